"""The grounding and pointing auxiliary objectives (pi0_grounded, pi0_pointing): a head on the
backbone's context learns where the instruction's object is, or where each named thing is; it
shapes h_t in training and is not needed at inference."""

import numpy as np
import pandas as pd
import pytest
import torch
from _policy_data import TINY_MODEL, make_stores, random_observation, run_train, tiny_config

from pamae.common.features import GROUNDING_DIM, POINTING_MAX
from pamae.data.dataset import DemoData
from pamae.data.env_state import (
    ENV_STATE_KEY,
    GROUNDING_KEY,
    POINTING_KEY,
    read_grounding_targets,
    write_env_state,
)
from pamae.data.store import read_store
from pamae.data.tokenizer import WordTokenizer
from pamae.models.backbone import GroundingHead, PointingHead
from pamae.models.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ENV_STATE_DIM, STATE_DIM
from pamae.models.normalize import Normalizer
from pamae.models.policy import load_policy
from pamae.models.vla import VLA
from pamae.training.objective import pretrain_loss

torch.set_num_threads(1)


def env_state_file(store, out, seed: int, grounding: bool = True):
    """An env-state file for a synthetic store, with random grounding targets (or without the column)."""
    frames = read_store(store).frames
    rng = np.random.default_rng(seed)
    columns = {
        "episode_index": frames["episode_index"].to_numpy(),
        "frame_index": frames["frame_index"].to_numpy(),
        ENV_STATE_KEY: list(rng.normal(size=(len(frames), ENV_STATE_DIM)).astype(np.float32)),
    }
    if grounding:
        targets = 5.0 + rng.normal(size=(len(frames), GROUNDING_DIM))  # about 5: far from the default 0
        columns[GROUNDING_KEY] = list(targets.astype(np.float32))
    write_env_state(pd.DataFrame(columns), out, store)
    return out


def test_the_head_standardizes_its_targets_and_reads_them_back_in_metres():
    head = GroundingHead(16, 2)
    targets = torch.tensor([[0.1, 0.2, 0.8, 0.0, 0.3, 0.82], [0.3, -0.2, 0.8, 0.0, -0.3, 0.82]])
    head.fit_standardization(targets)
    assert torch.allclose(head.target_mean, targets.mean(0).double().float())
    # a number that varies by under 1 cm keeps a 1 cm scale, not a tiny one that would amplify jitter
    assert torch.allclose(head.target_std, torch.tensor([0.1, 0.2, 0.01, 0.01, 0.3, 0.01]))
    context, mask = torch.randn(2, 5, 16), torch.tensor([[True] * 5, [True, True, True, False, False]])
    metres = head.locate(context, mask)
    torch.testing.assert_close(metres, head(context, mask) * head.target_std + head.target_mean)
    assert head.loss(context, mask, metres).item() == pytest.approx(0.0, abs=1e-10)
    with pytest.raises(ValueError, match="grounding targets must be"):
        head.fit_standardization(torch.zeros(3, 2))


def test_padding_tokens_do_not_move_the_prediction():
    head = GroundingHead(16, 2)
    context = torch.randn(1, 5, 16)
    mask = torch.tensor([[True, True, True, False, False]])
    changed = context.clone()
    changed[0, 3:] += 5.0
    torch.testing.assert_close(head(context, mask), head(changed, mask))


def grounded_batch(b: int = 3) -> dict:
    images = torch.randint(0, 255, (b, 2, 32, 32, 3), dtype=torch.uint8)
    return {
        "images": images,
        "tokens": torch.randint(1, 10, (b, TINY_MODEL.max_tokens)),
        "state": torch.randn(b, STATE_DIM),
        "actions": torch.rand(b, TINY_MODEL.horizon, 7) * 2 - 1,
        "action_mask": torch.ones(b, TINY_MODEL.horizon, dtype=torch.bool),
        "phi": torch.zeros(b, 4),
        "grounding": torch.randn(b, GROUNDING_DIM),
    }


def test_the_grounding_loss_trains_the_backbone_that_the_actions_read():
    torch.manual_seed(0)
    vla = VLA(MethodConfig.backbone_only("pi0_grounded"), TINY_MODEL, vocab_size=10)
    rng = np.random.default_rng(0)
    normalizer = Normalizer.fit("zscore", rng.normal(size=(20, STATE_DIM)), rng.uniform(-1, 1, (20, 7)))
    batch = grounded_batch()
    noise, tau = torch.randn(3, TINY_MODEL.horizon, 7), torch.full((3,), 0.5)
    total, terms = pretrain_loss(vla, batch, normalizer, noise, tau)
    assert set(terms) == {"fm", "ground"}
    torch.testing.assert_close(total, terms["fm"] + vla.backbone.grounding_weight * terms["ground"])
    vla.zero_grad()
    terms["ground"].backward()
    shared = vla.backbone.blocks[0].self_attn.q.weight.grad
    assert shared is not None and shared.abs().sum() > 0  # it reaches the trunk, not only the head
    assert all(p.grad is None for p in vla.action.parameters())  # and not the action expert
    del batch["grounding"]
    with pytest.raises(ValueError, match="pi0_grounded.*--env-state"):
        pretrain_loss(vla, batch, normalizer, noise, tau)


