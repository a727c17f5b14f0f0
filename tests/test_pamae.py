"""PAMAE's router, sparse top-k dispatch, upcycling and parameter budget (Sec. III-B)."""

import pytest
import torch
from _policy_data import TINY_MODEL

from pamae.models.action_expert import Conditioning, DenseExpert
from pamae.models.methods.pamae import PamaeExpert, combine_experts, expert_divergence, top_k_routing
from pamae.models.model_config import STATE_DIM

torch.set_num_threads(1)
CFG = TINY_MODEL


def conditioning(b, seed=0):
    g = torch.Generator().manual_seed(seed)
    context = torch.randn(b, 6, CFG.width, generator=g)
    mask = torch.ones(b, 6, dtype=torch.bool)
    return Conditioning(
        context, mask, torch.randn(b, STATE_DIM, generator=g), torch.rand(b, 4, generator=g), context.mean(1)
    )


def test_top_k_picks_the_largest_and_renormalizes():
    pi = torch.tensor([[0.1, 0.4, 0.2, 0.3]])
    sparse, ids = top_k_routing(pi, 2)
    assert set(ids[0].tolist()) == {1, 3}
    torch.testing.assert_close(sparse, torch.tensor([[0.0, 4 / 7, 0.0, 3 / 7]]))
    torch.testing.assert_close(sparse.sum(-1), torch.ones(1))


def make_pamae(variant="pi0", noise=0.01, seed=0):
    torch.manual_seed(seed)
    dense = DenseExpert(variant, CFG)
    torch.nn.init.normal_(dense.out_proj.weight, std=0.3)
    pamae = PamaeExpert(variant, CFG, experts=6, top_k=3, param_ratio=1.5)
    pamae.upcycle(dense, noise, torch.Generator().manual_seed(1))
    return dense, pamae


def test_only_selected_experts_run():
    _, pamae = make_pamae()
    calls = []
    for i, expert in enumerate(pamae.experts):
        expert.register_forward_hook(lambda mod, inp, out, i=i: calls.append((i, inp[0].shape[0])))
    z, tau = torch.randn(1, CFG.horizon, 7), torch.tensor([0.5])
    out = pamae(z, tau, conditioning(1))
    assert sorted(i for i, _ in calls) == sorted(out.topk[0].tolist()) and len(calls) == 3
    calls.clear()
    out = pamae(torch.randn(5, CFG.horizon, 7), torch.rand(5), conditioning(5, seed=1))
    rows = {i: int((out.topk == i).any(-1).sum()) for i in range(6)}
    assert dict(calls) == {i: n for i, n in rows.items() if n > 0}  # expert i saw exactly its rows
    assert sum(n for _, n in calls) == 5 * 3
    assert ((out.pi_sparse > 0).sum(-1) == 3).all()


def test_sparse_and_all_expert_dispatch_agree():
    _, pamae = make_pamae()
    cond, z, tau = conditioning(4), torch.randn(4, CFG.horizon, 7), torch.rand(4)
    sparse = pamae(z, tau, cond).velocity
    pamae.sparse_dispatch = False
    torch.testing.assert_close(pamae(z, tau, cond).velocity, sparse)


def test_combine_experts_is_the_weighted_sum():
    experts = torch.nn.ModuleList(torch.nn.Linear(2, 7) for _ in range(3))
    q = torch.randn(2, 4, 2)
    pi_sparse, ids = top_k_routing(torch.tensor([[0.5, 0.3, 0.2], [0.1, 0.2, 0.7]]), 2)
    expected = torch.stack(
        [
            0.625 * experts[0](q[0]) + 0.375 * experts[1](q[0]),
            (2 / 9) * experts[1](q[1]) + (7 / 9) * experts[2](q[1]),
        ]
    )
    torch.testing.assert_close(combine_experts(experts, q, pi_sparse, ids), expected)


def test_gradients_reach_the_router():
    _, pamae = make_pamae()
    out = pamae(torch.randn(3, CFG.horizon, 7), torch.rand(3), conditioning(3))
    out.velocity.pow(2).sum().backward()
    assert pamae.router.gate.weight.grad.abs().sum() > 0
    assert pamae.router.feature.weight.grad.abs().sum() > 0  # P h^pool is trainable


@pytest.mark.parametrize("variant", ["pi0", "pi05"])
def test_upcycled_pamae_starts_as_the_dense_expert(variant):
    dense, exact = make_pamae(variant, noise=0.0)
    cond, z, tau = conditioning(4), torch.randn(4, CFG.horizon, 7), torch.rand(4)
    with torch.no_grad():
        v_dense = dense(z, tau, cond).velocity
        torch.testing.assert_close(exact(z, tau, cond).velocity, v_dense, atol=1e-5, rtol=1e-5)
        _, noisy = make_pamae(variant, noise=0.01)
        gap = (noisy(z, tau, cond).velocity - v_dense).abs().max()
    assert 0 < gap < 0.05 * v_dense.abs().max()


def test_action_module_is_one_and_a_half_dense():
    dense, pamae = make_pamae()
    ratio = sum(p.numel() for p in pamae.parameters()) / sum(p.numel() for p in dense.parameters())
    assert ratio == pytest.approx(1.5, abs=0.03)


@pytest.mark.parametrize("batch, sparse", [(1, True), (4, True), (4, False)])
def test_forced_experts_replace_the_top_k(batch, sparse):
    _, pamae = make_pamae()
    pamae.sparse_dispatch = sparse
    cond, z, tau = conditioning(batch), torch.randn(batch, CFG.horizon, 7), torch.rand(batch)
    pamae.force_experts([4, 5])
    with torch.no_grad():
        out = pamae(z, tau, cond)
        q = pamae.trunk(z, tau, cond)
        pi = pamae.router(pamae.router.routing_feature(cond.pooled, cond.phi, tau))
        w = pi[:, [4, 5]] / pi[:, [4, 5]].sum(-1, keepdim=True)  # router weights renormalized over {4, 5}
        expected = w[:, 0, None, None] * pamae.experts[4](q) + w[:, 1, None, None] * pamae.experts[5](q)
    torch.testing.assert_close(out.velocity, expected)
    assert out.topk.tolist() == [[4, 5]] * batch  # routing outputs report the forced ids
    torch.testing.assert_close(out.pi, pi)
    assert (out.pi_sparse[:, :4] == 0).all()
    pamae.force_experts(None)
    assert pamae(z, tau, cond).topk.shape == (batch, 3)


@pytest.mark.parametrize("ids", [[6], [-1], [], [2, 2]])
def test_forced_experts_must_be_distinct_ids_in_range(ids):
    _, pamae = make_pamae()
    with pytest.raises(ValueError, match=r"\[0, 5\]"):
        pamae.force_experts(ids)


def test_expert_divergence():
    cond, z, tau = conditioning(3), torch.randn(3, CFG.horizon, 7), torch.rand(3)
    _, identical = make_pamae(noise=0.0)  # every expert the dense projection, residual MLP at zero
    assert expert_divergence(identical, z, tau, cond) == 0.0
    _, noisy = make_pamae(noise=0.01)
    assert 0.0 < expert_divergence(noisy, z, tau, cond) < 0.1

    class Opposite(torch.nn.Module):  # e_1(q) = q, e_2(q) = -q: ||e_1 - e_2|| = 2 ||q||
        def __init__(self):
            super().__init__()
            self.trunk = lambda z, tau, cond: z
            self.experts = torch.nn.ModuleList([torch.nn.Identity(), torch.nn.Identity()])
            self.experts[1].forward = lambda q: -q

    assert expert_divergence(Opposite(), z, tau, cond) == pytest.approx(2.0)
