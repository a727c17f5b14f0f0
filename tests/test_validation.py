"""Held-out validation L_fm: the split, the fixed noise, raw units, and what training logs."""

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
import torch
from _policy_data import make_stores, run_train, tiny_config

from pamae.common.atomic import STEP_KEY
from pamae.common.table_digest import CONTENT_KEY
from pamae.data.dataset import DemoData, FrameDataset, PairDataset
from pamae.data.tokenizer import WordTokenizer
from pamae.models.normalize import Normalizer
from pamae.training.validation import ValidationSet, action_scale, summary_rows

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("val")
    demos, labels = make_stores(root, count=2, image_size=32)
    return root, demos, labels


def test_holdout_is_the_last_episodes_of_every_store_and_never_a_training_item(stores):
    _, demos, labels = stores
    data = DemoData(demos, labels)
    held = data.holdout(1)
    for source in data.sources:  # one held-out episode per store: its last
        episodes = torch.unique(data.episode[source.start : source.stop])
        assert held[episodes].tolist() == [False] * (len(episodes) - 1) + [True]
    tokenizer = WordTokenizer.build(data.instructions)
    pairs = PairDataset(data, tokenizer, 4, 5, data.t95(~held), episodes=~held)
    batch = pairs.__getitems__(list(range(len(pairs))))
    assert not held[data.episode[batch["cur"]["index"]]].any()
    assert not held[data.episode[batch["prev"]["index"]]].any()
    frames = FrameDataset(data, tokenizer, 4, 5, data.t95(~held), episodes=~held)
    assert len(frames) == int((~held[data.episode]).sum())
    with pytest.raises(ValueError, match="too few to hold out 3"):
        data.holdout(3)


def test_noise_and_tau_are_fixed_whatever_the_run(stores):
    _, demos, labels = stores
    data = DemoData(demos, labels)
    dataset = FrameDataset(data, WordTokenizer.build(data.instructions), 4, 5, data.t95())
    a, b = ValidationSet.build(dataset, data.holdout(1)), ValidationSet.build(dataset, data.holdout(1))
    assert torch.equal(a.noise, b.noise) and torch.equal(a.tau, b.tau) and torch.equal(a.index, b.index)
    capped = ValidationSet.build(dataset, data.holdout(1), max_frames=5)
    assert len(capped) == 5 and set(capped.index.tolist()) <= set(a.index.tolist())


def test_raw_units_undo_the_normalizer_scale():
    action = torch.randn(200, 7).numpy() * [1, 2, 3, 4, 5, 6, 0.5]
    state = torch.randn(200, 11).numpy()
    z = Normalizer.fit("zscore", state, action)
    torch.testing.assert_close(action_scale(z), torch.tensor(action.std(0), dtype=torch.float32))
    q = Normalizer.fit("quantile", state, action)
    stats = q.stats["action"]
    torch.testing.assert_close(action_scale(q), (stats["q99"] - stats["q01"]) / 2)


def test_all_is_the_mean_of_the_task_means():
    table = pd.DataFrame({"task": ["a", "a", "a", "b"], "val_fm": [1.0, 1.0, 1.0, 3.0]})
    rows = {row["task"]: row for row in summary_rows(5, table)}
    assert rows["a"]["val_fm"] == 1.0 and rows["b"]["val_fm"] == 3.0
    assert rows["all"]["val_fm"] == 2.0 and rows["all"]["frames"] == 4 and rows["all"]["step"] == 5


