"""Report tables from synthetic evaluation outputs with known success rates."""

import argparse
import math

import numpy as np
import pandas as pd
import pytest
import yaml

from pamae.common.config import DEFAULT_CONFIG, REPO_ROOT, ConfigError, load_config
from pamae.reporting.claims import (
    CLAIM_COLUMNS,
    CONTRADICTED,
    EXCLUDED,
    INCONCLUSIVE,
    POSITIVE_CONTROL,
    SUPPORTED,
    Comparison,
    claims_table,
    judge,
    largest_drop_claim,
    matched_pairs,
    paired_comparison,
    paired_interaction,
    verdict,
)
from pamae.reporting.metrics import exact_mcnemar_power, normalized_mutual_information
from pamae.reporting.report import run
from pamae.reporting.tables import TASK_COLUMNS, Layout

LAYOUT = Layout.from_config(load_config(DEFAULT_CONFIG))
METHODS = sorted(set(LAYOUT.table1) | set(LAYOUT.table2))
PAPER = REPO_ROOT / "reports" / "paper"
BACKBONE_CLAIM = "PAMAE(pi0) beats its backbone pi0"


def synthetic_episodes(rates: dict[str, float], seeds=(0, 1), trials=10) -> pd.DataFrame:
    """Exactly round(rate * trials) successes in every (method, seed, task) cell, on the first
    trials: two methods' matched episodes are as concordant as their rates allow."""
    rows = []
    for method, rate in rates.items():
        for seed in seeds:
            for task in TASK_COLUMNS:
                wins = round(rate * trials)
                for trial in range(trials):
                    rows.append(episode(method, task, seed, trial, trial < wins))
    return pd.DataFrame(rows)


def episode(method: str, task: str, seed: int, trial: int, success: bool) -> dict:
    return {
        "method": method,
        "task": task,
        "seed": seed,
        "trial": trial,
        "env_seed": 1000 * seed + trial,
        "success": success,
        "steps": 10,
        "failure": "",
    }


def matched_episodes(better: str, worse: str, b: int, c: int, both: int, neither: int, seeds=(0, 1)):
    """In every (task, seed): b pairs where only `better` succeeds, c where only `worse` does,
    `both` where both do and `neither` where none does."""
    outcomes = [(1, 0)] * b + [(0, 1)] * c + [(1, 1)] * both + [(0, 0)] * neither
    rows = []
    for seed in seeds:
        for task in TASK_COLUMNS:
            for trial, (a, z) in enumerate(outcomes):
                rows.append(episode(better, task, seed, trial, bool(a)))
                rows.append(episode(worse, task, seed, trial, bool(z)))
    return pd.DataFrame(rows)


def synthetic_chunks() -> pd.DataFrame:
    # episode 1: dominant 0 0 1 1 | phases 0 0 1 1; episode 2: dominant 1 0 2 3 | phases 0 0 1 1
    return pd.DataFrame(
        {
            "method": "pamae_pi0",
            "task": "shelf_insert",
            "seed": 0,
            "trial": [0] * 4 + [1] * 4,
            "chunk": [0, 1, 2, 3] * 2,
            "dominant_expert": [0, 0, 1, 1, 1, 0, 2, 3],
            "phase": [0, 0, 1, 1] * 2,
        }
    )


def run_report(tmp_path, episodes: pd.DataFrame, chunks: pd.DataFrame, config=DEFAULT_CONFIG):
    tmp_path.mkdir(parents=True, exist_ok=True)
    episodes.to_parquet(tmp_path / "episodes.parquet")
    chunks.to_parquet(tmp_path / "routing.parquet")
    args = argparse.Namespace(
        config=config,
        scale="smoke",
        episodes=[tmp_path / "episodes.parquet"],
        routing=[tmp_path / "routing.parquet"],
        references=[],
        paper=PAPER,
        out_dir=tmp_path / "reports",
    )
    run(args)
    return tmp_path / "reports"


