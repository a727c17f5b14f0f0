"""Self-sufficient checkpoints: weights, optimizer, step, RNG, config, normalizer, T95, vocab.

Only tensors and primitive containers are stored, so `torch.load(weights_only=True)` reads
them. Writes are atomic (pamae.common.atomic), so a crash never leaves a half-written checkpoint.

Each checkpoint records `digests`: for each top-level entry, the sha256 of its content (every
tensor's bytes, dtype and shape, every other value's repr, with the keys that lead to it),
verified on load: torch.load checks no CRC, so a flipped byte inside a tensor would otherwise
load as a silently different weight. A checkpoint without digests (an older pamae's, or one
made by hand) loads unverified.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from pamae.common.atomic import atomic_file
from pamae.data.tokenizer import WordTokenizer
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ModelConfig
from pamae.models.normalize import Normalizer
from pamae.models.vla import VLA

FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or not what the caller needs; names the file."""


DIGESTS_KEY = "digests"


def _feed(digest, value, where: str) -> None:
    """Add `value` (tensors, primitive containers, primitives) to the hash, keys included."""
    if isinstance(value, torch.Tensor):
        tensor = value.detach().cpu().contiguous()
        digest.update(f"{where}:{tensor.dtype}:{tuple(tensor.shape)};".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy())
    elif isinstance(value, dict):
        digest.update(f"{where}:dict{len(value)};".encode())
        for key, item in value.items():
            _feed(digest, item, f"{where}/{key!r}")
    elif isinstance(value, list | tuple):
        digest.update(f"{where}:{type(value).__name__}{len(value)};".encode())
        for i, item in enumerate(value):
            _feed(digest, item, f"{where}/{i}")
    else:
        digest.update(f"{where}={value!r};".encode())


def payload_digests(payload: dict) -> dict[str, str]:
    """sha256 of each top-level entry of a checkpoint (its digests aside)."""
    digests = {}
    for key, value in payload.items():
        if key == DIGESTS_KEY:
            continue
        digest = hashlib.sha256()
        _feed(digest, value, key)
        digests[key] = digest.hexdigest()
    return digests


def save_checkpoint(path: Path, payload: dict) -> None:
    payload = {"format": FORMAT, **payload}
    payload[DIGESTS_KEY] = payload_digests(payload)
    with atomic_file(Path(path), overwrite=True) as tmp:
        torch.save(payload, tmp)


def verify_digests(path: Path, data: dict) -> None:
    """Refuse a checkpoint whose content differs from the digests recorded when it was written."""
    recorded = data.get(DIGESTS_KEY)
    if recorded is None:
        return
    actual = payload_digests(data)
    changed = sorted(key for key in set(recorded) | set(actual) if recorded.get(key) != actual.get(key))
    if changed:
        raise CheckpointError(
            f"checkpoint {path} is corrupt: the content of {', '.join(map(repr, changed))} differs "
            f"from the sha256 recorded when it was written (recorded {str(recorded.get(changed[0]))[:16]}, "
            f"found {str(actual.get(changed[0]))[:16]}); the file was damaged after it was written: "
            "train it again or restore it from a copy"
        )


def load_checkpoint(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unpickling failure means the same thing here
        raise CheckpointError(f"checkpoint {path} is unreadable: {err}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a pamae checkpoint (format {FORMAT})")
    verify_digests(path, data)
    return data


def check_finished(data: dict, source: str) -> None:
    """Refuse an intermediate checkpoint (`step` < `total_steps`: a last.pt of a run that has
    not finished) where a trained model is expected; checkpoints without both keys (not
    written by `pamae train`) are not judged here."""
    step, total = data.get("step"), data.get("total_steps")
    if step is not None and total is not None and int(step) < int(total):
        raise CheckpointError(
            f"{source} is an intermediate checkpoint (step {int(step)} of {int(total)}, "
            f"stage {data.get('stage')!r}): evaluate the model.pt of a finished run"
        )


def model_from_checkpoint(data: dict) -> tuple[VLA, Normalizer, WordTokenizer]:
    """Rebuild the model exactly as trained (weights loaded, eval mode)."""
    method = MethodConfig.from_dict(data["method"])
    cfg = ModelConfig.from_dict(data["model_config"])
    tokenizer = WordTokenizer(data["vocab"])
    model = VLA(method, cfg, len(tokenizer))
    model.load_state_dict(data["model"])
    model.eval()
    return model, Normalizer.from_dict(data["normalizer"]), tokenizer
