"""Deterministic streams of a training run: every random draw is a function of --seed and the step,
so a resumed run reaches the same weights as an uninterrupted one; and the learning-rate schedule."""

from __future__ import annotations

import functools
import math

import torch


def stream_seed(seed: int, stream: int, index: int) -> int:
    return (seed * 1_000_003 + stream * 998_244_353 + index) % (2**63 - 1)


@functools.lru_cache(maxsize=2)
def epoch_order(seed: int, epoch: int, n: int) -> torch.Tensor:
    return torch.randperm(n, generator=torch.Generator().manual_seed(stream_seed(seed, 1, epoch)))


def batch_indices(seed: int, step: int, n: int, batch: int) -> torch.Tensor:
    """Batch `step`: a slice of the seeded permutation of epoch step // (n // batch)."""
    if n < batch:
        raise ValueError(f"the training set has {n} items, fewer than batch_size {batch}")
    epoch, position = divmod(step, n // batch)
    return epoch_order(seed, epoch, n)[position * batch : (position + 1) * batch]


def learning_rate(step: int, total: int, base: float, warmup: int) -> float:
    """Linear warm-up, then cosine decay to 10% of the base rate."""
    if step < warmup:
        return base * (step + 1) / warmup
    progress = (step - warmup) / max(total - warmup, 1)
    return base * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0))))
