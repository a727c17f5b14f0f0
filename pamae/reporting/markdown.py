"""`comparison.md` of `pamae report`: our numbers beside the paper's, the claims' verdicts and
their power, the routing analysis and the reference rows, as Markdown lines.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from pamae.reporting.claims import ALPHA, CONTRADICTED, CONTROL_DESIGNED_DROP, EXCLUDED, POWER, SUPPORTED
from pamae.reporting.tables import METHOD, REFERENCE, TASK_COLUMNS, Layout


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