FIXTURE_RATES = {m: 0.5 for m in METHODS} | {"pamae_pi0": 0.8, "pamae_pi0_no_route": 0.3, "pi0_noisy": 0.2}


@pytest.fixture
def report_dir(tmp_path):
    return run_report(tmp_path, synthetic_episodes(FIXTURE_RATES), synthetic_chunks())


def paper_average(table: str, method_name: str) -> float:
    """The paper's Avg. of one row (Table I) or column (Table II), read the way a reader would."""
    if table == "table1":
        return pd.read_csv(PAPER / "table1.csv").set_index("Method").loc[method_name, "Avg."]
    return pd.read_csv(PAPER / "table2.csv").set_index("Task").loc["Avg.", method_name]


def test_table1_has_the_papers_shape_and_our_numbers(report_dir):
    table = pd.read_csv(report_dir / "table1.csv")
    assert table.columns.tolist() == ["Method", "kind", "T.C.", "D.C.", "L.O.", "S.I.", "C.U.", "Avg."]
    assert table["Method"].tolist() == list(LAYOUT.table1.values()) and (table["kind"] == "method").all()
    rows = table.set_index("Method").drop(columns="kind")
    assert (rows.loc["PAMAE(pi0)"] == 80.0).all()
    assert (rows.loc["pi0"] == 50.0).all()


def test_table2_has_tasks_as_rows_and_ablations_as_columns(report_dir):
    table = pd.read_csv(report_dir / "table2.csv")
    assert table.columns.tolist() == ["Task", "Base", "-S1", "-R", "-P", "Full"]
    assert table["Task"].tolist() == ["T.C.", "D.C.", "L.O.", "S.I.", "C.U.", "Avg."]
    assert (table["-R"] == 30.0).all() and (table["Full"] == 80.0).all()


def test_the_pamae_variants_are_the_methods_of_kind_pamae_in_config_order():
    expected = ("pamae_pi0", "pamae_pi05", "pamae_pi0_no_s1", "pamae_pi0_no_route", "pamae_pi0_no_phase")
    assert LAYOUT.pamae == expected


def test_the_tables_rows_and_columns_come_from_the_config(tmp_path):
    config = yaml.safe_load(DEFAULT_CONFIG.read_text())
    config["report"]["table1"] = {"pamae_pi0": "PAMAE(pi0)", "pi0": "pi0"}  # reordered, the rest left out
    del config["report"]["table2"]["pamae_pi0_no_s1"]
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    reports = run_report(tmp_path, synthetic_episodes(FIXTURE_RATES), synthetic_chunks(), config=path)
    assert pd.read_csv(reports / "table1.csv")["Method"].tolist() == ["PAMAE(pi0)", "pi0"]
    assert pd.read_csv(reports / "table2.csv").columns.tolist() == ["Task", "Base", "-R", "-P", "Full"]
    comparison = (reports / "comparison.md").read_text()
    assert "| PAMAE(pi0) |" in comparison and "| pi0 (labeled) |" not in comparison


def test_a_table_naming_an_unknown_method_is_refused(tmp_path):
    config = yaml.safe_load(DEFAULT_CONFIG.read_text())
    config["report"]["table1"]["pi1"] = "pi1"
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    with pytest.raises(ConfigError, match=r"config.yaml: report.table1: 'pi1' is not a method of `methods:`"):
        load_config(path)


def test_success_cells_carry_wilson_intervals(report_dir):
    cells = pd.read_csv(report_dir / "success.csv")
    assert (cells["trials"] == 20).all()
    assert ((cells["ci_low"] <= cells["rate"]) & (cells["rate"] <= cells["ci_high"])).all()
    assert "pi0_noisy" in set(cells["method"])  # the control is in the long tables, not in Table I/II


