"""Each loss of Sec. III-C and the two-stage schedule on cases computed by hand."""

import math

import pytest
import torch
from _methods import method_of

from pamae.models.methods import MethodConfig
from pamae.models.methods.pamae import (
    load_balance_loss,
    phase_loss,
    phase_priors,
    route_loss,
    smooth_loss,
    top_k_routing,
)
from pamae.models.methods.progress import forward_model_loss, progress_loss
from pamae.models.methods.schedule import anneal_factor
from pamae.reporting.metrics import phase_conditioned_dominance_purity


def test_phase_priors_for_six_experts():
    p = phase_priors(6, 0.6, 0.3)
    assert p.shape == (3, 6)
    torch.testing.assert_close(p.sum(1), torch.ones(3))
    torch.testing.assert_close(p[0], torch.tensor([0.6, 0.3, 0.025, 0.025, 0.025, 0.025]))
    torch.testing.assert_close(p[2], torch.tensor([0.025, 0.025, 0.025, 0.025, 0.6, 0.3]))
    assert p.argmax(1).tolist() == [0, 2, 4]  # one primary expert per phase: 2y
    p9 = phase_priors(9, 0.5, 0.2)  # m = M // 3 = 3: experts 3y, 3y + 1
    assert p9[1, 3].item() == pytest.approx(0.5) and p9[1, 4].item() == pytest.approx(0.2)
    assert p9[1, 5].item() == pytest.approx(0.3 / 7)
    torch.testing.assert_close(p9.sum(1), torch.ones(3))


@pytest.mark.parametrize(
    "experts, primary, secondary, match",
    [
        (5, 0.6, 0.3, "at least 6 experts"),
        (3, 0.6, 0.3, "experts=3"),
        (6, 0.8, 0.3, "0.8.*0.3"),
        (6, 0.3, 0.6, "prior_secondary=0.6"),
        (6, 0.6, 0.0, "do not fit"),
        (6, 0.1, 0.05, "share"),
    ],
)
def test_phase_priors_reject_masses_that_do_not_fit(experts, primary, secondary, match):
    with pytest.raises(ValueError, match=match):
        phase_priors(experts, primary, secondary)


def test_pamae_method_config_checks_the_prior_masses():
    with pytest.raises(ValueError, match="methods.bad: .*prior_primary=0.8"):
        method_of("pamae", name="bad", prior_primary=0.8, prior_secondary=0.3)


def test_a_method_takes_exactly_its_kinds_parameters():
    with pytest.raises(ValueError, match="methods.d: parameters of kind 'dense' are none; unknown experts"):
        method_of("dense", name="d", experts=2)  # only PAMAE has experts
    with pytest.raises(ValueError, match="methods.l: .*missing lambda_phase"):
        MethodConfig.build(
            "l", "pi0", "labeled", {"stage1_fraction": 0.2, "anneal_fraction": 0.3, "anneal_to": 0.1}
        )
    with pytest.raises(ValueError, match="methods.x.kind: unknown method kind 'moe'"):
        MethodConfig.build("x", "pi0", "moe", {})


def test_a_router_that_outputs_the_priors_has_pcp_one():
    """The dominant expert, as eval takes it (argmax of the renormalized top-k weights pi~), of a
    router with pi = p^(y) is expert 2y for every chunk of phase y, so PCP = 1 (the old equal-mass
    pair tied and capped PCP near 50%)."""
    priors = phase_priors(6, 0.6, 0.3)
    phases = torch.tensor([0, 0, 1, 2, 1, 1, 0, 2, 2, 2])
    pi_sparse, _ = top_k_routing(priors[phases], 3)
    dominant = pi_sparse.argmax(-1)
    assert dominant.tolist() == (2 * phases).tolist()
    assert phase_conditioned_dominance_purity(dominant.numpy(), phases.numpy()) == 1.0


def test_phase_loss_is_cross_entropy():
    assert phase_loss(torch.zeros(2, 3), torch.tensor([0, 2])).item() == pytest.approx(math.log(3))
    logits = torch.tensor([[math.log(2.0), 0.0, 0.0]])  # p = [1/2, 1/4, 1/4]
    assert phase_loss(logits, torch.tensor([1])).item() == pytest.approx(math.log(4))


