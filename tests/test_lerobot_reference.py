"""studies/lerobot_reference.py without lerobot: the adapter's keys, its chunks and its table,
with a stand-in for a LeRobot policy (the real ACT: the lerobot-marked test at the end)."""

import argparse
import importlib.util
import io
import os
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import torch
from PIL import Image

import pamae.evaluation.engine as engine
import pamae.evaluation.eval as pamae_eval
import pamae.models.policy
from pamae.common.table_digest import read_verified
from pamae.data import store
from pamae.evaluation.engine import observe

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("lerobot_reference", REPO / "studies" / "lerobot_reference.py")
study = importlib.util.module_from_spec(spec)
sys.modules["lerobot_reference"] = study
spec.loader.exec_module(study)

TASK = "shelf_insert"
SIZE = 32
HORIZON = 6


def test_the_adapters_keys_are_our_stores_and_our_engines():
    assert study.IMAGE_KEYS == store.IMAGE_KEYS
    assert store.CAMERA_OF_KEY == {
        "observation.images.agentview": "agentview",
        "observation.images.wrist": "robot0_eye_in_hand",
    }
    # the engine's observation carries each camera under the key the adapter reads for it
    env = SimpleNamespace(
        robot_state=lambda: np.arange(11.0),
        instruction="put the box on the shelf",
        render_cameras=lambda: {"agentview": image(1), "robot0_eye_in_hand": image(2)},
    )
    obs = observe(env, SimpleNamespace(needs_images=True, needs_env_state=False))
    batch = study.lerobot_batch([obs], study.IMAGE_KEYS)
    np.testing.assert_array_equal(batch["observation.images.agentview"][0], as_stored(image(1)))
    np.testing.assert_array_equal(batch["observation.images.wrist"][0], as_stored(image(2)))
    assert batch["observation.state"].dtype == torch.float32
    np.testing.assert_array_equal(batch["observation.state"][0], np.arange(11.0))
    assert batch["task"] == ["put the box on the shelf"]


def image(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)


def as_stored(rgb: np.ndarray) -> torch.Tensor:
    """A camera frame as LeRobotDataset gives it from our store: the PNG `pamae render` writes,
    decoded by PIL and made a tensor as torchvision's to_tensor does (C, H, W) / 255."""
    decoded = np.asarray(Image.open(io.BytesIO(store_png(rgb))).convert("RGB"))
    return torch.from_numpy(decoded.copy()).permute(2, 0, 1).float() / 255.0


def store_png(rgb: np.ndarray) -> bytes:
    from pamae.data.render import encode_png

    return encode_png(rgb)


def test_a_camera_the_stores_lack_or_a_wrong_image_is_named():
    obs = {"agentview": image(1), "wrist": image(2), "state": np.zeros(11), "instruction": ""}
    with pytest.raises(ValueError, match="observation.images.front"):
        study.lerobot_batch([obs], ["observation.images.front"])
    with pytest.raises(ValueError, match="uint8"):
        study.lerobot_batch([{**obs, "wrist": image(2).astype(np.float32)}], study.IMAGE_KEYS)


class FakeACT:
    """Stands in for lerobot's ACTPolicy: a config with lerobot's feature fields, and a chunk
    that depends on each row's own state and images (normalized values, some beyond +-1)."""

    def __init__(self, size: int = SIZE, ensemble: float | None = None):
        feature = SimpleNamespace(shape=(3, size, size))
        self.config = SimpleNamespace(
            image_features={key: feature for key in study.IMAGE_KEYS},
            chunk_size=HORIZON,
            temporal_ensemble_coeff=ensemble,
        )
        self.batch_sizes = []

    def predict_action_chunk(self, batch):
        state = batch["observation.state"]
        self.batch_sizes.append(len(state))
        brightness = batch["observation.images.agentview"].mean(dim=(1, 2, 3))
        steps = torch.arange(HORIZON, dtype=torch.float32)[None, :, None]
        return state[:, None, :7] * 0.5 + steps * 0.1 + brightness[:, None, None]


def chunk_policy(**kwargs) -> "study.LeRobotChunkPolicy":
    # pre: identity on the batch (the normalizer's place); post: x2 (the unnormalizer's place)
    return study.LeRobotChunkPolicy(FakeACT(**kwargs), lambda batch: batch, lambda chunk: 2.0 * chunk)


def observation(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "agentview": image(seed),
        "wrist": image(seed + 100),
        "state": rng.uniform(-1, 1, 11),
        "instruction": "x",
    }


def test_chunks_are_unnormalized_clipped_and_independent_of_the_batch():
    policy = chunk_policy()
    assert policy.image_size == SIZE and policy.needs_images and not policy.needs_env_state
    observations = [observation(seed) for seed in range(3)]
    together = policy.predict_chunks(observations, [{}] * 3, [None] * 3)
    assert policy.policy.batch_sizes == [policy.MIN_BATCH]  # padded as our Policy pads
    for i, (actions, routing) in enumerate(together):
        assert routing is None and actions.dtype == np.float32 and actions.shape == (HORIZON, 7)
        alone, _ = policy.predict_chunks([observations[i]], [{}], [None])[0]
        np.testing.assert_array_equal(actions, alone)
        raw = policy.policy.predict_action_chunk(study.lerobot_batch([observations[i]], study.IMAGE_KEYS))
        np.testing.assert_allclose(actions, (2.0 * raw[0]).clamp(-1, 1).numpy(), rtol=1e-6)
    assert np.abs(np.stack([a for a, _ in together])).max() == 1.0  # some were beyond the range


