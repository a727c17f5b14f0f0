"""An exponential moving average of the weights (openpi and Diffusion Policy evaluate one).

`ema_decay: 0` (the schema's default) keeps none: validation and model.pt use the trained
weights. With a decay d, after each optimizer step the average moves to d * avg + (1 - d) * w
(torch's AveragedModel; buffers such as the phi statistics are averaged too, and they never
change during a run), validation scores the average and model.pt holds it; last.pt keeps both,
so a resumed run continues the same average.
"""

from __future__ import annotations

import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn


class WeightAverage:
    """The EMA of `model`'s parameters and buffers, or nothing when decay is 0."""

    def __init__(self, model: torch.nn.Module, decay: float):
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {decay}")
        self.model, self.decay = model, decay
        self.average = None
        if decay:
            self.average = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)

    @property
    def evaluated(self) -> torch.nn.Module:
        """The weights validation scores and model.pt holds."""
        return self.model if self.average is None else self.average.module

    def update(self) -> None:
        if self.average is not None:
            self.average.update_parameters(self.model)

    def state_dict(self) -> dict | None:
        return None if self.average is None else self.average.state_dict()

    def load_state_dict(self, state: dict | None) -> None:
        if self.average is not None:
            if state is None:
                raise ValueError("the checkpoint holds no weight average, but ema_decay is set")
            self.average.load_state_dict(state)

    def evaluated_state(self) -> dict[str, torch.Tensor]:
        """model.pt's `model`: the evaluated weights, on the CPU."""
        return {key: value.cpu() for key, value in self.evaluated.state_dict().items()}
