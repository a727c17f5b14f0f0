"""A flow-matching VLA = backbone f_enc + one action module (dense, labeled, progress or PAMAE).

`VLA.encode` gives the context h_t (cacheable only where the backbone is frozen, a diagnostic),
`VLA.condition` packs it with state and the standardized phi, `VLA.velocity` is v_theta,
`VLA.sample` runs the Euler integration of flow.py and returns the router output of every flow
step.

phi standardization: the raw phi_t (pamae.common.features) has columns of very different size (dg_t is
~0.06), so `VLA.condition` replaces it by (phi_t - mean) / std with the training set's mean and
std, held in the buffers `phi_mean`, `phi_std` (defaults 0 and 1: the identity). Training
(training/objective.py) and inference (policy.py) both go through `condition`, and being buffers they
are saved in state_dict(), so every checkpoint carries them. Fine-tuning sets them once with
`fit_phi_standardization`; pretraining keeps the identity (the dense expert ignores phi).
"""

from __future__ import annotations

import torch
from torch import nn

from pamae.common.features import PHI_DIM
from pamae.models.action_expert import Conditioning, ExpertOutput
from pamae.models.backbone import Backbone, pool_context
from pamae.models.flow import sample
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ModelConfig

PHI_STD_FLOOR = 1e-3  # phi's columns are O(1); a (near-)constant column is amplified at most 1000x


class VLA(nn.Module):
    def __init__(self, method: MethodConfig, cfg: ModelConfig, vocab_size: int):
        super().__init__()
        self.method = method
        self.cfg = cfg
        self.backbone = Backbone(method.backbone, vocab_size, cfg)
        self.action = method.spec.build(method.backbone, cfg, method.params)
        self.register_buffer("phi_mean", torch.zeros(PHI_DIM))  # training-set mean of phi_t
        self.register_buffer("phi_std", torch.ones(PHI_DIM))  # and its std (floored)

    def encode(self, *observation: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """h_t = f_enc(o_t, l, s_t) with its token mask, from (images, tokens, state[, env_state])
        as Backbone.forward takes them: state normalized, env_state (the privileged object
        state) read by privileged variants only."""
        return self.backbone(*observation)

    @property
    def needs_env_state(self) -> bool:
        return self.backbone.privileged

    def condition(
        self, context: torch.Tensor, mask: torch.Tensor, state: torch.Tensor, phi: torch.Tensor
    ) -> Conditioning:
        """Conditioning from h_t, normalized s_t and the raw phi_t (B, 4), which is standardized
        here, the one place both training and inference pass: (phi_t - mean) / std."""
        phi = (phi - self.phi_mean) / self.phi_std
        return Conditioning(context, mask, state, phi, pool_context(context, mask))

    def velocity(
        self, z: torch.Tensor, tau: torch.Tensor, cond: Conditioning, pooled_first: torch.Tensor | None = None
    ) -> ExpertOutput:
        """v_hat(z^tau, h_t) as sampling integrates it (ProgressVLA: guided, given h_0^pool)."""
        return self.action.sampling_velocity(z, tau, cond, pooled_first)

    @torch.no_grad()
    def sample(
        self,
        cond: Conditioning,
        noise: torch.Tensor,
        num_steps: int,
        pooled_first: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, list[ExpertOutput]]:
        """Normalized action chunk from noise (tau = 1 -> 0) and each flow step's expert output."""
        outputs: list[ExpertOutput] = []

        def velocity_fn(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
            outputs.append(self.velocity(x, tau, cond, pooled_first))
            return outputs[-1].velocity

        return sample(velocity_fn, noise, num_steps), outputs

    def freeze_backbone(self) -> None:
        """A frozen-backbone diagnostic: the backbone is fixed (and in eval mode), only the action
        module trains."""
        self.backbone.requires_grad_(False)
        self.backbone.eval()

    def train(self, mode: bool = True) -> VLA:
        super().train(mode)
        if not next(self.backbone.parameters()).requires_grad:
            self.backbone.eval()
        return self


@torch.no_grad()
def fit_phi_standardization(model: VLA, phi_frames: torch.Tensor) -> None:
    """Set the model's phi standardization from the training frames' raw phi (N, 4): per-column
    mean and (population) std, the std floored at PHI_STD_FLOOR so a constant column stays finite."""
    phi = torch.as_tensor(phi_frames, dtype=torch.float64)
    if phi.ndim != 2 or phi.shape[1] != PHI_DIM or phi.shape[0] == 0:
        raise ValueError(f"phi standardization needs (N, {PHI_DIM}) frames, N > 0; got {tuple(phi.shape)}")
    model.phi_mean.copy_(phi.mean(0))
    model.phi_std.copy_(phi.std(0, correction=0).clamp_min(PHI_STD_FLOOR))


def load_pretrained(model: VLA, pretrained: dict[str, torch.Tensor], generator: torch.Generator) -> None:
    """Fine-tuning init: copy a pretrained dense VLA's backbone and expert into `model`; the
    method's kind decides how its action module starts from the dense expert (dense-based ones
    take its weights and keep their new heads' init, PAMAE upcycles it into its experts).
    The pretraining phi standardization (the identity) is not copied: fine-tuning fits its own.
    """
    backbone = {k.removeprefix("backbone."): v for k, v in pretrained.items() if k.startswith("backbone.")}
    model.backbone.load_state_dict(backbone)
    expert = {k.removeprefix("action."): v for k, v in pretrained.items() if k.startswith("action.")}
    model.method.spec.init_from_dense(model.action, expert, model.method.params, generator)
