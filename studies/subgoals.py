"""How far policies get through a task's ordered sub-goals in its evaluation trials (prints counts).

    python studies/subgoals.py --task lid_open \
        --policy pi0=results/cpu/methods/pi0/seed0/train/model.pt \
        --policy pamae_pi0=results/cpu/methods/pamae_pi0/seed0/train/model.pt [--trials 50] [--seed 0]

Runs the evaluation's own trials (`pamae.evaluation.engine.run_episodes`, the env seeds of `pamae eval
--seed S --trials N`, the scale's execute and randomization) and records, per trial, the
furthest of the task's sub-goals (`reward_stages()`, in the expert's order; docs/tasks.md names
them) that was ever reached during the episode: where a policy that fails stops. For Lid-Open
also the largest lid angle of each trial.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from pamae.common.config import DEFAULT_CONFIG, load_config, scale_settings
from pamae.evaluation.engine import make_eval_envs, run_episodes
from pamae.models.policy import load_policy
from pamae.tasks.base import PamaeTask


def furthest_subgoal(env: PamaeTask) -> int:
    """Index of the last sub-goal whose progress is defined (reached) now; 0 = only the first."""
    return max((i for i, value in enumerate(env.reward_stages()) if value is not None), default=0)


def measure(
    policy_path: Path, task: str, trials: int, seed: int, batch: int, max_steps: int | None, config: dict
) -> tuple[int, np.ndarray, list[float]]:
    """(successes, trials per furthest sub-goal, largest lid angle per trial where the task has one)."""
    settings = scale_settings(config)
    policy = load_policy(policy_path)
    envs = make_eval_envs(task, min(batch, trials), policy, settings["data"]["randomization"])
    seeds = [config["eval_seed_start"] + seed * trials + trial for trial in range(trials)]
    furthest: dict[int, int] = {}
    lid: dict[int, float] = {}

    def on_step(index: int, env: PamaeTask) -> None:
        furthest[index] = max(furthest.get(index, 0), furthest_subgoal(env))
        if hasattr(env, "lid_angle"):
            lid[index] = max(lid.get(index, 0.0), float(env.lid_angle()))

    try:
        horizon = max_steps or envs[0].default_horizon
        logs = run_episodes(envs, policy, seeds, settings["eval"]["execute"], horizon, 0.0, None, on_step)
        stages = len(envs[0].reward_stages())
    finally:
        for env in envs:
            env.close()
    counts = np.bincount([furthest[i] for i in range(trials)], minlength=stages)
    return sum(log.success for log in logs), counts, [lid[i] for i in sorted(lid)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--policy", action="append", required=True, help="NAME=PATH to a model.pt")
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0, help="the evaluation seed whose trials to run")
    parser.add_argument("--batch", type=int, default=10)
    parser.add_argument("--max-steps", type=int, default=None, help="default: the task's horizon")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--scale", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = load_config(args.config, args.scale)
    for entry in args.policy:
        name, _, path = entry.partition("=")
        successes, counts, lid = measure(
            Path(path), args.task, args.trials, args.seed, args.batch, args.max_steps, config
        )
        reached = ", ".join(f"{i + 1}: {int(c)}" for i, c in enumerate(counts))
        print(
            f"{name} {args.task}: {successes} of {args.trials} succeeded; "
            f"trials by furthest sub-goal {reached}"
        )
        if lid:
            print(
                f"{name} {args.task}: largest lid angle per trial, "
                f"median {np.median(lid):.2f} rad, max {max(lid):.2f}"
            )


if __name__ == "__main__":
    main()
