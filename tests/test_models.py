"""Backbone variants, adaRMSNorm, normalizers, phi, tokenizer, summary and the inference API."""

import numpy as np
import pytest
import torch
from _methods import method_of
from _policy_data import TINY_MODEL

from pamae.common.config import load_config
from pamae.common.features import episode_phi, gripper_opening, length_t95, phi_step
from pamae.data.tokenizer import WordTokenizer
from pamae.models.action_expert import Conditioning, DenseExpert
from pamae.models.backbone import Backbone
from pamae.models.checkpoint import model_from_checkpoint
from pamae.models.layers import AdaRMSNorm, RMSNorm
from pamae.models.methods import MethodConfig
from pamae.models.methods.pamae import PamaeExpert
from pamae.models.model_config import STATE_DIM
from pamae.models.normalize import Normalizer, discretize, undiscretize
from pamae.models.param_counts import summary_rows
from pamae.models.policy import Policy
from pamae.models.vla import PHI_STD_FLOOR, VLA, fit_phi_standardization, load_pretrained

torch.set_num_threads(1)
CFG = TINY_MODEL


def test_ada_rms_norm_at_init_is_rms_norm():
    x, cond = torch.randn(3, 5, 8), torch.randn(3, 4)
    normed, gate = AdaRMSNorm(8, 4)(x, cond)
    torch.testing.assert_close(normed, RMSNorm(8)(x))
    assert torch.equal(gate, torch.zeros(3, 1, 8))
    rms = RMSNorm(2)(torch.tensor([[3.0, 4.0]]))  # rms = sqrt((9 + 16) / 2)
    torch.testing.assert_close(rms, torch.tensor([[3.0, 4.0]]) / 12.5**0.5)


def test_state_discretization_round_trips_within_one_bin():
    x = torch.linspace(-1, 1, 2001)
    ids = discretize(x, 256)
    assert ids.min() == 0 and ids.max() == 255 and bool((ids[1:] >= ids[:-1]).all())
    assert (undiscretize(ids, 256) - x).abs().max() <= 1 / 256 + 1e-6  # half a bin width (2/256)
    assert discretize(torch.tensor([-5.0, 5.0]), 256).tolist() == [0, 255]  # clipped


@pytest.mark.parametrize("mode", ["zscore", "quantile"])
def test_normalizers_round_trip(mode):
    rng = np.random.default_rng(0)
    state, action = rng.normal(2, 3, size=(500, STATE_DIM)), rng.uniform(-1, 1, size=(500, 7))
    norm = Normalizer.fit(mode, state, action)
    x = torch.as_tensor(state[:10], dtype=torch.float32)
    torch.testing.assert_close(norm.unnormalize("state", norm.normalize("state", x)), x, atol=1e-5, rtol=1e-5)
    again = Normalizer.from_dict(norm.to_dict())
    torch.testing.assert_close(again.normalize("action", x[:, :7]), norm.normalize("action", x[:, :7]))
    if mode == "quantile":
        q01 = torch.as_tensor(np.quantile(action, 0.01, axis=0), dtype=torch.float32)
        q99 = torch.as_tensor(np.quantile(action, 0.99, axis=0), dtype=torch.float32)
        torch.testing.assert_close(norm.normalize("action", q01), -torch.ones(7), atol=1e-5, rtol=0)
        torch.testing.assert_close(norm.normalize("action", q99), torch.ones(7), atol=1e-5, rtol=0)
    else:
        z = norm.normalize("state", torch.as_tensor(state, dtype=torch.float32))
        torch.testing.assert_close(z.mean(0), torch.zeros(STATE_DIM), atol=1e-4, rtol=0)


def inputs(b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 255, (b, 2, 32, 32, 3), generator=g, dtype=torch.uint8)
    tokens = torch.tensor([[2, 3, 4, 0, 0]] * b)
    return images, tokens, torch.randn(b, STATE_DIM, generator=g)


def test_backbone_variants_differ_in_state_tokens():
    torch.manual_seed(0)
    pi0, pi05 = Backbone("pi0", 10, CFG), Backbone("pi05", 10, CFG)
    images, tokens, state = inputs()
    ctx0, mask0 = pi0(images, tokens, state)
    ctx5, mask5 = pi05(images, tokens, state)
    assert ctx0.shape == (2, 2 * 4 + 5, 16) and ctx5.shape == (2, 2 * 4 + 5 + STATE_DIM, 16)
    assert mask0[0].tolist() == [True] * 8 + [True] * 3 + [False] * 2
    torch.testing.assert_close(pi0(images, tokens, state + 1.0)[0], ctx0)  # pi0: no state in the prefix
    assert not torch.allclose(pi05(images, tokens, state + 1.0)[0], ctx5)  # pi05: discretized state tokens


