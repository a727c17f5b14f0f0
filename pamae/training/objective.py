"""Training objectives: pretraining (L_fm on single frames) and fine-tuning (adjacent pairs).

Fine-tuning stacks the pair's frames as [prev; cur] (2B rows) with the same noise eps and
flow time tau for both frames of a pair, so L_smooth compares pi_t and pi_{t-1} under equal
(eps, tau). The loss is L_fm plus the method kind's own terms (pamae.models.methods), each
computed and logged and entering the total with its scheduled weight, so a lambda of 0
removes it (the -R / -P ablations).
"""

from __future__ import annotations

import torch

from pamae.models.flow import flow_matching_loss, interpolate, sample_tau, target_velocity
from pamae.models.methods.base import ContextFn, PairBatch
from pamae.models.normalize import Normalizer
from pamae.models.vla import VLA


def draw_noise(
    batch: int, horizon: int, action_dim: int, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """eps ~ N(0, I) (B, H, 7) and tau ~ Beta(1.5, 1)*0.999+0.001 (B,), from one (CPU) generator.

    The training loop draws them for the whole batch, before the batch is split between
    data-parallel processes or moved to a GPU, so every process and device sees the same draw."""
    noise = torch.randn((batch, horizon, action_dim), generator=generator)
    return noise, sample_tau(batch, generator)


# the backbone's auxiliary heads (study variants): the logged term, the backbone's attribute (also
# the batch key of its targets), what it is taught
AUXILIARY_HEADS = (
    ("ground", "grounding", "to locate the named object"),
    ("point", "pointing", "to point at named things"),
)


LAYOUTS_TERM = "ground_layouts"  # the grounding loss on the --layouts frames


def auxiliary_term_names(model: VLA, with_layouts: bool = False) -> tuple[str, ...]:
    """The logged terms of the backbone's auxiliary heads, and of the layouts co-training where
    the run has it (losses.csv's extra columns)."""
    heads = tuple(term for term, name, _ in AUXILIARY_HEADS if getattr(model.backbone, name) is not None)
    return (*heads, LAYOUTS_TERM) if with_layouts else heads


def add_auxiliary_terms(
    model: VLA, context: torch.Tensor, mask: torch.Tensor, batch: dict, total: torch.Tensor, terms: dict
) -> torch.Tensor:
    """total + each auxiliary head's weighted loss (L_ground of a grounded backbone, L_point of a
    pointing one, none for the others), each logged in `terms`; a backbone without its targets in
    the batch is refused."""
    backbone = model.backbone
    for term, name, taught in AUXILIARY_HEADS:
        head = getattr(backbone, name)
        if head is None:
            continue
        if name not in batch:
            raise ValueError(
                f"backbone {model.method.backbone!r} is taught {taught}: give --env-state files written "
                f"by `pamae env-state` with the observation.{name}_target column"
            )
        terms[term] = head.batch_loss(backbone, context, mask, batch)
        total = total + getattr(backbone, f"{name}_weight") * terms[term]
    return total


def add_layouts_term(
    model: VLA, normalizer: Normalizer, batch: dict, total: torch.Tensor, terms: dict
) -> torch.Tensor:
    """total + the grounding loss on the batch's rendered first frames (--layouts: co-training, so
    the demos do not overwrite the binding the scenes teach), logged as LAYOUTS_TERM; a batch
    without layouts is returned as it is."""
    if "layouts" not in batch:
        return total
    layouts = batch["layouts"]
    state = normalizer.normalize("state", layouts["state"])
    context, mask = model.encode(layouts["images"], layouts["tokens"], state)
    terms[LAYOUTS_TERM] = model.backbone.grounding.loss(context, mask, layouts["grounding"])
    return total + model.backbone.grounding_weight * terms[LAYOUTS_TERM]


def pretrain_loss(
    model: VLA, batch: dict, normalizer: Normalizer, noise: torch.Tensor, tau: torch.Tensor
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_fm of backbone + dense expert, trained end to end; noise (B, H, 7) and tau (B,) from
    `draw_noise`."""
    state = normalizer.normalize("state", batch["state"])
    chunk = normalizer.normalize("action", batch["actions"])
    context, mask = model.encode(batch["images"], batch["tokens"], state, batch.get("env_state"))
    cond = model.condition(context, mask, state, batch["phi"])
    out = model.velocity(interpolate(chunk, noise, tau), tau, cond)
    fm = flow_matching_loss(out.velocity, target_velocity(chunk, noise), batch["action_mask"])
    terms = {"fm": fm}
    total = add_auxiliary_terms(model, context, mask, batch, fm, terms)
    return add_layouts_term(model, normalizer, batch, total, terms), terms


def finetune_loss(
    model: VLA,
    pair: dict,
    contexts: ContextFn,
    normalizer: Normalizer,
    weights: dict[str, float],
    noise: torch.Tensor,
    tau: torch.Tensor,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_fm + sum_k lambda_k L_k on a batch of B adjacent pairs, with the backbone context from
    `contexts` (a cache or the live frozen backbone); noise (B, H, 7) and tau (B,) from
    `draw_noise`, shared by the two frames of a pair."""
    prev, cur = pair["prev"], pair["cur"]
    frames = {key: torch.cat([prev[key], cur[key]]) for key in cur if key != "images"}
    b = prev["index"].shape[0]
    state = normalizer.normalize("state", frames["state"])
    chunk = normalizer.normalize("action", frames["actions"])
    context, mask = contexts(frames["index"])
    cond = model.condition(context, mask, state, frames["phi"])
    noise, tau = noise.repeat(2, 1, 1), tau.repeat(2)
    out = model.action(interpolate(chunk, noise, tau), tau, cond)
    terms = {"fm": flow_matching_loss(out.velocity, target_velocity(chunk, noise), frames["action_mask"])}
    method = model.method
    batch = PairBatch(frames, cond, chunk, b, contexts)
    terms.update(method.spec.aux_losses(model.action, method.params, out, batch))
    total = terms["fm"]
    for key, weight in weights.items():
        if weight != 0.0:
            total = total + weight * terms[key]
    total = add_auxiliary_terms(model, context, mask, frames, total, terms)
    return add_layouts_term(model, normalizer, pair, total, terms), terms
