"""The "VLM" backbone f_enc(o_t, l, s_t) -> context h_t (docs/design.md §7).

Per-camera CNN -> image patch tokens, word tokens of the instruction, and (pi05 only) the
robot state discretized into 256 bins, one token per state dimension, all in one prefix that
a transformer encoder mixes. Output: context tokens h_t (B, L, d) with a validity mask; the
pooled vector h_t^pool is their masked mean. pi0 keeps the state out of the prefix: it goes
to the action expert as a continuous token (action_expert.py). A privileged diagnostic variant adds
one last prefix token, a linear map of the simulator's object state (pamae.common.features.ENV_STATE_DIM
numbers, `PamaeTask.environment_state`). A grounded variant (pi0_grounded) carries a
`GroundingHead` that reads h_t and is trained to say where the instruction's object is: an
auxiliary objective that shapes h_t, unused at inference; a pointing variant (pi0_pointing) a
`PointingHead` that, given a thing's name, says where it is.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pamae.common.features import GROUNDING_DIM
from pamae.models.layers import MLP, Attention, Block, RMSNorm
from pamae.models.model_config import ENV_STATE_DIM, STATE_DIM, ModelConfig, grounding_weight_of, variant_of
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


class LocatingHead(nn.Module):
    """What the grounding and pointing heads share: a learned query attends over h_t and an MLP
    reads `dim` numbers of position from it, in standardized units; the buffers hold the training
    targets' mean and std, the std floored at 1 cm (a fixture's few-mm jitter is not worth a unit
    of loss)."""

    def __init__(self, width: int, heads: int, dim: int):
        super().__init__()
        self.query = nn.Parameter(torch.randn(1, 1, width) * 0.02)
        self.attend = Attention(width, heads)
        self.norm = RMSNorm(width)
        self.out = MLP(width, width, dim)
        self.register_buffer("target_mean", torch.zeros(dim))
        self.register_buffer("target_std", torch.ones(dim))

    def read(self, queries: torch.Tensor, context: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Standardized positions (B, Q, dim) for queries (B or 1, Q, width) over the context."""
        return self.out(self.norm(self.attend(queries, context, mask)))

    def standardized(self, target: torch.Tensor) -> torch.Tensor:
        return (target - self.target_mean) / self.target_std

    @torch.no_grad()
    def fit_points(self, points: torch.Tensor, floor: float = 0.01) -> None:
        """Mean and floored std per column of the training targets (M, dim)."""
        points = points.double()
        self.target_mean.copy_(points.mean(0))
        self.target_std.copy_(points.std(0, correction=0).clamp_min(floor))


class GroundingHead(LocatingHead):
    """Where the instruction's object is and where it goes (GROUNDING_DIM numbers), read off h_t
    by one learned query, as pointing is taught to a VLM."""

    def __init__(self, width: int, heads: int):
        super().__init__(width, heads, GROUNDING_DIM)

    def forward(self, context: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Standardized prediction (B, GROUNDING_DIM)."""
        return self.read(self.query.expand(context.shape[0], -1, -1), context, mask)[:, 0]

    def locate(self, context: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The prediction in metres (world frame)."""
        return self(context, mask) * self.target_std + self.target_mean

    def loss(self, context: torch.Tensor, mask: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Mean squared error in standardized units against the target in metres."""
        return F.mse_loss(self(context, mask), self.standardized(target))

    def batch_loss(
        self, backbone: nn.Module, context: torch.Tensor, mask: torch.Tensor, batch: dict
    ) -> torch.Tensor:
        """`loss` against the batch's "grounding" targets (the training objective's call)."""
        return self.loss(context, mask, batch["grounding"])

    def fit_standardization(self, targets: torch.Tensor) -> None:
        """From the training frames' targets (N, GROUNDING_DIM)."""
        if targets.ndim != 2 or targets.shape[1] != GROUNDING_DIM or targets.shape[0] == 0:
            raise ValueError(
                f"grounding targets must be (N, {GROUNDING_DIM}), N > 0; got {tuple(targets.shape)}"
            )
        self.fit_points(targets)


class PointingHead(LocatingHead):
    """Where the thing called NAME is, read off h_t: one query per name (the learned vector plus
    the mean word embedding of the name); positions standardized per axis."""

    def __init__(self, width: int, heads: int):
        super().__init__(width, heads, 3)

    def forward(self, context: torch.Tensor, mask: torch.Tensor, names: torch.Tensor) -> torch.Tensor:
        """names (B, P, width): the names' embeddings; standardized positions (B, P, 3)."""
        return self.read(self.query + names, context, mask)

    def loss(
        self,
        context: torch.Tensor,
        mask: torch.Tensor,
        names: torch.Tensor,
        valid: torch.Tensor,
        target: torch.Tensor,
    ) -> torch.Tensor:
        """Mean squared error over the valid (frame, name) pairs, in standardized units; target in metres."""
        error = (self(context, mask, names) - self.standardized(target)).pow(2).mean(-1)
        return (error * valid).sum() / valid.sum().clamp_min(1)

    def batch_loss(
        self, backbone: nn.Module, context: torch.Tensor, mask: torch.Tensor, batch: dict
    ) -> torch.Tensor:
        """`loss` against the batch's "pointing" targets, the names embedded by `backbone`."""
        names, valid = backbone.name_embeddings(batch["pointing_tokens"])
        return self.loss(context, mask, names, valid.to(context.dtype), batch["pointing"])

    def fit_standardization(self, targets: torch.Tensor, valid: torch.Tensor) -> None:
        """From the valid positions of the training frames' targets (N, P, 3)."""
        points = targets[valid.bool()]
        if len(points) == 0:
            raise ValueError("no pointing targets to fit: the stores name nothing to point at")
        self.fit_points(points)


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
        self.grounding_weight = grounding_weight_of(design, cfg)
        self.grounding = GroundingHead(d, cfg.heads) if self.grounding_weight > 0 else None
        self.pointing_weight = design.pointing_weight
        self.pointing = PointingHead(d, cfg.heads) if design.pointing_weight > 0 else None

    def name_embeddings(self, names: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Word ids of P names per row (B, P, T) -> their mean word embeddings (B, P, d) and
        which names are real (B, P): a name of padding ids only is none."""
        words = (names != 0).to(self.slot_embed.dtype).unsqueeze(-1)
        embedded = (self.word_embed(names) * words).sum(2) / words.sum(2).clamp_min(1.0)
        return embedded, (names != 0).any(-1)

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
