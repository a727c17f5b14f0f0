"""Report tables from synthetic evaluation outputs with known success rates."""

import argparse

import pandas as pd
import pytest

from pamae.config import REPO_ROOT
from pamae.report import TABLE1_ROWS, TABLE2_COLUMNS, TASK_COLUMNS, largest_drop_row, run, verdict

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
    assert "-R is the largest drop among the ablations | lowest Avg.: -R (30.0%) | - | supported" in text
    assert "| pi0 | 50.0 / 77.0 |" in text  # ours / the paper's


def test_largest_drop_needs_a_unique_lowest_ablation():
    assert largest_drop_row({"-S1": 40.0, "-R": 30.0, "-P": 35.0}).endswith("| supported |")
    assert largest_drop_row({"-S1": 30.0, "-R": 30.0, "-P": 35.0}).endswith("not supported (-S1, -R tie) |")
    assert "lowest Avg.: -P (20.0%)" in largest_drop_row({"-S1": 40.0, "-R": 30.0, "-P": 20.0})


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
