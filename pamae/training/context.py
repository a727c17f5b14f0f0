"""Backbone context h_t per frame, computed live or once and cached (docs/design.md §8).

In the reported protocol the backbone trains during fine-tuning, so h_t is computed per batch
with gradients (`LiveContext(..., grad=True)`). A frozen backbone (a diagnostic) gives every
frame a fixed h_t: `compute_contexts` runs it once over every frame of a dataset and
`ContextCache` serves rows by global frame index. A no-grad `LiveContext` and the cache give
the same tensors (a test checks).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from pamae.common.atomic import atomic_file
from pamae.common.device import to_device
from pamae.data.dataset import FrameDataset
from pamae.models.checkpoint import payload_digests
from pamae.models.normalize import Normalizer
from pamae.models.vla import VLA


class LiveContext:
    """h_t computed by the backbone for the requested frames, on the model's device: without
    gradients (validation, a frozen backbone) or, with `grad=True`, as part of the training graph
    (full fine-tuning: the backbone learns from every loss that reads h_t)."""

    def __init__(self, model: VLA, dataset: FrameDataset, normalizer: Normalizer, grad: bool = False):
        if dataset.data.images is None:
            raise ValueError("computing the context needs the images; load the demos with load_images=True")
        self.model, self.dataset, self.normalizer, self.grad = model, dataset, normalizer, grad

    def __call__(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        device = next(self.model.parameters()).device
        frames = to_device(self.dataset.frames(index.cpu()), device)
        state = self.normalizer.normalize("state", frames["state"])
        with torch.set_grad_enabled(self.grad and torch.is_grad_enabled()):
            return self.model.encode(frames["images"], frames["tokens"], state, frames.get("env_state"))


class ContextCache:
    """Precomputed h_t (N, L, d) and masks (N, L), indexed by global frame index. The cache stays
    in CPU memory (at the paper scale it outgrows a GPU's); rows go to `device` as requested."""

    def __init__(self, context: torch.Tensor, mask: torch.Tensor, device: torch.device | None = None):
        self.context, self.mask = context, mask
        self.device = device or context.device

    def __call__(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # index_select copies whole rows; context[index] goes element by element (4x slower)
        index = index.cpu()
        rows = self.context.index_select(0, index), self.mask.index_select(0, index)
        return to_device(rows, self.device)

    def on(self, device: torch.device) -> ContextCache:
        """The same cache, serving its rows on `device`."""
        return ContextCache(self.context, self.mask, device)

    def to_dict(self) -> dict[str, torch.Tensor]:
        return {"context": self.context, "mask": self.mask}


@torch.no_grad()
def compute_contexts(
    live: LiveContext, start: int, stop: int, batch_size: int = 256, progress=None
) -> ContextCache:
    """Run the backbone once over frames start..stop-1 (global indices)."""
    context = mask = None
    for first in range(start, stop, batch_size):
        index = torch.arange(first, min(first + batch_size, stop))
        ctx, m = live(index)
        if context is None:
            context = torch.empty((stop - start, *ctx.shape[1:]), dtype=ctx.dtype)
            mask = torch.empty((stop - start, *m.shape[1:]), dtype=torch.bool)
        rows = slice(first - start, first - start + len(index))
        context[rows], mask[rows] = ctx.cpu(), m.cpu()
        if progress is not None:
            progress(len(index))
    return ContextCache(context, mask)


def concat_caches(parts: list[ContextCache]) -> ContextCache:
    return ContextCache(torch.cat([p.context for p in parts]), torch.cat([p.mask for p in parts]))


def backbone_digest(model: VLA, vocab: list[str]) -> str:
    """Hash of the backbone weights and vocabulary: a cache is valid only for what made it."""
    digest = hashlib.sha256("\n".join(vocab).encode())
    for name, tensor in sorted(model.backbone.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def cache_file(cache_dir: Path, key: str, fingerprint: str) -> Path:
    """One file per (backbone + vocabulary, store): context-<key>-<store fingerprint>.pt."""
    return Path(cache_dir) / f"context-{key}-{fingerprint}.pt"


def save_cache(path: Path, cache: ContextCache) -> None:
    """Atomic, and `shared`: parallel fine-tunes may race to write the same file. The file
    records the sha256 of its tensors, verified by load_cache (torch.load checks no CRC)."""
    data = cache.to_dict()
    data["digests"] = payload_digests(data)
    with atomic_file(Path(path), overwrite=True, shared=True) as tmp:
        torch.save(data, tmp)


def load_cache(path: Path, rows: int) -> ContextCache:
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unpickling failure means the same thing here
        raise ValueError(f"context cache {path} is unreadable: {err}; delete it to recompute it") from None
    recorded = data.pop("digests", None)
    if recorded is not None and recorded != payload_digests(data):
        raise ValueError(
            f"context cache {path} is damaged: its tensors differ from the sha256 recorded when it "
            "was written; delete it to recompute it"
        )
    cache = ContextCache(data["context"], data["mask"])
    if cache.context.shape[0] != rows or cache.mask.shape[0] != rows:
        raise ValueError(f"context cache {path} holds {cache.context.shape[0]} frames, the store has {rows}")
    return cache
