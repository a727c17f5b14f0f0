"""`pamae report`: the paper's tables, our routing analysis and the comparison, from eval outputs.

Nothing here is typed by hand: every number comes from the per-episode and per-chunk Parquet
files that `pamae eval` wrote; the paper's own numbers are read from reports/paper/.

    table1.csv       Method x task success (%) + Avg., as the paper's Table I
    table2.csv       task x ablation success (%) + Avg., as the paper's Table II
    success.csv      long form: successes, trials, rate, Wilson 95% interval per (method, task)
    averages.csv     per-method average over tasks with a seed-level bootstrap 95% interval
    routing.csv      mean dominant-expert run length (chunks) and PCP per PAMAE variant
    comparison.md    ours beside the paper's, and a verdict on each of the paper's claims
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from pamae.data.store import atomic_file
from pamae.metrics import (
    bootstrap_mean_interval,
    mean_run_length,
    phase_conditioned_dominance_purity,
    wilson_interval,
)

TASK_COLUMNS = {
    "table_cleaning": "T.C.",
    "drawer_cycle": "D.C.",
    "lid_open": "L.O.",
    "shelf_insert": "S.I.",
    "cup_upright": "C.U.",
}
TABLE1_ROWS = {
    "pi0": "pi0",
    "pi0_labeled": "pi0 (labeled)",
    "pi05": "pi0.5",
    "progressvla": "ProgressVLA",
    "pamae_pi0": "PAMAE(pi0)",
    "pamae_pi05": "PAMAE(pi0.5)",
}
TABLE2_COLUMNS = {
    "pi0": "Base",
    "pamae_pi0_no_s1": "-S1",
    "pamae_pi0_no_route": "-R",
    "pamae_pi0_no_phase": "-P",
    "pamae_pi0": "Full",
}
PAMAE_METHODS = ("pamae_pi0", "pamae_pi05", "pamae_pi0_no_s1", "pamae_pi0_no_route", "pamae_pi0_no_phase")
BOOTSTRAP_SEED = 0
# with 2 seeds a seed-level bootstrap interval is only the span of the two values
MIN_SEEDS_FOR_VERDICT = 3
# success averages are sums of k/n fractions, whose float noise (~1e-17) must not decide a
# verdict: a tie computed in one row order can come out as +3e-17 ("same direction") in another
DIFFERENCE_DECIMALS = 12


def success_cells(episodes: pd.DataFrame) -> pd.DataFrame:
    """Long table: one row per (method, task) with the rate and its Wilson interval."""
    rows = []
    for (method, task), group in episodes.groupby(["method", "task"], sort=False):
        successes, trials = int(group["success"].sum()), len(group)
        low, high = wilson_interval(successes, trials)
        rows.append(
            {
                "method": method,
                "task": task,
                "successes": successes,
                "trials": trials,
                "rate": successes / trials,
                "ci_low": low,
                "ci_high": high,
            }
        )
    return pd.DataFrame(rows)


def per_seed_average(episodes: pd.DataFrame, method: str) -> pd.Series:
    """Success averaged over tasks for each training seed of `method` (index: seed)."""
    chosen = episodes[episodes["method"] == method]
    return chosen.groupby(["seed", "task"])["success"].mean().groupby("seed").mean()


def method_averages(episodes: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for method in episodes["method"].unique():
        per_seed = per_seed_average(episodes, method)
        low, high = bootstrap_mean_interval(per_seed.to_numpy(), seed=BOOTSTRAP_SEED)
        task_rates = episodes[episodes["method"] == method].groupby("task")["success"].mean()
        rows.append(
            {
                "method": method,
                "avg": task_rates.mean(),
                "ci_low": low,
                "ci_high": high,
                "seeds": len(per_seed),
            }
        )
    return pd.DataFrame(rows)


def percent_table(cells: pd.DataFrame, averages: pd.DataFrame, methods: dict[str, str]) -> pd.DataFrame:
    """Method rows x task columns in percent, with the task average as Avg."""
    rates = cells.pivot(index="method", columns="task", values="rate")
    present = [m for m in methods if m in rates.index]
    table = (100 * rates.reindex(index=present, columns=list(TASK_COLUMNS))).rename(columns=TASK_COLUMNS)
    table["Avg."] = 100 * averages.set_index("method").loc[present, "avg"]
    table.index = [methods[m] for m in present]
    return table.round(1)


def table1(cells: pd.DataFrame, averages: pd.DataFrame) -> pd.DataFrame:
    return percent_table(cells, averages, TABLE1_ROWS).rename_axis("Method").reset_index()


def table2(cells: pd.DataFrame, averages: pd.DataFrame) -> pd.DataFrame:
    wide = percent_table(cells, averages, TABLE2_COLUMNS).T
    return wide.rename_axis("Task").reset_index()


def routing_table(chunks: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for method in [m for m in PAMAE_METHODS if m in set(chunks["method"])]:
        chosen = chunks[chunks["method"] == method].sort_values(["task", "seed", "trial", "chunk"])
        episodes = [g["dominant_expert"].tolist() for _, g in chosen.groupby(["task", "seed", "trial"])]
        rows.append(
            {
                "method": method,
                "mean_run_length_chunks": mean_run_length(episodes),
                "PCP": 100 * phase_conditioned_dominance_purity(chosen["dominant_expert"], chosen["phase"]),
                "chunks": len(chosen),
            }
        )
    return pd.DataFrame(rows).round(3)


def paired_difference(
    episodes: pd.DataFrame, better: str, worse: str
) -> tuple[float, float, float, int] | None:
    """Mean over shared seeds of (avg success of `better` - of `worse`), bootstrap 95% interval, seeds."""
    a, b = per_seed_average(episodes, better), per_seed_average(episodes, worse)
    seeds = a.index.intersection(b.index)
    if len(seeds) == 0:
        return None
    diff = (a[seeds] - b[seeds]).to_numpy()
    low, high = bootstrap_mean_interval(diff, seed=BOOTSTRAP_SEED)
    mean, low, high = (round(float(x), DIFFERENCE_DECIMALS) for x in (diff.mean(), low, high))
    return mean, low, high, len(seeds)


def verdict(result: tuple[float, float, float, int] | None) -> str:
    """Our answer to one claim; a bootstrap over fewer than MIN_SEEDS_FOR_VERDICT seeds is no test."""
    if result is None:
        return "not measured (a method is missing)"
    mean, low, high, seeds = result
    if low > 0 and seeds < MIN_SEEDS_FOR_VERDICT:
        return (
            f"same direction, untested: {seeds} training seeds "
            f"(the bootstrap needs at least {MIN_SEEDS_FOR_VERDICT})"
        )
    if low > 0:
        return "supported (interval above 0)"
    if mean > 0:
        return "same direction, not significant (interval includes 0)"
    return "not supported (our difference is <= 0)"


def claims(episodes: pd.DataFrame) -> list[tuple[str, tuple[float, float, float, int] | None]]:
    """The paper's comparative claims as (statement, paired difference) pairs."""
    pairs = [
        ("PAMAE(pi0) beats its backbone pi0", "pamae_pi0", "pi0"),
        ("PAMAE(pi0.5) beats its backbone pi0.5", "pamae_pi05", "pi05"),
        ("PAMAE(pi0) beats pi0 (labeled): phase labels alone are not enough", "pamae_pi0", "pi0_labeled"),
        ("PAMAE(pi0) beats ProgressVLA: progress cues alone are not enough", "pamae_pi0", "progressvla"),
        ("Full beats -S1 (Stage-1 warm-up matters)", "pamae_pi0", "pamae_pi0_no_s1"),
        ("Full beats -R (routing alignment matters)", "pamae_pi0", "pamae_pi0_no_route"),
        ("Full beats -P (phase supervision matters)", "pamae_pi0", "pamae_pi0_no_phase"),
    ]
    return [(text, paired_difference(episodes, a, b)) for text, a, b in pairs]


