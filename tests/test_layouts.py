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

from pamae.common.config import DEFAULT_CONFIG, load_config
from pamae.common.features import GROUNDING_DIM, STATE_DIM
from pamae.data.layouts import layouts_instructions, read_layouts, read_layouts_files, write_layouts
from pamae.data.tokenizer import WordTokenizer
from pamae.models.checkpoint import load_checkpoint
from pamae.models.policy import load_policy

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
    readers = (lambda path: read_layouts(path, tokenizer, 8, 32), lambda path: layouts_instructions([path]))
    for read in readers:
        with pytest.raises(ValueError, match=rf"{partial}: no array 'instructions'"):
            read(partial)  # the vocabulary's reader checks the file as the training's does
        with pytest.raises(FileNotFoundError, match="none.npz does not exist; run `pamae layouts`"):
            read(tmp_path / "none.npz")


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
    # without the flags: the split's layouts block (smoke's pretraining split) and its randomization
    subprocess.run([*cmd, "--split", "pretrain", "--out", str(tmp_path / "pre.npz")], check=True, timeout=300)
    block = load_config(DEFAULT_CONFIG, "smoke")["scales"]["smoke"]["data"]["pretrain"]
    with np.load(tmp_path / "pre.npz") as data:
        start, count = block["layouts"]["seed_start"], block["layouts"]["count"]
        assert data["seeds"].tolist() == list(range(start, start + count))
        assert float(data["randomization"]) == block["randomization"]


def test_several_layouts_files_are_one_set_and_their_words_join_the_vocabulary(tmp_path):
    """One file per task, read as one set in order; a pretraining's vocabulary takes the layouts'
    words too, so a word its few demos never use is not <unk> (read_layouts would refuse it)."""
    tokenizer = WordTokenizer.build(INSTRUCTIONS)
    first = synthetic_layouts(tmp_path / "a.npz", count=3)
    second = synthetic_layouts(tmp_path / "b.npz", count=5, seed=1)
    both = read_layouts_files([first, second], tokenizer, 8, 32)
    one, two = (read_layouts(p, tokenizer, 8, 32) for p in (first, second))
    assert len(both) == 8 and both.tasks == ("synthetic", "synthetic")
    assert torch.equal(both.images, torch.cat([one.images, two.images]))
    assert torch.equal(both.grounding[3:], two.grounding)
    with pytest.raises(ValueError, match="no layouts files"):
        read_layouts_files([], tokenizer, 8, 32)
    demos, _ = make_stores(tmp_path, count=1, image_size=32)
    config = tiny_config(tmp_path / "config.yaml", pretrain_steps=2, checkpoint_every=2)
    env = str(env_state_file(demos[0], tmp_path / "env.parquet", 0))
    zebra = str(
        synthetic_layouts(tmp_path / "zebra.npz", count=4, words=("put the zebra in the purple bin",))
    )
    assert layouts_instructions([zebra]) == ["put the zebra in the purple bin"] * 4
    run_train(config, "pretrain", "pi0_grounded", tmp_path / "pre", demos, None, None, "--env-state", env,
              "--layouts", zebra, str(first))  # fmt: skip
    vocab = load_checkpoint(tmp_path / "pre" / "model.pt")["vocab"]
    assert "zebra" in vocab and set(WordTokenizer.build(INSTRUCTIONS).vocab) < set(vocab)


def test_the_recipe_gives_every_backbone_the_grounding_head(tmp_path):
    """model_common.grounding_weight > 0 (the workflow's recipe): pi0 and pi0.5 alike train the head
    on the demos' targets and the layouts in both stages, every method kind's fine-tuning included,
    and refuse to train without the targets; inference needs nothing more."""
    demos, labels = make_stores(tmp_path, count=1, image_size=32)
    config = tiny_config(
        tmp_path / "config.yaml", pretrain_steps=2, finetune_steps=2, checkpoint_every=2, grounding_weight=0.5
    )
    env = str(env_state_file(demos[0], tmp_path / "env.parquet", 0))
    layouts = str(synthetic_layouts(tmp_path / "layouts.npz"))
    with pytest.raises(ValueError, match="backbone 'pi0' reads the object state or grounding targets"):
        run_train(config, "pretrain", "pi0", tmp_path / "bare", demos)
    grounded = ("--env-state", env, "--layouts", layouts)
    for backbone in ("pi0", "pi05"):
        run_train(config, "pretrain", backbone, tmp_path / backbone, demos, None, None, *grounded)
        ckpt = load_checkpoint(tmp_path / backbone / "model.pt")
        assert ckpt["model_config"]["grounding_weight"] == 0.5
        assert "backbone.grounding.target_mean" in ckpt["model"]
        losses = pd.read_csv(tmp_path / backbone / "losses.csv")
        total = losses["fm"] + 0.5 * (losses["ground"] + losses["ground_layouts"])
        np.testing.assert_allclose(losses["loss"], total, rtol=1e-4)
    init = tmp_path / "pi0" / "model.pt"
    run_train(config, "finetune", "pamae_pi0", tmp_path / "ft", demos, labels, init, *grounded)
    tuned = pd.read_csv(tmp_path / "ft" / "losses.csv")
    assert (tuned["ground"] > 0).all() and (tuned["ground_layouts"] > 0).all()
    start, end = load_checkpoint(init)["model"], load_checkpoint(tmp_path / "ft" / "model.pt")["model"]
    key = "backbone.grounding.query"
    assert key in start and not torch.equal(start[key], end[key])  # the head trains in fine-tuning
    assert not load_policy(tmp_path / "ft" / "model.pt").needs_env_state