def test_plain_pi0_has_no_head_and_logs_no_grounding_term():
    vla = VLA(MethodConfig.backbone_only("pi0"), TINY_MODEL, vocab_size=10)
    assert vla.backbone.grounding is None
    assert not any(k.startswith("backbone.grounding") for k in vla.state_dict())


def test_grounded_pretrain_finetune_and_inference_without_the_object_state(tmp_path):
    demos, labels = make_stores(tmp_path, count=2, image_size=32)
    config = tiny_config(tmp_path / "config.yaml")
    env = [str(env_state_file(d, tmp_path / f"env{k}.parquet", k)) for k, d in enumerate(demos)]
    old = [
        str(env_state_file(d, tmp_path / f"old{k}.parquet", k, grounding=False)) for k, d in enumerate(demos)
    ]
    with pytest.raises(ValueError, match="--env-state"):
        run_train(config, "pretrain", "pi0_grounded", tmp_path / "no_env", demos)
    with pytest.raises(ValueError, match="lack observation.grounding_target"):
        run_train(
            config, "pretrain", "pi0_grounded", tmp_path / "old_env", demos, None, None, "--env-state", *old
        )
    run_train(config, "pretrain", "pi0_grounded", tmp_path / "pre", demos, None, None, "--env-state", *env)
    losses = pd.read_csv(tmp_path / "pre" / "losses.csv")
    assert "ground" in losses and losses["ground"].notna().all() and (losses["ground"] > 0).all()
    ckpt = load_checkpoint(tmp_path / "pre" / "model.pt")
    targets = np.concatenate(
        [read_grounding_targets(e, read_store(d).frames, d) for e, d in zip(env, demos, strict=True)]
    )
    fitted = ckpt["model"]["backbone.grounding.target_mean"].numpy()  # fitted on the training frames
    assert fitted.shape == (GROUNDING_DIM,) and np.abs(fitted - targets.mean(0)).max() < 0.5
    init = tmp_path / "pre" / "model.pt"
    config_ft = tiny_config(tmp_path / "config_ft.yaml")
    with pytest.raises(ValueError, match="--env-state"):
        run_train(config_ft, "finetune", "pi0_grounded", tmp_path / "ft_no_env", demos, labels, init)
    tune = ("finetune", "pi0_grounded", tmp_path / "ft", demos, labels, init, "--env-state", *env)
    run_train(config_ft, *tune)
    tuned = pd.read_csv(tmp_path / "ft" / "losses.csv")
    assert (tuned["ground"] > 0).all()  # fine-tuning keeps the objective (the backbone trains)
    policy = load_policy(init)
    assert not policy.needs_env_state  # inference reads only what pi0 reads
    obs = random_observation()
    policy.reset(1)
    actions, routing = policy.predict_chunk(obs, {"t": 0})
    assert actions.shape == (policy.horizon, 7) and routing is None


def pointing_file(store, out, names: list[str], seed: int):
    """An env-state file whose pointing targets are `names` at random positions about 5 m."""
    frames = read_store(store).frames
    rng = np.random.default_rng(seed)
    positions = np.zeros((len(frames), POINTING_MAX, 3), dtype=np.float32)
    positions[:, : len(names)] = 5.0 + rng.normal(size=(len(frames), len(names), 3))
    table = pd.DataFrame(
        {
            "episode_index": frames["episode_index"].to_numpy(),
            "frame_index": frames["frame_index"].to_numpy(),
            ENV_STATE_KEY: list(rng.normal(size=(len(frames), ENV_STATE_DIM)).astype(np.float32)),
            POINTING_KEY: list(positions.reshape(len(frames), -1)),
        }
    )
    write_env_state(table, out, store, pointing_names=names)
    return out


def test_a_name_is_the_mean_of_its_words_and_padding_names_nothing():
    vla = VLA(MethodConfig.backbone_only("pi0_pointing"), TINY_MODEL, vocab_size=10)
    names = torch.tensor([[[3, 4, 0, 0, 0], [0, 0, 0, 0, 0]]])
    embedded, valid = vla.backbone.name_embeddings(names)
    words = vla.backbone.word_embed.weight
    torch.testing.assert_close(embedded[0, 0], (words[3] + words[4]) / 2)
    assert valid.tolist() == [[True, False]]


