"""Rendered layouts (`pamae layouts`) and co-training a grounding head on them (`pamae train
--layouts`): the first frames of many scenes teach where the named object is without a demo."""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch
from _policy_data import INSTRUCTIONS, make_stores, run_train, tiny_config
from test_grounding import env_state_file

from pamae.common.features import GROUNDING_DIM, STATE_DIM
from pamae.data.layouts import read_layouts, write_layouts
from pamae.data.tokenizer import WordTokenizer
from pamae.models.checkpoint import load_checkpoint

torch.set_num_threads(1)


def synthetic_layouts(
    path, count: int = 12, size: int = 32, words: tuple[str, ...] = INSTRUCTIONS, seed: int = 0
):
    rng = np.random.default_rng(seed)
    arrays = {
        "seeds": np.arange(count),
        "instructions": np.array([words[i % len(words)] for i in range(count)]),
        "agentview": rng.integers(0, 256, (count, size, size, 3), dtype=np.uint8),
        "wrist": rng.integers(0, 256, (count, size, size, 3), dtype=np.uint8),
        "state": rng.normal(size=(count, STATE_DIM)).astype(np.float32),
        "grounding": (5.0 + rng.normal(size=(count, GROUNDING_DIM))).astype(np.float32),
    }
    write_layouts(path, arrays, "synthetic", 1.0)
    return path


def test_a_layouts_file_is_checked_against_the_run_it_trains(tmp_path):
    tokenizer = WordTokenizer.build(INSTRUCTIONS)
    good = synthetic_layouts(tmp_path / "good.npz")
    layouts = read_layouts(good, tokenizer, 8, 32)
    assert len(layouts) == 12 and layouts.images.shape == (12, 2, 32, 32, 3)
    assert layouts.tokens[0].tolist()[:2] == [tokenizer.ids["put"], tokenizer.ids["the"]]
    with pytest.raises(
        ValueError, match=r"'agentview' .* has shape \(12, 32, 32, 3\), expected \(12, 84, 84, 3\)"
    ):
        read_layouts(good, tokenizer, 8, 84)
    other = synthetic_layouts(tmp_path / "other.npz", words=("stack the zebra",))
    with pytest.raises(ValueError, match=r"words the stores' instructions never do \(\['stack', 'zebra'\]\)"):
        read_layouts(other, tokenizer, 8, 32)
    with pytest.raises(FileNotFoundError, match="run `pamae layouts`"):
        read_layouts(tmp_path / "none.npz", tokenizer, 8, 32)
    partial = tmp_path / "partial.npz"
    np.savez_compressed(partial, seeds=np.arange(3))
    with pytest.raises(ValueError, match="no array 'instructions'"):
        read_layouts(partial, tokenizer, 8, 32)


def test_co_training_adds_the_layouts_grounding_loss_and_changes_the_backbone(tmp_path):
    demos, _ = make_stores(tmp_path, count=1, image_size=32)
    config = tiny_config(tmp_path / "config.yaml", pretrain_steps=3, checkpoint_every=3)
    env = str(env_state_file(demos[0], tmp_path / "env.parquet", 0))
    layouts = str(synthetic_layouts(tmp_path / "layouts.npz"))
    grounded = ("pi0_grounded", demos, None, None, "--env-state", env)
    run_train(config, "pretrain", grounded[0], tmp_path / "plain", *grounded[1:])
    run_train(config, "pretrain", grounded[0], tmp_path / "co", *grounded[1:], "--layouts", layouts)
    run_train(config, "pretrain", grounded[0], tmp_path / "again", *grounded[1:], "--layouts", layouts)
    losses = pd.read_csv(tmp_path / "co" / "losses.csv")
    assert "ground_layouts" not in pd.read_csv(tmp_path / "plain" / "losses.csv")
    assert (losses["ground_layouts"] > 0).all()
    total = losses["fm"] + losses["ground"] + losses["ground_layouts"]  # grounding weight 1
    np.testing.assert_allclose(losses["loss"], total, rtol=1e-4)
    plain, co, again = (load_checkpoint(tmp_path / n / "model.pt") for n in ("plain", "co", "again"))
    key = "backbone.cameras.0.convs.0.weight"
    assert not torch.equal(plain["model"][key], co["model"][key])
    assert all(torch.equal(v, again["model"][k]) for k, v in co["model"].items())  # seeded draws
    assert "layouts" in co["settings"] and "layouts" not in plain["settings"]
    with pytest.raises(ValueError, match="backbone 'pi0' has none"):
        run_train(config, "pretrain", "pi0", tmp_path / "pi0", demos, None, None, "--layouts", layouts)


def test_fine_tuning_co_trains_on_layouts_too(tmp_path):
    """Full fine-tuning trains the backbone on the demos alone unless the layouts stay in the batches."""
    demos, labels = make_stores(tmp_path, count=1, image_size=32)
    config = tiny_config(tmp_path / "config.yaml", pretrain_steps=2, finetune_steps=2, checkpoint_every=2)
    env = str(env_state_file(demos[0], tmp_path / "env.parquet", 0))
    layouts = str(synthetic_layouts(tmp_path / "layouts.npz"))
    run_train(config, "pretrain", "pi0_grounded", tmp_path / "pre", demos, None, None, "--env-state", env)
    init = tmp_path / "pre" / "model.pt"
    tune = ("finetune", "pi0_grounded", tmp_path / "ft", demos, labels, init, "--env-state", env)
    run_train(config, *tune, "--layouts", layouts)
    losses = pd.read_csv(tmp_path / "ft" / "losses.csv")
    assert (losses["ground_layouts"] > 0).all() and (losses["ground"] > 0).all()
    frozen = tiny_config(tmp_path / "frozen.yaml", pretrain_steps=2, finetune_steps=2, backbone="frozen")
    with pytest.raises(ValueError, match="`backbone: frozen` keeps fixed"):
        run_train(
            frozen,
            "finetune",
            "pi0_grounded",
            tmp_path / "fz",
            demos,
            labels,
            init,
            "--env-state",
            env,
            "--layouts",
            layouts,
        )


def test_pamae_layouts_records_where_the_named_object_is(tmp_path):
    out = tmp_path / "layouts.npz"
    cmd = [sys.executable, "-m", "pamae", "layouts", "--scale", "smoke", "--task", "table_cleaning"]
    made = [*cmd, "--count", "3", "--seed", "7", "--randomization", "0.5", "--out", str(out)]
    subprocess.run(made, check=True, timeout=300)
    with np.load(out) as data:
        assert data["seeds"].tolist() == [7, 8, 9] and str(data["task"]) == "table_cleaning"
        assert float(data["randomization"]) == 0.5
        assert data["agentview"].shape == (3, 32, 32, 3) and data["agentview"].dtype == np.uint8
        instructions, targets = data["instructions"], data["grounding"]
    from pamae.tasks.registry import make_env
    from pamae.tasks.table_cleaning import OBJECTS

    env = make_env("table_cleaning", camera_size=32, randomization=0.5, observations=False)
    for seed, text, target in zip((7, 8, 9), instructions, targets, strict=True):
        env.reset_episode(seed)
        named = [i for i, spec in enumerate(OBJECTS) if spec.label in str(text)]
        assert len(named) == 1 and env.instruction == str(text)
        np.testing.assert_allclose(target[:3], env.body_pos(env.items[named[0]].root_body), atol=1e-6)
    env.close()
    refused = subprocess.run(
        [*cmd, "--count", "3", "--seed", "7", "--out", str(out)], capture_output=True, text=True
    )
    assert refused.returncode != 0 and "already exists" in refused.stderr