def test_averages_carry_an_episode_bootstrap_interval(report_dir):
    averages = pd.read_csv(report_dir / "averages.csv")
    assert averages.columns.tolist() == ["method", "avg", "ci_low", "ci_high", "seeds", "episodes"]
    averages = averages.set_index("method")
    assert (averages["seeds"] == 2).all() and (averages["episodes"] == 100).all()
    assert averages.loc["pi0_noisy", "avg"] == pytest.approx(0.2)
    # 100 episodes at 50%: the interval spans about +-10 points, far wider than the 2-seed spread (0)
    pi0 = averages.loc["pi0"]
    assert pi0["ci_low"] < 0.5 < pi0["ci_high"] and pi0["ci_high"] - pi0["ci_low"] > 0.1


def test_routing_table_with_the_two_reference_routers(report_dir):
    routing = pd.read_csv(report_dir / "routing.csv").set_index("method")
    assert routing.columns.tolist() == [
        "mean_run_length_chunks",
        "PCP",
        "chunks",
        "label_router_run_length",
        "label_router_pcp",
        "pcp_pairs",
        "nmi",
        "constant_router_run_length",
        "constant_router_pcp",
        "constant_router_nmi",
    ]
    row = routing.loc["pamae_pi0"]
    # runs: [0 0][1 1] and [1][0][2][3] -> 8 chunks / 6 runs; the phase runs are 2 long in both
    assert row["mean_run_length_chunks"] == pytest.approx(8 / 6, abs=1e-3)
    assert row["label_router_run_length"] == 2.0 and row["label_router_pcp"] == 100.0
    # the constant router: one run per 4-chunk episode, pure in every phase, no information
    assert row["constant_router_run_length"] == 4.0 and row["constant_router_pcp"] == 100.0
    assert row["constant_router_nmi"] == 0.0
    # phase 0: experts 0 0 1 0 -> 3/4; phase 1: experts 1 1 2 3 -> 2/4
    assert row["PCP"] == 62.5
    # pairs (expert // 2): phase 0: 0 0 0 0 -> 1; phase 1: 0 0 1 1 -> 1/2
    assert row["pcp_pairs"] == 75.0
    chunks = synthetic_chunks()
    expected = normalized_mutual_information(chunks["dominant_expert"], chunks["phase"])
    assert row["nmi"] == pytest.approx(expected, abs=1e-3) and 0 < row["nmi"] < 1


def test_comparison_names_no_seed_interval_and_states_the_power(report_dir):
    text = (report_dir / "comparison.md").read_text()
    assert "| pi0 | 50.0 / 77.0 |" in text  # ours / the paper's
    assert "seed-level" not in text and "fine-tune from one shared pretraining" in text
    assert "Power of the budget: each comparison pairs 100 matched episodes" in text
    assert f"| {BACKBONE_CLAIM} | +30.0 |" in text
    # NMI first; run length beside the label router's and the constant router's
    nmi = pd.read_csv(report_dir / "routing.csv").set_index("method").loc["pamae_pi0", "nmi"]
    assert f"| pamae_pi0 | {nmi:.3f} | 1.33 | 2.00 | 4.00 | 62.5 | 100.0 | 75.0 |" in text
    assert "ceiling" not in text.replace("not ceilings", "") and "oracle" not in text.lower()
    assert "do not cover the spread between training seeds" in text
    assert f"otherwise {EXCLUDED} when the interval's upper end is below the claimed gain" in text


