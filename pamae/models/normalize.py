"""State/action normalization (pi0: z-score; pi05: quantile to [-1, 1]) and pi05's state bins.

A mode may differ between state and action (`action_mode`): pi05's state bins need the
quantile map, a diagnostic variant normalizes its actions by z-score (models/config.py).

The normalizer is fitted once on the pretraining data, saved in every checkpoint and reused
by fine-tuning and inference, so a checkpoint is self-sufficient (diffusion_policy's rule).
"""

from __future__ import annotations

import numpy as np
import torch

MODES = ("zscore", "quantile")
KEYS = ("state", "action")
EPS = 1e-6


class Normalizer:
    """Per-dimension affine maps x -> (x - center) / half_range and back, for state and action.

    z-score: center = mean, half_range = std.  quantile: center = (q01 + q99) / 2,
    half_range = (q99 - q01) / 2, which maps [q01, q99] onto [-1, 1] (openpi's quantile norm).
    """

    def __init__(self, mode: str, stats: dict[str, dict[str, torch.Tensor]], action_mode: str | None = None):
        """`mode` for the state (and the action unless `action_mode` is given)."""
        for value in (mode, action_mode or mode):
            if value not in MODES:
                raise ValueError(f"normalization mode must be one of {MODES}, got {value!r}")
        self.mode = mode
        self.modes = {"state": mode, "action": action_mode or mode}
        self.stats = {
            k: {name: torch.as_tensor(v, dtype=torch.float32) for name, v in s.items()}
            for k, s in stats.items()
        }

    @classmethod
    def fit(
        cls, mode: str, state: np.ndarray, action: np.ndarray, action_mode: str | None = None
    ) -> Normalizer:
        stats = {}
        for key, values in (("state", state), ("action", action)):
            values = np.asarray(values, dtype=np.float64)
            stats[key] = {
                "mean": values.mean(0),
                "std": values.std(0),
                "q01": np.quantile(values, 0.01, axis=0),
                "q99": np.quantile(values, 0.99, axis=0),
            }
        return cls(mode, stats, action_mode)

    def _affine(self, key: str) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.stats[key]
        if self.modes[key] == "zscore":
            return s["mean"], s["std"].clamp_min(EPS)
        return (s["q01"] + s["q99"]) / 2, ((s["q99"] - s["q01"]) / 2).clamp_min(EPS)

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        center, half_range = (t.to(x.device) for t in self._affine(key))
        return (x - center) / half_range

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        center, half_range = (t.to(x.device) for t in self._affine(key))
        return x * half_range + center

    def to_dict(self) -> dict:
        """Tensors and strings only, so torch.load(weights_only=True) reads it back."""
        data = {
            "mode": self.mode,
            "stats": {k: {n: v.clone() for n, v in s.items()} for k, s in self.stats.items()},
        }
        if self.modes["action"] != self.mode:  # only then: checkpoints of pi0 / pi05 stay as they were
            data["action_mode"] = self.modes["action"]
        return data

    @classmethod
    def from_dict(cls, data: dict) -> Normalizer:
        return cls(data["mode"], data["stats"], data.get("action_mode"))


def discretize(x: torch.Tensor, bins: int = 256) -> torch.Tensor:
    """pi05's state tokens: normalized values in [-1, 1] (clipped) -> bin ids 0..bins-1."""
    unit = (x.clamp(-1.0, 1.0) + 1.0) / 2.0
    return (unit * bins).floor().clamp(0, bins - 1).long()


def undiscretize(ids: torch.Tensor, bins: int = 256) -> torch.Tensor:
    """Bin centres in [-1, 1]; |undiscretize(discretize(x)) - x| <= 1 / bins for x in [-1, 1]."""
    return (ids.float() + 0.5) / bins * 2.0 - 1.0
