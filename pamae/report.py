"""`pamae report`: the paper's tables, our routing analysis and the comparison, from eval outputs.

Nothing here is typed by hand: every number comes from the per-episode and per-chunk Parquet
files that `pamae eval` wrote; the paper's own numbers are read from reports/paper/. Which
methods the tables show, in which order and under which names, is the config's `report:` block;
the routing analysis covers the methods of kind pamae (Layout).

    table1.csv       Method x task success (%) + Avg., as the paper's Table I
    table2.csv       task x ablation success (%) + Avg., as the paper's Table II
    success.csv      long form: successes, trials, rate, Wilson 95% interval per (method, task)
    averages.csv     per-method average over tasks with an episode-level bootstrap 95% interval
                     stratified by (task, seed): it covers trial sampling, not training seeds
    claims.csv       each of the paper's claims (and a positive control) as a paired comparison
                     per matched episode: difference, bootstrap interval, exact McNemar p, the
                     minimum detectable difference of the budget and a verdict
    routing.csv      dominant-expert run length (chunks), PCP, pair PCP and NMI per PAMAE variant,
                     beside the run length and PCP of a router that follows the phase labels
    comparison.md    ours beside the paper's, and the verdicts
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pamae.atomic import atomic_file
from pamae.config import add_config_arguments, methods_of_kind, step_config
from pamae.metrics import (
    mcnemar_exact,
    mean_run_length,
    minimum_detectable_difference,
    normalized_mutual_information,
    oracle_pcp,
    oracle_run_length,
    phase_conditioned_dominance_purity,
    stratified_bootstrap,
    task_average,
    wilson_interval,
)

TASK_COLUMNS = {
    "table_cleaning": "T.C.",
    "drawer_cycle": "D.C.",
    "lid_open": "L.O.",
    "shelf_insert": "S.I.",
    "cup_upright": "C.U.",
}
EPISODE_KEYS = ["task", "seed", "trial"]  # trial states and flow noise are shared across methods
BOOTSTRAP_SEED = 0
ALPHA = 0.05  # two-sided significance level of every verdict (power 0.8 for the MDE)
# docs/design.md §9: pi0_noisy is pi0 with noise on the executed actions, tuned to lose 10 points.
# This is the design target the control must detect, not a result.
CONTROL_DESIGNED_DROP = 0.10
# success averages are sums of k/n fractions, whose float noise (~1e-17) must not decide a
# verdict: a tie computed in one row order can come out as +3e-17 ("same direction") in another
DIFFERENCE_DECIMALS = 12
CLAIM_COLUMNS = [
    "claim",
    "difference",
    "ci_low",
    "ci_high",
    "p_value",
    "mde",
    "verdict",
    "better",
    "worse",
    "pairs",
    "paper_difference",
]
NOT_MEASURED = "not measured (a method is missing)"


@dataclass(frozen=True)
class Layout:
    """What the report shows: Table I's rows and Table II's columns (method -> label, in order;
    the config's report.table1 and report.table2) and the PAMAE variants of the routing table."""

    table1: dict[str, str]
    table2: dict[str, str]
    pamae: tuple[str, ...]

    @classmethod
    def from_config(cls, config: dict) -> Layout:
        report = config["report"]
        return cls(dict(report["table1"]), dict(report["table2"]), tuple(methods_of_kind(config, "pamae")))


@dataclass(frozen=True)
class Claim:
    """A statement that method `better` succeeds more often than method `worse`."""

    text: str
    better: str
    worse: str
    control: bool = False  # the positive control: its expected effect is designed, not claimed


PAPER_CLAIMS = (
    Claim("PAMAE(pi0) beats its backbone pi0", "pamae_pi0", "pi0"),
    Claim("PAMAE(pi0.5) beats its backbone pi0.5", "pamae_pi05", "pi05"),
    Claim("PAMAE(pi0) beats pi0 (labeled): phase labels alone are not enough", "pamae_pi0", "pi0_labeled"),
    Claim("PAMAE(pi0) beats ProgressVLA: progress cues alone are not enough", "pamae_pi0", "progressvla"),
    Claim("Full beats -S1 (Stage-1 warm-up matters)", "pamae_pi0", "pamae_pi0_no_s1"),
    Claim("Full beats -R (routing alignment matters)", "pamae_pi0", "pamae_pi0_no_route"),
    Claim("Full beats -P (phase supervision matters)", "pamae_pi0", "pamae_pi0_no_phase"),
)
POSITIVE_CONTROL = Claim("pi0_noisy is worse than pi0 (positive control)", "pi0", "pi0_noisy", control=True)


@dataclass(frozen=True)
class Comparison:
    """A paired comparison of two methods on matched episodes; differences are fractions."""

    difference: float  # task-averaged success of `better` minus that of `worse`
    ci_low: float
    ci_high: float
    se: float
    p_value: float  # exact McNemar on the pooled discordant pairs
    mde: float  # minimum detectable difference at 80% power
    pairs: int
    better_only: int  # b: `better` succeeded, `worse` failed
    worse_only: int  # c: the reverse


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


def method_average(episodes: pd.DataFrame, method: str) -> float:
    """Success of `method` averaged over tasks (tasks weigh equally, like Table I's Avg.)."""
    chosen = episodes[episodes["method"] == method]
    return task_average(chosen["success"].astype(np.float64), chosen["task"])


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


def table1(cells: pd.DataFrame, averages: pd.DataFrame, rows: dict[str, str]) -> pd.DataFrame:
    return percent_table(cells, averages, rows).rename_axis("Method").reset_index()


def table2(cells: pd.DataFrame, averages: pd.DataFrame, columns: dict[str, str]) -> pd.DataFrame:
    wide = percent_table(cells, averages, columns).T
    return wide.rename_axis("Task").reset_index()


def routing_table(chunks: pd.DataFrame, methods: tuple[str, ...]) -> pd.DataFrame:
    """Run length, PCP, pair PCP and NMI per PAMAE variant, beside the phase-following oracle."""
    rows = []
    for method in [m for m in methods if m in set(chunks["method"])]:
        chosen = chunks[chunks["method"] == method].sort_values([*EPISODE_KEYS, "chunk"], kind="stable")
        episodes = [g for _, g in chosen.groupby(EPISODE_KEYS)]
        dominant, phase = chosen["dominant_expert"], chosen["phase"]
        rows.append(
            {
                "method": method,
                "mean_run_length_chunks": mean_run_length([g["dominant_expert"].tolist() for g in episodes]),
                "PCP": 100 * phase_conditioned_dominance_purity(dominant, phase),
                "chunks": len(chosen),
                "oracle_run_length": oracle_run_length([g["phase"].tolist() for g in episodes]),
                "oracle_pcp": 100 * oracle_pcp(phase),
                # the earlier prior design gave the pair {2y, 2y+1} of each phase equal mass
                "pcp_pairs": 100 * phase_conditioned_dominance_purity(dominant // 2, phase),
                "nmi": normalized_mutual_information(dominant, phase),
            }
        )
    return pd.DataFrame(rows).round(3)


def matched_pairs(episodes: pd.DataFrame, better: str, worse: str) -> pd.DataFrame:
    """Episodes of `better` and `worse` matched on (task, seed, trial), sorted by that key.

    Columns: task, seed, trial, a (success of `better`), b (success of `worse`).
    """
    sides = []
    for method, name in ((better, "a"), (worse, "b")):
        chosen = episodes.loc[episodes["method"] == method, [*EPISODE_KEYS, "env_seed", "success"]]
        if chosen.duplicated(EPISODE_KEYS).any():
            raise ValueError(f"{method} has more than one episode for some (task, seed, trial)")
        sides.append(chosen.rename(columns={"success": name, "env_seed": f"env_seed_{name}"}))
    pairs = sides[0].merge(sides[1], on=EPISODE_KEYS, how="inner")
    if (pairs["env_seed_a"] != pairs["env_seed_b"]).any():
        raise ValueError(f"{better} and {worse} started matched episodes from different env seeds")
    pairs = pairs.sort_values(EPISODE_KEYS, kind="stable").reset_index(drop=True)
    return pairs[[*EPISODE_KEYS, "a", "b"]].astype({"a": int, "b": int})


def paired_comparison(episodes: pd.DataFrame, better: str, worse: str) -> Comparison | None:
    """`better` minus `worse` on matched episodes; None when they share no episode."""
    pairs = matched_pairs(episodes, better, worse)
    if pairs.empty:
        return None
    diff = (pairs["a"] - pairs["b"]).astype(np.float64)
    boot = stratified_bootstrap(diff, pairs["task"], pairs["seed"], seed=BOOTSTRAP_SEED)
    b = int(((pairs["a"] == 1) & (pairs["b"] == 0)).sum())
    c = int(((pairs["a"] == 0) & (pairs["b"] == 1)).sum())
    n = len(pairs)
    pooled = (pairs["a"].sum() + pairs["b"].sum()) / (2 * n)
    return Comparison(
        difference=round(boot.estimate, DIFFERENCE_DECIMALS),
        ci_low=round(boot.low, DIFFERENCE_DECIMALS),
        ci_high=round(boot.high, DIFFERENCE_DECIMALS),
        se=round(boot.se, DIFFERENCE_DECIMALS),
        p_value=mcnemar_exact(b, c),
        mde=round(minimum_detectable_difference(n, (b + c) / n, pooled), DIFFERENCE_DECIMALS),
        pairs=n,
        better_only=b,
        worse_only=c,
    )


def verdict(result: Comparison | None, expected: float | None, control: bool = False) -> str:
    """Our answer to one claim whose expected gain is `expected` (a fraction; None: unknown).

    Significant means the bootstrap interval excludes 0 and McNemar's p < ALPHA. A result that is
    not significant is only evidence against the claim if the budget could have detected the
    claimed gain (the paper's difference, or the designed drop of the control): MDE <= expected.
    """
    if result is None:
        return NOT_MEASURED
    if result.ci_low > 0 and result.p_value < ALPHA:
        return "supported"
    if result.ci_high < 0 and result.p_value < ALPHA:
        return "contradicted (significantly worse)"
    if expected is not None and not math.isnan(expected) and result.mde > expected:
        kind = "designed" if control else "claimed"
        return f"untestable at this budget (MDE {100 * result.mde:.1f} pts > {kind} {100 * expected:.1f} pts)"
    if result.difference > 0:
        return "same direction, not significant"
    if expected is None or math.isnan(expected):
        return "not supported (our difference is <= 0)"
    return "not supported (the budget detects the claimed gain)"


# the paper's finding that -R hurts most, against the other two ablations
NO_ROUTE, OTHER_ABLATIONS = "pamae_pi0_no_route", ("pamae_pi0_no_s1", "pamae_pi0_no_phase")


def largest_drop_claim(episodes: pd.DataFrame, columns: dict[str, str]) -> Claim:
    """The claim that -R hurts most, tested like the others: the paired difference between the
    other ablation with the lowest average and -R (a 1-point gap in the averages is no finding).
    The ablations are named by their Table II columns."""
    averages = {
        method: method_average(episodes, method)
        for method in OTHER_ABLATIONS
        if (episodes["method"] == method).any()
    }
    drop = columns.get(NO_ROUTE, NO_ROUTE)
    if not averages:
        return Claim(f"{drop} is the largest drop among the ablations", OTHER_ABLATIONS[0], NO_ROUTE)
    runner_up = min(averages, key=averages.get)
    return Claim(
        f"{drop} is the largest drop among the ablations"
        f" ({columns.get(runner_up, runner_up)}, the next lowest, minus {drop})",
        runner_up,
        NO_ROUTE,
    )


def all_claims(episodes: pd.DataFrame, columns: dict[str, str]) -> list[Claim]:
    """The paper's claims, the largest-drop claim and the positive control, in report order."""
    return [*PAPER_CLAIMS, largest_drop_claim(episodes, columns), POSITIVE_CONTROL]


def paper_averages(paper_dir: Path, layout: Layout) -> dict[str, float]:
    """The paper's Avg. success (%) per method id, from its Table I and then Table II."""
    paper1 = pd.read_csv(paper_dir / "table1.csv").set_index("Method")["Avg."]
    paper2 = pd.read_csv(paper_dir / "table2.csv").set_index("Task").loc["Avg."]
    averages = {method: float(paper1[name]) for method, name in layout.table1.items() if name in paper1.index}
    for method, name in layout.table2.items():
        if name in paper2.index:
            averages.setdefault(method, float(paper2[name]))
    return averages


def paper_difference(claim: Claim, paper: dict[str, float]) -> float:
    """The paper's own difference (points) between the claim's two methods; nan if not reported."""
    if claim.control or claim.better not in paper or claim.worse not in paper:
        return float("nan")
    return round(paper[claim.better] - paper[claim.worse], DIFFERENCE_DECIMALS)


def in_points(fraction: float) -> float:
    """A success fraction in points, rounded so that x100 adds no float noise of its own."""
    return round(100 * fraction, DIFFERENCE_DECIMALS - 2)


def claim_row(claim: Claim, result: Comparison | None, paper: dict[str, float]) -> dict:
    """One row of claims.csv; every difference is in points of task-averaged success."""
    paper_points = paper_difference(claim, paper)
    expected = CONTROL_DESIGNED_DROP if claim.control else paper_points / 100
    numbers = (
        {name: float("nan") for name in ("difference", "ci_low", "ci_high", "p_value", "mde")}
        if result is None
        else {
            "difference": in_points(result.difference),
            "ci_low": in_points(result.ci_low),
            "ci_high": in_points(result.ci_high),
            "p_value": result.p_value,
            "mde": in_points(result.mde),
        }
    )
    return {
        "claim": claim.text,
        **numbers,
        "verdict": verdict(result, expected, control=claim.control),
        "better": claim.better,
        "worse": claim.worse,
        "pairs": None if result is None else result.pairs,
        "paper_difference": paper_points,
    }


def claims_table(episodes: pd.DataFrame, paper_dir: Path, layout: Layout) -> pd.DataFrame:
    """claims.csv: one paired comparison per claim, with the paper's difference beside it."""
    paper = paper_averages(paper_dir, layout)
    rows = [
        claim_row(claim, paired_comparison(episodes, claim.better, claim.worse), paper)
        for claim in all_claims(episodes, layout.table2)
    ]
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS).astype({"pairs": "Int64"})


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
        f"Power of the budget: each comparison pairs {pair_text} matched episodes; at 80% power and "
        f"two-sided alpha {ALPHA} the minimum detectable difference is {measured['mde'].min():.1f} to "
        f"{measured['mde'].max():.1f} points (Connor's McNemar formula at the observed discordant-pair "
        f"fraction; the unpaired bound where no pair was discordant){gain_text}, and the positive control "
        f"is designed to lose {100 * CONTROL_DESIGNED_DROP:.0f}."
    )


