"""`pamae video`: the replayed trial is the evaluated one, and the MP4 reads back frame by frame."""

import json

import imageio.v2 as imageio
import pandas as pd
import pytest
from _policy_data import tiny_checkpoints

from pamae.cli import main

TASK = "shelf_insert"
LABELS = ["--delta-g", "0.02", "--delta-v", "0.003", "--delta-c", "0.85"]
TRIAL = ["--execute", "3", "--max-steps", "10", "--randomization", "0.5", *LABELS]
SIZE = 48


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """A tiny PAMAE checkpoint (32 px observations) and its `pamae eval` tables for 2 trials."""
    root = tmp_path_factory.mktemp("video")
    policy, episodes = tiny_checkpoints(root, ("pamae_pi0",))["pamae_pi0"], root / "eval" / f"{TASK}.parquet"
    argv = ["eval", "--policy", str(policy), "--method", "pamae_pi0", "--task", TASK, "--seed", "1"]
    argv += ["--trials", "2", "--eval-seed-start", "4000", "--batch", "2", *TRIAL, "--out", str(episodes)]
    assert main([*argv, "--routing-out", str(episodes.with_suffix(".routing.parquet"))]) == 0
    return policy, episodes


def video_argv(policy, episodes, *extra):
    argv = ["video", "--policy", str(policy), "--method", "pamae_pi0", "--task", TASK]
    return argv + ["--episodes", str(episodes), *TRIAL, "--size", str(SIZE), "--fps", "10", *extra]


def test_video_of_a_trial_replays_it_and_reads_back(evaluated, tmp_path):
    policy, episodes = evaluated
    record = pd.read_parquet(episodes).iloc[1]  # the second trial of the batch, run alone
    out = tmp_path / "trial.mp4"
    assert main(video_argv(policy, episodes, "--trial-seed", str(record["env_seed"]), "--out", str(out))) == 0
    info = json.loads(out.with_suffix(".json").read_text())
    assert info["trial_seed"] == record["env_seed"] == 4003 and info["seed"] == 1
    assert info["replay_success"] == record["success"] and info["steps"] == record["steps"] == 10
    assert info["replay_matches"] and info["routing_matches"]  # chunk by chunk, router weights included
    reader = imageio.get_reader(out, format="FFMPEG")
    frames = [frame for frame in reader]
    meta = reader.get_meta_data()
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p") and meta["fps"] == 10
    assert len(frames) == info["frames"] == record["steps"] + 1  # the initial state + one per step
    height, width, _ = frames[0].shape
    assert width == 2 * SIZE == info["width"] and height == info["height"] > SIZE  # cameras + label band


def test_pick_never_claims_a_success_the_replay_did_not_show(evaluated, tmp_path):
    policy, episodes = evaluated
    table = pd.read_parquet(episodes)
    assert not table["success"].any()  # two untrained steps: no success
    # a table whose only trial claims a success at step 7: the replay must show its own failure
    claimed = tmp_path / "claimed.parquet"
    table[table["env_seed"] == 4003].assign(success=True, steps=7).to_parquet(claimed)
    pd.read_parquet(episodes.with_suffix(".routing.parquet")).to_parquet(
        claimed.with_suffix(".routing.parquet")
    )
    out = tmp_path / "pamae_pi0" / TASK
    assert main(video_argv(policy, claimed, "--pick", "--out-dir", str(out))) == 0
    index = pd.read_csv(out / "index.csv").set_index("outcome")
    success = index.loc["success"]
    assert success["file"] == "success.mp4" and success["trial_seed"] == 4003
    assert not success["replay_success"] and not success["replay_matches"] and "differs" in success["note"]
    info = json.loads((out / "success.json").read_text())
    assert info["eval_success"] and not info["replay_success"] and info["steps"] == 10
    assert pd.isna(index.loc["failure", "file"]) and "no failure among the 1" in index.loc["failure", "note"]
    assert sorted(p.name for p in out.iterdir()) == ["index.csv", "success.json", "success.mp4"]


def test_errors_name_the_trial_seed_and_the_checkpoint(evaluated, tmp_path, capsys):
    policy, episodes = evaluated
    out = ["--out", str(tmp_path / "v.mp4")]
    assert main(video_argv(policy, episodes, "--trial-seed", "77", *out)) == 1
    err = capsys.readouterr().err
    assert "trial seed 77 is not in" in err and "trial seeds: 4002..4003" in err
    missing = tmp_path / "nope.pt"
    assert main(video_argv(missing, episodes, "--trial-seed", "4002", *out)) == 1
    assert f"policy checkpoint {missing} does not exist" in capsys.readouterr().err
    assert main(video_argv(policy, episodes, "--trial-seed", "4002", *out, "--action-noise", "0.1")) == 1
    assert "evaluated with --action-noise 0.0, not 0.1" in capsys.readouterr().err
    assert not (tmp_path / "v.mp4").exists()


def test_a_rerun_rewrites_the_sidecar_byte_for_byte_and_logs_its_timings(evaluated, tmp_path, capsys):
    """The sidecar holds no wall-clock field (a rerun leaves a committed copy unchanged); the
    replay's and the video's seconds go to stderr, the job's log."""
    policy, episodes = evaluated
    seed = str(pd.read_parquet(episodes)["env_seed"].iloc[0])
    sidecars = []
    for run in ("first", "second"):
        out = tmp_path / run / "trial.mp4"
        out.parent.mkdir()
        assert main(video_argv(policy, episodes, "--trial-seed", seed, "--out", str(out))) == 0
        sidecars.append(out.with_suffix(".json").read_bytes())
        assert "replay" in capsys.readouterr().err
    assert sidecars[0] == sidecars[1]
    info = json.loads(sidecars[0])
    assert not {key for key in info if key.endswith("_s") or "time" in key or "second" in key}
