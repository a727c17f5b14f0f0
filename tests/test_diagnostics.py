"""The diagnostic backbone variants: pi0.5 with one design choice undone, and pi0 whose
context carries the simulator's object state, trained and run end to end on tiny stores."""

import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from _policy_data import TINY_MODEL, make_stores, random_observation, run_train, tiny_config

from pamae.common.config import SCHEMA_FILE
from pamae.data.env_state import ENV_STATE_KEY, read_env_state, write_env_state
from pamae.data.store import read_store
from pamae.models.checkpoint import load_checkpoint
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ENV_STATE_DIM, STATE_DIM, VARIANTS
from pamae.models.normalize import Normalizer
from pamae.models.policy import load_policy
from pamae.models.vla import VLA

torch.set_num_threads(1)


def model(backbone: str) -> VLA:
    torch.manual_seed(0)
    return VLA(MethodConfig.backbone_only(backbone), TINY_MODEL, vocab_size=10)


def test_pi0_and_pi05_keep_their_modules():
    """The variant table must not change what the reported backbones build."""
    pi0, pi05 = (set(model(b).state_dict()) for b in ("pi0", "pi05"))
    assert "action.trunk.state_in.weight" in pi0 and "action.trunk.time_fuse.0.weight" in pi0
    assert "backbone.bin_embed.weight" not in pi0 and "backbone.env_state_in.weight" not in pi0
    assert "backbone.bin_embed.weight" in pi05 and "action.trunk.time_mlp.0.weight" in pi05
    assert not any(k.startswith("action.trunk.state_in") for k in pi05)


def test_each_pi05_diagnostic_undoes_one_choice():
    state_expert = set(model("pi05_state_expert").state_dict())
    assert "action.trunk.state_in.weight" in state_expert and "action.trunk.time_mlp.0.weight" in state_expert
    assert "backbone.bin_embed.weight" not in state_expert
    assert set(model("pi05_zscore_actions").state_dict()) == set(model("pi05").state_dict())
    design = VARIANTS["pi05_zscore_actions"]
    assert (design.state_norm, design.action_norm) == ("quantile", "zscore")
    fused_time = set(model("pi05_fused_time").state_dict())
    assert "action.trunk.time_fuse.0.weight" in fused_time and "backbone.bin_embed.weight" in fused_time
    assert not any(k.startswith(("action.trunk.time_mlp", "action.trunk.state_in")) for k in fused_time)


def test_the_schema_names_every_variant():
    schema = yaml.safe_load(SCHEMA_FILE.read_text())
    assert schema["$defs"]["method"]["properties"]["backbone"]["enum"] == list(VARIANTS)


def test_a_normalizer_with_its_own_action_mode_round_trips():
    rng = np.random.default_rng(0)
    state, action = rng.normal(size=(50, STATE_DIM)), rng.uniform(-1, 1, size=(50, 7)) * [1, 2, 3, 1, 1, 1, 1]
    mixed = Normalizer.fit("quantile", state, action, action_mode="zscore")
    x_state, x_action = torch.tensor(state[:5]).float(), torch.tensor(action[:5]).float()
    torch.testing.assert_close(
        mixed.normalize("state", x_state),
        Normalizer.fit("quantile", state, action).normalize("state", x_state),
    )
    torch.testing.assert_close(
        mixed.normalize("action", x_action),
        Normalizer.fit("zscore", state, action).normalize("action", x_action),
    )
    again = Normalizer.from_dict(mixed.to_dict())
    assert again.modes == {"state": "quantile", "action": "zscore"}
    assert "action_mode" not in Normalizer.fit("zscore", state, action).to_dict()  # old checkpoints' layout


def test_the_privileged_context_depends_on_the_object_state():
    vla = model("pi0_privileged").eval()
    images = torch.zeros((2, 2, 32, 32, 3), dtype=torch.uint8)
    tokens, state = torch.ones((2, TINY_MODEL.max_tokens), dtype=torch.long), torch.zeros((2, STATE_DIM))
    env_state = torch.zeros((2, ENV_STATE_DIM))
    moved = env_state.clone()
    moved[1, 0] = 0.1
    with torch.no_grad():
        a, mask = vla.encode(images, tokens, state, env_state)
        b, _ = vla.encode(images, tokens, state, moved)
    assert mask.shape[1] == vla.backbone.num_tokens and bool(mask.all())
    assert torch.equal(a[0], b[0]) and not torch.equal(a[1], b[1])
    with pytest.raises(ValueError, match="pi0_privileged.*environment state"):
        vla.encode(images, tokens, state)


def fake_env_state(store: str, out, seed: int):
    """An environment-state file for a synthetic store (its frames have no real sim state)."""
    frames = read_store(store).frames
    rng = np.random.default_rng(seed)
    table = pd.DataFrame(
        {
            "episode_index": frames["episode_index"].to_numpy(),
            "frame_index": frames["frame_index"].to_numpy(),
            ENV_STATE_KEY: list(rng.normal(size=(len(frames), ENV_STATE_DIM)).astype(np.float32)),
        }
    )
    write_env_state(table, out, store)
    return out


def test_privileged_pretrain_finetune_and_inference(tmp_path):
    demos, labels = make_stores(tmp_path, count=2, image_size=32)
    config = tiny_config(tmp_path / "config.yaml")
    env = [str(fake_env_state(d, tmp_path / f"env{k}.parquet", k)) for k, d in enumerate(demos)]
    with pytest.raises(ValueError, match="--env-state"):
        run_train(config, "pretrain", "pi0_privileged", tmp_path / "no_env", demos)
    run_train(config, "pretrain", "pi0_privileged", tmp_path / "pre", demos, None, None, "--env-state", *env)
    init = tmp_path / "pre" / "model.pt"
    caches = sorted(p.name for p in (tmp_path / "pre" / "context_cache").glob("*.pt"))
    assert len(caches) == 2 and all(
        name.count("-") == 3 for name in caches
    )  # keyed by the env-state file too
    run_train(
        config, "finetune", "pamae_pi0_privileged", tmp_path / "ft", demos, labels, init, "--env-state", *env
    )
    ckpt = load_checkpoint(tmp_path / "ft" / "model.pt")
    assert ckpt["method"]["backbone"] == "pi0_privileged" and ckpt["method"]["kind"] == "pamae"
    policy = load_policy(tmp_path / "ft" / "model.pt")
    assert policy.needs_env_state
    obs = random_observation()
    obs["environment_state"] = np.zeros(ENV_STATE_DIM, dtype=np.float32)
    policy.reset(1)
    actions, routing = policy.predict_chunk(obs, {"t": 0})
    assert actions.shape == (16, 7) and routing is not None


def test_an_env_state_file_of_another_store_is_refused(tmp_path):
    demos, _ = make_stores(tmp_path, count=2, image_size=32)
    made = fake_env_state(demos[0], tmp_path / "env0.parquet", 0)
    frames = read_store(demos[1]).frames
    with pytest.raises(ValueError, match="not of the store"):
        read_env_state(made, frames, demos[1])
