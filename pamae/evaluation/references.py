"""`pamae reference`: what a non-learned controller scores on the methods' own trial states.

Two references, neither a method and neither trained; they say what "competent" means on a task:

    expert   the scripted expert that collected the demos (pamae.tasks.rollout.run_expert_episode),
             in closed loop on the true simulator state: the ceiling of a policy that imitates it
    replay   blind, open-loop replay of one training demo's executed actions (a DART store's
             perturbed ones, not its expert labels) from the trial's start state: what a policy
             gets that reproduces the demonstrated motion without looking. The demo is the first
             episode of the task's fine-tuning store (training never holds it out: validation
             holds out the last episodes of a store). After its last action the arm holds still
             with the last gripper command until the time limit

Trial t of training seed s starts from env seed `eval_seed_start + s * trials + t`, in an env
built by pamae.evaluation.eval's own builder at the scale's randomization, so every reference episode is
paired with the methods' episode of the same (task, seed, trial). Neither reads images: no
rendering, one CPU thread. Settings come from the config's scale (`--config FILE --scale NAME`);
each flag of SETTINGS overrides one.

Output (Parquet, written atomically, the sha256 of its values in its metadata): one row per
episode in `pamae eval`'s episode columns, `method` being the reference's name. A physics
fault (a MuJoCo warning; pamae.tasks.physics) ends a replay as a failure, as in evaluation; an
expert episode with a MuJoCo warning counts as a failure with the warning count in `failure`.
An exception stops the job.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pamae.common.atomic import atomic_files, check_file_outputs, written_by
from pamae.common.settings import add_config_arguments, output_file, step_config
from pamae.common.table_digest import write_table
from pamae.evaluation.engine import make_eval_envs
from pamae.evaluation.eval import SETTINGS as EVAL_SETTINGS
from pamae.tasks import get_task
from pamae.tasks.base import PamaeTask
from pamae.tasks.demonstrator import ScriptedExpert
from pamae.tasks.physics import mj_data, physics_fault, warning_counts
from pamae.tasks.rollout import run_expert_episode

REFERENCES = ("expert", "replay")

SETTINGS = {
    flag: EVAL_SETTINGS[flag] for flag in ("--trials", "--max-steps", "--eval-seed-start", "--randomization")
}

STEP = "reference"  # recorded in the table's Parquet metadata: what --overwrite may replace
WHAT = "a reference table"


@dataclass(frozen=True)
class ReferenceEpisode:
    success: bool
    steps: int
    failure: str = ""
    progress: float = 0.0  # the furthest point of the task's sub-goal chain, as evaluation records it


@dataclass(frozen=True)
class Blind:
    """What pamae.evaluation.eval's env builder asks of a policy, for a controller that reads no images."""

    needs_images: bool = False
    needs_env_state: bool = False
    image_size: int = 84


def trial_env_seeds(seed: int, trials: int, eval_seed_start: int) -> list[int]:
    """The env seeds of training seed `seed`'s trials, as `pamae eval` draws them."""
    return [eval_seed_start + seed * trials + trial for trial in range(trials)]


def time_limit(task_id: str, max_steps: int | None) -> int:
    """The episode time limit evaluation uses: max_steps, else the task's own horizon."""
    return max_steps or get_task(task_id).env_cls.default_horizon


def make_reference_env(task_id: str, randomization: float) -> PamaeTask:
    """An env built exactly as evaluation builds a non-rendering policy's (same trial states)."""
    return make_eval_envs(task_id, 1, Blind(), randomization)[0]


def replay_episode(env: PamaeTask, actions: np.ndarray, env_seed: int, max_steps: int) -> ReferenceEpisode:
    """Replay `actions` open loop from the trial state of `env_seed`; after the last one, hold
    the arm still with the last gripper command, until success or `max_steps` steps."""
    env.reset_episode(env_seed)
    counts_at_reset = warning_counts(mj_data(env.sim))
    hold = np.zeros(actions.shape[1])
    hold[-1] = actions[-1, -1]
    progress = 0.0
    for t in range(max_steps):
        action = np.asarray(actions[t] if t < len(actions) else hold, dtype=np.float64)
        _, _, _, info = env.step(action)
        fault = physics_fault(mj_data(env.sim), counts_at_reset, action)
        if fault is not None:
            return ReferenceEpisode(False, t + 1, f"physics: {fault}, step {t}", progress)
        progress = max(progress, env.progress(info["success"]))
        if info["success"]:
            return ReferenceEpisode(True, t + 1, progress=progress)
    return ReferenceEpisode(False, max_steps, progress=progress)


def expert_episode(env: PamaeTask, expert: ScriptedExpert, env_seed: int, max_steps: int) -> ReferenceEpisode:
    """The task's scripted expert (built on `env`) in closed loop from the trial state of `env_seed`."""
    reached = [0.0]

    def track(info: dict) -> None:
        reached[0] = max(reached[0], env.progress(info["success"]))

    record = run_expert_episode(env, expert, env_seed, max_steps=max_steps, on_step=track)
    if record.mujoco_warnings:
        failure = f"physics: {record.mujoco_warnings} MuJoCo warnings"
        return ReferenceEpisode(False, record.length, failure, reached[0])
    return ReferenceEpisode(record.success, record.length, progress=reached[0])


