"""Open-loop replay: how often do a recorded demo's actions, replayed blind, solve the eval states?

    python studies/replay_demos.py [--demos results/cpu/demos] [--replays 3] [--trials 10]

A calibration of what a scale's task randomization leaves to the policy: when replaying one
demo without looking solves most evaluation trial states, the scenes barely differ, and a
policy that fails them fails at reproducing the demonstrated motion (closed-loop precision),
not at adapting to the scene. Each of the first `--replays` demos of a task is replayed on the
trial states of evaluation seed 0 (`--eval-seed-start`, `--trials`, as `pamae eval` draws them)
in an env built with the store's own arguments; after its last action the arm holds still with
the last gripper command until the task's time limit (pamae.evaluation.references.replay_episode, which
the report's blind-replay reference rows run too). No rendering, one CPU thread.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import pamae.tasks  # noqa: F401 - registers the task envs with robosuite
from pamae.data.store import read_store
from pamae.evaluation.references import demo_actions, replay_episode
from pamae.tasks.sim import robosuite


def replay_task(store_dir: Path, replays: int, eval_seeds: list[int]) -> np.ndarray:
    """Success matrix (replays, trials) of the store's first demos on the given env seeds."""
    store = read_store(store_dir, columns=["episode_index"])
    env_args = store.info["env_args"]
    env = robosuite.make(env_args["env_name"], **env_args["env_kwargs"], has_offscreen_renderer=False)
    episodes = store.episodes["episode_index"].to_list()[:replays]
    results = np.zeros((len(episodes), len(eval_seeds)), dtype=bool)
    for i, episode in enumerate(episodes):
        _, actions = demo_actions(store_dir, episode)
        results[i] = [replay_episode(env, actions, seed, env.horizon).success for seed in eval_seeds]
    env.close()
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, default=Path("results/cpu/demos"), help="folder of task stores")
    parser.add_argument("--replays", type=int, default=3, help="demos replayed per task")
    parser.add_argument("--trials", type=int, default=10, help="trial states (eval seed 0's)")
    parser.add_argument("--eval-seed-start", type=int, default=1_000_000)
    args = parser.parse_args()
    stores = sorted(path for path in args.demos.iterdir() if (path / "meta").is_dir())
    if not stores:
        raise SystemExit(f"no demo stores under {args.demos}; run the workflow's collect step first")
    eval_seeds = [args.eval_seed_start + trial for trial in range(args.trials)]
    total = []
    for store_dir in stores:
        results = replay_task(store_dir, args.replays, eval_seeds)
        total.append(results.mean())
        per_demo = ", ".join(f"{int(row.sum())}/{row.size}" for row in results)
        print(f"{store_dir.name:15s} replayed blind: {100 * results.mean():5.1f} % ({per_demo} per demo)")
    print(f"{'average':15s}                {100 * np.mean(total):5.1f} %")


if __name__ == "__main__":
    main()
