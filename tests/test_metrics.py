"""Metrics on cases small enough to compute by hand."""

import math

import numpy as np
import pytest

from pamae.metrics import (
    connor_pairs_needed,
    mcnemar_exact,
    mean_run_length,
    minimum_detectable_difference,
    normalized_mutual_information,
    oracle_pcp,
    oracle_run_length,
    phase_conditioned_dominance_purity,
    primary_expert,
    run_lengths,
    stratified_bootstrap,
    task_average,
    usage_matrix,
    wilson_interval,
)

Z_A, Z_B = 1.959963984540054, 0.8416212335729143  # two-sided alpha 0.05; power 0.8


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
    for n in range(1, 201):  # exact at the ends for every n (the closed form rounds to +-1 ulp)
        assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0


def test_task_average_weighs_tasks_equally():
    # task a: 1 of 2 (0.5), task b: 3 of 4 (0.75) -> 0.625; pooling the 6 episodes would give 4/6
    assert task_average([1, 0, 1, 1, 1, 0], ["a", "a", "b", "b", "b", "b"]) == 0.625


def test_stratified_bootstrap_brackets_the_estimate_and_is_seeded():
    rng = np.random.default_rng(1)
    values = rng.integers(0, 2, size=80).astype(float)
    tasks, seeds = np.repeat(["a", "b"], 40), np.tile(np.repeat([0, 1], 20), 2)
    result = stratified_bootstrap(values, tasks, seeds, seed=3)
    assert result.low < result.estimate < result.high
    assert result.estimate == task_average(values, tasks)
    assert result == stratified_bootstrap(values, tasks, seeds, seed=3)
    # a stratum of 20 Bernoulli draws: the standard error is near sqrt(p (1 - p) / 80)
    assert 0.03 < result.se < 0.08


def test_stratified_bootstrap_ignores_row_order():
    rng = np.random.default_rng(2)
    frame = {"v": rng.integers(-1, 2, size=60).astype(float), "task": np.repeat(["a", "b", "c"], 20)}
    seeds = np.tile(np.repeat([0, 1], 10), 3)
    order = rng.permutation(60)
    straight = stratified_bootstrap(frame["v"], frame["task"], seeds, seed=0)
    shuffled = stratified_bootstrap(frame["v"][order], frame["task"][order], seeds[order], seed=0)
    assert straight == shuffled


@pytest.mark.parametrize("d", [1.0, 0.0, -1.0])
def test_stratified_bootstrap_of_a_constant_difference_is_exactly_that(d):
    tasks, seeds = np.repeat(["a", "b", "c"], 6), np.tile([0, 0, 0, 1, 1, 1], 3)
    result = stratified_bootstrap(np.full(18, d), tasks, seeds, seed=0)
    assert (result.estimate, result.low, result.high, result.se) == (d, d, d, 0.0)


def test_mcnemar_exact_by_hand():
    assert mcnemar_exact(0, 0) == 1.0
    # 5 discordant pairs all one way: 2 * (1/2)^5 = 2/32
    assert mcnemar_exact(5, 0) == 0.0625 and mcnemar_exact(0, 5) == 0.0625
    # b=10, c=2: n=12, P[X <= 2] = (C(12,0) + C(12,1) + C(12,2)) / 2^12 = (1 + 12 + 66) / 4096 = 79/4096
    assert mcnemar_exact(10, 2) == pytest.approx(2 * 79 / 4096) == pytest.approx(0.03857421875)
    # b=c=3: 2 * (1 + 6 + 15 + 20) / 64 = 84/64 > 1 -> capped at 1
    assert mcnemar_exact(3, 3) == 1.0


def test_mde_inverts_connors_formula():
    # p_d = 0.2, d = 0.1: (1.959964 sqrt(0.2) + 0.841621 sqrt(0.19))^2 / 0.01
    #   = (0.876522 + 0.366852)^2 / 0.01 = 1.243374^2 / 0.01 = 154.598 pairs
    n = (Z_A * math.sqrt(0.2) + Z_B * math.sqrt(0.19)) ** 2 / 0.01
    assert n == pytest.approx(154.598, abs=1e-3)
    assert connor_pairs_needed(0.1, 0.2, Z_A, Z_B) == pytest.approx(n)
    assert minimum_detectable_difference(n, 0.2, pooled_success=0.5) == pytest.approx(0.1, abs=1e-9)


def test_mde_decreases_with_the_number_of_pairs():
    mdes = [minimum_detectable_difference(n, 0.2, pooled_success=0.5) for n in (25, 50, 100, 200, 400)]
    assert all(a > b for a, b in zip(mdes[:-1], mdes[1:], strict=True))
    assert all(0 < m <= math.sqrt(0.2) for m in mdes)
    # fewer pairs than z_a^2 ~ 3.84 cannot detect even d = sqrt(p_d)
    assert minimum_detectable_difference(3, 0.2, pooled_success=0.5) == math.inf


def test_mde_without_discordant_pairs_is_the_unpaired_bound():
    # (1.959964 + 0.841621) sqrt(2 * 0.5 * 0.5 / 100) = 2.801585 * 0.0707107 = 0.198101
    assert minimum_detectable_difference(100, 0.0, pooled_success=0.5) == pytest.approx(0.198101, abs=1e-6)
    # (z_a + z_b) sqrt(2 * 0.2 * 0.8 / 100) = 2.801585 * 0.0565685 = 0.158481
    assert minimum_detectable_difference(100, 0.0, pooled_success=0.2) == pytest.approx(0.158481, abs=1e-6)
    # a pooled rate of 0 or 1 has no variance to plug in: p = 0.5 instead
    for p in (0.0, 1.0):
        assert minimum_detectable_difference(100, 0.0, p) == minimum_detectable_difference(100, 0.0, 0.5)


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


def test_nmi_is_zero_for_a_constant_router_and_one_for_a_bijection():
    phases = [0, 0, 1, 1, 2, 2]
    assert normalized_mutual_information([3, 3, 3, 3, 3, 3], phases) == 0.0
    assert normalized_mutual_information([4, 4, 0, 0, 5, 5], phases) == pytest.approx(1.0)
    # independent: each expert sees each phase equally often
    assert normalized_mutual_information([0, 1, 0, 1], [0, 0, 1, 1]) == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(normalized_mutual_information([0, 1, 2], [1, 1, 1]))


def test_nmi_by_hand():
    # d = 0 0 0 1, y = 0 0 1 1: H(y) = ln 2, H(d, y) = 1.5 ln 2, I = H(d) + H(y) - H(d, y) = H(d) - 0.5 ln 2
    # so NMI = H(d) / ln 2 - 0.5 = H2(1/4) - 0.5 = 0.811278 - 0.5
    h_d_bits = -(0.75 * math.log2(0.75) + 0.25 * math.log2(0.25))
    assert h_d_bits == pytest.approx(0.811278, abs=1e-6)
    assert normalized_mutual_information([0, 0, 0, 1], [0, 0, 1, 1]) == pytest.approx(h_d_bits - 0.5)


def test_oracle_follows_the_phase_labels():
    assert [primary_expert(y) for y in (0, 1, 2)] == [0, 2, 4]
    # phase runs: [0 0 | 1 1 1 | 2] and [0 | 2 2] -> lengths 2, 3, 1, 1, 2 -> mean 9/5
    assert oracle_run_length([[0, 0, 1, 1, 1, 2], [0, 2, 2]]) == pytest.approx(1.8)
    assert oracle_pcp([0, 0, 1, 2, 2]) == 1.0
    assert math.isnan(oracle_pcp([]))
