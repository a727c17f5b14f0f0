"""The "VLM" backbone f_enc(o_t, l, s_t) -> context h_t (docs/design.md §7).

Per-camera CNN -> image patch tokens, word tokens of the instruction, and (pi05 only) the
robot state discretized into 256 bins, one token per state dimension, all in one prefix that
a transformer encoder mixes. Output: context tokens h_t (B, L, d) with a validity mask; the
pooled vector h_t^pool is their masked mean. pi0 keeps the state out of the prefix: it goes
to the action expert as a continuous token (action_expert.py). A privileged diagnostic variant adds
one last prefix token, a linear map of the simulator's object state (pamae.common.features.ENV_STATE_DIM
numbers, `PamaeTask.environment_state`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pamae.models.layers import Block, RMSNorm
from pamae.models.model_config import ENV_STATE_DIM, STATE_DIM, ModelConfig, variant_of
from pamae.models.normalize import discretize

NUM_CAMERAS = 2  # agentview, wrist


class ImageEncoder(nn.Module):
    """uint8 (B, S, S, 3) -> (B, grid^2, width): a stride-4 patch conv, stride-2 convs, pooling."""

    def __init__(self, channels: tuple[int, ...], grid: int, width: int):
        super().__init__()
        convs, c_in = [], 3
        for i, c_out in enumerate(channels):
            kernel, stride = (4, 4) if i == 0 else (3, 2)
            convs.append(nn.Conv2d(c_in, c_out, kernel, stride, padding=0 if i == 0 else 1))
            c_in = c_out
        self.convs = nn.ModuleList(convs)
        self.pool = nn.AdaptiveAvgPool2d(grid)
        self.proj = nn.Linear(c_in, width)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.permute(0, 3, 1, 2).float().div(127.5).sub(1.0)
        for conv in self.convs:
            x = F.gelu(conv(x))
        return self.proj(self.pool(x).flatten(2).transpose(1, 2))


def pool_context(context: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """h^pool = mean of the valid context tokens."""
    weights = mask.to(context.dtype).unsqueeze(-1)
    return (context * weights).sum(1) / weights.sum(1).clamp_min(1.0)


class Backbone(nn.Module):
    def __init__(self, variant: str, vocab_size: int, cfg: ModelConfig):
        super().__init__()
        self.variant = variant
        self.cfg = cfg
        d = cfg.width
        self.cameras = nn.ModuleList(
            ImageEncoder(cfg.image_channels, cfg.image_grid, d) for _ in range(NUM_CAMERAS)
        )
        self.word_embed = nn.Embedding(vocab_size, d)
        design = variant_of(variant)
        self.state_tokens = design.state_input == "tokens"
        self.privileged = design.privileged
        n_tokens = NUM_CAMERAS * cfg.image_grid**2 + cfg.max_tokens
        if self.state_tokens:
            # one table for the 256 bins, shared by the state dims (the slot embedding tells them apart)
            self.bin_embed = nn.Embedding(cfg.state_bins, d)
            n_tokens += STATE_DIM
        if self.privileged:
            self.env_state_in = nn.Linear(ENV_STATE_DIM, d)
            n_tokens += 1
        self.slot_embed = nn.Parameter(torch.randn(n_tokens, d) * 0.02)
        self.blocks = nn.ModuleList(Block(d, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.backbone_layers))
        self.norm = RMSNorm(d)

    @property
    def num_tokens(self) -> int:
        return self.slot_embed.shape[0]

    def forward(
        self,
        images: torch.Tensor,
        tokens: torch.Tensor,
        state: torch.Tensor,
        env_state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """images (B, 2, S, S, 3) uint8, tokens (B, max_tokens) long, state (B, STATE_DIM) normalized,
        env_state (B, ENV_STATE_DIM) raw (privileged variants only; ignored by the others).

        Returns h_t (B, L, d) and its mask (B, L), True where a token is real (not padding).
        """
        parts = [encoder(images[:, i]) for i, encoder in enumerate(self.cameras)]
        parts.append(self.word_embed(tokens))
        b = tokens.shape[0]
        on = {"dtype": torch.bool, "device": tokens.device}
        masks = [torch.ones(b, sum(p.shape[1] for p in parts[:-1]), **on), tokens != 0]
        if self.state_tokens:
            parts.append(self.bin_embed(discretize(state, self.cfg.state_bins)))
            masks.append(torch.ones(b, STATE_DIM, **on))
        if self.privileged:
            if env_state is None:
                raise ValueError(f"backbone {self.variant!r} needs the environment state (env_state)")
            parts.append(self.env_state_in(env_state.to(self.slot_embed.dtype))[:, None])
            masks.append(torch.ones(b, 1, **on))
        x = torch.cat(parts, dim=1) + self.slot_embed
        mask = torch.cat(masks, dim=1)
        for block in self.blocks:
            x = block(x, mask=mask)
        return self.norm(x), mask
