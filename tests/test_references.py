"""Table I's reference rows: the scripted expert and the blind replay of a demo, on the methods'
own trial states, and their place in the report (below the methods, marked, in no claim)."""

import argparse
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pamae.cli import main as pamae_main
from pamae.common.config import DEFAULT_CONFIG, REPO_ROOT, load_config
from pamae.data.collect import collect
from pamae.data.store import read_store
from pamae.evaluation.engine import evaluate, make_eval_envs, run_episodes
from pamae.evaluation.references import (
    REFERENCES,
    demo_actions,
    make_reference_env,
    reference_episodes,
    trial_env_seeds,
)
from pamae.reporting.report import run
from pamae.reporting.tables import TASK_COLUMNS, Layout

TASK = "cup_upright"  # the shortest expert episodes (about 125 steps)
LOW = 0.1  # task randomization of the cpu scale
THRESHOLDS = {"delta_g": 0.02, "delta_v": 0.003, "delta_c": 0.85}


class Still:
    """A policy that holds still, so that `pamae eval` runs without a checkpoint."""

    needs_images = False
    needs_env_state = False
    image_size = 32

    def new_episode(self, seed: int) -> int:
        return seed

    def predict_chunks(self, observations, histories, episodes):
        return [(np.zeros((4, 7), dtype=np.float32), None) for _ in observations]


def test_reference_episodes_have_evals_keys_columns_and_trial_states():
    seed, trials, start = 1, 2, 4321
    evaluated, _ = evaluate(
        Still(), TASK, seed, trials, start, 4, THRESHOLDS, LOW, False, max_steps=1, batch=1
    )
    reference = reference_episodes("expert", TASK, seed, trials, start, LOW, max_steps=1)
    keys = ["task", "seed", "trial", "env_seed"]
    pd.testing.assert_frame_equal(reference[keys], evaluated[keys])
    assert reference["env_seed"].tolist() == [start + seed * trials + t for t in range(trials)]
    # pamae eval's table as `pamae eval` writes it: the method first, forced_experts last
    assert reference.columns.tolist() == ["method", *evaluated.columns, "forced_experts"]
    # the same initial sim state per trial, as evaluation's env builder and its reset give it
    at_reset: dict[int, np.ndarray] = {}

    def record(index, env):
        at_reset.setdefault(index, np.array(env.sim.get_state().flatten()))

    seeds = trial_env_seeds(seed, trials, start)
    envs = make_eval_envs(TASK, 1, Still(), LOW)
    run_episodes(envs, Still(), seeds, 4, 1, on_step=record)
    envs[0].close()
    env = make_reference_env(TASK, LOW)
    for trial, env_seed in enumerate(seeds):
        env.reset_episode(env_seed)
        assert np.array_equal(np.array(env.sim.get_state().flatten()), at_reset[trial]), trial
    env.close()


def test_the_expert_solves_its_own_trial_states_at_low_randomization():
    episodes = reference_episodes("expert", TASK, 0, 2, 1_000_000, LOW)
    assert episodes["success"].all() and (episodes["failure"] == "").all()
    assert (episodes["method"] == "expert").all() and (episodes["steps"] < 400).all()
    assert (episodes["progress"] == 1.0).all()  # success ends the sub-goal chain


@pytest.fixture(scope="module")
def demo_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("references") / "demos" / TASK
    collect(TASK, 1, seed=0, out=out, show_progress=False, randomization=LOW)
    return out


