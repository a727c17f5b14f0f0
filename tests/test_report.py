"""Report tables from synthetic evaluation outputs with known success rates."""

import argparse

import pandas as pd
import pytest

from pamae.config import REPO_ROOT
from pamae.report import (
    TABLE1_ROWS,
    TABLE2_COLUMNS,
    TASK_COLUMNS,
    largest_drop,
    paired_difference,
    per_seed_average,
    run,
    verdict,
)

METHODS = sorted(set(TABLE1_ROWS) | set(TABLE2_COLUMNS))


def synthetic_episodes(rates: dict[str, float], seeds=(0, 1), trials=10) -> pd.DataFrame:
    """Exactly round(rate * trials) successes in every (method, seed, task) cell."""
    rows = []
    for method, rate in rates.items():
        for seed in seeds:
            for task in TASK_COLUMNS:
                wins = round(rate * trials)
                for trial in range(trials):
                    rows.append(
                        {
                            "method": method,
                            "task": task,
                            "seed": seed,
                            "trial": trial,
                            "env_seed": trial,
                            "success": trial < wins,
                            "steps": 10,
                            "failure": "",
                        }
                    )
    return pd.DataFrame(rows)


def synthetic_chunks() -> pd.DataFrame:
    # one episode, dominant experts 0 0 1 1 | phases 0 0 1 1 -> run length 2, PCP 100
    return pd.DataFrame(
        {
            "method": "pamae_pi0",
            "task": "shelf_insert",
            "seed": 0,
            "trial": 0,
            "chunk": range(4),
            "dominant_expert": [0, 0, 1, 1],
            "phase": [0, 0, 1, 1],
        }
    )


@pytest.fixture
def report_dir(tmp_path):
    rates = {m: 0.5 for m in METHODS} | {"pamae_pi0": 0.8, "pamae_pi0_no_route": 0.3}
    synthetic_episodes(rates).to_parquet(tmp_path / "episodes.parquet")
    synthetic_chunks().to_parquet(tmp_path / "routing.parquet")
    args = argparse.Namespace(
        episodes=[tmp_path / "episodes.parquet"],
        routing=[tmp_path / "routing.parquet"],
        paper=REPO_ROOT / "reports" / "paper",
        scale="test",
        out_dir=tmp_path / "reports",
    )
    run(args)
    return tmp_path / "reports"


def test_table1_has_the_papers_shape_and_our_numbers(report_dir):
    table = pd.read_csv(report_dir / "table1.csv")
    assert table.columns.tolist() == ["Method", "T.C.", "D.C.", "L.O.", "S.I.", "C.U.", "Avg."]
    assert table["Method"].tolist() == list(TABLE1_ROWS.values())
    row = table.set_index("Method").loc["PAMAE(pi0)"]
    assert (row == 80.0).all()
    assert (table.set_index("Method").loc["pi0"] == 50.0).all()


def test_table2_has_tasks_as_rows_and_ablations_as_columns(report_dir):
    table = pd.read_csv(report_dir / "table2.csv")
    assert table.columns.tolist() == ["Task", "Base", "-S1", "-R", "-P", "Full"]
    assert table["Task"].tolist() == ["T.C.", "D.C.", "L.O.", "S.I.", "C.U.", "Avg."]
    assert (table["-R"] == 30.0).all() and (table["Full"] == 80.0).all()


def test_success_cells_carry_wilson_intervals(report_dir):
    cells = pd.read_csv(report_dir / "success.csv")
    assert (cells["trials"] == 20).all()
    assert ((cells["ci_low"] <= cells["rate"]) & (cells["rate"] <= cells["ci_high"])).all()


def test_routing_and_comparison(report_dir):
    routing = pd.read_csv(report_dir / "routing.csv").set_index("method")
    assert routing.loc["pamae_pi0", "mean_run_length_chunks"] == 2.0
    assert routing.loc["pamae_pi0", "PCP"] == 100.0
    text = (report_dir / "comparison.md").read_text()
    assert "| PAMAE(pi0) beats its backbone pi0 | +30.0 |" in text
    # -R 30% against -S1 and -P at 50%, the same in both seeds: the right direction, but 2 seeds
    assert (
        "| -R is the largest drop among the ablations (-S1, the next lowest, minus -R) | +20.0 | "
        "+20.0 to +20.0 | same direction, untested: 2 training seeds" in text
    )
    assert "| pi0 | 50.0 / 77.0 |" in text  # ours / the paper's


def ablation_episodes(s1: float, route: float, phase: float) -> pd.DataFrame:
    rates = {"pamae_pi0_no_s1": s1, "pamae_pi0_no_route": route, "pamae_pi0_no_phase": phase}
    return synthetic_episodes(rates, seeds=(0, 1, 2))


def test_largest_drop_is_a_paired_test_against_the_next_lowest_ablation():
    text, result = largest_drop(ablation_episodes(s1=0.4, route=0.3, phase=0.6))
    assert "(-S1, the next lowest, minus -R)" in text
    assert result[0] == pytest.approx(0.1) and result[3] == 3
    assert verdict(result).startswith("supported")
    _, tie = largest_drop(ablation_episodes(s1=0.3, route=0.3, phase=0.6))
    assert tie[0] == 0.0 and verdict(tie).startswith("not supported")
    text, lower = largest_drop(ablation_episodes(s1=0.4, route=0.3, phase=0.2))
    assert "(-P, the next lowest" in text and verdict(lower).startswith("not supported")


def test_largest_drop_without_the_ablations_is_not_measured():
    _, result = largest_drop(synthetic_episodes({"pi0": 0.5}))
    assert verdict(result).startswith("not measured")


def test_verdicts():
    assert verdict((0.1, 0.02, 0.2, 5)).startswith("supported")
    assert verdict((0.1, -0.02, 0.2, 5)).startswith("same direction, not significant")
    assert verdict((-0.1, -0.2, 0.0, 5)).startswith("not supported")
    assert verdict(None).startswith("not measured")


def test_two_seeds_never_support_a_claim():
    assert verdict((0.1, 0.02, 0.2, 2)) == (
        "same direction, untested: 2 training seeds (the bootstrap needs at least 3)"
    )
    assert verdict((-0.1, -0.2, -0.05, 2)).startswith("not supported")


def test_float_noise_in_the_averages_decides_no_verdict():
    """1/10 + 2/10 and 3/10 tie exactly but not in floats: the tie must stay a tie."""
    episodes = synthetic_episodes({"pamae_pi0": 0.0, "pi0": 0.0})
    first, second = list(TASK_COLUMNS)[:2]
    wins = {("pamae_pi0", first): 1, ("pamae_pi0", second): 2, ("pi0", first): 3}
    for (method, task), count in wins.items():
        cell = (episodes["method"] == method) & (episodes["task"] == task)
        episodes.loc[cell, "success"] = episodes.loc[cell, "trial"] < count
    raw = per_seed_average(episodes, "pamae_pi0") - per_seed_average(episodes, "pi0")
    assert (raw != 0).all()  # the float noise is really there
    result = paired_difference(episodes, "pamae_pi0", "pi0")
    assert result == (0.0, 0.0, 0.0, 2)
    assert verdict(result).startswith("not supported")
