"""`pamae collect`: run a task's scripted expert on consecutive seeds, keep the successes.

No rendering happens here; `pamae render` fills the images from the stored sim states.
Episode k is tried on seed `--seed + attempt`; collection stops after `--episodes` successes
or fails (writing nothing) after `--max-attempts` tries. All three, and the task randomization,
come from the config's demo split (`--split demos`: scales.<S>.data, `--split pretrain`:
scales.<S>.data.pretrain); max attempts = episodes x scales.<S>.data.max_attempts_factor.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from pamae.common.atomic import check_replaceable
from pamae.common.heap import frozen_heap
from pamae.common.settings import Setting, add_config_arguments, lookup, step_config
from pamae.common.step_reads import SPLIT_BLOCKS
from pamae.data.store import EXECUTED_ACTION_KEY, is_store
from pamae.data.store_write import write_store
from pamae.tasks import TASK_IDS, get_task, make_env
from pamae.tasks.rollout import EpisodeRecord, run_expert_episode
from pamae.tasks.sim import panda_osc_config


def split_settings(block: str) -> dict[str, Setting]:
    """The settings of the demo split whose config block is `block`."""
    return {
        "--episodes": Setting(f"{block}.demos_per_task", int, "successful episodes to keep"),
        "--seed": Setting(f"{block}.demo_seed_start", int, "seed of the first attempt"),
        "--randomization": Setting(f"{block}.randomization", float, "task randomization factor in (0, 1]"),
        "--dart-noise": Setting(
            f"{block}.dart_noise", float, "std of the noise on the executed arm actions (DART; 0: none)"
        ),
    }


MAX_ATTEMPTS_FACTOR = Setting("scale.data.max_attempts_factor", float, "attempts per episode kept")


def package_versions() -> dict[str, str]:
    names = ("pamae", "robosuite", "mujoco", "numpy", "pyarrow", "torch")
    found = {}
    for name in names:
        try:
            found[name] = version(name)
        except Exception:  # noqa: BLE001 - a missing optional package is simply not recorded
            continue
    found["python"] = platform.python_version()
    return found


def collection_env_kwargs(randomization: float) -> dict:
    """Everything `robosuite.make(env_name, **kwargs)` needs to rebuild the collection env."""
    return {"robots": "Panda", "controller_configs": panda_osc_config(), "randomization": randomization}


def records_to_tables(records: list[EpisodeRecord], fps: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Frames and episodes tables in the store's column names (task_index is a placeholder:
    `write_store` sets it to the row of the episode's instruction in meta/tasks.parquet)."""
    frame_parts, episode_rows, start = [], [], 0
    for episode_index, rec in enumerate(records):
        n = rec.length
        frame_parts.append(
            pd.DataFrame(
                {
                    "index": np.arange(start, start + n, dtype=np.int64),
                    "episode_index": np.full(n, episode_index, dtype=np.int64),
                    "frame_index": np.arange(n, dtype=np.int64),
                    "timestamp": (np.arange(n) / fps).astype(np.float32),
                    "task_index": np.zeros(n, dtype=np.int64),
                    "observation.state": list(np.asarray(rec.robot_states, dtype=np.float32)),
                    "action": list(np.asarray(rec.actions, dtype=np.float32)),
                    "sim_state": list(np.asarray(rec.sim_states, dtype=np.float64)),
                    "observation.eef_pos": list(np.asarray(rec.eef_pos, dtype=np.float32)),
                    "observation.gripper": np.asarray(rec.gripper, dtype=np.float32),
                    "expert_stage": np.asarray(rec.stages, dtype=np.int64),
                    # DART: the perturbed actions the env executed, which a replay reproduces
                    **(
                        {EXECUTED_ACTION_KEY: list(np.asarray(rec.executed_actions, dtype=np.float32))}
                        if rec.executed_actions
                        else {}
                    ),
                }
            )
        )
        episode_rows.append(
            {
                "episode_index": episode_index,
                "length": n,
                "seed": rec.seed,
                "success": rec.success,
                "instruction": rec.instruction,
                "task_index": 0,
                "model_file": rec.model_file,
                "ep_meta": json.dumps(rec.ep_meta, sort_keys=True),
                "dataset_from_index": start,
                "dataset_to_index": start + n,
                "mujoco_warnings": rec.mujoco_warnings,
            }
        )
        start += n
    return pd.concat(frame_parts, ignore_index=True), pd.DataFrame(episode_rows)