def test_a_demo_replayed_on_its_own_start_state_succeeds_where_it_did(demo_store, tmp_path):
    episode, actions = demo_actions(demo_store)
    demo = read_store(demo_store).episodes.set_index("episode_index").loc[episode]
    assert episode == 0 and len(actions) == demo["length"]
    # trial 0 of seed 0 starts from the demo's own seed: the replay is exact
    replayed = reference_episodes("replay", TASK, 0, 1, int(demo["seed"]), LOW, replayed=actions)
    assert replayed["success"].tolist() == [True] and replayed["steps"].tolist() == [len(actions)]
    assert replayed["progress"].tolist() == [1.0]
    # stopped after its first third, the same replay is part way along the chain
    cut = reference_episodes(
        "replay", TASK, 0, 1, int(demo["seed"]), LOW, replayed=actions[: len(actions) // 3]
    )
    assert not cut["success"].any() and 0.0 < cut["progress"].iloc[0] < 1.0
    # the command replays it on the evaluation's own trial states (a demo seed is refused there)
    out = tmp_path / "replay.parquet"
    args = ["--scale", "smoke", "--reference", "replay", "--task", TASK, "--seed", "0", "--trials", "1"]
    args += ["--randomization", str(LOW), "--max-steps", "400"]
    assert pamae_main(["reference", *args, "--demos", str(demo_store), "--out", str(out)]) == 0
    on_trials = reference_episodes("replay", TASK, 0, 1, 1_000_000, LOW, max_steps=400, replayed=actions)
    pd.testing.assert_frame_equal(pd.read_parquet(out), on_trials)


def test_replay_needs_a_demo_and_only_replay_takes_one(tmp_path, capsys):
    with pytest.raises(ValueError, match="only it, replays"):
        reference_episodes("expert", TASK, 0, 1, 0, LOW, replayed=np.zeros((3, 7)))
    with pytest.raises(ValueError, match="unknown reference 'oracle'"):
        reference_episodes("oracle", TASK, 0, 1, 0, LOW)
    args = ["reference", "--scale", "smoke", "--reference", "replay", "--task", TASK, "--seed", "0"]
    assert pamae_main([*args, "--out", str(tmp_path / "x.parquet")]) == 1
    assert "--reference replay needs --demos" in capsys.readouterr().err


def episodes_of(method: str, wins: int, trials: int = 4) -> list[dict]:
    """`wins` successes of `trials` in every task, on seed 0."""
    keys = {"method": method, "seed": 0, "steps": 5, "failure": "", "action_noise": 0.0, "forced_experts": ""}
    return [
        {**keys, "task": task, "trial": t, "env_seed": 100 + t, "success": t < wins}
        for task in TASK_COLUMNS
        for t in range(trials)
    ]


def report(tmp_path: Path, references: pd.DataFrame) -> Path:
    layout = Layout.from_config(load_config(DEFAULT_CONFIG))
    methods = sorted(set(layout.table1) | set(layout.table2) | {"pi0_noisy"})
    episodes = pd.DataFrame([row for method in methods for row in episodes_of(method, 2)])
    episodes.to_parquet(tmp_path / "episodes.parquet")
    references.to_parquet(tmp_path / "references.parquet")
    pd.DataFrame(columns=["method"]).to_parquet(tmp_path / "routing.parquet")
    args = argparse.Namespace(
        config=DEFAULT_CONFIG,
        scale="smoke",
        episodes=[tmp_path / "episodes.parquet"],
        routing=[tmp_path / "routing.parquet"],
        references=[tmp_path / "references.parquet"],
        paper=REPO_ROOT / "reports" / "paper",
        out_dir=tmp_path / "reports",
    )
    run(args)
    return tmp_path / "reports"


def test_table1_lists_the_references_below_the_methods_marked_and_in_no_claim(tmp_path):
    layout = Layout.from_config(load_config(DEFAULT_CONFIG))
    assert list(layout.references) == list(REFERENCES)
    out = report(tmp_path, pd.DataFrame(episodes_of("expert", 4) + episodes_of("replay", 1)))
    table = pd.read_csv(out / "table1.csv")
    assert table.columns.tolist() == ["Method", "kind", *TASK_COLUMNS.values(), "Avg."]
    assert table["Method"].tolist() == [*layout.table1.values(), *layout.references.values()]
    assert table["kind"].tolist() == ["method"] * len(layout.table1) + ["reference"] * 2
    rows = table.set_index("Method").drop(columns="kind")
    assert (rows.loc[layout.references["expert"]] == 100.0).all()
    assert (rows.loc[layout.references["replay"]] == 25.0).all()
    assert (rows.loc[layout.table1["pi0"]] == 50.0).all()
    claims = pd.read_csv(out / "claims.csv")
    assert not {"expert", "replay"} & (set(claims["better"]) | set(claims["worse"]))
    success = pd.read_csv(out / "success.csv").set_index(["method", "task"])
    assert success.loc[("replay", TASK), ["successes", "trials"]].tolist() == [1, 4]
    comparison = (out / "comparison.md").read_text()
    section = comparison[comparison.index("References, not methods") : comparison.index("## Table II")]
    assert "| Scripted expert | " + "100.0 | " * 5 + "100.0 (" in section
    assert "| Blind replay of a demo | 25.0 |" in section


def test_a_reference_named_like_a_method_is_refused(tmp_path):
    with pytest.raises(ValueError, match="pi0, which are methods' names"):
        report(tmp_path, pd.DataFrame(episodes_of("pi0", 1)))


def test_the_smoke_dag_runs_every_reference_before_the_report(tmp_path):
    command = [sys.executable, "-m", "snakemake", "--snakefile", str(REPO_ROOT / "Snakefile")]
    command += ["--directory", str(tmp_path), "--cores", "2", "-n", "-p", "results/smoke/reports/table1.csv"]
    command += ["--config", "scale=smoke"]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    counts = dict(re.findall(r"^(\w+)\s+(\d+)$", result.stdout, re.M))
    assert counts["reference"] == str(len(REFERENCES) * len(TASK_COLUMNS))  # smoke: 1 seed
    shells = re.findall(r"^Shell command: (pamae reference .*)$", result.stdout, re.M)
    replay = next(s for s in shells if f"--reference replay --task {TASK} " in s)
    assert f"--demos results/smoke/demos/{TASK} " in replay
    assert not any("--demos" in s for s in shells if "--reference expert" in s)
    report_shell = re.search(r"^Shell command: (pamae report .*)$", result.stdout, re.M)[1]
    files = [f"results/smoke/references/{r}/seed0/{t}.parquet" for r in REFERENCES for t in TASK_COLUMNS]
    assert f"--references {' '.join(files)} --paper" in report_shell
