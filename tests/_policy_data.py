"""Small synthetic demo stores + phase labels for the policy tests (no simulator needed)."""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
from PIL import Image

from pamae.common.config import DEFAULT_CONFIG
from pamae.data.labels import write_labels
from pamae.data.store_write import write_store
from pamae.models.model_config import STATE_DIM, ModelConfig

# the tiny model shared by the model tests: every size at its smallest useful value
TINY_MODEL = ModelConfig(
    width=16,
    heads=2,
    mlp_ratio=2,
    backbone_layers=1,
    expert_layers=1,
    expert_width=16,
    image_channels=(4, 8),
    image_grid=2,
    horizon=4,
    max_tokens=5,
    state_bins=256,
    flow_steps=3,
)
INSTRUCTIONS = ("put the red cube in the purple bin", "open the drawer, then close it")


def png(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def random_observation(image_size: int = 32, seed: int = 0) -> dict:
    """A policy observation of random images and state (what `Policy.predict_chunk` takes)."""
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 255, (2, image_size, image_size, 3), dtype=np.uint8)
    return {
        "agentview": images[0],
        "wrist": images[1],
        "state": rng.normal(size=STATE_DIM),
        "instruction": "x",
    }


def make_store(
    root: Path, task_index: int, episodes: int = 3, lengths=(9, 14), image_size: int = 32, seed: int = 0
) -> tuple[Path, Path]:
    """A rendered store under root/demos and its label file root/labels.parquet."""
    rng = np.random.default_rng(seed)
    frames, rows, labels, start = [], [], [], 0
    for e in range(episodes):
        n = int(rng.integers(lengths[0], lengths[1] + 1))
        t = np.arange(n)
        closed = (t >= n // 3) & (t < 2 * n // 3)
        gripper = np.where(closed, 0.1, 1.0).astype(np.float32)
        state = rng.normal(size=(n, STATE_DIM)).astype(np.float32)
        state[:, 7], state[:, 8] = gripper * 0.04, -gripper * 0.04
        action = rng.uniform(-1, 1, size=(n, 7)).astype(np.float32)
        action[:, 6] = np.where(closed, 1.0, -1.0)
        phase = np.where(t < n // 3, 0, np.where(t < 2 * n // 3, 1, 2))
        images = rng.integers(0, 255, size=(n, 2, image_size, image_size, 3), dtype=np.uint8)
        frames.append(
            pd.DataFrame(
                {
                    "index": start + t,
                    "episode_index": np.full(n, e),
                    "frame_index": t,
                    "timestamp": (t / 20).astype(np.float32),
                    "task_index": np.full(n, task_index),
                    "observation.state": list(state),
                    "action": list(action),
                    "sim_state": list(np.zeros((n, 3))),
                    "observation.eef_pos": list(state[:, :3]),
                    "observation.gripper": gripper,
                    "expert_stage": phase,
                    "observation.images.agentview": [png(im[0]) for im in images],
                    "observation.images.wrist": [png(im[1]) for im in images],
                }
            )
        )
        rows.append(
            {
                "episode_index": e,
                "length": n,
                "seed": seed * 100 + e,
                "success": True,
                "instruction": INSTRUCTIONS[(task_index + e) % len(INSTRUCTIONS)],
                "task_index": task_index,
                "model_file": "<mujoco/>",
                "ep_meta": json.dumps({}),
                "dataset_from_index": start,
                "dataset_to_index": start + n,
            }
        )
        labels.append(pd.DataFrame({"episode_index": np.full(n, e), "frame_index": t, "phase": phase}))
        start += n
    store = Path(root) / "demos"
    write_store(store, {"fps": 20, "env_args": {}}, pd.DataFrame(rows), pd.concat(frames, ignore_index=True))
    label_file = Path(root) / "labels.parquet"
    write_labels(pd.concat(labels, ignore_index=True), label_file, store)  # with the store's fingerprint
    return store, label_file


def make_stores(root: Path, count: int = 2, **kwargs) -> tuple[list[Path], list[Path]]:
    made = [make_store(Path(root) / f"task{k}", k, seed=k, **kwargs) for k in range(count)]
    return [m[0] for m in made], [m[1] for m in made]


def tiny_config(
    path: Path,
    pretrain_steps: int = 6,
    finetune_steps: int = 6,
    checkpoint_every: int = 3,
    grounding_weight: float = 0.0,
    **finetune: object,
) -> Path:
    """config.yaml with its smoke scale shrunk further, for training tests; `finetune` sets more
    keys of train.finetune (e.g. backbone="frozen", ema_decay=0.5). The recipe's grounding head
    (model_common.grounding_weight) is off unless `grounding_weight` says, so a test needs no
    env-state files unless it is about them."""
    config = yaml.safe_load(Path(DEFAULT_CONFIG).read_text())
    config["scale"] = "smoke"
    config["model_common"]["grounding_weight"] = grounding_weight
    train = config["scales"]["smoke"]["train"]
    train["pretrain"].update(steps=pretrain_steps, batch_size=4, warmup_steps=1)
    train["finetune"].update(steps=finetune_steps, batch_size=4, warmup_steps=1, **finetune)
    train.update(checkpoint_every=checkpoint_every, log_every=1)
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def train_args(config, stage, method, out, demos, labels=None, init=None, *extra) -> argparse.Namespace:
    """`pamae train` arguments as the CLI would parse them."""
    import pamae.training.train as train

    argv = ["--config", str(config), "--stage", stage, "--method", method, "--out", str(out)]
    argv += ["--demos", *map(str, demos)]
    if labels:
        argv += ["--labels", *map(str, labels)]
    if init:
        argv += ["--init", str(init)]
    parser = argparse.ArgumentParser()
    train.add_arguments(parser)
    return parser.parse_args(argv + list(extra))


def run_train(*args, **kwargs) -> None:
    """`pamae train` in this process (so tests can monkeypatch pamae.training.train)."""
    import pamae.training.train as train

    train.run(train_args(*args, **kwargs))


def tiny_checkpoints(root: Path, methods: tuple[str, ...]) -> dict[str, Path]:
    """model.pt of a 2-step pi0 pretraining on one 32 px store and of `methods` fine-tuned
    from it for 2 steps: real checkpoints, small enough for evaluation tests."""
    demos, labels = make_stores(root, count=1, image_size=32)
    config = tiny_config(root / "config.yaml", pretrain_steps=2, finetune_steps=2, checkpoint_every=2)
    run_train(config, "pretrain", "pi0", root / "pi0", demos)
    for method in methods:
        run_train(config, "finetune", method, root / method, demos, labels, root / "pi0" / "model.pt")
    return {method: root / method / "model.pt" for method in ("pi0", *methods)}
