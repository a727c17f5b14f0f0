"""Transformer pieces shared by the backbone and the action experts.

Pre-norm blocks with RMSNorm. A block can be conditioned on a vector c (pi05's flow time)
through adaRMSNorm: norm(x) * (1 + scale(c)) + shift(c) with a gated residual x + gate(c) * f,
scale/shift/gate zero-initialized (openpi's pi05; DiT's adaLN-Zero), so that at init the norm
is the plain RMSNorm.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class RMSNorm(nn.Module):
    """x / rms(x) * w, with w initialized to ones."""

    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


class AdaRMSNorm(nn.Module):
    """RMSNorm modulated by a condition c: returns (normed * (1 + scale) + shift, gate).

    The modulation Linear is zero-initialized: at init scale = shift = gate = 0, so the
    normalized output equals the plain RMSNorm and a gated residual adds nothing.
    """

    def __init__(self, dim: int, cond_dim: int, eps: float = 1e-6):
        super().__init__()
        self.norm = RMSNorm(dim, eps)
        self.modulation = nn.Linear(cond_dim, 3 * dim)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        scale, shift, gate = self.modulation(cond).unsqueeze(1).chunk(3, dim=-1)
        return self.norm(x) * (1.0 + scale) + shift, gate


class MLP(nn.Module):
    """Linear -> GELU -> Linear."""

    def __init__(self, dim_in: int, hidden: int, dim_out: int):
        super().__init__()
        self.fc1 = nn.Linear(dim_in, hidden)
        self.fc2 = nn.Linear(hidden, dim_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class Attention(nn.Module):
    """Multi-head attention; keys/values from `source` (cross) or from x itself (self)."""

    def __init__(self, dim: int, heads: int, source_dim: int | None = None):
        super().__init__()
        if dim % heads:
            raise ValueError(f"width {dim} is not divisible by {heads} heads")
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(source_dim or dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(
        self, x: torch.Tensor, source: torch.Tensor | None = None, key_mask: torch.Tensor | None = None
    ):
        """key_mask (B, L) is True for keys that may be attended to (False = padding)."""
        source = x if source is None else source
        b, n, d = x.shape
        q = self.q(x).view(b, n, self.heads, -1).transpose(1, 2)
        k, v = self.kv(source).view(b, source.shape[1], 2, self.heads, -1).permute(2, 0, 3, 1, 4)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.out(y.transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    """Pre-norm block: self-attention, optional cross-attention to a context, MLP.

    With `cond_dim` set, every norm is an AdaRMSNorm on the condition and each residual is
    gated (pi05's time conditioning); otherwise plain RMSNorm and ungated residuals (pi0).
    """

    def __init__(
        self,
        dim: int,
        heads: int,
        mlp_ratio: int,
        context_dim: int | None = None,
        cond_dim: int | None = None,
    ):
        super().__init__()
        self.conditioned = cond_dim is not None
        n_norms = 3 if context_dim is not None else 2
        if self.conditioned:
            self.norms = nn.ModuleList(AdaRMSNorm(dim, cond_dim) for _ in range(n_norms))
        else:
            self.norms = nn.ModuleList(RMSNorm(dim) for _ in range(n_norms))
        self.self_attn = Attention(dim, heads)
        self.cross_attn = Attention(dim, heads, source_dim=context_dim) if context_dim is not None else None
        self.mlp = MLP(dim, mlp_ratio * dim, dim)

    def _residual(self, i: int, x: torch.Tensor, cond: torch.Tensor | None, fn) -> torch.Tensor:
        if self.conditioned:
            normed, gate = self.norms[i](x, cond)
            return x + gate * fn(normed)
        return x + fn(self.norms[i](x))

    def forward(
        self,
        x: torch.Tensor,
        mask: torch.Tensor | None = None,
        context: torch.Tensor | None = None,
        context_mask: torch.Tensor | None = None,
        cond: torch.Tensor | None = None,
    ) -> torch.Tensor:
        x = self._residual(0, x, cond, lambda h: self.self_attn(h, key_mask=mask))
        if self.cross_attn is not None:
            x = self._residual(1, x, cond, lambda h: self.cross_attn(h, context, key_mask=context_mask))
        return self._residual(len(self.norms) - 1, x, cond, self.mlp)
