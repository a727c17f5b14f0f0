"""Dense flow-matching action expert v_theta(z^tau, h_t), in the pi0 and pi05 variants.

A transformer over the H noisy action tokens (pi0: plus one continuous state token) with
self-attention and cross-attention to the backbone context h_t (docs/design.md §7).

    pi0:  token_h = MLP([W_a z_h, emb(tau)])            (time fused per token by an MLP)
    pi05: token_h = W_a z_h;  c = MLP(emb(tau)) drives adaRMSNorm in every block (zero-init)

The variant's `Variant` (models/config.py) says which of the two time conditionings and
whether the state token is there; a diagnostic variant may combine them differently.

`ActionTrunk` is f_shared (everything but the output projection): PAMAE reuses it unchanged
and puts its experts where `DenseExpert.out_proj` is.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from pamae.models.flow import sincos_embedding
from pamae.models.layers import AdaRMSNorm, Block, RMSNorm
from pamae.models.model_config import ACTION_DIM, STATE_DIM, ModelConfig, variant_of


@dataclass
class Conditioning:
    """Everything an action module conditions on, for a batch of B frames."""

    context: torch.Tensor  # h_t (B, L, d)
    context_mask: torch.Tensor  # (B, L) bool
    state: torch.Tensor  # s_t normalized (B, STATE_DIM)
    phi: torch.Tensor  # phi_t (B, 4)
    pooled: torch.Tensor  # h_t^pool (B, d)


@dataclass
class ExpertOutput:
    """Velocity v_hat (B, H, 7) plus what the auxiliary losses and the evaluation log need."""

    velocity: torch.Tensor
    pi: torch.Tensor | None = None  # full router softmax pi (B, M)
    pi_sparse: torch.Tensor | None = None  # renormalized top-k weights pi~ (B, M), zeros off the top-k
    topk: torch.Tensor | None = None  # selected expert ids (B, k)
    phase_logits: torch.Tensor | None = None  # MLP_phase(r) (B, 3)


class ActionTrunk(nn.Module):
    """f_shared: everything of the dense expert except its output projection."""

    def __init__(self, variant: str, cfg: ModelConfig):
        super().__init__()
        w = cfg.expert_width
        self.variant = variant
        self.width = w
        design = variant_of(variant)
        self.state_token = design.state_input == "expert"
        self.fused_time = design.time_conditioning == "fused"
        self.action_in = nn.Linear(ACTION_DIM, w)
        self.pos_embed = nn.Parameter(torch.randn(cfg.horizon, w) * 0.02)
        if self.state_token:
            self.state_in = nn.Linear(STATE_DIM, w)
        if self.fused_time:
            self.time_fuse = nn.Sequential(nn.Linear(2 * w, w), nn.SiLU(), nn.Linear(w, w))
            cond_dim = None
            self.norm = RMSNorm(w)
        else:
            self.time_mlp = nn.Sequential(nn.Linear(w, w), nn.SiLU(), nn.Linear(w, w), nn.SiLU())
            cond_dim = w
            self.norm = AdaRMSNorm(w, w)
        self.blocks = nn.ModuleList(
            Block(w, cfg.heads, cfg.mlp_ratio, context_dim=cfg.width, cond_dim=cond_dim)
            for _ in range(cfg.expert_layers)
        )

    def forward(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditioning) -> torch.Tensor:
        """q^tau = f_shared(z^tau, h_t): (B, H, 7) noisy chunk -> (B, H, w) action-token features."""
        time = sincos_embedding(tau, self.width)
        x = self.action_in(z) + self.pos_embed
        c = None
        if self.fused_time:
            x = self.time_fuse(torch.cat([x, time[:, None].expand_as(x)], dim=-1))
        else:
            c = self.time_mlp(time)
        if self.state_token:
            x = torch.cat([self.state_in(cond.state)[:, None], x], dim=1)
        for block in self.blocks:
            x = block(x, context=cond.context, context_mask=cond.context_mask, cond=c)
        x = self.norm(x) if c is None else self.norm(x, c)[0]
        return x[:, 1:] if self.state_token else x


class ActionModule(nn.Module):
    """Base of every action module: `forward` is v_hat(z^tau, h_t) (with what the auxiliary
    losses need); `sampling_velocity` is what sampling integrates, the same unless a module
    steers it (ProgressVLA's guidance, from h_0^pool of the episode's first frame)."""

    def sampling_velocity(
        self, z: torch.Tensor, tau: torch.Tensor, cond: Conditioning, pooled_first: torch.Tensor | None
    ) -> ExpertOutput:
        return self(z, tau, cond)


class DenseExpert(ActionModule):
    """The single shared action expert of pi0 / pi05: v_theta = out_proj(f_shared(z, h))."""

    def __init__(self, variant: str, cfg: ModelConfig):
        super().__init__()
        self.trunk = ActionTrunk(variant, cfg)
        self.out_proj = nn.Linear(cfg.expert_width, ACTION_DIM)

    def forward(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditioning) -> ExpertOutput:
        return ExpertOutput(self.out_proj(self.trunk(z, tau, cond)))


class PhaseHead(nn.Module):
    """p^phase = Softmax(MLP_phase(r)); returns the 3 logits."""

    def __init__(self, dim_in: int, hidden: int, phases: int = 3):
        super().__init__()
        self.fc1 = nn.Linear(dim_in, hidden)
        self.fc2 = nn.Linear(hidden, phases)

    def forward(self, r: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(r)))

    @staticmethod
    def num_params(dim_in: int, hidden: int, phases: int = 3) -> int:
        return (dim_in + 1) * hidden + (hidden + 1) * phases


def phase_loss(phase_logits: torch.Tensor, phase: torch.Tensor) -> torch.Tensor:
    """L_phase = CE(Softmax(MLP_phase(r)), y), averaged over the batch."""
    return F.cross_entropy(phase_logits, phase)
