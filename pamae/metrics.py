"""Evaluation metrics of the paper (Sec. IV-B) and their uncertainty.

- success rate with a Wilson 95% score interval per (method, task) cell;
- a seed-level percentile bootstrap interval for averages over seeds (and tasks);
- mean dominant-expert run length, in action chunks;
- PCP = (1/|P|) sum_p max_i P(d_t = i | y_t = p), the phase-conditioned dominance purity;
- the expert-usage matrix (expert x phase, or expert x progress bin).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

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
    return max(0.0, centre - half), min(1.0, centre + half)


def bootstrap_mean_interval(
    values: Sequence[float], seed: int, n_resamples: int = 10_000, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of per-seed values (resampling seeds)."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) == 0:
        raise ValueError("bootstrap of an empty sample")
    if len(values) == 1:
        return float(values[0]), float(values[0])
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, len(values), size=(n_resamples, len(values)))].mean(axis=1)
    alpha = (1 - level) / 2
    low, high = np.quantile(means, [alpha, 1 - alpha])
    return float(low), float(high)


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


def usage_matrix(
    dominant: Sequence[int], groups: Sequence[int], num_experts: int, num_groups: int
) -> np.ndarray:
    """(num_experts, num_groups) matrix: column g is the distribution of the dominant expert in g."""
    counts = np.zeros((num_experts, num_groups), dtype=np.float64)
    np.add.at(counts, (np.asarray(dominant, dtype=int), np.asarray(groups, dtype=int)), 1.0)
    totals = counts.sum(axis=0, keepdims=True)
    return np.divide(counts, totals, out=np.zeros_like(counts), where=totals > 0)