def test_expert_variants_condition_differently():
    torch.manual_seed(0)
    context = torch.randn(2, 6, 16)
    cond = Conditioning(
        context,
        torch.ones(2, 6, dtype=torch.bool),
        torch.randn(2, STATE_DIM),
        torch.rand(2, 4),
        context.mean(1),
    )
    moved = Conditioning(context, cond.context_mask, cond.state + 1.0, cond.phi, cond.pooled)
    z, tau = torch.randn(2, 4, 7), torch.tensor([0.3, 0.9])
    pi0, pi05 = DenseExpert("pi0", CFG), DenseExpert("pi05", CFG)
    assert not torch.allclose(
        pi0(z, tau, cond).velocity, pi0(z, tau, moved).velocity
    )  # state token in suffix
    torch.testing.assert_close(
        pi05(z, tau, cond).velocity, pi05(z, tau, moved).velocity
    )  # state via prefix only
    # pi05 at init: zero gates make every block the identity, so the context cannot matter yet
    other = Conditioning(torch.randn(2, 6, 16), cond.context_mask, cond.state, cond.phi, cond.pooled)
    torch.testing.assert_close(pi05(z, tau, cond).velocity, pi05(z, tau, other).velocity)
    assert not torch.allclose(pi0(z, tau, cond).velocity, pi0(z, tau, other).velocity)


def test_phi_by_hand():
    gripper = np.array([1.0, 0.5, 0.2])
    actions = np.zeros((3, 7))
    actions[0, :2] = [3.0, 4.0]
    actions[:, 6] = [1.0, -1.0, 0.3]  # the gripper command is not in ||a_{t-1}||: arm dims only
    phi = episode_phi(gripper, actions, t95=2.0)
    np.testing.assert_allclose(
        phi, [[1.0, 0.0, 0.0, 0.0], [0.5, -0.5, 5.0, 0.5], [0.2, -0.3, 0.0, 1.0]], atol=1e-6
    )
    np.testing.assert_allclose(phi_step(1, 0.5, 1.0, actions[0], 2.0), phi[1])
    np.testing.assert_allclose(phi_step(7, 0.2, 0.2, actions[1], 2.0)[3], 1.0)  # rho clipped at 1
    assert length_t95(np.arange(1, 101)) == pytest.approx(95.05)
    state = np.zeros(STATE_DIM)
    state[-2:] = [0.02, -0.02]
    assert gripper_opening(state) == pytest.approx(0.5)


def test_tokenizer_is_deterministic():
    tok = WordTokenizer.build(["Put the red cube in the bin.", "open the drawer"])
    assert tok.vocab == ["<pad>", "<unk>", "bin", "cube", "drawer", "in", "open", "put", "red", "the"]
    assert tok.encode("put the BLUE cube", 6).tolist() == [7, 9, 1, 3, 0, 0]
    assert tok.encode("put the red cube in the bin", 3).tolist() == [7, 9, 8]


@pytest.mark.parametrize("scale", ["smoke", "cpu", "paper"])
def test_summary_ratio_is_about_one_and_a_half(scale):
    config = load_config(scale=scale)
    rows = {r["method"]: r for r in summary_rows(config, scale, 64)}
    for name in ("pamae_pi0", "pamae_pi05"):
        assert rows[name]["ratio"] == pytest.approx(1.5, abs=0.03)
        assert rows[name]["trainable"] == rows[name]["total"]  # full fine-tuning: the backbone trains
    assert rows["pi0"]["ratio"] == 1.0
    config["scales"][scale]["train"]["finetune"]["backbone"] = "frozen"  # the diagnostic
    frozen = {r["method"]: r for r in summary_rows(config, scale, 64)}
    assert frozen["pamae_pi0"]["trainable"] == frozen["pamae_pi0"]["action"]


def fake_checkpoint(method: MethodConfig, seed=0, phi_frames=None) -> dict:
    torch.manual_seed(seed)
    tok = WordTokenizer.build(["put the red cube in the bin"])
    rng = np.random.default_rng(0)
    norm = Normalizer.fit("zscore", rng.normal(size=(50, STATE_DIM)), rng.uniform(-1, 1, size=(50, 7)))
    model = VLA(method, CFG, len(tok))
    if phi_frames is not None:
        fit_phi_standardization(model, phi_frames)
    return {
        "stage": "finetune",
        "model": model.state_dict(),
        "method": method.to_dict(),
        "model_config": CFG.to_dict(),
        "vocab": tok.vocab,
        "normalizer": norm.to_dict(),
        "t95": 20.0,
        "image_size": 32,
    }