def test_claims_csv_has_the_columns_and_one_row_per_claim(report_dir):
    claims = pd.read_csv(report_dir / "claims.csv", keep_default_na=False)
    assert claims.columns.tolist() == [*CLAIM_COLUMNS, "difference_seed0", "difference_seed1"]
    assert claims.columns.tolist()[:8] == [
        "claim",
        "difference",
        "ci_low",
        "ci_high",
        "p_value",
        "mde",
        "power_at_claim",
        "verdict",
    ]
    assert len(claims) == 9 and claims["claim"].iloc[-1] == POSITIVE_CONTROL.text
    row = claims.set_index("claim").loc[BACKBONE_CLAIM]
    assert float(row["difference"]) == 30.0 and row["verdict"] == SUPPORTED and int(row["pairs"]) == 100
    # both seeds have the same rates, so each seed's pairs give the same +30
    assert float(row["difference_seed0"]) == 30.0 and float(row["difference_seed1"]) == 30.0
    # the paper's difference is read from its Table I, not typed
    paper = paper_average("table1", "PAMAE(pi0)") - paper_average("table1", "pi0")
    assert float(row["paper_difference"]) == pytest.approx(paper, abs=1e-3)
    # -R 30% against -S1 and -P at 50%, 20 discordant pairs all one way: the claim holds
    drop = claims[claims["claim"].str.startswith("-R is the largest drop")].iloc[0]
    assert "(-S1, the next lowest, minus -R)" in drop["claim"] and drop["verdict"] == SUPPORTED
    paper = paper_average("table2", "-S1") - paper_average("table2", "-R")
    assert float(drop["paper_difference"]) == pytest.approx(paper, abs=1e-3)
    # the control: pi0 50% vs pi0_noisy 20%, a 30-point drop, detected; no paper number for it,
    # but its power is stated at the designed 10-point drop
    control = claims.set_index("claim").loc[POSITIVE_CONTROL.text]
    assert float(control["difference"]) == 30.0 and control["verdict"] == SUPPORTED
    assert control["paper_difference"] == "" and 0 < float(control["power_at_claim"]) <= 1


def test_a_claim_without_its_methods_is_not_measured(tmp_path):
    episodes = synthetic_episodes({"pi0": 0.5, "pamae_pi0": 0.6})
    claims = claims_table(episodes, PAPER, LAYOUT).set_index("claim")
    control = claims.loc[POSITIVE_CONTROL.text]
    assert control["verdict"] == "not measured (a method is missing)"
    numbers = ["difference", "ci_low", "ci_high", "p_value", "mde", "power_at_claim", "pairs"]
    assert control[[*numbers, "difference_seed0", "difference_seed1"]].isna().all()
    assert claims.loc[BACKBONE_CLAIM, "verdict"] != "not measured (a method is missing)"


def backbone_verdict(**counts) -> tuple[str, pd.Series]:
    row = claims_table(matched_episodes("pamae_pi0", "pi0", **counts), PAPER, LAYOUT).set_index("claim")
    return row.loc[BACKBONE_CLAIM, "verdict"], row.loc[BACKBONE_CLAIM]


CLAIMED = paper_average("table1", "PAMAE(pi0)") - paper_average("table1", "pi0")  # 9.2 points


def test_verdict_supported():
    # 30 of 100 pairs go to PAMAE, none the other way: +30 points, p = 2^-29
    text, row = backbone_verdict(b=3, c=0, both=2, neither=5)
    assert text == SUPPORTED and row["difference"] == 30.0 and row["p_value"] == pytest.approx(2**-29)


def test_verdict_contradicted():
    text, row = backbone_verdict(b=0, c=3, both=2, neither=5)
    assert text == CONTRADICTED and row["ci_high"] < 0


def test_verdict_inconclusive_when_the_interval_holds_both_0_and_the_claimed_gain():
    # every pair discordant, half each way: 0 points, and an interval of about +-20 points
    text, row = backbone_verdict(b=5, c=5, both=0, neither=0)
    assert row["difference"] == 0.0 and row["p_value"] == 1.0
    assert row["ci_low"] < 0 and row["ci_high"] > CLAIMED and row["mde"] > CLAIMED
    assert text == INCONCLUSIVE
    # 100 pairs all discordant: m = 100, so the power is P[Binom(100, q) >= 61] with
    # q = (1 + 0.092) / 2 = 0.546 (61-39 is the first split the exact test rejects: p = 0.035)
    q = (1 + CLAIMED / 100) / 2
    by_hand = sum(math.comb(100, k) * q**k * (1 - q) ** (100 - k) for k in range(61, 101))
    assert row["power_at_claim"] == pytest.approx(by_hand, rel=1e-9)