def demo_actions(store_dir: Path, episode: int | None = None) -> tuple[int, np.ndarray]:
    """(episode index, actions (T, action_dim)) of one demo of a store: `episode`, or its first.

    The actions the env executed: a DART store's `action` column holds the expert's labels, which
    replayed would not retrace the demo, so its `action.executed` column is replayed instead."""
    from pamae.data.store import EXECUTED_ACTION_KEY, read_info, read_store

    executed = EXECUTED_ACTION_KEY in read_info(Path(store_dir)).get("features", {})
    key = EXECUTED_ACTION_KEY if executed else "action"
    store = read_store(store_dir, columns=["episode_index", "frame_index", key])
    episodes = store.episodes["episode_index"].to_list()
    if not episodes:
        raise ValueError(f"demo store {store_dir} has no episodes")
    chosen = min(episodes) if episode is None else episode
    if chosen not in episodes:
        raise ValueError(f"demo store {store_dir} has no episode {chosen}; it has {len(episodes)}")
    frames = store.frames[store.frames["episode_index"] == chosen].sort_values("frame_index")
    return int(chosen), np.stack(frames[key].to_numpy()).astype(np.float64)


def reference_episodes(
    reference: str,
    task_id: str,
    seed: int,
    trials: int,
    eval_seed_start: int,
    randomization: float,
    max_steps: int | None = None,
    replayed: np.ndarray | None = None,
) -> pd.DataFrame:
    """Episode table of `reference` on the trial states of training seed `seed` (module doc);
    `replayed`: the actions the replay reference replays (demo_actions)."""
    if reference not in REFERENCES:
        raise ValueError(f"unknown reference {reference!r}; references: {', '.join(REFERENCES)}")
    if trials <= 0:
        raise ValueError(f"--trials must be positive, got {trials}")
    if (reference == "replay") != (replayed is not None):
        raise ValueError("the replay reference, and only it, replays a demo's actions")
    limit = time_limit(task_id, max_steps)
    env = make_reference_env(task_id, randomization)
    expert = get_task(task_id).expert_cls(env) if replayed is None else None
    rows = []
    try:
        for trial, env_seed in enumerate(trial_env_seeds(seed, trials, eval_seed_start)):
            if expert is not None:
                result = expert_episode(env, expert, env_seed, limit)
            else:
                result = replay_episode(env, replayed, env_seed, limit)
            rows.append(
                {
                    "method": reference,
                    "task": task_id,
                    "seed": seed,
                    "trial": trial,
                    "env_seed": env_seed,
                    "success": result.success,
                    "steps": result.steps,
                    "failure": result.failure,
                    "progress": float(result.progress),
                    "action_noise": 0.0,
                    "forced_experts": "",
                }
            )
    finally:
        env.close()
    return pd.DataFrame(rows)


def write_reference_table(episodes: pd.DataFrame, out: Path, overwrite: bool) -> None:
    """Write a reference's episodes atomically, recording the step and the sha256 of the values
    (pamae.common.table_digest), as `pamae eval` does its tables."""
    with atomic_files([out], overwrite, written_by(STEP), WHAT) as (tmp,):
        write_table(episodes, tmp, STEP)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, SETTINGS)
    parser.add_argument("--reference", required=True, choices=REFERENCES, help="which reference runs")
    parser.add_argument("--task", required=True, help="task id")
    parser.add_argument("--seed", type=int, required=True, help="training seed index (selects trial states)")
    parser.add_argument(
        "--demos", type=Path, default=None, help="the task's fine-tuning demo store (replay only)"
    )
    parser.add_argument("--out", type=Path, required=True, help="episodes parquet to write")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")


def run(args: argparse.Namespace) -> None:
    _, settings = step_config(args, SETTINGS)
    output_file(args.out, "--out")
    check_file_outputs([args.out], args.overwrite, written_by(STEP), WHAT)  # before any episode
    demo, replayed = {}, None
    if args.reference == "replay":
        if args.demos is None:
            raise ValueError("--reference replay needs --demos, the task's fine-tuning demo store")
        if not args.demos.is_dir():
            raise FileNotFoundError(f"demo store {args.demos} does not exist")
        episode, replayed = demo_actions(args.demos)
        demo = {"demo_episode": episode}
    episodes = reference_episodes(
        args.reference,
        args.task,
        args.seed,
        settings["trials"],
        settings["eval_seed_start"],
        settings["randomization"],
        max_steps=settings["max_steps"],
        replayed=replayed,
    )
    write_reference_table(episodes, args.out, args.overwrite)
    summary = {"reference": args.reference, "task": args.task, "seed": args.seed, **demo}
    print(json.dumps({**summary, "success_rate": float(episodes["success"].mean())}))
