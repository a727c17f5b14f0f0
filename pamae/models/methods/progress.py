"""ProgressVLA-style baseline: dense expert + progress head + latent forward model + guidance.

A reimplementation from the paper's description (the original code is unpublished):

    progress head   P(l, o_0, o_t) = sigmoid(MLP([h_0^pool, h_t^pool])) in [0, 1], label t / (T - 1)
    forward model   F(h_t^pool, a_chunk) = h_t^pool + MLP([h_t^pool, a_chunk])  ~  h_{t+H}^pool
    guidance        at each Euler step, with a_hat = z - tau v (the clean chunk implied by v),
                    v <- v - s * d P(h_0, F(h_t, a_hat)) / d a_hat

The language l is inside both pooled contexts. Left open by the original and decided here:
guidance differentiates with respect to the predicted clean chunk only (v is held fixed, so no
backward pass through the expert), the forward model works in the pooled backbone space,
and the guidance scale s is a config value.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from pamae.models.action_expert import Conditioning, DenseExpert, ExpertOutput
from pamae.models.backbone import pool_context
from pamae.models.flow import predicted_clean
from pamae.models.layers import MLP
from pamae.models.methods.base import WEIGHT, MethodKind, PairBatch, param
from pamae.models.model_config import ACTION_DIM, ModelConfig


class ProgressExpert(DenseExpert):
    def __init__(self, variant: str, cfg: ModelConfig, guidance_scale: float):
        super().__init__(variant, cfg)
        self.guidance_scale = guidance_scale
        d = cfg.width
        self.progress_head = MLP(2 * d, d, 1)
        self.forward_model = MLP(d + cfg.horizon * ACTION_DIM, d, d)

    def progress(self, pooled_first: torch.Tensor, pooled: torch.Tensor) -> torch.Tensor:
        """P(l, o_0, o_t) in [0, 1], (B,)."""
        return torch.sigmoid(self.progress_head(torch.cat([pooled_first, pooled], dim=-1))).squeeze(-1)

    def predict_next(self, pooled: torch.Tensor, chunk: torch.Tensor) -> torch.Tensor:
        """F(h_t^pool, a_chunk): the pooled context expected after executing the chunk."""
        return pooled + self.forward_model(torch.cat([pooled, chunk.flatten(1)], dim=-1))

    def sampling_velocity(
        self, z: torch.Tensor, tau: torch.Tensor, cond: Conditioning, pooled_first: torch.Tensor | None
    ) -> ExpertOutput:
        """Guided by the progress head when the episode's h_0^pool is given."""
        if pooled_first is None:
            return self(z, tau, cond)
        return self.guided_velocity(z, tau, cond, pooled_first, self.guidance_scale)

    def guided_velocity(
        self, z: torch.Tensor, tau: torch.Tensor, cond: Conditioning, pooled_first: torch.Tensor, scale: float
    ) -> ExpertOutput:
        """v - s * grad_a P(h_0, F(h_t, a_hat)): steers the chunk toward higher predicted progress."""
        out = self.forward(z, tau, cond)
        if scale == 0.0:
            return out
        with torch.enable_grad():
            a_hat = predicted_clean(z, out.velocity, tau).detach().requires_grad_(True)
            progress = self.progress(pooled_first, self.predict_next(cond.pooled, a_hat))
            (grad,) = torch.autograd.grad(progress.sum(), a_hat)
        return ExpertOutput(out.velocity - scale * grad)


def progress_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """MSE between predicted progress in [0, 1] and the demo's t / (T - 1)."""
    return F.mse_loss(predicted, target)


def forward_model_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """MSE between F(h_t, a_chunk) and the pooled context H steps later (end-clipped)."""
    return F.mse_loss(predicted, target)


@dataclass(frozen=True)
class ProgressParams:
    lambda_progress: float = param(WEIGHT)
    lambda_forward: float = param(WEIGHT)
    guidance_scale: float = param(WEIGHT)  # s of the guidance at sampling


class Progress(MethodKind):
    name = "progress"
    Params = ProgressParams
    terms = ("progress", "forward")
    new_heads = ("progress_head.", "forward_model.")
    keeps_first_context = True
    differentiates_at_sampling = True

    def build(self, backbone: str, cfg: ModelConfig, params: ProgressParams) -> nn.Module:
        return ProgressExpert(backbone, cfg, params.guidance_scale)

    def loss_weights(self, params: ProgressParams, step: int, total: int) -> dict[str, float]:
        return {"progress": params.lambda_progress, "forward": params.lambda_forward}

    def aux_losses(
        self, action: nn.Module, params: ProgressParams, out: ExpertOutput, batch: PairBatch
    ) -> dict[str, torch.Tensor]:
        """The progress head on the frame and on the forward model's prediction of the frame H
        steps on; the forward model against that frame's pooled context."""
        frames = batch.frames
        pooled_first = pool_context(*batch.contexts(frames["first_index"]))
        with torch.no_grad():  # the forward model's target: a trained backbone must not chase it
            pooled_future = pool_context(*batch.contexts(frames["future_index"]))
        predicted_next = action.predict_next(batch.cond.pooled, batch.chunk)
        progress = progress_loss(action.progress(pooled_first, batch.cond.pooled), frames["progress"])
        progress = progress + progress_loss(
            action.progress(pooled_first, predicted_next), frames["future_progress"]
        )
        return {"progress": progress, "forward": forward_model_loss(predicted_next, pooled_future)}
