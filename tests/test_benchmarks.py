"""Every benchmark script runs at a tiny size on the current code and prints what it claims.

Each script runs as a subprocess, as a user runs it; its inputs (demo stores, a checkpoint,
Snakemake benchmark files) are built tiny here. expert_specialization.py and
validation_pairs.py have theirs in test_validation.py.
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from _policy_data import make_stores, run_train, tiny_config

from pamae.common.config import load_config
from pamae.data.collect import collect
from pamae.data.render import render_store
from pamae.data.store import read_store
from pamae.models.methods import KINDS, MethodConfig
from pamae.models.model_config import REPORTED_BACKBONES, ModelConfig

torch.set_num_threads(1)
BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"  # timing scripts
STUDIES = BENCHMARKS.parent / "studies"  # one-off analyses
TASK = "table_cleaning"  # the shortest time limit (150 steps)
NUMBER = r"(-?\d+(?:\.\d+)?)"


def run_script(script: str, *args, cwd: Path) -> list[str]:
    """The script's printed lines; it must exit 0. Run as a user runs it by hand: without the
    GL settings `make` exports (a script that imported mujoco before pamae drew garbage so)."""
    folder = BENCHMARKS if (BENCHMARKS / script).exists() else STUDIES
    command = [sys.executable, str(folder / script), *map(str, args)]
    environ = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=cwd, env=environ)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout.splitlines()


def match(pattern: str, line: str) -> tuple[str, ...]:
    found = re.fullmatch(pattern, line)
    assert found, f"{line!r} does not match {pattern!r}"
    return found.groups()


@pytest.fixture(scope="module")
def sim_demo(tmp_path_factory):
    """One expert demo of TASK: its raw store (under demos/) and its rendered copy."""
    root = tmp_path_factory.mktemp("sim")
    collect(TASK, 1, seed=0, out=root / "demos" / TASK, show_progress=False)
    render_store(root / "demos" / TASK, root / "rendered" / TASK, 32, show_progress=False)
    return root


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A one-step pretrained pi0 on a synthetic store: any checkpoint load_policy accepts."""
    root = tmp_path_factory.mktemp("policy")
    demos, _ = make_stores(root, count=1)
    run_train(tiny_config(root / "config.yaml", pretrain_steps=1), "pretrain", "pi0", root / "pre", demos)
    return root / "pre" / "model.pt"


def test_bench_models_prints_latency_and_throughput_of_every_method_kind(tmp_path):
    config = load_config(scale="smoke")
    cfg = ModelConfig.from_config(config, "smoke")
    lines = run_script(
        "bench_models.py", "--scale", "smoke", "--repeats", "1", "--train-steps", "1", cwd=tmp_path
    )
    assert lines[0].startswith("scale smoke, torch ") and lines[0].endswith(", 1 thread(s)")
    assert (
        lines[1] == f"inference latency per chunk (batch 1, {cfg.flow_steps} flow steps, H={cfg.horizon}), ms"
    )
    pair = rf"\s+dense\s+{NUMBER}\s+PAMAE\s+{NUMBER}\s+ratio {NUMBER}x"
    for i, backbone in enumerate(REPORTED_BACKBONES):
        full, gen, sparse = lines[2 + 3 * i : 5 + 3 * i]
        pamae = MethodConfig.from_config(config, f"pamae_{backbone}")
        for line, part in ((full, "full chunk:"), (gen, "action gen:")):
            dense_ms, pamae_ms, ratio = map(float, match(rf"\s+{backbone}\s+{part}{pair}", line))
            assert dense_ms > 0 and pamae_ms > 0
            assert ratio == pytest.approx(pamae_ms / dense_ms, abs=0.01)
        k, m = pamae.params.top_k, pamae.params.experts
        top_k = rf"\s+{backbone}\s+action gen: top-{k} sparse\s+{NUMBER}\s+all {m} experts"
        sparse_ms, all_ms, ratio = map(float, match(rf"{top_k}\s+{NUMBER}\s+ratio {NUMBER}x", sparse))
        assert sparse_ms == pamae_ms and all_ms > 0  # the same PAMAE timing as the line above
        assert ratio == pytest.approx(sparse_ms / all_ms, abs=0.01)
    rest = lines[2 + 3 * len(REPORTED_BACKBONES) :]
    train = config["scales"]["smoke"]["train"]
    pre, fine = train["pretrain"]["batch_size"], train["finetune"]["batch_size"]
    assert rest[0] == (
        f"training throughput, frames/s (pretrain batch {pre} frames; "
        f"fine-tune batch {fine} pairs = {2 * fine} frames)"
    )
    rows = [line.split() for line in rest[1:]]
    pretrained, finetuned_rows = rows[: len(REPORTED_BACKBONES)], rows[len(REPORTED_BACKBONES) :]
    assert [row[:2] for row in pretrained] == [["pretrain", b] for b in REPORTED_BACKBONES]
    finetuned = [row[1] for row in finetuned_rows]
    assert all(row[0] == "fine-tune" and row[3:] == ["(cached", "context)"] for row in finetuned_rows)
    assert {MethodConfig.from_config(config, name).kind for name in finetuned} == set(KINDS)
    assert all(float(row[2]) > 0 for row in rows)