def test_verdict_excludes_the_claimed_gain_below_the_intervals_upper_end():
    # 1000 pairs, 2% discordant, a tie: the interval (about +-1.2 points) excludes the paper's 9.2
    text, row = backbone_verdict(b=1, c=1, both=49, neither=49)
    assert row["difference"] == 0.0 and row["ci_high"] < CLAIMED
    assert text == EXCLUDED


def test_a_small_gain_in_the_claimed_direction_can_exclude_the_claim():
    # b=20, c=10 over 1000 pairs: +1 point, p = 2 P[Binom(30, 1/2) <= 10] ~ 0.099, not significant;
    # the interval's upper end (~2.3) is below the claimed 9.2: the old "same direction" row
    text, row = backbone_verdict(b=2, c=1, both=47, neither=50)
    assert row["difference"] == pytest.approx(1.0) and 0.05 < row["p_value"] < 0.1
    assert 0 < row["ci_high"] < CLAIMED and text == EXCLUDED


def test_the_verdict_rule_on_hand_cases():
    nan = float("nan")
    assert judge(0.01, 0.2, 0.01, 0.3) == SUPPORTED
    assert judge(0.01, 0.05, 0.01, 0.3) == SUPPORTED  # significant wins over the excluded gain
    assert judge(-0.3, -0.01, 0.01, 0.3) == CONTRADICTED
    # an interval off 0 is not enough without p < 0.05, nor p < 0.05 without the interval
    assert judge(0.01, 0.2, 0.06, 0.3) == EXCLUDED
    assert judge(0.01, 0.4, 0.06, 0.3) == INCONCLUSIVE
    assert judge(-0.01, 0.4, 0.01, 0.3) == INCONCLUSIVE
    assert judge(-0.3, -0.01, 0.2, 0.3) == EXCLUDED
    # the claimed gain on the interval's upper end is not excluded; no claimed gain, nothing excluded
    assert judge(-0.1, 0.3, 0.5, 0.3) == INCONCLUSIVE
    assert judge(-0.1, 0.1, 0.5, nan) == INCONCLUSIVE and judge(-0.1, 0.1, 0.5, None) == INCONCLUSIVE
    # the committed cpu rows PAMAE(pi0) - pi0 and "-R is the largest drop" (points)
    assert judge(-2.0, 2.8, 0.8714, 9.2) == EXCLUDED and judge(-3.8, 1.4, 0.4514, 2.0) == EXCLUDED
    # the positive control (designed drop 10) with its committed numbers
    assert judge(9.6, 15.8, 1.289e-12, 10.0) == SUPPORTED
    assert verdict(None, 0.09) == "not measured (a method is missing)"
    comparison = Comparison(0.0, -0.1, 0.05, 0.05, 1.0, 0.2, 100, 5, 5, discordance=0.1)
    assert verdict(comparison, 0.092) == EXCLUDED and verdict(comparison, 0.03) == INCONCLUSIVE


def test_the_positive_control_is_judged_against_its_designed_drop():
    # a 10-point drop at 100 pairs, 10 discordant: significant
    detected = claims_table(matched_episodes("pi0", "pi0_noisy", b=1, c=0, both=4, neither=5), PAPER, LAYOUT)
    assert detected.set_index("claim").loc[POSITIVE_CONTROL.text, "verdict"] == SUPPORTED
    # 1000 pairs, 20 discordant and balanced: the interval excludes the designed 10 points
    tied = claims_table(matched_episodes("pi0", "pi0_noisy", b=1, c=1, both=49, neither=49), PAPER, LAYOUT)
    row = tied.set_index("claim").loc[POSITIVE_CONTROL.text]
    assert row["verdict"] == EXCLUDED
    # a 10-point drop needs 10% discordance: all 100 discordant pairs go one way, so the power
    # is P[Binom(1000, 0.1) >= 6], 1 to many digits
    assert row["power_at_claim"] == pytest.approx(exact_mcnemar_power(1000, 0.1, 0.1)) and row[
        "power_at_claim"
    ] == pytest.approx(1.0)


