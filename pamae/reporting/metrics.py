"""Evaluation metrics of the paper (Sec. IV-B) and their uncertainty (docs/statistics.md).

- success rate with a Wilson 95% score interval per (method, task) cell;
- the task-averaged success (tasks weigh equally, like Table I's Avg.) with a percentile
  bootstrap over episodes stratified by (task, seed): with 2 training seeds that share one
  pretraining, a bootstrap over seeds could only return {a, (a+b)/2, b}, so no interval here is
  computed from seeds;
- paired comparisons per matched episode: the exact McNemar test on the discordant pairs, its
  exact power and minimum detectable difference (80% power) by enumeration over the binomial,
  and an exact sign-flip test for a difference of two paired differences;
- mean dominant-expert run length, in action chunks;
- PCP = (1/|P|) sum_p max_i P(d_t = i | y_t = p), the phase-conditioned dominance purity;
- NMI = I(d; y) / H(y) of the dominant expert and the phase, and two reference routers on the
  same chunks: one that follows the post-hoc phase labels perfectly, one that never switches;
- the expert-usage matrix (expert x phase, or expert x progress bin).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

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


@functools.cache
def mcnemar_critical_count(discordant: int, alpha: float = 0.05) -> int | None:
    """Smallest b with b > c = discordant - b that `mcnemar_exact(b, c)` rejects at `alpha`.

    The edge of the exact test's rejection region in the first method's favour; None when even
    b = discordant is not significant (2 / 2^m >= alpha: m <= 5 at alpha 0.05). The p-value of
    c = j is min(1, 2 T_j / 2^m) with T_j = sum_{k <= j} C(m, k), computed as `mcnemar_exact`
    does (exact integers, one division), for j = 0, 1, ... while it stays below alpha.
    """
    total, term, largest = 0, 1, None  # term = C(m, j)
    for j in range(discordant):
        if j >= discordant - j:
            break  # c must stay below b
        total += term
        if min(1.0, 2 * total / 2**discordant) >= alpha:
            break
        largest = j
        term = term * (discordant - j) // (j + 1)
    return None if largest is None else discordant - largest


def log_factorials(n: int) -> np.ndarray:
    """log k! for k = 0..n."""
    return np.concatenate([[0.0], np.cumsum(np.log(np.arange(1, n + 1, dtype=np.float64)))])


def binomial_log_pmf(trials: np.ndarray, k: np.ndarray, probability: float, lf: np.ndarray) -> np.ndarray:
    """log P[Binom(trials, probability) = k] elementwise (0 < probability < 1; lf: log_factorials)."""
    log_choose = lf[trials] - lf[k] - lf[trials - k]
    return log_choose + k * math.log(probability) + (trials - k) * math.log1p(-probability)


# Binom(n, p_d) masses below this share of the largest are left out of the power's sum (at most
# n + 1 of them: < 1e-13 in all up to 1000 pairs, far below every digit printed), so that
# thousands of pairs stay fast
NEGLIGIBLE_MASS = 1e-16


def exact_mcnemar_power(
    pairs: int, discordant_fraction: float, difference: float, alpha: float = 0.05
) -> float:
    """Probability that the exact McNemar test rejects at `alpha` in favour of the first method.

    The design: `pairs` matched pairs, each discordant with probability p_d and then won by the
    first method with probability q = (p_d + d) / (2 p_d), so that the success difference is d.
    The number of discordant pairs m ~ Binom(pairs, p_d) and b | m ~ Binom(m, q); the power is
    sum_m P[m] P[b >= k_m | m] with k_m the test's own critical count (no normal approximation).
    Needs 0 <= d <= p_d <= 1.
    """
    if not 0 <= difference <= discordant_fraction <= 1:
        raise ValueError(
            f"need 0 <= difference <= discordant fraction <= 1, got {difference}, {discordant_fraction}"
        )
    if discordant_fraction == 0:
        return 0.0
    lf = log_factorials(pairs)
    counts = np.arange(pairs + 1)
    if discordant_fraction == 1:
        weights = (counts == pairs).astype(np.float64)
    else:
        weights = np.exp(binomial_log_pmf(np.full(pairs + 1, pairs), counts, discordant_fraction, lf))
    kept = np.flatnonzero(weights > NEGLIGIBLE_MASS * weights.max()).tolist()
    critical = {m: mcnemar_critical_count(m, alpha) for m in kept}
    kept = [m for m in kept if critical[m] is not None]
    if not kept:
        return 0.0
    q = min(1.0, (discordant_fraction + difference) / (2 * discordant_fraction))
    m = np.array(kept)[:, None]
    if q == 1:  # every discordant pair goes to the first method: b = m >= k_m
        tails = np.ones(len(kept))
    else:
        columns = np.arange(m.max() + 1)[None, :]
        b = np.minimum(columns, m)  # clipped so that the masked cells stay finite
        inside = (columns <= m) & (columns >= np.array([critical[k] for k in kept])[:, None])
        tails = np.where(inside, np.exp(binomial_log_pmf(m, b, q, lf)), 0.0).sum(axis=1)
    return float(min((weights[kept] * tails).sum(), 1.0))


def design_discordance(pairs: int, discordant: int, pooled_success: float) -> float:
    """The discordant-pair share p_d that the power of a comparison is computed at.

    The observed share discordant / pairs; with no discordant pair observed it gives no usable
    value, so the share that two independent methods at the pooled success rate p would show,
    2 p (1 - p) (at p = 0.5 when p is 0 or 1): the unpaired design's discordance.
    """
    if discordant > 0:
        return discordant / pairs
    p = pooled_success if 0 < pooled_success < 1 else 0.5
    return 2 * p * (1 - p)


def minimum_detectable_difference(
    pairs: int, discordant_fraction: float, *, alpha: float = 0.05, power: float = 0.80
) -> float:
    """Smallest success difference d (a fraction) that `pairs` matched pairs detect with `power`.

    By the exact McNemar power at the discordant share p_d (`exact_mcnemar_power`, increasing in
    d), solved for d by bisection on (0, p_d]: a difference needs d <= p_d. inf when even d = p_d
    falls short (too few pairs, e.g. fewer than 6 at alpha 0.05, or too little discordance).
    """
    if pairs <= 0 or discordant_fraction <= 0:
        return math.inf
    if exact_mcnemar_power(pairs, discordant_fraction, discordant_fraction, alpha) < power:
        return math.inf
    low, high = 0.0, discordant_fraction
    for _ in range(32):  # a bracket of p_d / 2^32: far below the 0.01 points printed
        middle = (low + high) / 2
        if exact_mcnemar_power(pairs, discordant_fraction, middle, alpha) < power:
            low = middle
        else:
            high = middle
    return high


def connor_pairs_needed(difference: float, discordant_fraction: float, z_a: float, z_b: float) -> float:
    """Connor's (1987) normal approximation of the pairs a McNemar test needs to detect `difference`
    at the discordant share p_d: n = (z_a sqrt(p_d) + z_b sqrt(p_d - d^2))^2 / d^2. Kept as a
    cross-check only: at a few dozen discordant pairs it promises more power than the exact test
    delivers (docs/statistics.md)."""
    p_d, d = discordant_fraction, difference
    return (z_a * math.sqrt(p_d) + z_b * math.sqrt(max(p_d - d * d, 0.0))) ** 2 / d**2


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


def label_router_run_length(phase_episodes: Sequence[Sequence[int]]) -> float:
    """Mean run length of a router that follows the post-hoc phase labels perfectly.

    Its dominant expert is the primary expert of each chunk's phase, so its runs are the phase
    runs of the same episodes. A reference, not a ceiling: a router that switches less than the
    phases do (at the extreme, a constant one) has longer runs; a short phase (phase 1 is 5-11%
    of the demo frames) keeps a phase-following router's runs short.
    """
    return mean_run_length([[primary_expert(y) for y in episode] for episode in phase_episodes])


def label_router_pcp(phases: Sequence[int], phase_set: Sequence[int] = (0, 1, 2)) -> float:
    """PCP of the phase-following router on the same chunks (computed, not assumed to be 1)."""
    return phase_conditioned_dominance_purity([primary_expert(y) for y in phases], phases, phase_set)


def constant_router_run_length(phase_episodes: Sequence[Sequence[int]]) -> float:
    """Mean run length of a router that keeps one expert on top throughout: one run per episode,
    so the mean episode length in chunks. It scores PCP 1 and NMI 0: the other end from the
    label router, which is why NMI, not run length or PCP, measures phase-following."""
    return mean_run_length([[0] * len(episode) for episode in phase_episodes])


def usage_matrix(
    dominant: Sequence[int], groups: Sequence[int], num_experts: int, num_groups: int
) -> np.ndarray:
    """(num_experts, num_groups) matrix: column g is the distribution of the dominant expert in g."""
    counts = np.zeros((num_experts, num_groups), dtype=np.float64)
    np.add.at(counts, (np.asarray(dominant, dtype=int), np.asarray(groups, dtype=int)), 1.0)
    totals = counts.sum(axis=0, keepdims=True)
    return np.divide(counts, totals, out=np.zeros_like(counts), where=totals > 0)


def sign_flip_p_value(differences: Sequence[int]) -> float:
    """Two-sided exact sign-flip test of integer paired differences centred on 0.

    Under H0 each matched trial's difference is as likely to have either sign, so the null
    distribution of S = sum_i d_i is that of sum_i s_i |d_i| over independent fair signs s_i: the
    convolution, over each magnitude a held by n_a trials, of a (2 B - n_a) with B ~ Binom(n_a, 1/2).
    p = P[|S| >= |observed S|]. On differences in {-1, 0, 1} this is the exact McNemar test; on a
    difference of two paired differences (values -2..2) it tests whether they differ.
    """
    values = np.asarray(differences)
    if not np.array_equal(values, np.round(values)):
        raise ValueError("the sign-flip test needs integer differences")
    magnitudes = np.abs(values.astype(np.int64))
    observed = abs(int(values.astype(np.int64).sum()))
    total = int(magnitudes.sum())
    if observed == 0:
        return 1.0  # every sum is at least 0 away from 0 (as McNemar's b = c)
    distribution = np.zeros(2 * total + 1)  # index s + total
    distribution[total] = 1.0
    for magnitude in np.unique(magnitudes[magnitudes > 0]).tolist():
        n = int((magnitudes == magnitude).sum())
        lf = log_factorials(n)
        heads = np.arange(n + 1)
        shift = np.zeros(2 * magnitude * n + 1)
        shift[2 * magnitude * heads] = np.exp(lf[n] - lf[heads] - lf[n - heads] - n * math.log(2))
        # shift[j] is P[S_a = j - a n]; the convolution keeps the array centred on 0
        distribution = np.convolve(distribution, shift)[magnitude * n : magnitude * n + 2 * total + 1]
    sums = np.arange(-total, total + 1)
    return float(min(1.0, distribution[np.abs(sums) >= observed].sum()))
