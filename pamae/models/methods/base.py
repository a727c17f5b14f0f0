"""What a method kind is: the one interface the rest of the code talks to (docs/design.md §7-8).

A kind (dense, labeled, progress, pamae: one module each, registered in `methods/__init__.py`)
owns everything that makes its methods differ:

    Params          its hyper-parameters, a dataclass whose fields are read from config.yaml
                    (no defaults here: the config says every value); each field declares the
                    JSON Schema of its values (`param`), which pamae.models.schema writes into
                    the config schema
    build           its action module, which replaces the dense expert after pretraining
    init_from_dense how that module starts from the pretrained dense expert
    new_heads       the module's parameters pretraining does not have (trained at head_lr)
    terms           the auxiliary losses it adds to L_fm, computed by `aux_losses` on a
                    fine-tuning batch, weighted by `loss_weights` at each step
    keeps_first_context / differentiates_at_sampling   what inference must do for it

The fine-tuning loss is L_fm + sum_k lambda_k(step) L_k over the kind's terms
(pamae.training.objective); the evaluation and the report need nothing else from a kind.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import torch
from torch import nn

from pamae.models.action_expert import Conditioning, ExpertOutput
from pamae.models.model_config import ModelConfig

# the config schema's shared value types ($defs of workflow/schemas/config.schema.yaml)
WEIGHT = {"$ref": "#/$defs/weight"}  # a loss weight or scale, >= 0
FRACTION = {"$ref": "#/$defs/fraction"}  # a share of the fine-tuning steps, in [0, 1]


def param(schema: dict) -> Any:
    """A field of a kind's Params: no default (config.yaml gives every value) and the JSON
    Schema its values must pass (python -m pamae.models.schema writes it into the schema file)."""
    return field(metadata={"schema": schema})


ContextFn = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


@dataclass
class PairBatch:
    """A fine-tuning batch as the auxiliary losses see it: B adjacent pairs of frames stacked
    [prev; cur] (2B rows: rows :B are the frames t - 1, rows B: the frames t)."""

    frames: dict[str, torch.Tensor]  # the dataset's fields, 2B rows
    cond: Conditioning  # what the action module conditioned on
    chunk: torch.Tensor  # the normalized target chunk (2B, H, 7)
    pairs: int  # B
    contexts: ContextFn  # backbone context (h, mask) of global frame indices (cache or live)


class MethodKind:
    """Base of the kinds; the defaults are the dense expert's (no terms, nothing new)."""

    name: ClassVar[str]
    Params: ClassVar[type]
    terms: ClassVar[tuple[str, ...]] = ()
    new_heads: ClassVar[tuple[str, ...]] = ()
    keeps_first_context: ClassVar[bool] = False  # inference remembers h_0^pool of the t = 0 frame
    differentiates_at_sampling: ClassVar[bool] = False  # sampling needs autograd (guidance)

    def check(self, params: Any) -> None:
        """Raise ValueError when the parameters do not fit together (beyond the schema's checks)."""

    def build(self, backbone: str, cfg: ModelConfig, params: Any) -> nn.Module:
        raise NotImplementedError

    def init_from_dense(
        self, action: nn.Module, dense: dict[str, torch.Tensor], params: Any, generator: torch.Generator
    ) -> None:
        """Load the pretrained dense expert's weights; the new heads keep their own init."""
        missing, unexpected = action.load_state_dict(dense, strict=False)
        bad = [k for k in missing if not k.startswith(self.new_heads)] + list(unexpected)
        if bad:
            raise ValueError(f"pretrained checkpoint does not match the {self.name} expert: keys {bad[:5]}")

    def loss_weights(self, params: Any, step: int, total: int) -> dict[str, float]:
        """lambda of each auxiliary term at `step` (0-based) of `total` fine-tuning steps."""
        return {}

    def aux_losses(
        self, action: nn.Module, params: Any, out: ExpertOutput, batch: PairBatch
    ) -> dict[str, torch.Tensor]:
        """Each auxiliary term on the batch (all of `terms`, whatever their weight, for the log)."""
        return {}


@dataclass(frozen=True)
class NoParams:
    """A kind without hyper-parameters."""