def test_per_seed_differences_come_from_each_seeds_pairs():
    # seed 0: 3 of 10 pairs per task go to PAMAE; seed 1: 1 of 10, and 1 the other way
    seed0 = matched_episodes("pamae_pi0", "pi0", b=3, c=0, both=2, neither=5, seeds=(0,))
    seed1 = matched_episodes("pamae_pi0", "pi0", b=1, c=1, both=4, neither=4, seeds=(1,))
    claims = claims_table(pd.concat([seed0, seed1], ignore_index=True), PAPER, LAYOUT).set_index("claim")
    row = claims.loc[BACKBONE_CLAIM]
    assert row["difference_seed0"] == 30.0 and row["difference_seed1"] == 0.0
    assert row["difference"] == 15.0  # the pooled estimate is their mean at equal pairs per seed


def ablation_episodes(s1: float, route: float, phase: float) -> pd.DataFrame:
    rates = {"pamae_pi0_no_s1": s1, "pamae_pi0_no_route": route, "pamae_pi0_no_phase": phase}
    return synthetic_episodes(rates, seeds=(0, 1, 2))


def test_largest_drop_is_a_paired_test_against_the_next_lowest_ablation():
    episodes = ablation_episodes(s1=0.4, route=0.3, phase=0.6)
    claim = largest_drop_claim(episodes, LAYOUT.table2)
    assert "(-S1, the next lowest, minus -R)" in claim.text
    result = paired_comparison(episodes, claim.better, claim.worse)
    assert result.difference == pytest.approx(0.1) and result.pairs == 150 and result.better_only == 15
    assert verdict(result, 0.02) == SUPPORTED
    tie = ablation_episodes(s1=0.3, route=0.3, phase=0.6)
    claim = largest_drop_claim(tie, LAYOUT.table2)
    tied = paired_comparison(tie, claim.better, claim.worse)
    # no discordant pair at all: an interval of exactly 0, which excludes the claimed 2 points
    assert tied.difference == 0.0 and tied.ci_high == 0.0 and verdict(tied, 0.02) == EXCLUDED
    lower = ablation_episodes(s1=0.4, route=0.3, phase=0.2)
    claim = largest_drop_claim(lower, LAYOUT.table2)
    assert "(-P, the next lowest" in claim.text
    assert verdict(paired_comparison(lower, claim.better, claim.worse), 0.02) == CONTRADICTED


def test_largest_drop_without_the_ablations_is_not_measured():
    claims = claims_table(synthetic_episodes({"pi0": 0.5}), PAPER, LAYOUT)
    drop = claims[claims["claim"].str.startswith("-R is the largest drop")].iloc[0]
    assert drop["verdict"] == "not measured (a method is missing)"


def test_matched_pairs_refuse_different_trial_states():
    episodes = synthetic_episodes({"pamae_pi0": 0.5, "pi0": 0.5})
    assert len(matched_pairs(episodes, "pamae_pi0", "pi0")) == 100
    episodes.loc[episodes["method"] == "pi0", "env_seed"] += 1
    with pytest.raises(ValueError, match="different env seeds"):
        matched_pairs(episodes, "pamae_pi0", "pi0")


