"""Evaluation metrics of the paper (Sec. IV-B) and their uncertainty (docs/design.md §10).

- success rate with a Wilson 95% score interval per (method, task) cell;
- the task-averaged success (tasks weigh equally, like Table I's Avg.) with a percentile
  bootstrap over episodes stratified by (task, seed): with 2 training seeds that share one
  pretraining, a bootstrap over seeds could only return {a, (a+b)/2, b}, so no interval here is
  computed from seeds;
- paired comparisons per matched episode: the exact McNemar test on the discordant pairs and the
  minimum detectable difference (80% power) of the budget;
- mean dominant-expert run length, in action chunks;
- PCP = (1/|P|) sum_p max_i P(d_t = i | y_t = p), the phase-conditioned dominance purity;
- NMI = I(d; y) / H(y) of the dominant expert and the phase, and the ceilings of a router that
  follows the post-hoc phase labels perfectly (the oracle);
- the expert-usage matrix (expert x phase, or expert x progress bin).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import pandas as pd

Z_95 = 1.959963984540054  # two-sided 95% standard-normal quantile


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; (0, 1) when there are no trials."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z**2 / trials
    centre = (p + z**2 / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z**2 / (4 * trials**2)) / denom
    # exact at the ends: centre - half of 0 successes comes out a float ulp above 0 (and the
    # bound above the rate 0), centre + half of n successes an ulp below 1
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


@dataclass(frozen=True)
class BootstrapResult:
    """A point estimate with its percentile bootstrap interval and bootstrap standard error."""

    estimate: float
    low: float
    high: float
    se: float


def task_average(values: Sequence[float], tasks: Sequence[object]) -> float:
    """Mean over tasks of the per-task mean of `values`: tasks weigh equally, like Table I's Avg."""
    frame = pd.DataFrame({"v": np.asarray(values, dtype=np.float64), "task": np.asarray(tasks)})
    # each task's values are summed in sorted order, so the row order of the input changes no bit
    return float(np.mean([np.sort(g.to_numpy()).sum() / len(g) for _, g in frame.groupby("task")["v"]]))


