"""`pamae report`: the paper's tables, our routing analysis and the comparison, from eval outputs.

Nothing here is typed by hand: every number comes from the per-episode and per-chunk Parquet
files that `pamae eval` wrote; the paper's own numbers are read from reports/paper/. Which
methods the tables show, in which order and under which names, is the config's `report:` block;
the routing analysis covers the methods of kind pamae (Layout).

    table1.csv       Method x task success (%) + Avg., as the paper's Table I; below the methods
                     (kind "method") the reference rows (kind "reference": the scripted expert
                     and the blind replay of a demo, pamae.references, on the same trial states;
                     the config's report.references), which never enter a claim
    table2.csv       task x ablation success (%) + Avg., as the paper's Table II
    success.csv      long form: successes, trials, rate, Wilson 95% interval per (method, task),
                     the references' rows included
    averages.csv     per-method (and per-reference) average over tasks with an episode-level
                     bootstrap 95% interval stratified by (task, seed): it covers trial
                     sampling, not training seeds
    claims.csv       each of the paper's claims (and a positive control) as a paired comparison
                     per matched episode (pamae.claims): difference, bootstrap interval, exact
                     McNemar p, the exact MDE and power at the claimed gain, the verdict, and the
                     difference on each training seed's pairs
    routing.csv      dominant-expert run length (chunks), PCP, pair PCP and NMI per PAMAE variant,
                     beside two reference routers on the same chunks: one following the phase
                     labels, one never switching (references, not ceilings)
    comparison.md    ours beside the paper's, and the verdicts
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pamae.atomic import atomic_file
from pamae.claims import (
    ALPHA,
    BOOTSTRAP_SEED,
    CONTRADICTED,
    CONTROL_DESIGNED_DROP,
    EPISODE_KEYS,
    EXCLUDED,
    POWER,
    SUPPORTED,
    claims_table,
)
from pamae.config import add_config_arguments, methods_of_kind, step_config
from pamae.metrics import (
    constant_router_run_length,
    label_router_pcp,
    label_router_run_length,
    mean_run_length,
    normalized_mutual_information,
    phase_conditioned_dominance_purity,
    stratified_bootstrap,
    wilson_interval,
)

TASK_COLUMNS = {
    "table_cleaning": "T.C.",
    "drawer_cycle": "D.C.",
    "lid_open": "L.O.",
    "shelf_insert": "S.I.",
    "cup_upright": "C.U.",
}


@dataclass(frozen=True)
class Layout:
    """What the report shows: Table I's rows and Table II's columns (method -> label, in order;
    the config's report.table1 and report.table2), the PAMAE variants of the routing table and
    Table I's reference rows (reference -> label, report.references)."""

    table1: dict[str, str]
    table2: dict[str, str]
    pamae: tuple[str, ...]
    references: dict[str, str] = field(default_factory=dict)

    @classmethod
    def from_config(cls, config: dict) -> Layout:
        report = config["report"]
        return cls(
            dict(report["table1"]),
            dict(report["table2"]),
            tuple(methods_of_kind(config, "pamae")),
            dict(report.get("references", {})),
        )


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


def method_averages(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per method: the task average and its episode bootstrap interval stratified by (task, seed).

    Training seeds share one pretraining and there are few of them, so the interval is over the
    sampling of trial states given the trained policies, never over seeds.
    """
    rows = []
    for method in episodes["method"].unique():
        chosen = episodes[episodes["method"] == method]
        result = stratified_bootstrap(
            chosen["success"].astype(np.float64), chosen["task"], chosen["seed"], seed=BOOTSTRAP_SEED
        )
        rows.append(
            {
                "method": method,
                "avg": result.estimate,
                "ci_low": result.low,
                "ci_high": result.high,
                "seeds": chosen["seed"].nunique(),
                "episodes": len(chosen),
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


METHOD, REFERENCE = "method", "reference"  # table1.csv's `kind` column


def table1(
    cells: pd.DataFrame,
    averages: pd.DataFrame,
    rows: dict[str, str],
    references: dict[str, str] | None = None,
) -> pd.DataFrame:
    """The methods' rows in `rows` order, then the references' (kind marks which is which)."""
    parts = []
    for kind, labels in ((METHOD, rows), (REFERENCE, references or {})):
        part = percent_table(cells, averages, labels).rename_axis("Method").reset_index()
        part.insert(1, "kind", kind)
        if kind == METHOD or len(part):
            parts.append(part)
    return pd.concat(parts, ignore_index=True)


def table2(cells: pd.DataFrame, averages: pd.DataFrame, columns: dict[str, str]) -> pd.DataFrame:
    wide = percent_table(cells, averages, columns).T
    return wide.rename_axis("Task").reset_index()


def routing_table(chunks: pd.DataFrame, methods: tuple[str, ...]) -> pd.DataFrame:
    """Run length, PCP, pair PCP and NMI per PAMAE variant, beside two reference routers on the
    same chunks: the label router (follows the phase labels: NMI 1) and the constant router (one
    expert throughout: PCP 100, NMI 0). Neither is a ceiling; NMI separates them."""
    rows = []
    for method in [m for m in methods if m in set(chunks["method"])]:
        chosen = chunks[chunks["method"] == method].sort_values([*EPISODE_KEYS, "chunk"], kind="stable")
        episodes = [g for _, g in chosen.groupby(EPISODE_KEYS)]
        dominant, phase = chosen["dominant_expert"], chosen["phase"]
        phases = [g["phase"].tolist() for g in episodes]
        constant = np.zeros(len(chosen), dtype=int)
        rows.append(
            {
                "method": method,
                "mean_run_length_chunks": mean_run_length([g["dominant_expert"].tolist() for g in episodes]),
                "PCP": 100 * phase_conditioned_dominance_purity(dominant, phase),
                "chunks": len(chosen),
                "label_router_run_length": label_router_run_length(phases),
                "label_router_pcp": 100 * label_router_pcp(phase),
                # the earlier prior design gave the pair {2y, 2y+1} of each phase equal mass
                "pcp_pairs": 100 * phase_conditioned_dominance_purity(dominant // 2, phase),
                "nmi": normalized_mutual_information(dominant, phase),
                "constant_router_run_length": constant_router_run_length(phases),
                "constant_router_pcp": 100 * phase_conditioned_dominance_purity(constant, phase),
                "constant_router_nmi": normalized_mutual_information(constant, phase),
            }
        )
    return pd.DataFrame(rows).round(3)


def points(value: float, signed: bool = True) -> str:
    return "-" if pd.isna(value) else (f"{value:+.1f}" if signed else f"{value:.1f}")


def power_sentence(claims: pd.DataFrame) -> str:
    """How much the budget can detect: pairs per comparison and the range of MDEs."""
    measured = claims.dropna(subset=["mde"])
    if measured.empty:
        return "No claim could be measured (methods are missing)."
    pairs = measured["pairs"].astype(int)
    pair_text = f"{pairs.min()}" if pairs.min() == pairs.max() else f"{pairs.min()}-{pairs.max()}"
    gains = claims["paper_difference"].dropna()
    gain_text = (
        f"; the paper claims gains of {gains.min():.1f} to {gains.max():.1f} points" if len(gains) else ""
    )
    return (
        f"Power of the budget: each comparison pairs {pair_text} matched episodes; at {100 * POWER:.0f}% "
        f"power and two-sided alpha {ALPHA} the minimum detectable difference is {measured['mde'].min():.1f} "
        f"to {measured['mde'].max():.1f} points (the exact McNemar test's power, enumerated over the "
        "binomial at the observed discordant-pair share; at the share two independent methods would show "
        f"where no pair was discordant){gain_text}, and the positive control is designed to lose "
        f"{100 * CONTROL_DESIGNED_DROP:.0f}. The power is a property of the design and decides no verdict."
    )


def seed_text(row: pd.Series, seeds: list[str]) -> str:
    values = [points(row[c]) for c in seeds if not pd.isna(row[c])]
    return ", ".join(values) if values else "-"


def seed_heading(seeds: list[str]) -> str:
    names = ", ".join(c.removeprefix("difference_seed") for c in seeds)
    return f"Seed {names} (pts)" if len(seeds) == 1 else f"Seeds {names} (pts)"


def claims_markdown(claims: pd.DataFrame) -> list[str]:
    seeds = [c for c in claims.columns if c.startswith("difference_seed")]
    lines = [
        "## The paper's claims, tested on our numbers",
        "",
        "Difference = task-averaged success of the first method minus the second (points), paired per "
        "matched episode (same task, seed and trial: the same initial state and flow noise). 95% CI: "
        "percentile bootstrap of the matched pairs within each (task, seed) stratum; p: exact McNemar "
        "test on the discordant pairs. Paper: the paper's own difference (the claimed gain; for the "
        f"control, its designed drop of {100 * CONTROL_DESIGNED_DROP:.0f}).",
        "",
        f"Verdict, one rule for every row: {SUPPORTED} when the interval is above 0 and p < {ALPHA}; "
        f"{CONTRADICTED} when it is below 0 and p < {ALPHA}; otherwise {EXCLUDED} when the interval's "
        "upper end is below the claimed gain; otherwise inconclusive.",
        "",
        "What the intervals cover: the sampling of trial states given the trained policies. They do not "
        "cover the spread between training seeds (which share one pretraining); the per-seed "
        "differences, each on that seed's matched pairs alone, show that spread.",
        "",
        power_sentence(claims),
        "",
        "| Claim | Difference (pts) | 95% CI | p (McNemar) | Paper (pts) | Verdict | MDE (pts) "
        f"| Power at claim | {seed_heading(seeds)} |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for _, row in claims.iterrows():
        ci = "-" if pd.isna(row["ci_low"]) else f"{row['ci_low']:+.1f} to {row['ci_high']:+.1f}"
        p = "-" if pd.isna(row["p_value"]) else f"{row['p_value']:.3g}"
        power = "-" if pd.isna(row["power_at_claim"]) else f"{100 * row['power_at_claim']:.0f}%"
        lines.append(
            f"| {row['claim']} | {points(row['difference'])} | {ci} | {p} "
            f"| {points(row['paper_difference'])} | {row['verdict']} | {points(row['mde'], signed=False)} "
            f"| {power} | {seed_text(row, seeds)} |"
        )
    return lines


def routing_markdown(routing: pd.DataFrame, paper_dir: Path) -> list[str]:
    paper = pd.read_csv(paper_dir / "routing.csv")
    reported = "; ".join(
        f"{row['Method']} run length {row['mean_run_length_chunks']:g} chunks, PCP {row['PCP']:.1f}%"
        for _, row in paper.iterrows()
    )
    lines = [
        f"## Routing (paper: {reported})",
        "",
        "NMI = I(d; y) / H(y) of the dominant expert d and the phase y is the measure of phase-following: "
        "0 for a constant router, 1 when the dominant expert determines the phase. Run length and PCP are "
        "shown beside two reference routers on the same episodes, which are references, not ceilings: the "
        "label router follows the post-hoc phase labels perfectly (its dominant expert is the primary "
        "expert 2y of each chunk's phase y; NMI 1), the constant router keeps one expert throughout "
        "(PCP 100%, NMI 0, and a run length of the whole episode). A phase-following router's runs are "
        "bounded by the phases' lengths, and phase 1 is short (docs/statistics.md). Pair PCP groups "
        "experts into their phase pairs {2y, 2y+1}.",
        "",
        "| Method | NMI | run length (chunks) | label router | constant router | PCP (%) | label router PCP "
        "(%) | pair PCP (%) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for _, row in routing.iterrows():
        lines.append(
            f"| {row['method']} | {row['nmi']:.3f} | {row['mean_run_length_chunks']:.2f} "
            f"| {row['label_router_run_length']:.2f} | {row['constant_router_run_length']:.2f} "
            f"| {row['PCP']:.1f} | {row['label_router_pcp']:.1f} | {row['pcp_pairs']:.1f} |"
        )
    return lines


def references_markdown(rows: pd.DataFrame, avg: pd.DataFrame, labels: dict[str, str]) -> list[str]:
    """Table I's reference rows: neither a method nor in the paper, and never in a claim."""
    if rows.empty:
        return []
    reference_of = {v: k for k, v in labels.items()}
    lines = [
        "",
        "References, not methods (no policy; docs/references.md), on the same trial states: the scripted "
        "expert that collected the demos, in closed loop on the simulator's state, and the blind replay "
        "of the first fine-tuning demo's recorded actions from each trial's start state. "
        "They enter no claim.",
        "",
        "| Reference | " + " | ".join(TASK_COLUMNS.values()) + " | Avg. (trials 95% CI) |",
        "|---|" + "---|" * (len(TASK_COLUMNS) + 1),
    ]
    for _, row in rows.iterrows():
        a = avg.loc[reference_of[row["Method"]]]
        cells = " | ".join(points(row[c], signed=False) for c in TASK_COLUMNS.values())
        interval = f"{100 * a['ci_low']:.1f}-{100 * a['ci_high']:.1f}"
        lines.append(f"| {row['Method']} | {cells} | {row['Avg.']:.1f} ({interval}) |")
    return lines


def comparison_markdown(
    ours1: pd.DataFrame,
    ours2: pd.DataFrame,
    averages: pd.DataFrame,
    routing: pd.DataFrame,
    claims: pd.DataFrame,
    episodes: pd.DataFrame,
    paper_dir: Path,
    scale: str,
    layout: Layout,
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
        "The training seeds fine-tune from one shared pretraining, so every interval below covers the "
        "sampling of trial states (an episode bootstrap stratified by task and seed) given the trained "
        "policies, not the variation between training runs; none is computed from the seeds.",
        "",
        "## Table I: success (%), ours / paper; Avg. with its episode-bootstrap 95% interval",
        "",
        "| Method | " + " | ".join(TASK_COLUMNS.values()) + " | Avg. (ours, trials 95% CI) | Avg. (paper) |",
        "|---|" + "---|" * (len(TASK_COLUMNS) + 2),
    ]
    method_of = {v: k for k, v in layout.table1.items()}
    for _, row in ours1[ours1["kind"] == METHOD].iterrows():
        name = row["Method"]
        cells = [f"{row[c]:.1f} / {paper1.loc[name, c]:.1f}" for c in TASK_COLUMNS.values()]
        a = avg.loc[method_of[name]]
        lines.append(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {row['Avg.']:.1f} ({100 * a['ci_low']:.1f}-{100 * a['ci_high']:.1f})"
            + f" | {paper1.loc[name, 'Avg.']:.1f} |"
        )
    lines += references_markdown(ours1[ours1["kind"] == REFERENCE], avg, layout.references)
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
    lines += ["", *claims_markdown(claims), "", *routing_markdown(routing, paper_dir)]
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


def reference_episodes(references: pd.DataFrame, labels: dict[str, str], methods: set[str]) -> pd.DataFrame:
    """The reference episodes the layout shows; a reference named like a method is refused (its
    episodes would be pooled with the method's)."""
    if references.empty:
        return references
    clash = sorted(set(references["method"]) & methods)
    if clash:
        raise ValueError(f"--references holds episodes of {', '.join(clash)}, which are methods' names")
    return references[references["method"].isin(list(labels))]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # the tables' methods and labels, the scale's name for the headings
    parser.add_argument("--episodes", type=Path, nargs="+", required=True, help="episode parquet files")
    parser.add_argument("--routing", type=Path, nargs="+", required=True, help="routing parquet files")
    parser.add_argument(
        "--references",
        type=Path,
        nargs="*",
        default=[],
        help="episode parquet files of `pamae reference` (Table I's reference rows; no claims)",
    )
    parser.add_argument("--paper", type=Path, default=Path("reports/paper"), help="paper's numbers")
    parser.add_argument("--out-dir", type=Path, default=Path("reports"), help="where tables go")


def run(args: argparse.Namespace) -> None:
    config, _ = step_config(args)
    layout = Layout.from_config(config)
    episodes = load_tables(args.episodes)
    chunks = load_tables(args.routing)
    references = reference_episodes(load_tables(args.references), layout.references, set(episodes["method"]))
    scored = pd.concat([episodes, references], ignore_index=True) if len(references) else episodes
    cells, averages = success_cells(scored), method_averages(scored)
    ours1 = table1(cells, averages, layout.table1, layout.references)
    ours2 = table2(cells, averages, layout.table2)
    routing = routing_table(chunks, layout.pamae) if len(chunks) else pd.DataFrame()
    claims = claims_table(episodes, args.paper, layout)
    out = args.out_dir
    write_csv(ours1, out / "table1.csv")
    write_csv(ours2, out / "table2.csv")
    write_csv(cells, out / "success.csv")
    write_csv(averages, out / "averages.csv")
    write_csv(claims, out / "claims.csv")
    write_csv(routing, out / "routing.csv")
    write_text(
        comparison_markdown(
            ours1, ours2, averages, routing, claims, episodes, args.paper, config["scale"], layout
        ),
        out / "comparison.md",
    )
    print(ours1.to_string(index=False))
    print(np.round(ours2.set_index("Task"), 1).to_string())
