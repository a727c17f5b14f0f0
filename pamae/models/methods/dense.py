"""pi0 / pi0.5: the dense action expert alone, fine-tuned with L_fm only (the paper's baselines,
and the pretraining 'method' of each backbone)."""

from __future__ import annotations

from torch import nn

from pamae.models.action_expert import DenseExpert
from pamae.models.methods.base import MethodKind, NoParams
from pamae.models.model_config import ModelConfig


class Dense(MethodKind):
    name = "dense"
    Params = NoParams

    def build(self, backbone: str, cfg: ModelConfig, params: NoParams) -> nn.Module:
        return DenseExpert(backbone, cfg)