def stratified_bootstrap(
    values: Sequence[float],
    tasks: Sequence[object],
    seeds: Sequence[object],
    seed: int,
    n_resamples: int = 10_000,
    level: float = 0.95,
) -> BootstrapResult:
    """Percentile bootstrap of `task_average(values, tasks)`, resampling within (task, seed) strata.

    `values` are per-episode numbers: a success (0/1) for one method, or the matched difference
    success_A - success_B of a pair of episodes (same task, seed and trial: the same initial state
    and flow noise) for a paired comparison. Resampling keeps every stratum's size, so each task
    and each training seed keeps its share; the interval covers the sampling of trial states only,
    not the sampling of training seeds (ours share one pretraining, and two of them say nothing
    about that spread). Strata are visited in sorted order and each stratum's values are sorted, so
    the result does not depend on the row order of the input.
    """
    frame = pd.DataFrame(
        {"v": np.asarray(values, dtype=np.float64), "task": np.asarray(tasks), "seed": np.asarray(seeds)}
    )
    if frame.empty:
        raise ValueError("bootstrap of an empty sample")
    rng = np.random.default_rng(seed)
    task_sums: dict[object, np.ndarray] = {}
    for (task, _), stratum in frame.groupby(["task", "seed"])["v"]:
        v = np.sort(stratum.to_numpy())
        draws = v[rng.integers(0, len(v), size=(n_resamples, len(v)))].sum(axis=1)
        task_sums[task] = task_sums.get(task, 0.0) + draws
    counts = frame.groupby("task").size()
    statistics = np.mean([task_sums[task] / counts[task] for task in counts.index], axis=0)
    alpha = (1 - level) / 2
    low, high = np.quantile(statistics, [alpha, 1 - alpha])
    return BootstrapResult(
        estimate=task_average(frame["v"], frame["task"]),
        low=float(low),
        high=float(high),
        se=float(statistics.std(ddof=1)),
    )


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value on the discordant pairs of a paired binary comparison.

    b = pairs where A succeeded and B failed, c = the reverse; concordant pairs carry no
    information about the difference. Under H0 each discordant pair goes either way with
    probability 1/2: p = min(1, 2 P[Binom(b + c, 1/2) <= min(b, c)]); 1 when b + c = 0.
    """
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1))
    return min(1.0, 2 * tail / 2**n)  # exact integers, one correctly rounded division


def connor_pairs_needed(difference: float, discordant_fraction: float, z_a: float, z_b: float) -> float:
    """Connor (1987): pairs a McNemar test needs to detect `difference` given the discordant share
    p_d: n = (z_a sqrt(p_d) + z_b sqrt(p_d - d^2))^2 / d^2 (decreasing in d on (0, sqrt(p_d)])."""
    p_d, d = discordant_fraction, difference
    return (z_a * math.sqrt(p_d) + z_b * math.sqrt(max(p_d - d * d, 0.0))) ** 2 / d**2


def minimum_detectable_difference(
    pairs: float,
    discordant_fraction: float,
    pooled_success: float,
    alpha: float = 0.05,
    power: float = 0.80,
) -> float:
    """Smallest success difference (a fraction) that `pairs` matched pairs detect with `power`.

    Paired design: Connor's (1987) McNemar sample-size formula solved for d by bisection on
    (0, sqrt(p_d)], at the observed discordant-pair fraction p_d (a difference d needs at least
    d^2 <= p_d discordance). It is inf when even d = sqrt(p_d) needs more pairs (fewer than
    z_a^2 ~ 3.8). With no discordant pair observed, p_d = 0 gives no usable plug-in value, so we
    fall back to the conservative unpaired two-proportion MDE (z_a + z_b) sqrt(2 p (1 - p) / n)
    at the pooled success rate p (at p = 0.5 when p is 0 or 1). With equal trials per task the
    pooled difference is the task-averaged one, so this is the MDE of the Avg. difference too.
    `pairs` may be fractional (to invert the formula in a test).
    """
    if pairs <= 0:
        return math.inf
    normal = NormalDist()
    z_a, z_b = normal.inv_cdf(1 - alpha / 2), normal.inv_cdf(power)
    if discordant_fraction <= 0:
        p = pooled_success if 0 < pooled_success < 1 else 0.5
        return (z_a + z_b) * math.sqrt(2 * p * (1 - p) / pairs)
    low, high = 0.0, math.sqrt(discordant_fraction)
    if connor_pairs_needed(high, discordant_fraction, z_a, z_b) > pairs:
        return math.inf
    for _ in range(100):  # halves the bracket to float resolution
        middle = (low + high) / 2
        if connor_pairs_needed(middle, discordant_fraction, z_a, z_b) > pairs:
            low = middle
        else:
            high = middle
    return high


def run_lengths(dominant: Sequence[int]) -> list[int]:
    """Lengths of the maximal runs of equal consecutive values: [1,1,2,1] -> [2,1,1]."""
    dominant = list(dominant)
    if not dominant:
        return []
    lengths, current = [], 1
    for previous, value in zip(dominant[:-1], dominant[1:], strict=True):
        if value == previous:
            current += 1
        else:
            lengths.append(current)
            current = 1
    lengths.append(current)
    return lengths


def mean_run_length(episodes: Sequence[Sequence[int]]) -> float:
    """Average run length of the dominant expert, pooled over the runs of all episodes."""
    lengths = [length for episode in episodes for length in run_lengths(episode)]
    return float(np.mean(lengths)) if lengths else float("nan")


def phase_conditioned_dominance_purity(
    dominant: Sequence[int], phases: Sequence[int], phase_set: Sequence[int] = (0, 1, 2)
) -> float:
    """PCP: mean over phases p of max_i P(d = i | y = p); phases without chunks are skipped."""
    frame = pd.DataFrame({"d": np.asarray(dominant), "y": np.asarray(phases)})
    purities = []
    for phase in phase_set:
        in_phase = frame.loc[frame["y"] == phase, "d"]
        if len(in_phase):
            purities.append(in_phase.value_counts(normalize=True).iloc[0])
    return float(np.mean(purities)) if purities else float("nan")


def entropy(labels: Sequence[object]) -> float:
    """Shannon entropy (nats) of the empirical distribution of `labels`."""
    p = pd.Series(np.asarray(labels)).value_counts(normalize=True).to_numpy()
    return float(-(p * np.log(p)).sum())


def normalized_mutual_information(dominant: Sequence[int], phases: Sequence[int]) -> float:
    """NMI = I(d; y) / H(y) of the dominant expert d and the phase y, from their joint counts.

    PCP rewards a router that puts one expert on top in each phase even if that is the same expert
    in every phase; NMI is the share of the phase's uncertainty that the dominant expert removes:
    0 for a constant router, 1 when d determines y. nan when H(y) = 0 (a single phase).
    """
    d, y = np.asarray(dominant), np.asarray(phases)
    h_y = entropy(y)
    if len(y) == 0 or h_y == 0:
        return float("nan")
    joint = pd.Series(list(zip(d.tolist(), y.tolist(), strict=True)))
    mutual = entropy(d) + h_y - entropy(joint)
    return float(min(max(mutual / h_y, 0.0), 1.0))  # clip float noise only


def primary_expert(phase: int) -> int:
    """The expert a phase's prior p^(y) puts its largest mass on: 2y (docs/design.md §7)."""
    return 2 * int(phase)


def oracle_run_length(phase_episodes: Sequence[Sequence[int]]) -> float:
    """Mean run length of a router that follows the post-hoc phase labels perfectly.

    Its dominant expert is the primary expert of each chunk's phase, so its runs are the phase
    runs of the same episodes: the ceiling that a phase-following router reaches, which the
    paper's 8 chunks should be read against (short episodes cap it).
    """
    return mean_run_length([[primary_expert(y) for y in episode] for episode in phase_episodes])


def oracle_pcp(phases: Sequence[int], phase_set: Sequence[int] = (0, 1, 2)) -> float:
    """PCP of the phase-following router on the same chunks (computed, not assumed to be 1)."""
    return phase_conditioned_dominance_purity([primary_expert(y) for y in phases], phases, phase_set)


def usage_matrix(
    dominant: Sequence[int], groups: Sequence[int], num_experts: int, num_groups: int
) -> np.ndarray:
    """(num_experts, num_groups) matrix: column g is the distribution of the dominant expert in g."""
    counts = np.zeros((num_experts, num_groups), dtype=np.float64)
    np.add.at(counts, (np.asarray(dominant, dtype=int), np.asarray(groups, dtype=int)), 1.0)
    totals = counts.sum(axis=0, keepdims=True)
    return np.divide(counts, totals, out=np.zeros_like(counts), where=totals > 0)