def test_finetune_logs_validation_and_starts_where_pretraining_ended(stores, tmp_path):
    root, demos, labels = stores
    config = tiny_config(tmp_path / "config.yaml")
    run_train(config, "pretrain", "pi0", tmp_path / "pre", demos)
    run_train(config, "finetune", "pi0", tmp_path / "ft", demos, labels, tmp_path / "pre" / "model.pt")
    pre = pd.read_csv(tmp_path / "pre" / "validation.csv")
    ft = pd.read_csv(tmp_path / "ft" / "validation.csv")
    assert sorted(ft["step"].unique()) == [0, 3, 6] and set(ft["task"]) >= {"all"}
    # the fine-tune's step 0 is the pretrained dense model on the same frames, noise and tau
    end = pre[(pre["step"] == 6) & (pre["task"] == "all")]["val_fm"].item()
    start = ft[(ft["step"] == 0) & (ft["task"] == "all")]["val_fm"].item()
    assert start == pytest.approx(end, rel=1e-4)
    frames = pd.read_parquet(tmp_path / "ft" / "validation_frames.parquet")
    metadata = pq.read_schema(tmp_path / "ft" / "validation_frames.parquet").metadata
    assert metadata[CONTENT_KEY] and metadata[STEP_KEY] == b"train"  # verified by its readers
    assert list(frames.columns) == ["task", "episode", "frame", "val_fm"] and (frames["val_fm"] > 0).all()
    final = ft[(ft["step"] == 6) & (ft["task"] == "all")]["val_fm"].item()
    task_means = frames.groupby("task")["val_fm"].mean()
    assert final == pytest.approx(task_means.mean(), rel=1e-5)


def test_expert_specialization_benchmark_runs_at_a_tiny_size(stores, tmp_path):
    """studies/expert_specialization.py on a tiny PAMAE run: its start row is the run's step 0."""
    root, demos, labels = stores
    config = tiny_config(tmp_path / "config.yaml")
    run_train(config, "pretrain", "pi0", tmp_path / "pre", demos)
    run_train(config, "finetune", "pamae_pi0", tmp_path / "ft", demos, labels, tmp_path / "pre" / "model.pt")
    command = [sys.executable, str(REPO / "studies" / "expert_specialization.py")]
    command += ["--policy", str(tmp_path / "ft" / "model.pt"), "--init", str(tmp_path / "pre" / "model.pt")]
    command += ["--demos", *map(str, demos), "--labels", *map(str, labels), "--holdout-episodes", "1"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    rows = {
        line.split()[0]: line.split() for line in result.stdout.splitlines() if line.startswith(("up", "fi"))
    }
    curve = pd.read_csv(tmp_path / "ft" / "validation.csv")
    start = curve[(curve["step"] == 0) & (curve["task"] == "all")]["val_fm"].item()
    end = curve[(curve["step"] == curve["step"].max()) & (curve["task"] == "all")]["val_fm"].item()
    assert float(rows["upcycled"][3]) == pytest.approx(start, abs=2e-5)  # printed with 5 decimals
    assert float(rows["fine-tuned"][2]) == pytest.approx(end, abs=2e-5)


def test_validation_pairs_benchmark_runs_at_a_tiny_size(stores, tmp_path):
    """studies/validation_pairs.py: a run's start and end as its validation.csv has them."""
    root, demos, labels = stores
    config = tiny_config(tmp_path / "config.yaml")
    run_train(config, "pretrain", "pi0", tmp_path / "pre", demos)
    for method in ("pi0", "pamae_pi0"):
        out = tmp_path / "runs" / "p" / method / "seed0" / "train"
        run_train(config, "finetune", method, out, demos, labels, tmp_path / "pre" / "model.pt")
    command = [sys.executable, str(REPO / "studies" / "validation_pairs.py"), str(tmp_path / "runs")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "p: pamae_pi0 - pi0 val_fm = " in result.stdout
    curve = pd.read_csv(tmp_path / "runs" / "p" / "pi0" / "seed0" / "train" / "validation.csv")
    start = curve[(curve["step"] == 0) & (curve["task"] == "all")]["val_fm"].item()
    line = next(words for words in map(str.split, result.stdout.splitlines()) if words[:2] == ["p", "pi0"])
    assert float(line[2]) == pytest.approx(start, abs=2e-5)
