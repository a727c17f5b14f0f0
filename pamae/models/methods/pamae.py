"""PAMAE: the phase-aware sparse mixture-of-experts action expert (paper Sec. III-B/III-C).

    q^tau      = f_shared(z^tau, h_t)                      shared trunk (the dense expert's)
    e_i^tau    = f_i^expert(q^tau),  i = 1..M               per-token MLP heads -> velocity
    r^tau      = [P h_t^pool, phi_t, tau]                   routing feature
    pi^tau     = Softmax(W r^tau)                           router
    pi~^tau    = top-k(pi^tau), renormalized                sparse weights
    v_hat^tau  = sum_i pi~_i e_i^tau                        only the k selected experts run
    p^phase    = Softmax(MLP_phase(r^tau))                  phase head (training only)

Losses (one function each): L_phase = CE(p^phase, y), L_route = KL(pi || p^(y)),
L_smooth = ||pi_t - pi_{t-1}||^2 over adjacent frames, L_lb = KL(mean_batch pi || u);
L_fm lives in flow.py. Phase priors p^(y): one primary expert per phase, prior_primary (0.6)
on expert 2y, prior_secondary (0.3) on 2y + 1, the other M - 2 share the rest (docs/design.md §7;
equal mass on the pair made the dominant expert a coin flip between 2y and 2y + 1).
phi reaches r already standardized with the training-set mean and std (VLA.condition).

Diagnostics: `forced_experts` replaces the top-k by a fixed expert set (does a phase's chunk
fit worse with another phase's experts?); `expert_divergence` measures how different the
experts' velocities are.

Choice the paper leaves open: h_t enters r through a trainable projection P of its pooled
vector, so L_phase shapes the feature the router reads ("retain explicit phase information")
even where the backbone is frozen (a diagnostic); in full fine-tuning L_phase and L_route also
reach the backbone through h_t^pool.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from pamae.common.features import PHI_DIM
from pamae.models.action_expert import (
    ActionModule,
    ActionTrunk,
    Conditioning,
    DenseExpert,
    ExpertOutput,
    PhaseHead,
    phase_loss,
)
from pamae.models.methods.base import FRACTION, WEIGHT, MethodKind, PairBatch, param
from pamae.models.methods.schedule import stage2_factor
from pamae.models.model_config import ACTION_DIM, NUM_PHASES, ModelConfig


class ExpertHead(nn.Module):
    """f_i^expert(q) = W_i q + b_i + MLP_i(q): upcycled from the dense output projection.

    W_i, b_i start as copies of the dense projection plus small noise; the residual MLP's last
    layer starts at zero, so each expert initially predicts (almost) the dense velocity. W_i and
    the MLP's first layer share one Linear (rows 0..6 are W_i): one matmul instead of two.
    """

    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.inp = nn.Linear(width, ACTION_DIM + hidden)  # [W_i; first MLP layer]
        self.out = nn.Linear(hidden, ACTION_DIM)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        y = self.inp(q)
        return y[..., :ACTION_DIM] + self.out(F.silu(y[..., ACTION_DIM:]))

    @torch.no_grad()
    def copy_projection(self, weight: torch.Tensor, bias: torch.Tensor) -> None:
        self.inp.weight[:ACTION_DIM] = weight
        self.inp.bias[:ACTION_DIM] = bias

    @staticmethod
    def num_params(width: int, hidden: int) -> int:
        return (width + 1) * (ACTION_DIM + hidden) + (hidden + 1) * ACTION_DIM


class Router(nn.Module):
    """pi = Softmax(W r), r = [P h^pool, phi, tau]."""

    def __init__(self, context_dim: int, feature_dim: int, experts: int):
        super().__init__()
        self.feature = nn.Linear(context_dim, feature_dim)  # P
        self.gate = nn.Linear(feature_dim + PHI_DIM + 1, experts)  # W
        nn.init.normal_(self.gate.weight, std=0.01)
        nn.init.zeros_(self.gate.bias)

    def routing_feature(self, pooled: torch.Tensor, phi: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.feature(pooled), phi, tau[:, None]], dim=-1)

    def forward(self, r: torch.Tensor) -> torch.Tensor:
        # W r as a product and a sum over features, not a matmul: CPU matmul kernels round a
        # row differently by its position in the batch for this narrow layer (M logits), and
        # evaluation batches trials that must not depend on their neighbours (pamae.evaluation.eval).
        logits = (r[:, None, :] * self.gate.weight).sum(-1) + self.gate.bias
        return torch.softmax(logits, dim=-1)

    @staticmethod
    def num_params(context_dim: int, feature_dim: int, experts: int) -> int:
        return (context_dim + 1) * feature_dim + (feature_dim + PHI_DIM + 2) * experts


def top_k_routing(pi: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """pi~: keep the k largest pi_i, renormalize them to sum to 1, zero the rest.

    Returns (pi~ (B, M), selected ids (B, k)); gradients flow to pi through the kept entries.
    """
    values, ids = pi.topk(k, dim=-1)
    sparse = torch.zeros_like(pi).scatter(-1, ids, values / values.sum(-1, keepdim=True))
    return sparse, ids


def forced_routing(pi: torch.Tensor, experts: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """The diagnostic replacement of top-k: pi~ = pi renormalized over the given experts (same ids
    for every row), zeros elsewhere. Returns (pi~ (B, M), ids (B, len(experts)))."""
    ids = torch.tensor(experts, dtype=torch.long, device=pi.device).expand(pi.shape[0], -1)
    values = pi.gather(-1, ids)
    sparse = torch.zeros_like(pi).scatter(-1, ids, values / values.sum(-1, keepdim=True))
    return sparse, ids


def combine_experts(
    experts: nn.ModuleList, q: torch.Tensor, pi_sparse: torch.Tensor, ids: torch.Tensor, sparse: bool = True
) -> torch.Tensor:
    """v_hat = sum_i pi~_i e_i(q). Sparse dispatch runs expert i only on the rows that selected it
    (and never runs an expert no row selected); `sparse=False` runs every expert on every row
    (same result; the benchmark's baseline)."""
    if not sparse:
        return sum(pi_sparse[:, i, None, None] * expert(q) for i, expert in enumerate(experts))
    if q.shape[0] == 1:  # batch 1 (inference): just the k selected experts, no gather/scatter
        return sum(pi_sparse[0, i] * experts[i](q) for i in ids[0].tolist())
    out = q.new_zeros(*q.shape[:-1], ACTION_DIM)
    for i in sorted(set(ids.flatten().tolist())):
        rows = (ids == i).any(-1).nonzero(as_tuple=True)[0]
        out = out.index_add(0, rows, pi_sparse[rows, i, None, None] * experts[i](q[rows]))
    return out


def expert_hidden_size(
    trunk_params: int, dense_head_params: int, width: int, context_dim: int, experts: int, ratio: float
) -> int:
    """Residual-MLP width that makes the PAMAE action module ~`ratio` x the dense one.

    dense = trunk + out_proj; PAMAE = trunk + M experts + router + phase head, all linear in
    the hidden width, so solve for it (at least 1).
    """
    target = ratio * (trunk_params + dense_head_params)
    fixed = (
        trunk_params
        + Router.num_params(context_dim, width, experts)
        + PhaseHead.num_params(width + PHI_DIM + 1, width)
    )
    per_hidden = experts * (ExpertHead.num_params(width, 1) - ExpertHead.num_params(width, 0))
    base = experts * ExpertHead.num_params(width, 0)
    return max(1, round((target - fixed - base) / per_hidden))


class PamaeExpert(ActionModule):
    def __init__(self, variant: str, cfg: ModelConfig, experts: int, top_k: int, param_ratio: float):
        super().__init__()
        if not 1 <= top_k <= experts:
            raise ValueError(f"top_k must be in [1, experts={experts}], got {top_k}")
        w = cfg.expert_width
        self.cfg = cfg
        self.top_k = top_k
        self.sparse_dispatch = True
        # diagnostic: when set, these expert ids replace the top-k selection (see force_experts)
        self.forced_experts: tuple[int, ...] | None = None
        self.trunk = ActionTrunk(variant, cfg)
        trunk_params = sum(p.numel() for p in self.trunk.parameters())
        self.hidden = expert_hidden_size(
            trunk_params, (w + 1) * ACTION_DIM, w, cfg.width, experts, param_ratio
        )
        self.experts = nn.ModuleList(ExpertHead(w, self.hidden) for _ in range(experts))
        self.router = Router(cfg.width, w, experts)
        self.phase_head = PhaseHead(w + PHI_DIM + 1, w)

    @torch.no_grad()
    def upcycle(self, dense: DenseExpert, noise: float, generator: torch.Generator) -> None:
        """Start from a pretrained dense expert: copy its trunk, copy its output projection into
        every expert with relative noise `noise` (std of the copied weight times `noise`)."""
        self.trunk.load_state_dict(dense.trunk.state_dict())
        w, b = dense.out_proj.weight, dense.out_proj.bias
        scale = noise * float(w.std())
        for expert in self.experts:
            expert.copy_projection(
                w + scale * torch.randn(w.shape, generator=generator),
                b + scale * torch.randn(b.shape, generator=generator),
            )

    def force_experts(self, ids: list[int] | tuple[int, ...] | None) -> None:
        """Route every row to these experts (router weights renormalized over them) instead of the
        top-k; None restores top-k routing. A diagnostic: the training objective never sets it."""
        if ids is None:
            self.forced_experts = None
            return
        ids = tuple(int(i) for i in ids)
        experts = len(self.experts)
        if not ids or len(set(ids)) != len(ids) or not all(0 <= i < experts for i in ids):
            raise ValueError(f"forced experts must be distinct ids in [0, {experts - 1}], got {list(ids)}")
        self.forced_experts = ids

    def forward(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditioning) -> ExpertOutput:
        q = self.trunk(z, tau, cond)
        r = self.router.routing_feature(cond.pooled, cond.phi, tau)  # phi already standardized
        pi = self.router(r)
        if self.forced_experts is None:
            pi_sparse, ids = top_k_routing(pi, self.top_k)
        else:
            pi_sparse, ids = forced_routing(pi, self.forced_experts)
        velocity = combine_experts(self.experts, q, pi_sparse, ids, sparse=self.sparse_dispatch)
        phase_logits = self.phase_head(r) if self.training else None  # training-only head
        return ExpertOutput(velocity, pi=pi, pi_sparse=pi_sparse, topk=ids, phase_logits=phase_logits)


# ----- priors and auxiliary losses (Sec. III-C) -------------------------------------------------


def check_prior_masses(experts: int, primary: float, secondary: float) -> None:
    """The phase priors p^(y) (pamae.phase_priors) fit: M >= 6, 0 < secondary < primary,
    primary + secondary < 1, and the share (1 - primary - secondary) / (M - 2) of every other
    expert below primary, so that expert m y is the unique argmax of row y."""
    if experts < 2 * NUM_PHASES:
        raise ValueError(
            f"phase priors need at least {2 * NUM_PHASES} experts (a primary and a secondary per phase), "
            f"got experts={experts}"
        )
    rest = (1.0 - primary - secondary) / (experts - 2)
    if not (0.0 < secondary < primary and primary + secondary < 1.0 and rest < primary):
        raise ValueError(
            f"phase prior masses do not fit: prior_primary={primary}, prior_secondary={secondary} "
            f"with experts={experts} (need 0 < prior_secondary < prior_primary, "
            f"prior_primary + prior_secondary < 1, and the other experts' share {rest:.4g} < prior_primary)"
        )


def phase_priors(experts: int, primary: float, secondary: float) -> torch.Tensor:
    """p^(y) for y = 0, 1, 2 as rows of a (3, M) matrix: one primary expert per phase.

    With m = M // 3 (M = 6: m = 2), row y puts `primary` on expert m y, `secondary` on m y + 1
    and shares 1 - primary - secondary equally among the other M - 2 experts, so expert m y is
    the unique argmax of row y. ValueError when M < 6 or the masses do not fit.
    """
    check_prior_masses(experts, primary, secondary)
    m = experts // NUM_PHASES
    priors = torch.full((NUM_PHASES, experts), (1.0 - primary - secondary) / (experts - 2))
    for y in range(NUM_PHASES):
        priors[y, m * y] = primary
        priors[y, m * y + 1] = secondary
    return priors


def route_loss(pi: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_route = KL(pi || p^(y)) = sum_i pi_i log(pi_i / p_i), on the full softmax, batch mean."""
    return (pi * (pi.clamp_min(1e-12).log() - target.log())).sum(-1).mean()


def smooth_loss(pi_t: torch.Tensor, pi_prev: torch.Tensor) -> torch.Tensor:
    """L_smooth = ||pi_t - pi_{t-1}||_2^2 for adjacent frames of one episode, mean over pairs."""
    return (pi_t - pi_prev).pow(2).sum(-1).mean()


def load_balance_loss(pi: torch.Tensor) -> torch.Tensor:
    """L_lb = KL(pi_bar || u), pi_bar = batch mean of pi, u uniform = sum_i pi_bar_i log(M pi_bar_i)."""
    pi_bar = pi.mean(0)
    return (pi_bar * (pi_bar.clamp_min(1e-12).log() + math.log(pi.shape[-1]))).sum()


# ----- the method kind ---------------------------------------------------------------------------


@dataclass(frozen=True)
class PamaeParams:
    experts: int = param({"type": "integer", "minimum": 3})  # M
    top_k: int = param({"type": "integer", "minimum": 1})  # k
    # action module size / the dense expert's (paper: 450M / 300M)
    param_ratio: float = param({"type": "number", "exclusiveMinimum": 1})
    upcycle_noise: float = param(WEIGHT)  # relative noise on the upcycled expert projections
    # p^(y) on expert m y (one primary expert per phase), and on expert m y + 1; the other M - 2
    # share the rest. prior_primary + prior_secondary < 1 and top_k <= experts (JSON Schema cannot
    # compare two keys): pamae.common.config.cross_field_problems checks them
    prior_primary: float = param({"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 1})
    prior_secondary: float = param({"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 1})
    stage1_fraction: float = param(FRACTION)
    anneal_fraction: float = param(FRACTION)
    anneal_to: float = param(FRACTION)
    lambda_b1: float = param(WEIGHT)  # Stage 1: L_fm + lambda_b1 L_lb
    lambda_phase: float = param(WEIGHT)
    lambda_route: float = param(WEIGHT)
    lambda_smooth: float = param(WEIGHT)
    lambda_lb: float = param(WEIGHT)


class Pamae(MethodKind):
    name = "pamae"
    Params = PamaeParams
    terms = ("phase", "route", "smooth", "lb")
    new_heads = ("router.", "phase_head.")

    def check(self, params: PamaeParams) -> None:
        check_prior_masses(params.experts, params.prior_primary, params.prior_secondary)

    def build(self, backbone: str, cfg: ModelConfig, params: PamaeParams) -> nn.Module:
        return PamaeExpert(backbone, cfg, params.experts, params.top_k, params.param_ratio)

    def init_from_dense(
        self,
        action: nn.Module,
        dense: dict[str, torch.Tensor],
        params: PamaeParams,
        generator: torch.Generator,
    ) -> None:
        """Upcycle: the trunk copied, the output projection copied into every expert with noise."""
        expert = DenseExpert(action.trunk.variant, action.cfg)
        expert.load_state_dict(dense)
        action.upcycle(expert, params.upcycle_noise, generator)

    def loss_weights(self, params: PamaeParams, step: int, total: int) -> dict[str, float]:
        factor = stage2_factor(step, total, params.stage1_fraction, params.anneal_fraction, params.anneal_to)
        if factor is None:
            return {"phase": 0.0, "route": 0.0, "smooth": 0.0, "lb": params.lambda_b1}
        return {
            "phase": params.lambda_phase * factor,
            "route": params.lambda_route * factor,
            "smooth": params.lambda_smooth,
            "lb": params.lambda_lb * factor,
        }

    def aux_losses(
        self, action: nn.Module, params: PamaeParams, out: ExpertOutput, batch: PairBatch
    ) -> dict[str, torch.Tensor]:
        phase = batch.frames["phase"]
        priors = phase_priors(params.experts, params.prior_primary, params.prior_secondary).to(out.pi.device)
        return {
            "phase": phase_loss(out.phase_logits, phase),
            "route": route_loss(out.pi, priors[phase]),
            "smooth": smooth_loss(out.pi[batch.pairs :], out.pi[: batch.pairs]),
            "lb": load_balance_loss(out.pi),
        }


# ----- diagnostics ------------------------------------------------------------------------------


@torch.no_grad()
def expert_divergence(
    action_module: PamaeExpert, z: torch.Tensor, tau: torch.Tensor, cond: Conditioning
) -> float:
    """How different the experts are: the mean over rows and expert pairs i < j of
    ||e_i(q) - e_j(q)||_2, divided by the mean over rows and experts of ||e_i(q)||_2, with
    q = f_shared(z^tau, h_t) and the norm over the whole (H, 7) chunk. 0 for identical experts.
    """
    q = action_module.trunk(z, tau, cond)
    e = torch.stack([expert(q).flatten(1) for expert in action_module.experts], dim=1)  # (B, M, H*7)
    m = e.shape[1]
    if m < 2:
        return 0.0
    i, j = torch.triu_indices(m, m, offset=1)
    mean_gap = (e[:, i] - e[:, j]).norm(dim=-1).mean()  # exact differences, not cdist's matmul form
    scale = e.norm(dim=-1).mean()
    return float(mean_gap / scale.clamp_min(1e-12))
