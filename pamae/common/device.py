"""Where training and evaluation run: `--device auto|cpu|cuda` and `--precision auto|fp32|bf16`.

Data, demo stores, generators and checkpoints stay on the CPU; tensors move to the device at
the model's boundary. Every random draw is made on the CPU from its seeded generator and then
moved, so a seed gives the same noise on any device, and on the CPU nothing moves at all: the
CPU path is bitwise the one without this module.
"""

from __future__ import annotations

import argparse
import contextlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # torch is imported where it is used: `pamae eval --help` stays fast
    import torch

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16")


def add_device_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--device", choices=DEVICES, default="auto", help="auto = cuda when a GPU is visible, else cpu"
    )
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="bf16 autocast of the forward passes; auto = bf16 on cuda, fp32 on cpu",
    )


def resolve_device(name: str) -> torch.device:
    """`auto` picks cuda when present; asking for cuda without one is an error, not a fallback."""
    import torch

    if name not in DEVICES:
        raise ValueError(f"--device must be one of {DEVICES}, got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda: torch sees no CUDA device (torch.cuda.is_available() is False)")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


def resolve_precision(name: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype, or None for plain fp32."""
    import torch

    if name not in PRECISIONS:
        raise ValueError(f"--precision must be one of {PRECISIONS}, got {name!r}")
    if name == "auto":
        name = "bf16" if device.type == "cuda" else "fp32"
    return torch.bfloat16 if name == "bf16" else None


def autocast(device: torch.device, dtype: torch.dtype | None):
    """Mixed precision for a forward pass; a no-op context in fp32."""
    import torch

    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def to_device(value, device: torch.device):
    """Tensors (also inside dicts, lists and tuples) moved to `device`; anything else as is."""
    import torch

    if isinstance(value, torch.Tensor):
        return value.to(device, non_blocking=True)
    if isinstance(value, dict):
        return {key: to_device(item, device) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(to_device(item, device) for item in value)
    return value


def describe(device: torch.device, dtype: torch.dtype | None) -> str:
    import torch

    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    return f"device {device} ({name}), {'bf16 autocast' if dtype is not None else 'fp32'}"
