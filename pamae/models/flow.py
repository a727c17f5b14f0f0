"""Flow matching for action chunks (paper Sec. III-A, docs/design.md §6).

The paper writes z^tau = tau * a + (1 - tau) * eps with target u* = eps - a and integrates
from tau = 0; those signs disagree (that path's velocity is a - eps). We use openpi's
self-consistent convention instead:

    x^tau = tau * eps + (1 - tau) * a          (tau = 1 is pure noise, tau = 0 the clean chunk)
    u*    = dx^tau / dtau = eps - a            (the paper's target)
    tau   ~ Beta(1.5, 1) * 0.999 + 0.001       (more weight on noisy times)
    sampling: x <- x + dt * v(x, tau), dt = -1/N, from tau = 1 down to 0.

The router of PAMAE sees this tau.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch


def interpolate(actions: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """x^tau = tau * eps + (1 - tau) * a; tau has one value per chunk (B,)."""
    t = tau.reshape(-1, *([1] * (actions.dim() - 1)))
    return t * noise + (1.0 - t) * actions


def target_velocity(actions: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """u*(x^tau | a) = eps - a, constant along the straight path."""
    return noise - actions


def sample_tau(batch: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """tau ~ Beta(1.5, 1) * 0.999 + 0.001, drawn from an explicit generator.

    Beta(1.5, 1) has CDF x^1.5, so inverse-CDF sampling u^(1/1.5) needs only a uniform draw,
    which keeps the draw reproducible through `generator`.
    """
    u = torch.rand(batch, generator=generator)
    return u.pow(1.0 / 1.5) * 0.999 + 0.001


def predicted_clean(x: torch.Tensor, velocity: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """a_hat = x^tau - tau * v: the clean chunk implied by a velocity at time tau."""
    return x - tau.reshape(-1, *([1] * (x.dim() - 1))) * velocity


VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def sample(velocity_fn: VelocityFn, noise: torch.Tensor, num_steps: int) -> torch.Tensor:
    """Euler integration from tau = 1 (noise) to tau = 0 with dt = -1/N.

    `velocity_fn(x, tau)` gets tau as a (B,) tensor. With the oracle v = eps - a the result is
    exactly a for any N, because the path is straight.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    dt = -1.0 / num_steps
    x = noise
    for step in range(num_steps):
        tau = torch.full((noise.shape[0],), 1.0 + step * dt, dtype=noise.dtype, device=noise.device)
        x = x + dt * velocity_fn(x, tau)
    return x


def flow_matching_loss(
    velocity: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """L_fm = E ||v_hat - (eps - a)||^2, as openpi: the mean squared error per action element,
    averaged over valid chunk steps (mask (B, H) drops steps padded past the episode end)."""
    per_step = (velocity - target).pow(2).mean(-1)
    if mask is None:
        return per_step.mean()
    mask = mask.to(per_step.dtype)
    return (per_step * mask).sum() / mask.sum().clamp_min(1.0)


def sincos_embedding(
    tau: torch.Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0
) -> torch.Tensor:
    """Sine-cosine features of the flow time (openpi's periods), (B,) -> (B, dim)."""
    if dim % 2:
        raise ValueError(f"time embedding width must be even, got {dim}")
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=tau.dtype, device=tau.device)
    period = min_period * (max_period / min_period) ** fraction
    angle = tau[:, None] / period[None, :] * 2.0 * math.pi
    return torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1)
