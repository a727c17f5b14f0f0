"""Held-out validation L_fm in raw action units: the cheap, precise signal of action quality.

Rollout success at our budgets resolves differences of ~10 points at best; the flow-matching
loss on demo frames that training never saw resolves much smaller ones and costs seconds, so
the protocol is chosen on it and rollouts confirm it (docs/design.md §8).

Exactness: each validation frame gets one fixed noise eps and flow time tau, drawn from
VALIDATION_SEED and the frame's position in the held-out set, never from the training seed or
step, so every method, seed and step is scored on the same (frame, eps, tau) triples.

Raw units: both normalizations are per-dimension affine maps a_n = (a - c) / s (z-score and
quantile), so a velocity error e_n in normalized units is s * e_n in raw action units;
val_fm = mean over valid chunk steps and the 7 dims of (s * (v_hat - u))^2. That makes pi0
(z-score) and pi0.5 (quantile) comparable.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import pandas as pd
import torch

from pamae.common.device import to_device
from pamae.data.dataset import FrameDataset
from pamae.models.flow import interpolate, sample_tau, target_velocity
from pamae.models.model_config import ACTION_DIM
from pamae.models.normalize import Normalizer
from pamae.models.vla import VLA

VALIDATION_SEED = 7_201_917  # fixed for every run: the same eps and tau on every frame
MAX_FRAMES = 4096  # held-out frames scored (an even stride through them when there are more)

ContextFn = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


@dataclass
class ValidationSet:
    """The held-out frames with their fixed noise and flow time."""

    index: torch.Tensor  # global frame indices (N,)
    noise: torch.Tensor  # eps (N, H, ACTION_DIM)
    tau: torch.Tensor  # (N,)

    @classmethod
    def build(
        cls, dataset: FrameDataset, held_out: torch.Tensor, max_frames: int = MAX_FRAMES
    ) -> ValidationSet:
        index = dataset.data.frames_of(held_out)
        if len(index) > max_frames:
            index = index[torch.linspace(0, len(index) - 1, max_frames).round().long()]
        generator = torch.Generator().manual_seed(VALIDATION_SEED)
        noise = torch.randn((len(index), dataset.horizon, ACTION_DIM), generator=generator)
        return cls(index, noise, sample_tau(len(index), generator))

    def __len__(self) -> int:
        return len(self.index)


def action_scale(normalizer: Normalizer) -> torch.Tensor:
    """s per action dim: raw = s * normalized + c."""
    zero = torch.zeros(1, ACTION_DIM)
    return (normalizer.unnormalize("action", zero + 1.0) - normalizer.unnormalize("action", zero))[0]


@torch.no_grad()
def frame_losses(
    model: VLA,
    dataset: FrameDataset,
    vset: ValidationSet,
    contexts: ContextFn,
    normalizer: Normalizer,
    batch_size: int = 512,
) -> torch.Tensor:
    """val_fm of every validation frame (N,), the model in eval mode (restored afterwards), in
    fp32 on the model's device; `contexts` serves h_t on that device."""
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    scale = action_scale(normalizer).to(device)
    out = torch.empty(len(vset))
    try:
        for first in range(0, len(vset), batch_size):
            rows = slice(first, first + batch_size)
            frames = to_device(dataset.frames(vset.index[rows], images=False), device)
            state = normalizer.normalize("state", frames["state"])
            chunk = normalizer.normalize("action", frames["actions"])
            context, mask = contexts(vset.index[rows])
            cond = model.condition(context, mask, state, frames["phi"])
            noise, tau = vset.noise[rows].to(device), vset.tau[rows].to(device)
            velocity = model.action(interpolate(chunk, noise, tau), tau, cond).velocity
            error = (scale * (velocity - target_velocity(chunk, noise))).pow(2).mean(-1)  # (B, H)
            valid = frames["action_mask"].float()
            out[rows] = ((error * valid).sum(-1) / valid.sum(-1).clamp_min(1.0)).cpu()
    finally:
        model.train(was_training)
    return out


def frame_table(dataset: FrameDataset, vset: ValidationSet, losses: torch.Tensor) -> pd.DataFrame:
    """One row per validation frame: task, store-local episode id (global episode), frame, val_fm."""
    data = dataset.data
    return pd.DataFrame(
        {
            "task": data.task_of(vset.index),
            "episode": data.episode[vset.index].numpy(),
            "frame": data.frame[vset.index].numpy(),
            "val_fm": losses.numpy().astype("float64"),
        }
    )


def summary_rows(step: int, table: pd.DataFrame) -> list[dict]:
    """Mean val_fm per task, and `task = all`: the mean of the task means (tasks weigh equally,
    as in Table I's Avg.), for the validation log."""
    rows = [
        {"step": step, "task": task, "val_fm": float(group["val_fm"].mean()), "frames": len(group)}
        for task, group in table.groupby("task", sort=True)
    ]
    average = sum(row["val_fm"] for row in rows) / len(rows)
    rows.append({"step": step, "task": "all", "val_fm": average, "frames": len(table)})
    return rows
