"""The paper's claims as paired comparisons on matched episodes, and the verdict rule.

Every claim is "method `better` succeeds more often than method `worse`". It is measured on the
episodes the two share (same task, seed and trial: the same initial state and flow noise) and
turned into words by one rule (docs/statistics.md):

    supported                                    interval above 0 and McNemar p < ALPHA
    contradicted                                 interval below 0 and McNemar p < ALPHA
    not supported: the claimed gain is excluded  otherwise, interval's upper end < the claimed gain
    inconclusive                                 otherwise

The power of the budget (the exact MDE, and the exact power at the claimed gain) is printed
beside the verdict and never decides it: it is a property of the design, not of the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from pamae.reporting.metrics import (
    design_discordance,
    exact_mcnemar_power,
    mcnemar_exact,
    minimum_detectable_difference,
    sign_flip_p_value,
    stratified_bootstrap,
    task_average,
)

if TYPE_CHECKING:
    from pamae.reporting.tables import Layout

EPISODE_KEYS = ["task", "seed", "trial"]  # trial states and flow noise are shared across methods
BOOTSTRAP_SEED = 0
ALPHA = 0.05  # two-sided significance level of every verdict (power 0.8 for the MDE)
POWER = 0.80
# The design target of the positive control (pi0 with noise on its executed actions, tuned to
# lose 10 points): the gain its row is judged and powered against, not a result.
CONTROL_DESIGNED_DROP = 0.10
# success averages are sums of k/n fractions, whose float noise (~1e-17) must not decide a
# verdict: a tie computed in one row order can come out as +3e-17 in another
DIFFERENCE_DECIMALS = 12
CLAIM_COLUMNS = [
    "claim",
    "difference",
    "ci_low",
    "ci_high",
    "p_value",
    "mde",
    "power_at_claim",
    "verdict",
    "better",
    "worse",
    "pairs",
    "paper_difference",
]
SUPPORTED = "supported"
CONTRADICTED = "contradicted"
EXCLUDED = "not supported: the claimed gain is excluded"
INCONCLUSIVE = "inconclusive"
NOT_MEASURED = "not measured (a method is missing)"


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
    mde: float  # exact minimum detectable difference at POWER
    pairs: int
    better_only: int  # b: `better` succeeded, `worse` failed
    worse_only: int  # c: the reverse
    discordance: float = math.nan  # the discordant share the power is computed at
    by_seed: tuple[tuple[int, float], ...] = ()  # (seed, the difference on that seed's pairs)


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


def seed_differences(diff: pd.Series, pairs: pd.DataFrame) -> tuple[tuple[int, float], ...]:
    """The task-averaged difference on each training seed's pairs alone: the seed spread that
    the bootstrap interval (which resamples trials within each seed) does not cover."""
    return tuple(
        (int(seed), round(task_average(diff[rows.index], rows["task"]), DIFFERENCE_DECIMALS))
        for seed, rows in pairs.groupby("seed")
    )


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
    discordance = design_discordance(n, b + c, pooled)
    return Comparison(
        difference=round(boot.estimate, DIFFERENCE_DECIMALS),
        ci_low=round(boot.low, DIFFERENCE_DECIMALS),
        ci_high=round(boot.high, DIFFERENCE_DECIMALS),
        se=round(boot.se, DIFFERENCE_DECIMALS),
        p_value=mcnemar_exact(b, c),
        mde=round(
            minimum_detectable_difference(n, discordance, alpha=ALPHA, power=POWER), DIFFERENCE_DECIMALS
        ),
        pairs=n,
        better_only=b,
        worse_only=c,
        discordance=discordance,
        by_seed=seed_differences(diff, pairs),
    )


def judge(ci_low: float, ci_high: float, p_value: float, claimed_gain: float | None) -> str:
    """The verdict rule on plain numbers (the interval and the gain in the same unit).

    Significance needs both the interval and the exact test; a result that is not significant
    only counts against the claim when its interval excludes the claimed gain (nan or None: no
    gain was claimed, so nothing can be excluded).
    """
    if ci_low > 0 and p_value < ALPHA:
        return SUPPORTED
    if ci_high < 0 and p_value < ALPHA:
        return CONTRADICTED
    if claimed_gain is not None and not math.isnan(claimed_gain) and ci_high < claimed_gain:
        return EXCLUDED
    return INCONCLUSIVE


def verdict(result: Comparison | None, claimed_gain: float | None) -> str:
    """Our answer to one claim whose claimed gain is `claimed_gain` (a fraction)."""
    if result is None:
        return NOT_MEASURED
    return judge(result.ci_low, result.ci_high, result.p_value, claimed_gain)


def power_at(result: Comparison | None, gain: float) -> float:
    """Exact McNemar power of this comparison's design to detect `gain` (a fraction).

    At the design's discordant share, or at the gain where that is larger (a gain d needs a
    discordance of at least d); nan without a positive gain.
    """
    if result is None or math.isnan(gain) or gain <= 0:
        return math.nan
    gain = min(gain, 1.0)
    discordance = gain if math.isnan(result.discordance) else max(result.discordance, gain)
    return exact_mcnemar_power(result.pairs, discordance, gain, ALPHA)


def method_average(episodes: pd.DataFrame, method: str) -> float:
    """Success of `method` averaged over tasks (tasks weigh equally, like Table I's Avg.)."""
    chosen = episodes[episodes["method"] == method]
    return task_average(chosen["success"].astype(np.float64), chosen["task"])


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


def seed_column(seed: int) -> str:
    return f"difference_seed{seed}"


def claim_row(claim: Claim, result: Comparison | None, paper: dict[str, float]) -> dict:
    """One row of claims.csv; every difference is in points of task-averaged success."""
    paper_points = paper_difference(claim, paper)
    claimed = CONTROL_DESIGNED_DROP if claim.control else paper_points / 100
    names = ("difference", "ci_low", "ci_high", "p_value", "mde", "power_at_claim")
    numbers = (
        dict.fromkeys(names, float("nan"))
        if result is None
        else {
            "difference": in_points(result.difference),
            "ci_low": in_points(result.ci_low),
            "ci_high": in_points(result.ci_high),
            "p_value": result.p_value,
            "mde": in_points(result.mde),
            "power_at_claim": power_at(result, claimed),
        }
    )
    by_seed = {} if result is None else {seed_column(s): in_points(d) for s, d in result.by_seed}
    return {
        "claim": claim.text,
        **numbers,
        "verdict": verdict(result, claimed),
        "better": claim.better,
        "worse": claim.worse,
        "pairs": None if result is None else result.pairs,
        "paper_difference": paper_points,
        **by_seed,
    }


def claims_table(episodes: pd.DataFrame, paper_dir: Path, layout: Layout) -> pd.DataFrame:
    """claims.csv: one paired comparison per claim, the paper's difference and the per-seed
    differences (difference_seed<s>, one per training seed in `episodes`) beside it."""
    paper = paper_averages(paper_dir, layout)
    rows = [
        claim_row(claim, paired_comparison(episodes, claim.better, claim.worse), paper)
        for claim in all_claims(episodes, layout.table2)
    ]
    seeds = sorted(int(s) for s in episodes["seed"].unique()) if "seed" in episodes else []
    columns = [*CLAIM_COLUMNS, *(seed_column(s) for s in seeds)]
    return pd.DataFrame(rows, columns=columns).astype({"pairs": "Int64"})


@dataclass(frozen=True)
class Interaction:
    """Whether a paired difference depends on a condition: (a1 - b1) - (a2 - b2) per matched
    trial, where both comparisons ran on the same trial states; fractions."""

    difference: float  # the difference of the two task-averaged paired differences
    ci_low: float
    ci_high: float
    se: float
    p_value: float  # exact sign-flip test of the per-trial difference of differences
    first: float  # a1 - b1 on the shared trials
    second: float  # a2 - b2 on the shared trials
    trials: int


def paired_interaction(
    episodes: pd.DataFrame, first: tuple[str, str], second: tuple[str, str]
) -> Interaction | None:
    """`first`'s paired difference minus `second`'s, on the trials all four methods share.

    The bootstrap resamples whole trials within (task, seed) strata, as for a single comparison,
    so the correlation of the two differences (same trial states) is kept; the p-value is the
    exact sign-flip test of the per-trial difference of differences (McNemar's test generalized
    to the values -2..2). None when the four share no trial.
    """
    one, two = matched_pairs(episodes, *first), matched_pairs(episodes, *second)
    both = one.merge(two, on=EPISODE_KEYS, suffixes=("_1", "_2"))
    if both.empty:
        return None
    d1 = (both["a_1"] - both["b_1"]).astype(np.int64)
    d2 = (both["a_2"] - both["b_2"]).astype(np.int64)
    dd = d1 - d2
    boot = stratified_bootstrap(dd.astype(np.float64), both["task"], both["seed"], seed=BOOTSTRAP_SEED)
    return Interaction(
        difference=round(boot.estimate, DIFFERENCE_DECIMALS),
        ci_low=round(boot.low, DIFFERENCE_DECIMALS),
        ci_high=round(boot.high, DIFFERENCE_DECIMALS),
        se=round(boot.se, DIFFERENCE_DECIMALS),
        p_value=sign_flip_p_value(dd.to_numpy()),
        first=round(task_average(d1.astype(np.float64), both["task"]), DIFFERENCE_DECIMALS),
        second=round(task_average(d2.astype(np.float64), both["task"]), DIFFERENCE_DECIMALS),
        trials=len(both),
    )
