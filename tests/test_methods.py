"""The method kinds' registry: every configured method parses to its kind, and a new kind needs
nothing but its own module (here: one defined in the test) to build, fine-tune and sample."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch
from _methods import method_of
from _policy_data import TINY_MODEL
from torch import nn

import pamae.models.methods as methods
from pamae.common.config import DEFAULT_CONFIG, load_config
from pamae.models.action_expert import Conditioning, DenseExpert, ExpertOutput
from pamae.models.methods import KINDS, TERMS, MethodConfig, MethodKind, PairBatch
from pamae.models.normalize import Normalizer
from pamae.models.vla import VLA, load_pretrained
from pamae.training.objective import finetune_loss


def test_every_configured_method_has_a_kind_and_round_trips():
    config = load_config(DEFAULT_CONFIG)
    for name, entry in config["methods"].items():
        if entry["kind"] == "control":  # evaluation-only (pamae.common.controls)
            continue
        method = MethodConfig.from_config(config, name)
        assert method.spec is KINDS[entry["kind"]]
        assert MethodConfig.from_dict(method.to_dict()) == method


def test_the_logged_terms_are_fm_then_every_kinds_own():
    assert TERMS[0] == "fm" and set(TERMS[1:]) == {t for kind in KINDS.values() for t in kind.terms}
    assert len(TERMS) == len(set(TERMS))


def test_an_old_flat_checkpoint_dict_reads_as_its_kind():
    """Checkpoints of an older pamae recorded every kind's parameters in one flat dict."""
    flat = {**method_of("pamae").to_dict(), "guidance_scale": 0.0, "lambda_progress": 0.0}
    assert MethodConfig.from_dict({**flat, "kind": "dense"}).params == methods.NoParams()
    assert MethodConfig.from_dict(flat) == method_of("pamae")


@dataclass(frozen=True)
class ShrinkParams:
    lambda_shrink: float


class Shrink(MethodKind):
    """A made-up kind: the dense expert plus an L2 penalty on its velocity."""

    name = "shrink"
    Params = ShrinkParams
    terms = ("shrink",)

    def build(self, backbone: str, cfg, params: ShrinkParams) -> nn.Module:
        return DenseExpert(backbone, cfg)

    def loss_weights(self, params: ShrinkParams, step: int, total: int) -> dict[str, float]:
        return {"shrink": params.lambda_shrink}

    def aux_losses(self, action, params, out: ExpertOutput, batch: PairBatch) -> dict[str, torch.Tensor]:
        return {"shrink": out.velocity.pow(2).mean()}


def test_a_new_kind_is_one_module(monkeypatch):
    monkeypatch.setitem(KINDS, "shrink", Shrink())
    method = MethodConfig.build("pi0_shrink", "pi0", "shrink", {"lambda_shrink": 0.5})
    with pytest.raises(ValueError, match="methods.bad: parameters of kind 'shrink' are lambda_shrink"):
        MethodConfig.build("bad", "pi0", "shrink", {})
    torch.manual_seed(0)
    pretrained = VLA(MethodConfig.backbone_only("pi0"), TINY_MODEL, 10)
    model = VLA(method, TINY_MODEL, 10)
    load_pretrained(model, pretrained.state_dict(), torch.Generator().manual_seed(0))
    model.freeze_backbone()
    torch.testing.assert_close(model.action.out_proj.weight, pretrained.action.out_proj.weight)

    b, h, tokens = 3, TINY_MODEL.horizon, 5
    context = torch.randn(2 * b + 1, tokens, TINY_MODEL.width)
    mask = torch.ones(2 * b + 1, tokens, dtype=torch.bool)

    def frames(index):
        return {
            "index": index,
            "state": torch.randn(b, 11),
            "actions": torch.rand(b, h, 7) * 2 - 1,
            "action_mask": torch.ones(b, h, dtype=torch.bool),
            "phi": torch.rand(b, 4),
            "phase": torch.zeros(b, dtype=torch.long),
        }

    pair = {"prev": frames(torch.arange(b)), "cur": frames(torch.arange(b) + b)}
    rng = np.random.default_rng(0)
    normalizer = Normalizer.fit("zscore", rng.normal(size=(20, 11)), rng.uniform(-1, 1, (20, 7)))
    weights = method.loss_weights(0, 10)
    loss, terms = finetune_loss(
        model, pair, lambda i: (context[i], mask[i]), normalizer, weights, torch.randn(b, h, 7), torch.rand(b)
    )
    assert set(terms) == {"fm", "shrink"}
    torch.testing.assert_close(loss, terms["fm"] + 0.5 * terms["shrink"])
    cond = Conditioning(context[:b], mask[:b], torch.randn(b, 11), torch.rand(b, 4), context[:b].mean(1))
    chunk, _ = model.sample(cond, torch.randn(b, h, 7), TINY_MODEL.flow_steps)
    assert chunk.shape == (b, h, 7)