def test_temporal_ensembling_and_odd_cameras_are_refused():
    with pytest.raises(ValueError, match="temporal_ensemble_coeff"):
        chunk_policy(ensemble=0.01)
    act = FakeACT()
    act.config.image_features["observation.images.wrist"] = SimpleNamespace(shape=(3, 16, 16))
    with pytest.raises(ValueError, match="one size"):
        study.LeRobotChunkPolicy(act, None, None)


def test_the_eval_table_is_pamae_evals(tmp_path, monkeypatch):
    """The study's eval and `pamae eval` on the same trial states write the same columns and
    keys (read back through read_verified); only `method` and the policy's outcomes differ."""

    def limited(*args, **kwargs):  # both commands' own engine, with a short time limit
        return evaluate(*args, **{**kwargs, "max_steps": 4})

    evaluate = engine.evaluate
    monkeypatch.setattr(engine, "evaluate", limited)
    monkeypatch.setattr(pamae_eval, "evaluate", limited)
    monkeypatch.setattr(study, "load_act", lambda path: chunk_policy())
    common = ["--task", TASK, "--seed", "1", "--scale", "smoke", "--trials", "2"]
    study.main(["eval", "--policy", str(tmp_path), "--out", str(tmp_path / "act.parquet"), *common])

    class Still:  # a pi0 checkpoint's stand-in for `pamae eval`
        method = SimpleNamespace(name="pi0")
        needs_images, needs_env_state, image_size = False, False, SIZE

        def new_episode(self, seed):
            return seed

        def predict_chunks(self, observations, histories, episodes):
            return [(np.zeros((4, 7), np.float32), None) for _ in observations]

    monkeypatch.setattr(pamae.models.policy, "load_policy", lambda path, **kw: Still())
    (tmp_path / "model.pt").write_bytes(b"")
    parser = argparse.ArgumentParser()
    pamae_eval.add_arguments(parser)
    argv = ["--policy", str(tmp_path / "model.pt"), "--method", "pi0", *common]
    argv += ["--out", str(tmp_path / "pi0.parquet"), "--routing-out", str(tmp_path / "r.parquet")]
    pamae_eval.run(parser.parse_args(argv))
    ours = read_verified(tmp_path / "act.parquet").to_pandas()
    theirs = read_verified(tmp_path / "pi0.parquet").to_pandas()
    assert list(ours.columns) == list(theirs.columns)
    assert (ours.dtypes == theirs.dtypes).all()
    keys = ["task", "seed", "trial", "env_seed", "action_noise", "forced_experts"]
    pd.testing.assert_frame_equal(ours[keys], theirs[keys])
    assert set(ours["method"]) == {"act_lerobot"} and ours["env_seed"].tolist() == theirs["env_seed"].tolist()
    assert (ours["failure"] == "").all() and (ours["steps"] == 4).all()


def test_lerobot_train_gets_every_setting_explicitly(tmp_path):
    args = argparse.Namespace(
        chunk_size=16, execute=8, dim_model=128, encoder_layers=1, lr=3e-4, batch_size=8, steps=20,
        seed=5, num_workers=0, log_freq=5, save_freq=0, out=tmp_path,
    )  # fmt: skip
    argv = study.train_argv(args, "local/drawer_cycle", tmp_path / "store")
    flags = dict(item.removeprefix("--").split("=", 1) for item in argv[1:])
    assert argv[0].endswith("lerobot-train") and len(flags) == len(argv) - 1
    assert set(study.ACT_SETTINGS) <= set(flags)
    assert flags["policy.pretrained_backbone_weights"] == flags["policy.temporal_ensemble_coeff"] == "null"
    assert flags["policy.dim_model"] == "128" and flags["policy.dim_feedforward"] == "512"
    assert flags["seed"] == "5" and flags["steps"] == "20" and flags["save_freq"] == "20"
    assert flags["output_dir"] == str(tmp_path / "train") and flags["dataset.root"] == str(tmp_path / "store")


def test_step_times_are_read_from_lerobots_log_lines():
    log = (
        "INFO 2026-12-22 13:01:02 ot_train.py:372 step:10 smpl:80 ep:0 epch:0.01 loss:4.812 grdn:61.4 "
        "lr:1.0e-04 updt_s:0.412 data_s:0.031\n"
        "INFO 2026-12-22 13:01:07 ot_train.py:372 step:2K smpl:16K ep:61 epch:1.01 loss:0.5 grdn:3.2 "
        "lr:1.0e-04 updt_s:0.398 data_s:0.029\n"
    )
    assert study.step_times(log) == [
        {"step": 10, "loss": 4.812, "update_s": 0.412, "data_s": 0.031},
        {"step": 2000, "loss": 0.5, "update_s": 0.398, "data_s": 0.029},
    ]


def test_a_real_act_checkpoint_loads_through_lerobots_api(tmp_path):
    """Only where lerobot is installed (the scratch venv of scripts/check_lerobot.sh)."""
    pytest.importorskip("lerobot")
    checkpoint = os.environ.get("PAMAE_ACT_CHECKPOINT")
    if not checkpoint:
        pytest.skip("set PAMAE_ACT_CHECKPOINT to a lerobot-train ACT pretrained_model directory")
    policy = study.load_act(Path(checkpoint))
    chunk, routing = policy.predict_chunks([observation(0)], [{}], [None])[0]
    assert routing is None and chunk.shape == (policy.horizon, 7) and np.abs(chunk).max() <= 1.0
