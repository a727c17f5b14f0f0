"""pi0 (labeled): the dense expert plus a phase head trained with L_phase; no routing. The
control that tells whether phase supervision alone, without experts, explains PAMAE's gain."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from pamae.common.features import PHI_DIM
from pamae.models.action_expert import Conditioning, DenseExpert, ExpertOutput, PhaseHead, phase_loss
from pamae.models.methods.base import FRACTION, WEIGHT, MethodKind, PairBatch, param
from pamae.models.methods.schedule import stage2_factor
from pamae.models.model_config import ModelConfig


class LabeledExpert(DenseExpert):
    """The head reads [mean_h q_h, phi, tau]: the trunk's features, so the phase supervision
    reaches the shared action expert (and, through h_t, the fine-tuned backbone), which is what
    this control is meant to test.
    """

    def __init__(self, variant: str, cfg: ModelConfig):
        super().__init__(variant, cfg)
        w = cfg.expert_width
        self.phase_head = PhaseHead(w + PHI_DIM + 1, w)

    def forward(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditioning) -> ExpertOutput:
        q = self.trunk(z, tau, cond)
        if not self.training:  # the phase head is for training only
            return ExpertOutput(self.out_proj(q))
        r = torch.cat([q.mean(1), cond.phi, tau[:, None]], dim=-1)
        return ExpertOutput(self.out_proj(q), phase_logits=self.phase_head(r))


@dataclass(frozen=True)
class LabeledParams:
    lambda_phase: float = param(WEIGHT)
    stage1_fraction: float = param(FRACTION)  # PAMAE's two-stage schedule, with only l_phase non-zero
    anneal_fraction: float = param(FRACTION)
    anneal_to: float = param(FRACTION)


class Labeled(MethodKind):
    name = "labeled"
    Params = LabeledParams
    terms = ("phase",)
    new_heads = ("phase_head.",)

    def build(self, backbone: str, cfg: ModelConfig, params: LabeledParams) -> nn.Module:
        return LabeledExpert(backbone, cfg)

    def loss_weights(self, params: LabeledParams, step: int, total: int) -> dict[str, float]:
        factor = stage2_factor(step, total, params.stage1_fraction, params.anneal_fraction, params.anneal_to)
        return {"phase": 0.0 if factor is None else params.lambda_phase * factor}

    def aux_losses(
        self, action: nn.Module, params: LabeledParams, out: ExpertOutput, batch: PairBatch
    ) -> dict[str, torch.Tensor]:
        return {"phase": phase_loss(out.phase_logits, batch.frames["phase"])}