def test_bench_data_prints_collect_and_render_rates(tmp_path):
    lines = run_script("bench_data.py", "--tasks", TASK, "--episodes", "1", "--size", "16", cwd=tmp_path)
    assert lines[0].split()[:3] == ["task", "collect", "steps/s"] and lines[0].endswith(
        "(size 16, 2 cameras)"
    )
    assert len(lines) == 2
    collect_rate, render_rate = map(float, match(rf"{TASK}\s+{NUMBER}\s+{NUMBER}", lines[1]))
    assert collect_rate > 0 and render_rate > 0


SNAKEMAKE_HEADER = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"


def write_benchmark(path: Path, wall_s: float, cpu_s: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(SNAKEMAKE_HEADER + f"{wall_s}\t0:00:00\t1\t1\t1\t1\t0\t0\t50\t{cpu_s}\n")


def test_stage_times_sums_each_stage_and_names_a_missing_run(tmp_path):
    root = tmp_path / "results" / "benchmarks"
    write_benchmark(root / "collect" / "drawer_cycle.tsv", 30, 24)
    write_benchmark(root / "collect" / "nested" / "lid_open.tsv", 90, 96)
    write_benchmark(root / "train" / "pi0" / "seed0.tsv", 600, 1200)
    lines = run_script("stage_times.py", "--results", tmp_path / "results", cwd=tmp_path)
    assert lines[0].split() == ["jobs", "wall_min", "cpu_min", "longest_min"]
    assert [line.split() for line in lines[2:4]] == [
        ["collect", "2", "2.0", "2.0", "1.5"],
        ["train", "1", "10.0", "20.0", "10.0"],
    ]
    assert lines[4] == "total: 12.0 min summed job wall, 22.0 min CPU"
    command = [sys.executable, str(BENCHMARKS / "stage_times.py"), "--results", str(tmp_path / "none")]
    missing = subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert missing.returncode != 0 and "no benchmark files under" in missing.stderr


def test_replay_demos_solves_the_demos_own_start_state(sim_demo, tmp_path):
    """Trial 0 is the demo's own seed, so replaying its actions blind must succeed there."""
    seed = int(read_store(sim_demo / "demos" / TASK).episodes["seed"].iloc[0])
    args = ["--demos", sim_demo / "demos", "--replays", "1", "--trials", "2", "--eval-seed-start", seed]
    lines = run_script("replay_demos.py", *args, cwd=tmp_path)
    assert len(lines) == 2
    percent, solved = match(rf"{TASK}\s+replayed blind:\s+{NUMBER} % \((\d)/2 per demo\)", lines[0])
    assert int(solved) >= 1 and float(percent) == 50.0 * int(solved)
    (average,) = match(rf"average\s+{NUMBER} %", lines[1])
    assert float(average) == float(percent)


def test_closed_loop_vs_demo_starts_on_the_demo_and_prints_every_step(sim_demo, checkpoint, tmp_path):
    store = read_store(sim_demo / "rendered" / TASK)
    episode = store.episodes.iloc[0]
    args = ["--policy", checkpoint, "--task", TASK, "--store", sim_demo / "rendered" / TASK]
    lines = run_script("closed_loop_vs_demo.py", *args, "--max-steps", "24", "--every", "10", cwd=tmp_path)
    head = rf"{TASK}, demo episode 0 \(seed {int(episode['seed'])}, {int(episode['length'])} steps\): "
    success, steps = match(head + r"policy success (True|False) after (\d+) steps", lines[0])
    assert int(steps) <= 24 and (success == "True" or int(steps) == 24)
    assert lines[1].split()[:3] == ["step", "to", "demo(t)"]
    row = rf"\s+(\d+)\s+{NUMBER} cm\s+{NUMBER} cm \(\s*(\d+)\)\s+{NUMBER}\s+{NUMBER}"
    rows = [match(row, line) for line in lines[2:]]
    assert [int(r[0]) for r in rows] == list(range(0, int(steps), 10))
    for _, to_demo, to_nearest, frame, _, _ in rows:
        assert float(to_demo) >= float(to_nearest) >= 0 and 0 <= int(frame) < int(episode["length"])
    # step 0 is the demo's own start state: no gap, and the same gripper opening
    _, to_demo, to_nearest, frame, gripper, demo_gripper = rows[0]
    assert float(to_demo) == float(to_nearest) == 0.0 and int(frame) == 0 and gripper == demo_gripper


def test_bench_env_prints_both_control_paths_and_the_floor(tmp_path):
    lines = run_script("bench_env.py", "--tasks", TASK, "--steps", "3", "--repeats", "1", cwd=tmp_path)
    assert lines[0] == "zero-action env steps/s, best of 1 x 3 steps"
    assert lines[1].split() == ["task", "robosuite", "ours", "floor", "speed-up", "x", "floor"]
    before, after, floor, speedup, over = map(
        float, match(rf"{TASK}\s+{NUMBER}\s+{NUMBER}\s+{NUMBER}\s+{NUMBER}x\s+{NUMBER}x", lines[2])
    )
    assert min(before, after, floor) > 0
    assert speedup == pytest.approx(after / before, rel=0.05, abs=0.01)  # of the unrounded rates
    assert over == pytest.approx(floor / after, rel=0.05, abs=0.01)


def test_bench_eval_runs_a_job_both_ways_with_the_same_episodes(checkpoint, tmp_path):
    args = ["--policy", checkpoint, "--task", TASK, "--trials", "3", "--batch", "2", "--max-steps", "6"]
    lines = run_script("bench_eval.py", *args, cwd=tmp_path)
    head = f"task {TASK}, 3 trials, 18 env steps, execute 8, 32 px, method pi0, batch 2; "
    assert lines[0] == head + "same episode table: True"
    before_s, before_rate = map(float, match(rf"before :\s+{NUMBER} s\s+{NUMBER} episodes/s", lines[1]))
    now_s, now_rate, ratio = map(
        float, match(rf"now    :\s+{NUMBER} s\s+{NUMBER} episodes/s  \({NUMBER}x\)", lines[2])
    )
    # seconds are printed to 0.1 s, rates and the ratio from the unrounded seconds
    assert 3 / (before_s + 0.05) <= before_rate <= 3 / max(before_s - 0.05, 1e-3)
    assert 3 / (now_s + 0.05) <= now_rate <= 3 / max(now_s - 0.05, 1e-3)
    assert ratio == pytest.approx(now_rate / before_rate, rel=0.01)
    assert re.fullmatch(rf"zero actions, same steps: {NUMBER} s; .*policy overhead -?\d+%", lines[3]), lines[
        3
    ]
    parts = dict(re.findall(r"(env building|rendering|policy inference|env steps) (\d+\.\d) s", lines[4]))
    assert parts.keys() == {"env building", "rendering", "policy inference", "env steps"}
    assert lines[5] == "rendering, 1 round(s) taking turns; same episode table: True"
    old, new, ratio, old_pair, new_pair, pair_ratio, old_building, new_building = map(
        float,
        match(
            rf"round 0: rendering robosuite {NUMBER} s, shared renderer {NUMBER} s \({NUMBER}x; "
            rf"per pair {NUMBER} / {NUMBER} ms, {NUMBER}x\); "
            rf"env building {NUMBER} s, {NUMBER} s; policy overhead robosuite -?\d+%, now -?\d+%",
            lines[6],
        ),
    )
    assert old > 0 and new > 0 and ratio == pytest.approx(old / new, rel=0.05)
    # the same trajectories, so as many pairs both ways: the per-pair ratio is the total's
    assert old_pair > 0 and new_pair > 0 and pair_ratio == pytest.approx(ratio, rel=0.05)
    assert old_building > 0 and new_building > 0


def test_bench_render_times_every_way_and_finds_them_bitwise_but_side_by_side(tmp_path):
    lines = run_script("bench_render.py", "--tiny", "--threads", "0", cwd=tmp_path)
    assert lines[0] == "task shelf_insert, 16 px, 2 cameras, LP_NUM_THREADS=0, 1 rounds x 2 pairs"
    assert lines[1].split() == [
        "way",
        "pairs/s",
        "range",
        "ms/pair",
        "cpu",
        "ms",
        "x",
        "raw",
        "differing",
        "px",
    ]
    row = rf"\s+{NUMBER}\s+{NUMBER}-{NUMBER}\s+{NUMBER}\s+{NUMBER}\s+{NUMBER}\s+(-|\d+)"
    ways = ["empty scene", "raw mujoco, two calls", "raw mujoco, one call", "robosuite sim.render"]
    ways += ["pamae, all geoms", "pamae render_cameras"]
    rates = {}
    for way, line in zip(ways, lines[2:8], strict=True):
        rate, low, high, ms, cpu, ratio, differing = match(re.escape(way) + row, line)
        assert float(low) <= float(rate) <= float(high) and float(ms) == pytest.approx(
            1e3 / float(rate), rel=0.01, abs=0.01
        )
        assert (differing == "-") == (way == "empty scene")
        if way not in ("empty scene", "raw mujoco, one call"):
            assert differing == "0", line  # bitwise the images of robosuite's sim.render
        rates[way] = float(rate)
    (speedup,) = match(rf"pamae render_cameras over robosuite sim.render: {NUMBER}x \(rounds .*\)", lines[8])
    assert float(speedup) == pytest.approx(
        rates["pamae render_cameras"] / rates["robosuite sim.render"], rel=0.02
    )
    restore = rf"scene restore \+ first pair per episode: robosuite context {NUMBER} s, shared {NUMBER} s"
    assert all(float(seconds) > 0 for seconds in match(restore, lines[9]))


def test_subgoals_counts_every_trial_once(checkpoint, tmp_path):
    args = ["--task", "lid_open", "--policy", f"p={checkpoint}", "--trials", "3", "--batch", "2"]
    lines = run_script("subgoals.py", *args, "--max-steps", "6", "--scale", "smoke", cwd=tmp_path)
    successes, counts = match(r"p lid_open: (\d+) of 3 succeeded; trials by furthest sub-goal (.*)", lines[0])
    reached = dict(part.split(": ") for part in counts.split(", "))
    assert list(reached) == ["1", "2", "3", "4", "5"]  # Lid-Open's five sub-goals, in order
    assert sum(map(int, reached.values())) == 3 and int(successes) == 0  # 6 steps cannot succeed
    median, largest = map(
        float, match(rf"p lid_open: largest lid angle per trial, median {NUMBER} rad, max {NUMBER}", lines[1])
    )
    assert 0 <= median <= largest


def test_diagnostics_compare_pairs_the_runs_it_finds(tmp_path):
    """`diagnostics.py compare` on made-up evaluation tables: pi0_privileged wins 3 of 4 trials
    that pi0 loses, on the same env seeds; validation L_fm is read from every run found."""
    import pandas as pd

    for method, wins in (("pi0", [0, 0, 0, 0, 1]), ("pi0_privileged", [1, 1, 1, 0, 1])):
        run = tmp_path / "methods" / method / "seed0"
        (run / "eval").mkdir(parents=True)
        (run / "train").mkdir()
        pd.DataFrame(
            {
                "method": method,
                "task": "lid_open",
                "seed": 0,
                "trial": range(5),
                "env_seed": range(1000, 1005),
                "success": [bool(w) for w in wins],
            }
        ).to_parquet(run / "eval" / "lid_open.parquet")
        pd.DataFrame({"step": [0, 10], "task": "all", "val_fm": [0.02, 0.01]}).to_csv(
            run / "train" / "validation.csv", index=False
        )
    lines = run_script("diagnostics.py", "compare", "--results", tmp_path, cwd=tmp_path)
    text = "\n".join(lines)
    assert "pi0_privileged - pi0: +60.0 points" in text and "(5 matched episodes)" in text
    assert re.search(r"^pi0\s+20\.0\s+20\.0\s+5$", text, re.M), text  # lid_open, average, episodes
    assert re.search(r"^pi0_privileged\s+80\.0\s+80\.0\s+5$", text, re.M), text
    assert re.search(r"pi0_privileged\s+seed0\s+0\.02\s+0\.01", text), text


def test_diagnostics_normalization_measures_the_half_range_in_stds(tmp_path):
    """A checkpoint whose dx has q01 = -1, q99 = 1 and std 0.25: quantile's half-range is 4 stds."""
    import torch

    from pamae.models.checkpoint import FORMAT

    action = {
        "mean": torch.zeros(7),
        "std": torch.full((7,), 0.5).index_fill(0, torch.tensor([0]), 0.25),
        "q01": -torch.ones(7),
        "q99": torch.ones(7),
    }
    checkpoint = {"format": FORMAT, "normalizer": {"mode": "quantile", "stats": {"action": action}}}
    torch.save(checkpoint, tmp_path / "model.pt")
    lines = run_script("diagnostics.py", "normalization", "--checkpoint", tmp_path / "model.pt", cwd=tmp_path)
    rows = {line.split()[0]: line.split() for line in lines[2:]}
    assert set(rows) == {"dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"}
    assert float(rows["dx"][-1]) == 4.0 and float(rows["gripper"][-1]) == 2.0 and float(rows["dx"][-2]) == 1.0


def test_render_levers_adopted_geometry_equals_the_levers_applied_live(tmp_path):
    lines = run_script("render_levers.py", "--pairs", "1", cwd=tmp_path)
    assert lines[0].startswith("shelf_insert, 84 px, CPU ms per pair against MuJoCo's default geometry")
    rows = {}
    for line in lines[1:-1]:
        name, ms, ratio, agent, wrist, largest = match(
            rf"(.+?)\s+{NUMBER} ms\s+{NUMBER}x\s+agentview (\d+), robot0_eye_in_hand (\d+)\s+max (\d+)", line
        )
        assert float(ms) > 0 and float(ratio) > 0
        rows[name] = (int(agent) + int(wrist), int(largest))
    assert len(rows) == 7
    assert rows["defaults again"] == (0, 0)  # a second context draws the same pixels
    assert rows["no skybox"] == (0, 0)  # no camera sees the sky
    assert rows["slices 12, stacks 6"][0] > 0  # coarser primitives change the table legs' outlines
    assert rows["adopted"] == rows["all three"]
    assert lines[-1] == "adopted images equal 'all three': True"


HAS_CXX = any(map(shutil.which, ("g++", "c++", "clang++")))


@pytest.mark.slow  # inductor compiles the step for about a minute
@pytest.mark.skipif(not HAS_CXX, reason="inductor needs a C++ compiler")
def test_bench_compile_times_eager_and_compiled_steps_on_the_same_loss(tmp_path):
    lines = run_script("bench_compile.py", "--scale", "smoke", "--steps", "1", "--rounds", "1", cwd=tmp_path)
    (compile_s,) = match(
        rf"scale smoke, pi0, batch \d+, torch \S+, 1 thread\(s\); first compiled step {NUMBER} s", lines[0]
    )
    assert float(compile_s) > 0
    rates = {}
    for line in lines[1:3]:
        name, rate, low, high = match(rf"(eager|compiled)\s+{NUMBER} frames/s \({NUMBER}-{NUMBER}\)", line)
        rates[name] = float(rate)
        assert float(low) == float(high) == float(rate)  # one round
    (ratio,) = match(rf"compiled / eager: {NUMBER}x \(rounds .*\)", lines[3])
    assert float(ratio) == pytest.approx(rates["compiled"] / rates["eager"], rel=0.02)
    (gap,) = match(r"loss, compiled - eager on the same weights: (\S+)", lines[4])
    assert abs(float(gap)) < 1e-4  # the compiled step computes the same loss
