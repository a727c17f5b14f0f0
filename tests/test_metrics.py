"""Metrics on cases small enough to compute by hand."""

import math

import numpy as np
import pytest

from pamae.metrics import (
    bootstrap_mean_interval,
    mean_run_length,
    phase_conditioned_dominance_purity,
    run_lengths,
    usage_matrix,
    wilson_interval,
)


def test_wilson_matches_the_closed_form():
    # 8 of 10, z = 1.96: centre (0.8 + 0.19208) / 1.38416, half 1.96 sqrt(0.016 + 0.0009604) / 1.38416
    low, high = wilson_interval(8, 10, z=1.96)
    centre = (0.8 + 1.96**2 / 20) / (1 + 1.96**2 / 10)
    half = 1.96 * math.sqrt(0.8 * 0.2 / 10 + 1.96**2 / 400) / (1 + 1.96**2 / 10)
    assert low == pytest.approx(centre - half) and high == pytest.approx(centre + half)
    assert low == pytest.approx(0.4902, abs=1e-4) and high == pytest.approx(0.9433, abs=1e-4)


def test_wilson_edges_stay_inside_unit_interval():
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(0, 20)[1] > 0.0
    assert wilson_interval(20, 20)[1] == 1.0 and wilson_interval(20, 20)[0] < 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_bootstrap_is_seeded_and_brackets_the_mean():
    values = [0.6, 0.7, 0.8, 0.9, 0.75]
    a = bootstrap_mean_interval(values, seed=3)
    assert a == bootstrap_mean_interval(values, seed=3)
    assert a[0] < np.mean(values) < a[1]
    assert 0.6 <= a[0] and a[1] <= 0.9
    assert bootstrap_mean_interval([0.5], seed=0) == (0.5, 0.5)


def test_run_lengths_by_hand():
    assert run_lengths([1, 1, 2, 1]) == [2, 1, 1]
    assert run_lengths([3, 3, 3]) == [3]
    assert run_lengths([]) == []
    # runs 2,1,1 and 4 -> mean 2
    assert mean_run_length([[1, 1, 2, 1], [0, 0, 0, 0]]) == 2.0


def test_pcp_by_hand():
    dominant = [0, 0, 1, 2, 2, 2, 3, 4]
    phases = [0, 0, 0, 1, 1, 1, 2, 2]
    # phase 0: expert 0 in 2 of 3; phase 1: expert 2 in 3 of 3; phase 2: 1 of 2
    expected = (2 / 3 + 1 + 1 / 2) / 3
    assert phase_conditioned_dominance_purity(dominant, phases) == pytest.approx(expected)
    # a perfectly phase-consistent router scores 1
    assert phase_conditioned_dominance_purity([5, 5, 1, 1], [0, 0, 2, 2]) == 1.0


def test_usage_matrix_columns_are_distributions():
    matrix = usage_matrix([0, 0, 1, 2], [0, 0, 0, 1], num_experts=3, num_groups=3)
    np.testing.assert_allclose(matrix[:, 0], [2 / 3, 1 / 3, 0])
    np.testing.assert_allclose(matrix[:, 1], [0, 0, 1])
    np.testing.assert_allclose(matrix[:, 2], [0, 0, 0])
