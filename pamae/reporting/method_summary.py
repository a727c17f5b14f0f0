"""`pamae method-summary`: one method's success per task over all its seeds, with intervals.

The per-method target (`results/{scale}/methods/{method}/summary.csv`) lets a user rerun one
ablation and read its numbers without rebuilding the paper's tables.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pamae.common.settings import add_config_arguments, step_config
from pamae.reporting.tables import load_tables, success_cells, write_csv


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # reads no setting; a bad config or scale stops it all the same
    parser.add_argument("--episodes", type=Path, nargs="+", required=True, help="episode parquet files")
    parser.add_argument("--out", type=Path, required=True, help="CSV file to write")


def run(args: argparse.Namespace) -> None:
    step_config(args)
    episodes = load_tables(args.episodes)
    if episodes.empty:
        raise ValueError(f"no episodes in {', '.join(map(str, args.episodes))}")
    cells = success_cells(episodes)
    failures = episodes.groupby(["method", "task"], sort=False)["failure"].apply(
        lambda f: int((f != "").sum())
    )
    cells["simulator_failures"] = failures.to_numpy()
    cells["mean_steps"] = episodes.groupby(["method", "task"], sort=False)["steps"].mean().to_numpy()
    write_csv(cells, args.out)
    print(cells.to_string(index=False))
