"""Self-sufficient checkpoints: weights, optimizer, step, RNG, config, normalizer, T95, vocab.

Only tensors and primitive containers are stored, so `torch.load(weights_only=True)` reads
them. Writes are atomic (pamae.atomic), so a crash never leaves a half-written checkpoint.
"""

from __future__ import annotations

from pathlib import Path

import torch

from pamae.atomic import atomic_file
from pamae.data.tokenizer import WordTokenizer
from pamae.models.config import ModelConfig
from pamae.models.methods import MethodConfig
from pamae.models.normalize import Normalizer
from pamae.models.vla import VLA

FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or not what the caller needs; names the file."""


def save_checkpoint(path: Path, payload: dict) -> None:
    with atomic_file(Path(path), overwrite=True) as tmp:
        torch.save({"format": FORMAT, **payload}, tmp)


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
