"""Measure a scripted expert: success rate over consecutive seeds, lengths, MuJoCo warnings.

Usage:
    pamae check-expert --task drawer_cycle --seeds 100 [--start 0]
    pamae check-expert --task all --seeds 100 --randomization 1   # every task at its full ranges

The task randomization is the config scale's (scales.<S>.data.randomization), as the demos are
collected, unless --randomization overrides it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from pamae.common.settings import RANDOMIZATION, add_config_arguments, step_config
from pamae.tasks import get_task, make_env
from pamae.tasks.rollout import run_expert_episode


def check_expert(
    task_id: str,
    num_seeds: int,
    start_seed: int,
    randomization: float,
    show_progress: bool = True,
) -> dict:
    """Run the expert on seeds start..start+num_seeds-1 and summarise the outcome."""
    spec = get_task(task_id)
    env = make_env(task_id, randomization=randomization, observations=False)
    expert = spec.expert_cls(env)
    lengths, failures, warnings, steps = [], [], 0, 0
    started = time.perf_counter()
    seeds = range(start_seed, start_seed + num_seeds)
    for seed in tqdm(seeds, desc=f"expert {task_id}", disable=not show_progress):
        record = run_expert_episode(env, expert, seed)
        steps += record.length
        warnings += record.mujoco_warnings
        if record.success:
            lengths.append(record.length)
        else:
            failures.append((seed, expert.stage_name))
    elapsed = time.perf_counter() - started
    env.close()
    return {
        "task": task_id,
        "seeds": num_seeds,
        "successes": len(lengths),
        "success_rate": len(lengths) / num_seeds,
        "mean_length": float(np.mean(lengths)) if lengths else float("nan"),
        "max_length": int(max(lengths)) if lengths else 0,
        "mujoco_warnings": warnings,
        "failures": failures,
        "steps_per_s": steps / elapsed,
    }


def format_report(result: dict) -> str:
    lines = [
        f"{result['task']}: {result['successes']}/{result['seeds']} successes "
        f"({100 * result['success_rate']:.1f}%), mean length {result['mean_length']:.1f} "
        f"(max {result['max_length']}), MuJoCo warnings {result['mujoco_warnings']}, "
        f"{result['steps_per_s']:.0f} steps/s"
    ]
    for seed, stage in result["failures"]:
        lines.append(f"  failed seed {seed} in stage {stage}")
    return "\n".join(lines)


SETTINGS = {"--randomization": RANDOMIZATION}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, SETTINGS)
    parser.add_argument("--task", required=True, help="task id, e.g. drawer_cycle, or 'all'")
    parser.add_argument("--seeds", type=int, default=100, help="number of consecutive seeds")
    parser.add_argument("--start", type=int, default=0, help="first seed")


def run(args: argparse.Namespace) -> None:
    from pamae.tasks import TASK_IDS

    _, settings = step_config(args, SETTINGS)
    if args.seeds <= 0:
        raise ValueError(f"--seeds must be positive, got {args.seeds}")
    for task_id in TASK_IDS if args.task == "all" else [args.task]:
        print(
            format_report(check_expert(task_id, args.seeds, args.start, settings["randomization"])),
            flush=True,
        )