def test_route_loss_is_kl_pi_to_prior():
    pi, p = torch.tensor([[0.5, 0.5]]), torch.tensor([[0.25, 0.75]])
    expected = 0.5 * math.log(0.5 / 0.25) + 0.5 * math.log(0.5 / 0.75)
    assert route_loss(pi, p).item() == pytest.approx(expected)
    # direction: KL(pi || p), not KL(p || pi)
    reverse = 0.25 * math.log(0.25 / 0.5) + 0.75 * math.log(0.75 / 0.5)
    assert route_loss(pi, p).item() != pytest.approx(reverse)
    uniform = torch.full((1, 6), 1 / 6)
    u = 1 / 6
    by_hand = u * math.log(u / 0.6) + u * math.log(u / 0.3) + 4 * u * math.log(u / 0.025)
    assert route_loss(uniform, phase_priors(6, 0.6, 0.3)[:1]).item() == pytest.approx(by_hand, rel=1e-5)
    assert route_loss(p, p).item() == pytest.approx(0.0, abs=1e-7)


def test_smooth_loss_over_adjacent_pairs():
    pi_t = torch.tensor([[1.0, 0.0], [0.5, 0.5]])
    pi_prev = torch.tensor([[0.5, 0.5], [0.5, 0.5]])
    assert smooth_loss(pi_t, pi_prev).item() == pytest.approx((0.25 + 0.25 + 0.0) / 2)


def test_load_balance_loss():
    collapsed = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    assert load_balance_loss(collapsed).item() == pytest.approx(math.log(2))
    balanced = torch.tensor([[1.0, 0.0], [0.0, 1.0]])  # each sample sure, but the batch uses both equally
    assert load_balance_loss(balanced).item() == pytest.approx(0.0, abs=1e-7)
    skewed = torch.tensor([[0.75, 0.25]])
    assert load_balance_loss(skewed).item() == pytest.approx(0.75 * math.log(1.5) + 0.25 * math.log(0.5))


def test_progress_losses_are_mse():
    assert progress_loss(torch.tensor([0.5, 1.0]), torch.tensor([0.0, 1.0])).item() == pytest.approx(0.125)
    assert forward_model_loss(torch.ones(1, 4), torch.zeros(1, 4)).item() == pytest.approx(1.0)


def pamae_method(**kwargs):
    values = dict(
        stage1_fraction=0.2,
        anneal_fraction=0.3,
        anneal_to=0.1,
        lambda_b1=0.001,
        lambda_phase=0.1,
        lambda_route=0.5,
        lambda_smooth=0.2,
        lambda_lb=0.01,
    )
    values.update(kwargs)
    return method_of("pamae", **values)


def test_schedule_breakpoints():
    m = pamae_method()
    # Stage 1 = steps 0..19 of 100: L_fm + lambda_b1 L_lb only
    assert m.loss_weights(0, 100) == {"phase": 0.0, "route": 0.0, "smooth": 0.0, "lb": 0.001}
    assert m.loss_weights(19, 100)["route"] == 0.0
    # Stage 2 starts at 20 with the full weights
    assert m.loss_weights(20, 100) == pytest.approx({"phase": 0.1, "route": 0.5, "smooth": 0.2, "lb": 0.01})
    # anneal begins after 70% of Stage 2: 20 + 0.7 * 80 = 76
    assert m.loss_weights(76, 100) == pytest.approx({"phase": 0.1, "route": 0.5, "smooth": 0.2, "lb": 0.01})
    halfway = m.loss_weights(88, 100)  # (88 - 76) / 24 = 0.5 -> factor 0.55
    assert halfway == pytest.approx({"phase": 0.055, "route": 0.275, "smooth": 0.2, "lb": 0.0055})
    # at the end: 10% of the initial values; L_smooth unchanged
    assert m.loss_weights(100, 100) == pytest.approx(
        {"phase": 0.01, "route": 0.05, "smooth": 0.2, "lb": 0.001}
    )


def test_schedule_without_stage_one_and_ablations():
    no_s1 = pamae_method(stage1_fraction=0.0)
    assert no_s1.loss_weights(0, 100)["route"] == 0.5
    assert anneal_factor(70, 0, 100, 0.3, 0.1) == 1.0 and anneal_factor(
        85, 0, 100, 0.3, 0.1
    ) == pytest.approx(0.55)
    assert pamae_method(lambda_route=0.0).loss_weights(50, 100)["route"] == 0.0
    labeled = method_of("labeled", lambda_phase=0.1, stage1_fraction=0.2)
    assert labeled.loss_weights(10, 100) == {"phase": 0.0} and labeled.loss_weights(30, 100) == {"phase": 0.1}
    assert method_of("dense").loss_weights(5, 10) == {}
    assert method_of("progress", lambda_progress=1.0, lambda_forward=0.5).loss_weights(5, 10) == {
        "progress": 1.0,
        "forward": 0.5,
    }