def largest_drop(episodes: pd.DataFrame) -> tuple[str, tuple[float, float, float, int] | None]:
    """The claim that -R hurts most, tested like the others: the paired difference between the
    other ablation with the lowest average and -R (a 1-point gap in the averages is no finding)."""
    method_of = {name: method for method, name in TABLE2_COLUMNS.items()}
    averages = {
        name: per_seed_average(episodes, method_of[name]).mean()
        for name in ("-S1", "-P")
        if (episodes["method"] == method_of[name]).any()
    }
    if not averages:
        return "-R is the largest drop among the ablations", None
    runner_up = min(averages, key=averages.get)
    return (
        f"-R is the largest drop among the ablations ({runner_up}, the next lowest, minus -R)",
        paired_difference(episodes, method_of[runner_up], method_of["-R"]),
    )


def comparison_markdown(
    ours1: pd.DataFrame,
    ours2: pd.DataFrame,
    averages: pd.DataFrame,
    routing: pd.DataFrame,
    episodes: pd.DataFrame,
    paper_dir: Path,
    scale: str,
) -> str:
    paper1 = pd.read_csv(paper_dir / "table1.csv").set_index("Method")
    paper2 = pd.read_csv(paper_dir / "table2.csv").set_index("Task")
    avg = averages.set_index("method")
    seeds = int(episodes.groupby("method")["seed"].nunique().min())
    lines = [
        f"# Ours ({scale} scale) beside the paper",
        "",
        "Generated by `pamae report` from the evaluation outputs; regenerate, do not edit.",
        f"Trials per (method, task): {int(episodes.groupby(['method', 'task']).size().min())}; "
        f"training seeds per method: {seeds}.",
        "",
        "## Table I: success (%), ours / paper; Avg. with a seed-level bootstrap 95% interval",
        "",
        "| Method | " + " | ".join(TASK_COLUMNS.values()) + " | Avg. (ours, 95% CI) | Avg. (paper) |",
        "|---|" + "---|" * (len(TASK_COLUMNS) + 2),
    ]
    method_of = {v: k for k, v in TABLE1_ROWS.items()}
    for _, row in ours1.iterrows():
        name = row["Method"]
        cells = [f"{row[c]:.1f} / {paper1.loc[name, c]:.1f}" for c in TASK_COLUMNS.values()]
        a = avg.loc[method_of[name]]
        lines.append(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {row['Avg.']:.1f} ({100 * a['ci_low']:.1f}-{100 * a['ci_high']:.1f})"
            + f" | {paper1.loc[name, 'Avg.']:.1f} |"
        )
    lines += [
        "",
        "## Table II: ablations, success (%), ours / paper",
        "",
        "| Task | " + " | ".join(c for c in ours2.columns if c != "Task") + " |",
        "|---|" + "---|" * (len(ours2.columns) - 1),
    ]
    for _, row in ours2.iterrows():
        cells = [f"{row[c]:.1f} / {paper2.loc[row['Task'], c]:.1f}" for c in ours2.columns if c != "Task"]
        lines.append(f"| {row['Task']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## The paper's claims, tested on our numbers",
        "",
        "Difference = mean over training seeds of the task-averaged success difference (points), "
        "with a paired seed-level bootstrap 95% interval.",
        "",
        "| Claim | Difference (pts) | 95% CI | Verdict |",
        "|---|---|---|---|",
    ]
    for text, result in [*claims(episodes), largest_drop(episodes)]:
        numbers = (
            ("-", "-")
            if result is None
            else (f"{100 * result[0]:+.1f}", f"{100 * result[1]:+.1f} to {100 * result[2]:+.1f}")
        )
        lines.append(f"| {text} | {numbers[0]} | {numbers[1]} | {verdict(result)} |")
    lines += [
        "",
        "## Routing (paper: PAMAE(pi0) run length 8 chunks, PCP 89.0%)",
        "",
        "| Method | mean run length (chunks) | PCP (%) |",
        "|---|---|---|",
    ]
    for _, row in routing.iterrows():
        lines.append(f"| {row['method']} | {row['mean_run_length_chunks']:.2f} | {row['PCP']:.1f} |")
    return "\n".join(lines) + "\n"


