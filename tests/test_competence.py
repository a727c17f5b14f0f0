"""The competence ladder's table (pamae competence) on synthetic episodes with known answers,
and the config copy its shorter fine-tunes read (pamae.common.config_override)."""

import argparse
import re

import pandas as pd
import pytest
import yaml
from _workflow_dry_run import dry_run, shells

from pamae.common.config import DEFAULT_CONFIG, REPO_ROOT
from pamae.common.config_override import main as override_main
from pamae.common.config_override import with_setting
from pamae.reporting.claims import EXCLUDED, SUPPORTED
from pamae.reporting.competence import parse_levels, run

TASKS = ("drawer_cycle", "lid_open")


def episodes(method: str, successes: dict[str, list[int]]) -> pd.DataFrame:
    """One seed's episodes of `method`: successes[task][trial], progress 1 at success else 0.5."""
    rows = [
        {
            "method": method,
            "task": task,
            "seed": 0,
            "trial": trial,
            "env_seed": 1000 + trial,
            "success": bool(won),
            "progress": 1.0 if won else 0.5,
        }
        for task, outcomes in successes.items()
        for trial, won in enumerate(outcomes)
    ]
    return pd.DataFrame(rows)


def write_level(tmp_path, steps: int, pi0: list[int], pamae: list[int]) -> list[str]:
    """Both methods at one level, the same outcomes on every task."""
    files = []
    for method, outcomes in (("pi0", pi0), ("pamae_pi0", pamae)):
        path = tmp_path / f"{method}_{steps}.parquet"
        episodes(method, {task: outcomes for task in TASKS}).to_parquet(path)
        files.append(str(path))
    return files


def ladder_args(tmp_path, levels: list[list[str]]) -> argparse.Namespace:
    return argparse.Namespace(
        config=DEFAULT_CONFIG,
        scale="smoke",
        level=levels,
        paper=REPO_ROOT / "reports" / "paper",
        out=tmp_path / "competence.csv",
        growth_out=tmp_path / "competence_growth.csv",
        figure=tmp_path / "competence.png",
    )


def test_each_level_gets_both_successes_the_paired_gain_and_a_verdict(tmp_path):
    low = write_level(tmp_path, 100, pi0=[1] * 10 + [0] * 30, pamae=[1] * 10 + [0] * 30)  # 25% each
    high = write_level(tmp_path, 400, pi0=[1] * 20 + [0] * 20, pamae=[1] * 40)  # 50% vs 100%
    run(ladder_args(tmp_path, [["400", *high], ["100", *low]]))
    table = pd.read_csv(tmp_path / "competence.csv")
    assert table["level"].tolist() == [100, 400]  # lowest first, whatever the order given
    assert table["pi0_success"].tolist() == [25.0, 50.0]
    assert table["pamae_success"].tolist() == [25.0, 100.0]
    assert table["difference"].tolist() == [0.0, 50.0]
    assert table["pairs"].tolist() == [80, 80]
    assert table.loc[1, "ci_low"] > 0 and table.loc[1, "p_value"] < 1e-10
    assert table.loc[1, "verdict"] == SUPPORTED
    # no discordant pair at the low level: the claimed gain (9.2 points) lies above its interval
    assert table.loc[0, "p_value"] == 1.0 and table.loc[0, "verdict"] == EXCLUDED
    assert table["pi0_progress"].tolist() == [0.625, 0.75]
    growth = pd.read_csv(tmp_path / "competence_growth.csv")
    assert growth[["higher", "lower", "gain_higher", "gain_lower", "growth"]].values.tolist() == [
        [400, 100, 50.0, 0.0, 50.0]
    ]
    assert growth.loc[0, "ci_low"] > 0 and growth.loc[0, "trials"] == 80
    assert (tmp_path / "competence.png").stat().st_size > 0


def test_a_level_without_one_of_the_methods_is_refused_with_its_files(tmp_path):
    files = write_level(tmp_path, 100, pi0=[1, 0], pamae=[0, 1])
    with pytest.raises(ValueError, match=r"--level 100: no episodes of pi0 in .*pamae_pi0_100\.parquet"):
        run(ladder_args(tmp_path, [["100", files[1]]]))


@pytest.mark.parametrize(
    ("levels", "message"),
    [
        ([["x", "a.parquet"]], "--level x: the first value must be a positive step count"),
        ([["0", "a.parquet"]], "--level 0: the first value"),
        ([["10"]], "--level 10: no episode files"),
        ([["10", "a.parquet"], ["10", "b.parquet"]], "--level 10 given twice"),
    ],
)
def test_malformed_levels_are_refused(levels, message):
    with pytest.raises(ValueError, match=message):
        parse_levels(levels)


def test_the_config_copy_changes_one_setting_and_refuses_unknown_keys(tmp_path):
    config = yaml.safe_load(DEFAULT_CONFIG.read_text())
    changed = with_setting(config, "scales.cpu.train.finetune.steps", 1500)
    before = config["scales"]["cpu"]["train"]["finetune"]
    assert changed["scales"]["cpu"]["train"]["finetune"]["steps"] == 1500
    assert before["steps"] != 1500  # the input is untouched
    changed["scales"]["cpu"]["train"]["finetune"]["steps"] = before["steps"]
    assert changed == config
    with pytest.raises(KeyError, match="scales.cpu.train.finetune.stepz: no such setting"):
        with_setting(config, "scales.cpu.train.finetune.stepz", 1)
    with pytest.raises(KeyError, match="scales.nope: no such mapping"):
        with_setting(config, "scales.nope.steps", 1)
    out = tmp_path / "sub" / "config.yaml"
    override_main(["--config", str(DEFAULT_CONFIG), "--set", "seed=7", "--out", str(out)])
    assert yaml.safe_load(out.read_text())["seed"] == 7


def test_the_ladder_reaches_above_the_budget_and_is_compared_lowest_first(tmp_path):
    """Multiples above 1 are longer complete fine-tunes; the table's levels come sorted, so the
    growth is measured from the longest (a dry run of the smoke DAG: 20 fine-tuning steps)."""
    out = dry_run(tmp_path, "competence", override="report: {competence_fractions: [4.0, 0.5, 1.0]}\n")
    counts = dict(re.findall(r"^(\w+)\s+(\d+)$", out, re.M))
    assert counts["ladder_finetune"] == "4"  # 10 and 80 steps x pi0, PAMAE(pi0); 1.0 is the workflow's own
    ladder = shells(out, "python -m pamae.common.config_override ")
    assert sorted(re.findall(r"train\.finetune\.steps=(\d+)", " ".join(ladder))) == ["10", "10", "80", "80"]
    (table,) = shells(out, "pamae competence ")
    assert re.findall(r"--level (\d+) ", table) == ["10", "20", "80"]