def test_float_noise_in_the_averages_decides_no_verdict():
    """1/10 + 2/10 and 3/10 tie exactly but not in floats: the tie must stay a tie."""
    episodes = synthetic_episodes({"pamae_pi0": 0.0, "pi0": 0.0})
    first, second = list(TASK_COLUMNS)[:2]
    wins = {("pamae_pi0", first): 1, ("pamae_pi0", second): 2, ("pi0", first): 3}
    for (method, task), count in wins.items():
        cell = (episodes["method"] == method) & (episodes["task"] == task)
        episodes.loc[cell, "success"] = episodes.loc[cell, "trial"] < count
    rates = episodes.groupby(["method", "task"])["success"].mean().unstack()
    assert rates.loc["pamae_pi0"].mean() - rates.loc["pi0"].mean() != 0  # the float noise is really there
    result = paired_comparison(episodes, "pamae_pi0", "pi0")
    assert result.difference == 0.0
    assert verdict(result, 0.092) == EXCLUDED


def test_claims_are_deterministic_and_ignore_row_order(tmp_path):
    episodes = synthetic_episodes(FIXTURE_RATES)
    # give the methods some discordant pairs so the bootstrap has something to resample
    rng = np.random.default_rng(0)
    episodes["success"] = episodes["success"] ^ (rng.random(len(episodes)) < 0.2)
    first = run_report(tmp_path / "a", episodes, synthetic_chunks())
    again = run_report(tmp_path / "b", episodes, synthetic_chunks())
    shuffled = episodes.sample(frac=1.0, random_state=1).reset_index(drop=True)
    reordered = run_report(tmp_path / "c", shuffled, synthetic_chunks())
    expected = (first / "claims.csv").read_bytes()
    assert (again / "claims.csv").read_bytes() == expected
    assert (reordered / "claims.csv").read_bytes() == expected
    averages = [pd.read_csv(d / "averages.csv").set_index("method").sort_index() for d in (first, reordered)]
    pd.testing.assert_frame_equal(*averages)


def four_methods(outcomes: list[tuple[int, int, int, int]], seeds=(0, 1)) -> pd.DataFrame:
    """Methods a1, b1, a2, b2 on the same trials: in every (task, seed), trial t has outcomes[t]."""
    rows = []
    for seed in seeds:
        for task in TASK_COLUMNS:
            for trial, outcome in enumerate(outcomes):
                for method, success in zip(("a1", "b1", "a2", "b2"), outcome, strict=True):
                    rows.append(episode(method, task, seed, trial, bool(success)))
    return pd.DataFrame(rows)


def test_difference_of_differences_on_a_hand_case():
    # per (task, seed) of 10 trials: a1 - b1 wins 3 (+0.3), a2 - b2 wins 1 (+0.1); trial 0 is won
    # in both, so the per-trial difference of differences is 0 1 1 0 0 0 0 0 0 0: +0.2, and all 20
    # nonzero trials of the 10 strata are positive: the sign-flip p is 2 / 2^20
    outcomes = [(1, 0, 1, 0), (1, 0, 0, 0), (1, 0, 0, 0)] + [(0, 0, 0, 0)] * 7
    result = paired_interaction(four_methods(outcomes), ("a1", "b1"), ("a2", "b2"))
    assert result.first == pytest.approx(0.3) and result.second == pytest.approx(0.1)
    assert result.difference == pytest.approx(0.2) and result.trials == 100
    assert result.p_value == pytest.approx(2 / 2**20) and 0 < result.ci_low < 0.2 < result.ci_high
    # +2 on one trial and -2 on another in every stratum: equal gains, p = 1
    swapped = [(1, 0, 0, 1), (0, 1, 1, 0)] + [(1, 1, 1, 1)] * 8
    null = paired_interaction(four_methods(swapped), ("a1", "b1"), ("a2", "b2"))
    assert null.difference == 0.0 and null.first == 0.0 and null.p_value == 1.0
    assert null.ci_low < 0 < null.ci_high


def test_difference_of_differences_needs_shared_trials():
    episodes = four_methods([(1, 0, 1, 0)])
    episodes.loc[episodes["method"].isin(["a2", "b2"]), "trial"] += 5
    episodes.loc[episodes["method"].isin(["a2", "b2"]), "env_seed"] += 5
    assert paired_interaction(episodes, ("a1", "b1"), ("a2", "b2")) is None