def write_csv(frame: pd.DataFrame, path: Path) -> None:
    with atomic_file(path, overwrite=True) as tmp:
        frame.to_csv(tmp, index=False, float_format="%.4g")


def write_text(text: str, path: Path) -> None:
    with atomic_file(path, overwrite=True) as tmp:
        tmp.write_text(text)


def load_tables(files: list[Path]) -> pd.DataFrame:
    frames = [pd.read_parquet(f) for f in files]
    frames = [f for f in frames if len(f)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=Path, nargs="+", required=True, help="episode parquet files")
    parser.add_argument("--routing", type=Path, nargs="+", required=True, help="routing parquet files")
    parser.add_argument("--paper", type=Path, default=Path("reports/paper"), help="paper's numbers")
    parser.add_argument("--scale", required=True, help="scale name for the headings")
    parser.add_argument("--out-dir", type=Path, default=Path("reports"), help="where tables go")


def run(args: argparse.Namespace) -> None:
    episodes = load_tables(args.episodes)
    chunks = load_tables(args.routing)
    cells, averages = success_cells(episodes), method_averages(episodes)
    ours1, ours2 = table1(cells, averages), table2(cells, averages)
    routing = routing_table(chunks) if len(chunks) else pd.DataFrame()
    out = args.out_dir
    write_csv(ours1, out / "table1.csv")
    write_csv(ours2, out / "table2.csv")
    write_csv(cells, out / "success.csv")
    write_csv(averages, out / "averages.csv")
    write_csv(routing, out / "routing.csv")
    write_text(
        comparison_markdown(ours1, ours2, averages, routing, episodes, args.paper, args.scale),
        out / "comparison.md",
    )
    print(ours1.to_string(index=False))
    print(np.round(ours2.set_index("Task"), 1).to_string())