def observation():
    rng = np.random.default_rng(1)
    return {
        "agentview": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
        "wrist": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
        "state": rng.normal(size=STATE_DIM).astype(np.float32),
        "instruction": "put the red cube in the bin",
    }


def test_predict_chunk_pamae_reports_routing():
    method = method_of("pamae", experts=6, top_k=3)
    policy = Policy(fake_checkpoint(method))
    assert policy.needs_images
    policy.reset(seed=3)
    actions, routing = policy.predict_chunk(observation(), {"t": 0})
    assert actions.shape == (4, 7) and actions.dtype == np.float32 and np.abs(actions).max() <= 1.0
    assert (
        routing["weights"].shape == (3, 6)
        and routing["probs"].shape == (3, 6)
        and routing["topk"].shape == (3, 3)
    )
    np.testing.assert_allclose(routing["weights"].sum(1), 1.0, atol=1e-6)
    assert ((routing["weights"] > 0).sum(1) == 3).all()
    np.testing.assert_allclose(routing["tau"], [1.0, 2 / 3, 1 / 3], atol=1e-6)
    policy.reset(seed=3)
    again, _ = policy.predict_chunk(observation(), {"t": 0})
    np.testing.assert_array_equal(actions, again)  # same seed, same chunk
    later, _ = policy.predict_chunk(observation(), {"t": 5, "prev_gripper": 1.0, "prev_action": np.ones(7)})
    assert later.shape == (4, 7)
    with pytest.raises(ValueError, match="prev_gripper"):
        policy.predict_chunk(observation(), {"t": 5})
    bad = dict(observation(), wrist=np.zeros((16, 16, 3), np.uint8))
    with pytest.raises(ValueError, match="wrist"):
        policy.predict_chunk(bad, {"t": 0})


@pytest.mark.parametrize("kind", ["dense", "labeled", "progress"])
def test_predict_chunk_other_methods(kind):
    method = method_of(kind, name=kind, **({"guidance_scale": 0.5} if kind == "progress" else {}))
    policy = Policy(fake_checkpoint(method))
    policy.reset(0)
    actions, routing = policy.predict_chunk(observation(), {"t": 0})
    assert actions.shape == (4, 7) and routing is None
    if kind == "progress":
        policy.reset(0)
        with pytest.raises(ValueError, match="t = 0"):
            policy.predict_chunk(observation(), {"t": 3, "prev_gripper": 1.0, "prev_action": np.zeros(7)})


def test_progress_guidance_raises_predicted_progress():
    from pamae.models.methods.progress import ProgressExpert

    torch.manual_seed(0)
    expert = ProgressExpert("pi0", CFG, guidance_scale=0.0)
    context = torch.randn(3, 6, 16)
    cond = Conditioning(
        context,
        torch.ones(3, 6, dtype=torch.bool),
        torch.randn(3, STATE_DIM),
        torch.rand(3, 4),
        context.mean(1),
    )
    first = torch.randn(3, 16)
    noise = torch.randn(3, 4, 7, generator=torch.Generator().manual_seed(0))

    def final_progress(scale):
        from pamae.models.flow import sample

        chunk = sample(lambda x, tau: expert.guided_velocity(x, tau, cond, first, scale).velocity, noise, 5)
        return expert.progress(first, expert.predict_next(cond.pooled, chunk)).detach()

    plain, guided = final_progress(0.0), final_progress(2.0)
    assert (guided > plain).all()


PAMAE = method_of("pamae", experts=6, top_k=3)


def synthetic_episode(n=30, seed=0):
    """Gripper openings and executed actions of one episode, the gripper command continuous as
    when sampled (demos have exactly +-1, which the arm-only norm makes irrelevant)."""
    rng = np.random.default_rng(seed)
    gripper = np.clip(np.cumsum(rng.normal(0, 0.1, n)) + 0.5, 0.0, 1.0)
    actions = rng.uniform(-1, 1, size=(n, 7)).astype(np.float32)
    return gripper, actions


def test_phi_offline_equals_online():
    """Training's episode_phi and the policy's per-step phi (Policy._phi from the history eval
    passes) agree exactly, raw and after the model's standardization (VLA.condition)."""
    gripper, actions = synthetic_episode()
    training = np.concatenate([episode_phi(*synthetic_episode(40, s), t95=20.0) for s in range(3)])
    policy = Policy(fake_checkpoint(PAMAE, phi_frames=torch.from_numpy(training)))
    assert policy.t95 == 20.0
    offline = episode_phi(gripper, actions, policy.t95)
    online = []
    for t in range(len(gripper)):
        history = {"t": t, "gripper": float(gripper[t])}
        if t > 0:
            history.update(prev_gripper=float(gripper[t - 1]), prev_action=actions[t - 1])
        online.append(policy._phi(observation(), history))
    online = torch.stack(online)
    np.testing.assert_array_equal(online.numpy(), offline)
    demo_like = actions.copy()
    demo_like[:, 6] = np.where(actions[:, 6] > 0, 1.0, -1.0)  # a demo's +-1 gripper command
    np.testing.assert_array_equal(episode_phi(gripper, demo_like, policy.t95), offline)
    n = len(gripper)
    context, mask, state = torch.randn(n, 6, 16), torch.ones(n, 6, dtype=torch.bool), torch.randn(n, 11)
    standardized_online = policy.model.condition(context, mask, state, online).phi
    standardized_offline = policy.model.condition(context, mask, state, torch.from_numpy(offline)).phi
    assert torch.equal(standardized_online, standardized_offline)
    assert not torch.equal(standardized_online, online)  # the standardization did something