def collect(
    task_id: str,
    episodes: int,
    seed: int,
    out: Path,
    max_attempts: int | None = None,
    overwrite: bool = False,
    show_progress: bool = True,
    randomization: float = 1.0,
    dart_noise: float = 0.0,
) -> dict:
    """Collect `episodes` successful expert demos of `task_id` into the store at `out`
    (`dart_noise` > 0: executed actions perturbed, clean expert actions recorded)."""
    spec = get_task(task_id)
    if episodes <= 0:
        raise ValueError(f"--episodes must be positive, got {episodes}")
    if not math.isfinite(dart_noise) or dart_noise < 0:
        raise ValueError(f"--dart-noise must be a finite number >= 0, got {dart_noise}")
    max_attempts = math.ceil(2 * episodes) if max_attempts is None else max_attempts
    if max_attempts < episodes:
        raise ValueError(f"--max-attempts ({max_attempts}) is smaller than --episodes ({episodes})")
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists; pass --overwrite to replace it")
    if overwrite:
        check_replaceable(out, is_store, "a demo store")  # before minutes of collection, not after
    env_kwargs = collection_env_kwargs(randomization)
    records: list[EpisodeRecord] = []
    attempts = 0
    with frozen_heap():  # the automatic full collections and robosuite's at close (pamae.common.heap)
        env = make_env(task_id, **env_kwargs, observations=False)  # the recorder reads the sim itself
        expert = spec.expert_cls(env)
        with tqdm(total=episodes, desc=f"collect {task_id}", disable=not show_progress) as bar:
            while len(records) < episodes and attempts < max_attempts:
                record = run_expert_episode(env, expert, seed + attempts, action_noise=dart_noise)
                attempts += 1
                if record.success:
                    records.append(record)
                    bar.update(1)
                bar.set_postfix(attempts=attempts)
        env.close()
    if len(records) < episodes:
        raise RuntimeError(
            f"{task_id}: the expert succeeded on only {len(records)} of {attempts} attempts "
            f"(seeds {seed}..{seed + attempts - 1}); needed {episodes}. Nothing was written."
        )
    fps = int(env.control_freq)
    frames, episode_table = records_to_tables(records, fps)
    info = {
        "fps": fps,
        "robot_type": "panda",
        "task": task_id,
        "env_args": {"env_name": spec.env_name, "env_kwargs": env_kwargs},
        "expert": {
            "attempts": attempts,
            "successes": len(records),
            "first_seed": seed,
            # DART: std of the noise the executed arm actions carried (the recorded ones are clean)
            **({"dart_noise": dart_noise} if dart_noise else {}),
        },
        "versions": package_versions(),
    }
    write_store(out, info, episode_table, frames, overwrite=overwrite)
    return info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, split_settings("scale.data<.pretrain>"))
    parser.add_argument("--task", required=True, help=f"one of {', '.join(TASK_IDS)}")
    parser.add_argument(
        "--split",
        choices=tuple(SPLIT_BLOCKS),
        default="demos",
        help="the config's demo split to collect (default demos)",
    )
    parser.add_argument(
        "--max-attempts",
        type=int,
        default=None,
        help=f"give up after this many (default: episodes x {MAX_ATTEMPTS_FACTOR.path()})",
    )
    parser.add_argument("--out", type=Path, required=True, help="store directory to create")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")


def run(args: argparse.Namespace) -> None:
    config, split = step_config(args, split_settings(SPLIT_BLOCKS[args.split]))
    max_attempts = args.max_attempts
    if max_attempts is None:
        max_attempts = int(split["episodes"] * lookup(config, MAX_ATTEMPTS_FACTOR, args.config))
    info = collect(
        args.task,
        split["episodes"],
        split["seed"],
        args.out,
        max_attempts,
        args.overwrite,
        randomization=split["randomization"],
        dart_noise=split["dart_noise"],
    )
    expert = info["expert"]
    print(
        f"{args.task}: kept {expert['successes']} episodes from {expert['attempts']} attempts "
        f"({100 * expert['successes'] / expert['attempts']:.1f}% expert success) -> {args.out}"
    )
