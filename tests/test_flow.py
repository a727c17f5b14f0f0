"""Flow matching (docs/design.md §6): x^tau = tau eps + (1 - tau) a, u* = eps - a, Euler from tau = 1."""

import math

import pytest
import torch

from pamae.models.flow import (
    flow_matching_loss,
    interpolate,
    predicted_clean,
    sample,
    sample_tau,
    sincos_embedding,
    target_velocity,
)

torch.set_num_threads(1)


def test_interpolate_and_target_by_hand():
    a, eps = torch.tensor([[[1.0]]]), torch.tensor([[[3.0]]])
    x = interpolate(a, eps, torch.tensor([0.25]))
    assert x.item() == pytest.approx(0.25 * 3 + 0.75 * 1)  # 1.5
    assert target_velocity(a, eps).item() == 2.0
    assert interpolate(a, eps, torch.tensor([1.0])).item() == 3.0  # tau = 1 is noise
    assert interpolate(a, eps, torch.tensor([0.0])).item() == 1.0  # tau = 0 is the chunk
    assert predicted_clean(x, target_velocity(a, eps), torch.tensor([0.25])).item() == pytest.approx(1.0)


@pytest.mark.parametrize("steps", [1, 3, 10])
def test_oracle_velocity_recovers_the_chunk(steps):
    g = torch.Generator().manual_seed(0)
    a, eps = torch.randn(4, 5, 7, generator=g), torch.randn(4, 5, 7, generator=g)
    out = sample(lambda x, tau: eps - a, eps, steps)
    torch.testing.assert_close(out, a, atol=1e-5, rtol=0)


def test_sample_visits_tau_from_one_down():
    seen = []
    sample(lambda x, tau: seen.append(tau[0].item()) or torch.zeros_like(x), torch.zeros(1, 1, 1), 4)
    assert seen == pytest.approx([1.0, 0.75, 0.5, 0.25])


def test_tau_distribution_and_determinism():
    tau = sample_tau(20000, torch.Generator().manual_seed(1))
    assert 0.001 <= tau.min() and tau.max() <= 1.0
    assert tau.mean().item() == pytest.approx(0.6 * 0.999 + 0.001, abs=0.01)  # Beta(1.5, 1) mean 0.6
    assert torch.equal(tau, sample_tau(20000, torch.Generator().manual_seed(1)))


def test_flow_matching_loss_by_hand():
    v, u = torch.tensor([[[1.0, 2.0], [3.0, 3.0]]]), torch.zeros(1, 2, 2)
    assert flow_matching_loss(v, u).item() == pytest.approx((2.5 + 9.0) / 2)
    mask = torch.tensor([[True, False]])
    assert flow_matching_loss(v, u, mask).item() == pytest.approx(2.5)


def test_sincos_embedding():
    emb = sincos_embedding(torch.tensor([0.0, 0.5]), 8)
    assert emb.shape == (2, 8)
    assert torch.equal(emb[0], torch.tensor([0.0] * 4 + [1.0] * 4))
    assert emb[1, 0].item() == pytest.approx(math.sin(0.5 / 4e-3 * 2 * math.pi), abs=1e-4)


def test_learned_velocity_covers_both_modes():
    """A tiny velocity net trained on a 1-D mixture of +-1 samples both modes."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(2, 64),
        torch.nn.SiLU(),
        torch.nn.Linear(64, 64),
        torch.nn.SiLU(),
        torch.nn.Linear(64, 1),
    )
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(1200):
        a = (torch.randint(0, 2, (256, 1, 1), generator=g) * 2 - 1).float() + 0.05 * torch.randn(
            256, 1, 1, generator=g
        )
        eps, tau = torch.randn(256, 1, 1, generator=g), sample_tau(256, g)
        x = interpolate(a, eps, tau)
        v = net(torch.cat([x.reshape(-1, 1), tau[:, None]], dim=1)).reshape(-1, 1, 1)
        loss = flow_matching_loss(v, target_velocity(a, eps))
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        out = sample(
            lambda x, tau: net(torch.cat([x.reshape(-1, 1), tau[:, None]], 1)).reshape(-1, 1, 1),
            torch.randn(2000, 1, 1, generator=g),
            20,
        ).flatten()
    near_minus, near_plus = ((out + 1).abs() < 0.3).float().mean(), ((out - 1).abs() < 0.3).float().mean()
    assert near_minus > 0.3 and near_plus > 0.3
    assert (out.abs() < 0.5).float().mean() < 0.15