def test_fit_phi_standardization_by_hand():
    model = VLA(PAMAE, CFG, 10)
    torch.testing.assert_close(model.phi_mean, torch.zeros(4))  # default: the identity
    torch.testing.assert_close(model.phi_std, torch.ones(4))
    phi = torch.tensor([[0.0, 1.0, 2.0, 0.5], [1.0, 3.0, 2.0, 0.5]])  # two constant columns
    fit_phi_standardization(model, phi)
    torch.testing.assert_close(model.phi_mean, torch.tensor([0.5, 2.0, 2.0, 0.5]))
    torch.testing.assert_close(model.phi_std, torch.tensor([0.5, 1.0, PHI_STD_FLOOR, PHI_STD_FLOOR]))
    context, mask = torch.randn(2, 6, CFG.width), torch.ones(2, 6, dtype=torch.bool)
    out = model.condition(context, mask, torch.randn(2, 11), phi).phi
    torch.testing.assert_close(out, torch.tensor([[-1.0, -1.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="N, 4"):
        fit_phi_standardization(model, torch.zeros(0, 4))


def test_phi_standardization_travels_with_the_checkpoint():
    """Fine-tune checkpoints carry phi_mean/phi_std (buffers in state_dict); a pretraining
    checkpoint (identity standardization) still initializes a fine-tune model."""
    phi = torch.from_numpy(episode_phi(*synthetic_episode(), t95=20.0))
    checkpoint = fake_checkpoint(PAMAE, phi_frames=phi)
    assert "phi_mean" in checkpoint["model"] and "phi_std" in checkpoint["model"]
    model, _, _ = model_from_checkpoint(checkpoint)
    torch.testing.assert_close(model.phi_mean, phi.mean(0))
    torch.testing.assert_close(model.phi_std, phi.std(0, correction=0))
    pretrain = VLA(MethodConfig.backbone_only("pi0"), CFG, 10)
    finetune = VLA(PAMAE, CFG, 10)
    fit_phi_standardization(finetune, phi)
    load_pretrained(finetune, pretrain.state_dict(), torch.Generator().manual_seed(0))
    torch.testing.assert_close(finetune.phi_mean, phi.mean(0))  # not overwritten by the identity
    torch.testing.assert_close(finetune.action.trunk.action_in.weight, pretrain.action.trunk.action_in.weight)


def test_the_dense_expert_ignores_phi_so_pretraining_is_unchanged():
    torch.manual_seed(0)
    model = VLA(MethodConfig.backbone_only("pi0"), CFG, 10).eval()
    context, mask, state = torch.randn(2, 6, 16), torch.ones(2, 6, dtype=torch.bool), torch.randn(2, 11)
    z, tau = torch.randn(2, CFG.horizon, 7), torch.rand(2)
    before = model.velocity(z, tau, model.condition(context, mask, state, torch.rand(2, 4))).velocity
    fit_phi_standardization(model, torch.rand(10, 4))
    after = model.velocity(z, tau, model.condition(context, mask, state, torch.rand(2, 4))).velocity
    torch.testing.assert_close(before, after)


def test_policy_with_forced_experts():
    policy = Policy(fake_checkpoint(PAMAE), force_experts=[2, 3])
    assert isinstance(policy.model.action, PamaeExpert) and policy.model.action.forced_experts == (2, 3)
    policy.reset(0)
    _, routing = policy.predict_chunk(observation(), {"t": 0})
    assert routing["topk"].tolist() == [[2, 3]] * CFG.flow_steps
    assert (routing["weights"][:, [0, 1, 4, 5]] == 0).all()
    with pytest.raises(ValueError, match=r"pamae_pi0.*\[0, 5\]"):
        Policy(fake_checkpoint(PAMAE), force_experts=[6])
    dense = method_of("dense")
    with pytest.raises(ValueError, match="PAMAE policy; method pi0 is kind 'dense'"):
        Policy(fake_checkpoint(dense), force_experts=[0])