def test_the_pointing_loss_counts_only_real_names():
    head = PointingHead(16, 2)
    context, mask = torch.randn(2, 5, 16), torch.ones(2, 5, dtype=torch.bool)
    names, valid = torch.randn(2, 3, 16), torch.tensor([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    target = torch.randn(2, 3, 3)
    moved = target.clone()
    moved[0, 2] += 100.0  # not a real name
    assert head.loss(context, mask, names, valid, target) == head.loss(context, mask, names, valid, moved)
    moved[1, 0] += 1.0
    assert head.loss(context, mask, names, valid, target) != head.loss(context, mask, names, valid, moved)


def test_pointing_pretrain_reads_each_stores_names(tmp_path):
    demos, _ = make_stores(tmp_path, count=2, image_size=32)
    config = tiny_config(tmp_path / "config.yaml")
    env = [
        str(pointing_file(demos[0], tmp_path / "p0.parquet", ["red cube", "purple bin"], 0)),
        str(pointing_file(demos[1], tmp_path / "p1.parquet", ["drawer"], 1)),
    ]
    data = DemoData(demos, env_state_files=env)
    assert data.pointing_names == [["red cube", "purple bin"], ["drawer"]]
    tokenizer = WordTokenizer.build(data.instructions)
    tokens = data.pointing_tokens(tokenizer, TINY_MODEL.max_tokens)
    assert tokens.shape == (2, POINTING_MAX, TINY_MODEL.max_tokens)
    assert torch.equal(tokens[0, 0], tokenizer.encode("red cube", TINY_MODEL.max_tokens))
    assert tokens[0, 2:].eq(0).all() and tokens[1, 1:].eq(0).all()
    run_train(config, "pretrain", "pi0_pointing", tmp_path / "pre", demos, None, None, "--env-state", *env)
    losses = pd.read_csv(tmp_path / "pre" / "losses.csv")
    assert "point" in losses and (losses["point"] > 0).all() and "ground" not in losses
    fitted = load_checkpoint(tmp_path / "pre" / "model.pt")["model"]["backbone.pointing.target_mean"]
    assert np.abs(fitted.numpy() - 5.0).max() < 0.5  # fitted on the real names' positions only
    assert not load_policy(tmp_path / "pre" / "model.pt").needs_env_state


def test_a_pretraining_starts_its_backbone_from_another_checkpoints(tmp_path, monkeypatch):
    """--init-backbone (a backbone taught on rendered layouts, docs/protocol.md): the run's first
    weights are the file's backbone and heads; the run records the file; a mismatch is refused."""
    import pamae.training.setup as setup

    demos, _ = make_stores(tmp_path, count=1, image_size=32)
    config = tiny_config(tmp_path / "config.yaml", pretrain_steps=2, checkpoint_every=2)
    env = [str(env_state_file(demos[0], tmp_path / "env.parquet", 0))]
    grounded = ("pi0_grounded", None, None, "--env-state", *env)
    run_train(config, "pretrain", grounded[0], tmp_path / "source", demos, *grounded[1:])
    source = tmp_path / "source" / "model.pt"
    started = {}
    real = setup.start_backbone

    def spy(model, *args):
        real(model, *args)
        started.update({k: v.clone() for k, v in model.backbone.state_dict().items()})

    monkeypatch.setattr(setup, "start_backbone", spy)
    extra = ("--init-backbone", str(source))
    run_train(config, "pretrain", grounded[0], tmp_path / "next", demos, *grounded[1:], *extra)
    weights = load_checkpoint(source)["model"]
    assert started and all(torch.equal(v, weights[f"backbone.{k}"]) for k, v in started.items())
    recorded = load_checkpoint(tmp_path / "next" / "model.pt")
    assert recorded["init_backbone"] == str(source) and "init_backbone" in recorded["settings"]
    with pytest.raises(CheckpointError, match="backbone 'pi0_grounded', but this run trains 'pi0'"):
        run_train(config, "pretrain", "pi0", tmp_path / "plain", demos, None, None, *extra)
    original = load_checkpoint(source)
    other = {**original, "vocab": [*original["vocab"], "zebra"]}
    other.pop("digests"), other.pop("format")
    save_checkpoint(tmp_path / "other_vocab.pt", other)
    with pytest.raises(CheckpointError, match=r"only in the file: \['zebra'\]; only in this run's: \[\]"):
        run_train(
            config,
            "pretrain",
            grounded[0],
            tmp_path / "vocab",
            demos,
            *grounded[1:],
            "--init-backbone",
            str(tmp_path / "other_vocab.pt"),
        )
    with pytest.raises(ValueError, match="--init-backbone is for --stage pretrain"):
        run_train(config, "finetune", "pi0", tmp_path / "ft", demos, None, source, *extra)
