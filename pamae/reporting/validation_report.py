"""`pamae validation-report`: held-out validation L_fm per method and task, with intervals.

Reads every fine-tuning run's validation_frames.parquet (the final model's val_fm per held-out
frame, raw action units) and validation.csv (the curve), and writes

    validation.csv         method, task, val_fm, ci_low, ci_high, start_val_fm, seeds, episodes;
                           `task = all` is the mean of the task means (as Table I's Avg.)
    validation_curves.png  val_fm (task = all) over fine-tuning steps, mean over seeds

val_fm is averaged over a method's seeds frame by frame; the 95% interval is a percentile
bootstrap over held-out episodes, resampled within each task, so it covers which demos were
held out, not the training seeds (which share one pretraining). start_val_fm is the mean over
seeds of step 0, the model fine-tuning starts from (for pi0: the pretrained dense VLA).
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
from pamae.common.settings import add_config_arguments, step_config  # noqa: E402
from pamae.common.table_digest import read_verified  # noqa: E402
from pamae.reporting.metrics import BootstrapResult, stratified_bootstrap  # noqa: E402

BOOTSTRAP_SEED = 0
RESAMPLES = 2000


def run_tables(run_dir: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(per-frame final val_fm, curve) of one run, tagged with its method and seed."""
    frames_file, curve_file = run_dir / "validation_frames.parquet", run_dir / "validation.csv"
    for path in (frames_file, curve_file):
        if not path.is_file():
            raise FileNotFoundError(
                f"{path} does not exist: the run has no held-out validation "
                "(scales.<S>.train.validation_episodes is 0, or the run predates it)"
            )
    curve = pd.read_csv(curve_file)
    method, seed = method_and_seed(run_dir)
    return (
        read_verified(frames_file).to_pandas().assign(method=method, seed=seed),
        curve.assign(method=method, seed=seed),
    )


def method_and_seed(run_dir: Path) -> tuple[str, int]:
    """results/{scale}/methods/{method}/seed{s}/train -> (method, s)."""
    seed_dir = run_dir.parent if run_dir.name == "train" else run_dir
    if not seed_dir.name.startswith("seed") or not seed_dir.name[4:].isdigit():
        raise ValueError(f"{run_dir}: expected a run directory .../{{method}}/seed{{s}}/train")
    return seed_dir.parent.name, int(seed_dir.name[4:])


def episode_means(frames: pd.DataFrame) -> pd.DataFrame:
    """val_fm per (method, task, episode): mean over the method's seeds and the episode's frames."""
    per_frame = frames.groupby(["method", "task", "episode", "frame"], sort=True)["val_fm"].mean()
    return per_frame.groupby(["method", "task", "episode"]).mean().reset_index()


def interval(episodes: pd.DataFrame) -> BootstrapResult:
    """Task-averaged val_fm of these episodes, episodes resampled within each task."""
    return stratified_bootstrap(
        episodes["val_fm"],
        episodes["task"],
        np.zeros(len(episodes)),
        seed=BOOTSTRAP_SEED,
        n_resamples=RESAMPLES,
    )


def summary(frames: pd.DataFrame, curves: pd.DataFrame) -> pd.DataFrame:
    rows = []
    episodes = episode_means(frames)
    for method, group in episodes.groupby("method", sort=False):
        start = curves[(curves["method"] == method) & (curves["step"] == 0)].groupby("task")["val_fm"].mean()
        seeds = int(frames.loc[frames["method"] == method, "seed"].nunique())
        for task in [*sorted(group["task"].unique()), "all"]:
            chosen = group if task == "all" else group[group["task"] == task]
            result = interval(chosen)
            rows.append(
                {
                    "method": method,
                    "task": task,
                    "val_fm": result.estimate,
                    "ci_low": result.low,
                    "ci_high": result.high,
                    "start_val_fm": float(start.get(task, np.nan)),
                    "seeds": seeds,
                    "episodes": len(chosen),
                }
            )
    return pd.DataFrame(rows)


def curve_figure(curves: pd.DataFrame, path: Path) -> None:
    overall = curves[curves["task"] == "all"].groupby(["method", "step"], sort=False)["val_fm"].mean()
    overall = overall.reset_index()
    fig, ax = plt.subplots(figsize=(7, 4))
    sns.lineplot(data=overall, x="step", y="val_fm", hue="method", ax=ax, marker="o", markersize=3)
    ax.set_yscale("log")
    ax.set_xlabel("fine-tuning step")
    ax.set_ylabel("held-out val L_fm (raw action units)")
    ax.set_title("Validation L_fm, mean over seeds (task average)")
    ax.legend(fontsize=7, ncols=2)
    with atomic_file(path, overwrite=True) as tmp:
        fig.savefig(tmp, dpi=120, format="png", bbox_inches="tight")
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # reads no setting; a bad config or scale stops it all the same
    parser.add_argument("--runs", type=Path, nargs="+", required=True, help="fine-tuning run directories")
    parser.add_argument("--out", type=Path, required=True, help="validation.csv to write")
    parser.add_argument("--figure", type=Path, required=True, help="validation_curves.png to write")


def run(args: argparse.Namespace) -> None:
    step_config(args)
    tables = [run_tables(Path(run_dir)) for run_dir in args.runs]
    frames = pd.concat([t[0] for t in tables], ignore_index=True)
    curves = pd.concat([t[1] for t in tables], ignore_index=True)
    table = summary(frames, curves)
    with atomic_file(args.out, overwrite=True) as tmp:
        table.to_csv(tmp, index=False, float_format="%.6g")
    curve_figure(curves, args.figure)
    print(table[table["task"] == "all"].to_string(index=False))
