"""Teach the binding on many layouts: Table-Cleaning's first frames, no demonstrations (docs/protocol.md,
"Teaching the binding on rendered layouts"; a study record, not part of the suite).

    python docs/studies/tc_layouts.py make COUNT SEED OUT.npz
    python docs/studies/tc_layouts.py train LAYOUTS.npz STORE OUT.pt [--steps N] [--seed S]

`make` resets Table-Cleaning (the cpu scale's randomization and image size) to COUNT episode seeds
from SEED and keeps what the policy sees at the first frame (both cameras, the instruction, the
robot state) and where the instruction's object and bin are (`PamaeTask.grounding_target`): a
layout costs a reset and a render, no scripted demonstration. `train` trains a pi0_grounded
backbone and its grounding head on them alone (the head's loss only; the vocabulary is the one
`pamae train` builds from STORE, a rendered T.C. store, so the file can start its pretraining:
`pamae train --stage pretrain --method pi0_grounded --init-backbone OUT.pt ...`). It holds out the
last 10% of the layouts and prints, every 500 steps, how often the object nearest the head's
prediction is the named one on them (chance: 1 in 4).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pamae.common.config import load_config
from pamae.data.dataset import DemoData
from pamae.data.tokenizer import WordTokenizer, words
from pamae.models.checkpoint import save_checkpoint
from pamae.models.methods import MethodConfig
from pamae.models.model_config import STATE_DIM, ModelConfig
from pamae.models.vla import VLA
from pamae.training.streams import learning_rate

CONFIG = Path(__file__).resolve().parents[2] / "config.yaml"
OBJECTS = 4  # Table-Cleaning's objects lead its env state (7 numbers each: position, quaternion)
HELD_OUT = 0.1


def make_layouts(count: int, seed: int, out: Path) -> None:
    from pamae.tasks.registry import make_env

    settings = load_config(CONFIG, "cpu")["scales"]["cpu"]["data"]
    env = make_env(
        "table_cleaning",
        camera_size=int(settings["image_size"]),
        randomization=float(settings["randomization"]),
        observations=False,
    )
    columns: dict[str, list] = {k: [] for k in ("agentview", "wrist", "state", "grounding", "objects")}
    instructions, t0 = [], time.time()
    for episode in tqdm(range(seed, seed + count), desc="layouts", mininterval=5.0):
        env.reset_episode(episode)
        views = env.render_cameras()
        columns["agentview"].append(views["agentview"])
        columns["wrist"].append(views["robot0_eye_in_hand"])
        columns["state"].append(env.robot_state())
        columns["grounding"].append(env.grounding_target())
        columns["objects"].append(env.environment_state()[: OBJECTS * 7].reshape(OBJECTS, 7)[:, :3])
        instructions.append(env.instruction)
    env.close()
    np.savez_compressed(
        out,
        seeds=np.arange(seed, seed + count),
        instructions=np.array(instructions),
        **{k: np.stack(v) for k, v in columns.items()},
    )
    print(f"{count} layouts in {time.time() - t0:.1f} s -> {out}", file=sys.stderr)


def named_object_hits(model: VLA, layouts: dict, rows: np.ndarray, tokens: torch.Tensor) -> int:
    """Of these layouts, how many the grounding head points at the named object (nearest of four)."""
    model.eval()
    with torch.no_grad():
        images = torch.from_numpy(np.stack([layouts["agentview"][rows], layouts["wrist"][rows]], 1))
        state = torch.zeros(len(rows), STATE_DIM)  # pi0 keeps the state out of the prefix
        context, mask = model.encode(images, tokens[rows], state, None)
        guess = model.backbone.grounding.locate(context, mask)[:, :3].numpy()
    model.train()
    objects = layouts["objects"][rows]
    target = layouts["grounding"][rows, :3]
    pointed = np.linalg.norm(objects - guess[:, None], axis=2).argmin(1)
    named = np.linalg.norm(objects - target[:, None], axis=2).argmin(1)
    return int((pointed == named).sum())


def train_backbone(path: Path, store: Path, out: Path, steps: int, seed: int, batch: int, lr: float) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    config = load_config(CONFIG, "cpu")
    cfg = ModelConfig.from_config(config, "cpu")
    layouts = dict(np.load(path))
    tokenizer = WordTokenizer.build(DemoData([store]).instructions)  # as `pamae train` builds it
    unknown = sorted({w for t in layouts["instructions"] for w in words(str(t))} - set(tokenizer.vocab))
    if unknown:
        raise SystemExit(f"{path}: words the store's instructions never use: {unknown}")
    tokens = torch.stack([tokenizer.encode(str(t), cfg.max_tokens) for t in layouts["instructions"]])
    model = VLA(MethodConfig.backbone_only("pi0_grounded"), cfg, len(tokenizer))
    count = len(tokens)
    held = np.arange(count) >= int(round(count * (1 - HELD_OUT)))
    train_rows, held_rows = np.flatnonzero(~held), np.flatnonzero(held)
    head = model.backbone.grounding
    head.fit_standardization(torch.from_numpy(layouts["grounding"][train_rows]))
    params = list(model.backbone.parameters())
    optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=0.0)
    generator = torch.Generator().manual_seed(seed)
    images = torch.from_numpy(np.stack([layouts["agentview"], layouts["wrist"]], 1))
    targets = torch.from_numpy(layouts["grounding"])
    state = torch.zeros(batch, STATE_DIM)
    t0 = time.time()
    for step in range(steps):
        for group in optimizer.param_groups:
            group["lr"] = lr * learning_rate(step, steps, 1.0, 200)
        rows = torch.from_numpy(train_rows)[torch.randint(len(train_rows), (batch,), generator=generator)]
        context, mask = model.encode(images[rows], tokens[rows], state, None)
        loss = head.loss(context, mask, targets[rows])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()
        if (step + 1) % 500 == 0 or step + 1 == steps:
            hits = named_object_hits(model, layouts, held_rows, tokens)
            fit = named_object_hits(model, layouts, train_rows[: len(held_rows)], tokens)
            print(
                f"step {step + 1}: loss {loss.item():.4f}; named object on held-out layouts {hits} of "
                f"{len(held_rows)}, on training layouts {fit} of {len(held_rows)} ({time.time() - t0:.0f} s)",
                flush=True,
            )
    save_checkpoint(
        out,
        {
            "stage": "layouts",
            "model": {f"backbone.{k}": v for k, v in model.backbone.state_dict().items()},
            "vocab": tokenizer.vocab,
            "method": {"backbone": "pi0_grounded"},
            "model_config": cfg.to_dict(),
            "layouts": str(path),
            "steps": steps,
            "seed": seed,
        },
    )
    print(f"backbone -> {out}", file=sys.stderr)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    make = sub.add_parser("make")
    make.add_argument("count", type=int)
    make.add_argument("seed", type=int)
    make.add_argument("out", type=Path)
    train = sub.add_parser("train")
    train.add_argument("layouts", type=Path)
    train.add_argument("store", type=Path)
    train.add_argument("out", type=Path)
    train.add_argument("--steps", type=int, default=6000)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--batch", type=int, default=64)
    train.add_argument("--lr", type=float, default=5e-4)
    args = parser.parse_args()
    if args.command == "make":
        make_layouts(args.count, args.seed, args.out)
    else:
        train_backbone(args.layouts, args.store, args.out, args.steps, args.seed, args.batch, args.lr)


if __name__ == "__main__":
    main()
