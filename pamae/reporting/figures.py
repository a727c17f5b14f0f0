"""`pamae figures`: the report's figures, drawn with seaborn from the generated tables.

success.png          success rate per method and task with Wilson 95% intervals
expert_usage.png     Fig. 1's heatmap: dominant-expert share over coarse phase and over
                     normalized progress, for each PAMAE variant evaluated (the config's
                     methods of kind pamae, in `methods:` order)
training_curves.png  fine-tuning loss (total and L_fm) per method, mean over seeds
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402

from pamae.common.atomic import atomic_file  # noqa: E402
from pamae.common.config import methods_of_kind  # noqa: E402
from pamae.common.settings import add_config_arguments, step_config  # noqa: E402
from pamae.reporting.metrics import usage_matrix  # noqa: E402
from pamae.reporting.tables import TASK_COLUMNS, load_tables  # noqa: E402

PROGRESS_BINS = 10


def save(fig: plt.Figure, path: Path) -> None:
    with atomic_file(path, overwrite=True) as tmp:
        fig.savefig(tmp, dpi=120, format="png", bbox_inches="tight")
    plt.close(fig)


def success_figure(cells: pd.DataFrame, path: Path) -> None:
    cells = cells.assign(task=cells["task"].map(TASK_COLUMNS).fillna(cells["task"]))
    methods = list(dict.fromkeys(cells["method"]))
    tasks = list(dict.fromkeys(cells["task"]))
    fig, ax = plt.subplots(figsize=(1.2 + 1.6 * len(tasks), 4))
    width = 0.8 / len(methods)
    palette = sns.color_palette("tab10", len(methods))
    for i, method in enumerate(methods):
        rows = cells[cells["method"] == method].set_index("task").reindex(tasks)
        x = np.arange(len(tasks)) + (i - (len(methods) - 1) / 2) * width
        err = np.vstack([rows["rate"] - rows["ci_low"], rows["ci_high"] - rows["rate"]]) * 100
        ax.bar(x, 100 * rows["rate"], width, yerr=err, capsize=2, color=palette[i], label=method)
    ax.set_xticks(np.arange(len(tasks)), tasks)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.set_title("Success per task, Wilson 95% intervals")
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    save(fig, path)


def usage_figure(chunks: pd.DataFrame, path: Path, pamae: list[str]) -> None:
    methods = [m for m in pamae if m in set(chunks.get("method", []))]
    chunks = chunks[chunks["dominant_expert"] >= 0]
    if not methods or chunks.empty:
        fig, ax = plt.subplots(figsize=(4, 2))
        ax.text(0.5, 0.5, "no PAMAE routing logs", ha="center", va="center")
        ax.axis("off")
        save(fig, path)
        return
    experts = int(chunks["dominant_expert"].max()) + 1
    fig, axes = plt.subplots(len(methods), 2, figsize=(9, 2.4 * len(methods)), squeeze=False)
    for row, method in enumerate(methods):
        mine = chunks[chunks["method"] == method]
        by_phase = usage_matrix(mine["dominant_expert"], mine["phase"], experts, 3)
        bins = np.minimum((mine["progress"] * PROGRESS_BINS).astype(int), PROGRESS_BINS - 1)
        by_progress = usage_matrix(mine["dominant_expert"], bins, experts, PROGRESS_BINS)
        for ax, matrix, xlabel, ticks in (
            (axes[row][0], by_phase, "coarse phase", ["0 pre", "1 contact", "2 post"]),
            (
                axes[row][1],
                by_progress,
                "normalized progress",
                [f"{(b + 0.5) / PROGRESS_BINS:.2f}" for b in range(PROGRESS_BINS)],
            ),
        ):
            sns.heatmap(
                matrix,
                ax=ax,
                vmin=0,
                vmax=1,
                cmap="viridis",
                cbar=True,
                xticklabels=ticks,
                yticklabels=[f"e{i}" for i in range(experts)],
            )
            ax.set_xlabel(xlabel)
            ax.set_ylabel(f"{method}\ndominant expert")
            ax.tick_params(axis="x", labelsize=6)
    fig.suptitle("Share of chunks whose dominant expert is e_i (columns sum to 1)")
    fig.tight_layout()
    save(fig, path)


def training_figure(loss_files: list[Path], path: Path) -> None:
    frames = []
    for file in loss_files:
        run_dir = file.parent
        table = pd.read_csv(file)
        table["method"] = run_dir.parent.parent.name
        table["seed"] = run_dir.parent.name
        frames.append(table)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    if frames:
        losses = pd.concat(frames, ignore_index=True)
        for ax, column, title in ((axes[0], "loss", "total fine-tuning loss"), (axes[1], "fm", "L_fm")):
            sns.lineplot(data=losses, x="step", y=column, hue="method", ax=ax, errorbar=None, linewidth=1)
            ax.set_yscale("log")
            ax.set_title(title)
            ax.legend(fontsize=6)
    save(fig, path)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # which methods are PAMAE variants
    parser.add_argument("--success", type=Path, required=True, help="reports/success.csv")
    parser.add_argument("--routing", type=Path, nargs="+", required=True, help="routing parquet files")
    parser.add_argument("--losses", type=Path, nargs="*", default=[], help="fine-tuning losses.csv files")
    parser.add_argument("--out-dir", type=Path, default=Path("reports/figures"))


def run(args: argparse.Namespace) -> None:
    config, _ = step_config(args)
    success_figure(pd.read_csv(args.success), args.out_dir / "success.png")
    usage_figure(
        load_tables(args.routing), args.out_dir / "expert_usage.png", methods_of_kind(config, "pamae")
    )
    training_figure(args.losses, args.out_dir / "training_curves.png")
    print(f"figures -> {args.out_dir}")