def claims_markdown(claims: pd.DataFrame) -> list[str]:
    lines = [
        "## The paper's claims, tested on our numbers",
        "",
        "Difference = task-averaged success of the first method minus the second (points), paired per "
        "matched episode (same task, seed and trial: the same initial state and flow noise). 95% CI: "
        "percentile bootstrap of the matched pairs within each (task, seed) stratum; p: exact McNemar "
        f"test on the discordant pairs; a claim is supported when the interval excludes 0 and p < {ALPHA}. "
        "MDE: the difference the budget detects with 80% power. Paper: the paper's own difference.",
        "",
        power_sentence(claims),
        "",
        "| Claim | Difference (pts) | 95% CI | p (McNemar) | MDE (pts) | Paper (pts) | Verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for _, row in claims.iterrows():
        ci = "-" if pd.isna(row["ci_low"]) else f"{row['ci_low']:+.1f} to {row['ci_high']:+.1f}"
        p = "-" if pd.isna(row["p_value"]) else f"{row['p_value']:.3g}"
        lines.append(
            f"| {row['claim']} | {points(row['difference'])} | {ci} | {p} "
            f"| {points(row['mde'], signed=False)} | {points(row['paper_difference'])} | {row['verdict']} |"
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
        "Oracle = a router that follows the post-hoc phase labels perfectly (its dominant expert is the "
        "primary expert 2y of each chunk's phase y) on the same episodes: the ceiling of run length and "
        "PCP here. Pair PCP groups experts into their phase pairs {2y, 2y+1}. NMI = I(d; y) / H(y): 0 for "
        "a constant router, 1 when the dominant expert determines the phase.",
        "",
        "| Method | run length (chunks) | oracle run length | PCP (%) | oracle PCP (%) | pair PCP (%) "
        "| NMI |",
        "|---|---|---|---|---|---|---|",
    ]
    for _, row in routing.iterrows():
        lines.append(
            f"| {row['method']} | {row['mean_run_length_chunks']:.2f} | {row['oracle_run_length']:.2f} "
            f"| {row['PCP']:.1f} | {row['oracle_pcp']:.1f} | {row['pcp_pairs']:.1f} | {row['nmi']:.3f} |"
        )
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # the tables' methods and labels, the scale's name for the headings
    parser.add_argument("--episodes", type=Path, nargs="+", required=True, help="episode parquet files")
    parser.add_argument("--routing", type=Path, nargs="+", required=True, help="routing parquet files")
    parser.add_argument("--paper", type=Path, default=Path("reports/paper"), help="paper's numbers")
    parser.add_argument("--out-dir", type=Path, default=Path("reports"), help="where tables go")


def run(args: argparse.Namespace) -> None:
    config, _ = step_config(args)
    layout = Layout.from_config(config)
    episodes = load_tables(args.episodes)
    chunks = load_tables(args.routing)
    cells, averages = success_cells(episodes), method_averages(episodes)
    ours1, ours2 = table1(cells, averages, layout.table1), table2(cells, averages, layout.table2)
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
