"""`pamae data-summary`: one row per task describing the demos and their phase labels."""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from pamae.common.atomic import atomic_file
from pamae.common.settings import add_config_arguments, step_config
from pamae.data.labels import PHASES, check_labels, expert_agreement, read_label_table
from pamae.data.store import read_store


def summarize_task(demos: Path, labels_file: Path) -> dict:
    """Episode counts, expert success, lengths, phase shares and labeler agreement of one task."""
    from pamae.tasks import get_task

    store = read_store(demos, columns=["episode_index", "frame_index"])
    check_labels(labels_file, demos)
    labels = read_label_table(labels_file)
    if len(labels) != len(store.frames):
        raise ValueError(f"{labels_file} has {len(labels)} rows but {demos} has {len(store.frames)} frames")
    task_id = store.info["task"]
    expert = store.info["expert"]
    shares = labels["phase"].value_counts(normalize=True).reindex(PHASES, fill_value=0.0)
    phases_per_episode = labels.groupby("episode_index")["phase"].nunique()
    return {
        "task": task_id,
        "episodes": len(store.episodes),
        "frames": len(store.frames),
        "expert_attempts": expert["attempts"],
        "expert_success_rate": expert["successes"] / expert["attempts"],
        "mean_episode_length": store.episodes["length"].mean(),
        "phase0_share": shares[0],
        "phase1_share": shares[1],
        "phase2_share": shares[2],
        "episodes_with_all_phases": float((phases_per_episode == len(PHASES)).mean()),
        "labeler_agreement": expert_agreement(labels, get_task(task_id).expert_cls.stage_phases),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # the scale's name is written into the table
    parser.add_argument("--demos", type=Path, nargs="+", required=True, help="one store per task")
    parser.add_argument("--labels", type=Path, nargs="+", required=True, help="labels, same order")
    parser.add_argument("--out", type=Path, required=True, help="CSV file to write")


def run(args: argparse.Namespace) -> None:
    config, _ = step_config(args)
    if len(args.demos) != len(args.labels):
        raise ValueError(f"got {len(args.demos)} --demos but {len(args.labels)} --labels")
    rows = [summarize_task(d, lab) for d, lab in zip(args.demos, args.labels, strict=True)]
    table = pd.DataFrame(rows)
    table.insert(0, "scale", config["scale"])
    with atomic_file(args.out, overwrite=True) as tmp:
        table.to_csv(tmp, index=False, float_format="%.4f")
    print(table.to_string(index=False))
