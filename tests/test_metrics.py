"""Metrics on cases small enough to compute by hand."""

import itertools
import math
from collections import Counter

import numpy as np
import pytest

from pamae.reporting.metrics import (
    connor_pairs_needed,
    constant_router_run_length,
    design_discordance,
    exact_mcnemar_power,
    label_router_pcp,
    label_router_run_length,
    mcnemar_critical_count,
    mcnemar_exact,
    mean_run_length,
    minimum_detectable_difference,
    normalized_mutual_information,
    phase_conditioned_dominance_purity,
    primary_expert,
    run_lengths,
    sign_flip_p_value,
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


def test_the_critical_count_is_the_edge_of_the_exact_tests_rejection_region():
    # 5 pairs all one way: p = 2/32 > 0.05, nothing rejects; 6: p = 2/64; 9: 8-1 gives
    # 2 * 10/512 = 0.039 but 7-2 gives 2 * 46/512 = 0.18
    assert mcnemar_critical_count(5) is None and mcnemar_critical_count(0) is None
    assert mcnemar_critical_count(6) == 6 and mcnemar_critical_count(9) == 8
    for m in range(1, 80):
        rejected = [b for b in range(m + 1) if b > m - b and mcnemar_exact(b, m - b) < 0.05]
        assert mcnemar_critical_count(m) == (min(rejected) if rejected else None)


def test_exact_power_by_hand():
    # every pair discordant (p_d = 1), so m = n; the test rejects only at b = 6 of 6 (2/64)
    assert exact_mcnemar_power(6, 1.0, 0.0) == pytest.approx(1 / 64)  # q = 1/2
    assert exact_mcnemar_power(6, 1.0, 1.0) == 1.0  # q = 1
    assert exact_mcnemar_power(5, 1.0, 1.0) == 0.0  # 5 pairs can never reject
    # 7 pairs reject only at 7-0 (2/128; 6-1 gives 16/128): q^7 at q = (1 + 0.5) / 2
    assert exact_mcnemar_power(7, 1.0, 0.5) == pytest.approx(0.75**7)
    # p_d = d = 1/2: each pair is a win with probability 1/2 and never a loss, so the test
    # rejects when all 6 are discordant: 1/64
    assert exact_mcnemar_power(6, 0.5, 0.5) == pytest.approx(1 / 64)
    assert exact_mcnemar_power(100, 0.0, 0.0) == 0.0
    with pytest.raises(ValueError, match="need 0 <= difference <= discordant fraction"):
        exact_mcnemar_power(100, 0.1, 0.2)


def brute_force_power(outcome_counts: Counter, pairs: int, discordance: float, difference: float) -> float:
    """Sum over every sequence of pair outcomes (win, loss, concordant) of its probability where the
    exact test rejects in favour of the first method."""
    win, loss = (discordance + difference) / 2, (discordance - difference) / 2
    return sum(
        count * win**b * loss**c * (1 - discordance) ** (pairs - b - c)
        for (b, c), count in outcome_counts.items()
        if b > c and mcnemar_exact(b, c) < 0.05
    )


def test_exact_power_matches_a_brute_force_enumeration_of_10_pairs():
    counts = Counter((seq.count(0), seq.count(1)) for seq in itertools.product(range(3), repeat=10))
    assert sum(counts.values()) == 3**10
    for discordance, difference in [(0.6, 0.3), (1.0, 0.5), (0.9, 0.9), (0.3, 0.1), (0.8, 0.0)]:
        expected = brute_force_power(counts, 10, discordance, difference)
        assert exact_mcnemar_power(10, discordance, difference) == pytest.approx(expected, abs=1e-14)


def test_exact_mde_by_hand():
    # p_d = 1 and 6 pairs: power q^6 with q = (1 + d) / 2, so 80% at d = 2 * 0.8^(1/6) - 1
    assert minimum_detectable_difference(6, 1.0) == pytest.approx(2 * 0.8 ** (1 / 6) - 1, abs=1e-8)
    assert 2 * 0.8 ** (1 / 6) - 1 == pytest.approx(0.926984, abs=1e-6)
    # fewer than 6 pairs, or no discordance, detect nothing
    assert minimum_detectable_difference(5, 1.0) == math.inf
    assert minimum_detectable_difference(100, 0.0) == math.inf


def test_exact_mde_is_where_the_exact_power_reaches_80_percent():
    for pairs, discordance in [(500, 0.076), (100, 0.3), (1000, 0.02)]:
        mde = minimum_detectable_difference(pairs, discordance)
        assert exact_mcnemar_power(pairs, discordance, mde) >= 0.8
        assert exact_mcnemar_power(pairs, discordance, mde - 1e-6) < 0.8
    mdes = [minimum_detectable_difference(n, 0.2) for n in (25, 50, 100, 200, 400)]
    assert all(a > b for a, b in zip(mdes[:-1], mdes[1:], strict=True))


def test_connors_approximation_promises_more_than_the_exact_test_delivers():
    # the committed PAMAE(pi0) - pi0 design: 500 pairs, 38 discordant. Connor's formula says 3.45
    # points need 500 pairs; the exact test has only ~77% power there, and 80% at ~3.57 points
    assert connor_pairs_needed(0.03446, 0.076, Z_A, Z_B) == pytest.approx(500, abs=0.5)
    assert exact_mcnemar_power(500, 0.076, 0.03446) == pytest.approx(0.769, abs=1e-3)
    assert minimum_detectable_difference(500, 0.076) == pytest.approx(0.03566, abs=1e-5)


def test_design_discordance_falls_back_to_independent_methods():
    assert design_discordance(500, 38, 0.2) == 0.076
    assert design_discordance(100, 0, 0.2) == pytest.approx(2 * 0.2 * 0.8)
    assert design_discordance(100, 0, 0.0) == 0.5 == design_discordance(100, 0, 1.0)


def test_sign_flip_test_by_hand():
    # [2, 1]: sums +-2 +-1 = 3, 1, -1, -3 equally likely; |S| >= 3 in 2 of 4
    assert sign_flip_p_value([2, 1, 0]) == pytest.approx(0.5)
    # [2, 2, 2]: |S| = 6 in 2 of 8 sign patterns
    assert sign_flip_p_value([2, 2, 2]) == pytest.approx(0.25)
    assert sign_flip_p_value([0, 0]) == 1.0 and sign_flip_p_value([2, -2, 1, -1]) == 1.0
    values = [2, -1, 1, 2, 1, -2, 2]
    flips = itertools.product([1, -1], repeat=len(values))
    extreme = sum(abs(sum(s * v for s, v in zip(signs, values, strict=True))) >= 5 for signs in flips)
    assert sign_flip_p_value(values) == pytest.approx(extreme / 2 ** len(values))
    with pytest.raises(ValueError, match="integer differences"):
        sign_flip_p_value([0.5, 1])


def test_sign_flip_on_minus_one_zero_one_is_mcnemar():
    for b in range(12):
        for c in range(12):
            assert sign_flip_p_value([1] * b + [-1] * c + [0] * 4) == pytest.approx(mcnemar_exact(b, c))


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


def test_reference_routers_follow_the_labels_or_never_switch():
    assert [primary_expert(y) for y in (0, 1, 2)] == [0, 2, 4]
    # phase runs: [0 0 | 1 1 1 | 2] and [0 | 2 2] -> lengths 2, 3, 1, 1, 2 -> mean 9/5
    assert label_router_run_length([[0, 0, 1, 1, 1, 2], [0, 2, 2]]) == pytest.approx(1.8)
    assert label_router_pcp([0, 0, 1, 2, 2]) == 1.0
    assert math.isnan(label_router_pcp([]))
    # one run per episode: (6 + 3) / 2 chunks, longer than the label router's
    assert constant_router_run_length([[0, 0, 1, 1, 1, 2], [0, 2, 2]]) == 4.5
