"""The fine-tuning recipe: the backbone trains for every method kind, its own learning rate,
L_phase reaching it (-P differs from the full model), the weight average, DART collection."""

import numpy as np
import pytest
import torch
from _policy_data import make_stores, run_train, tiny_config

from pamae.common.config import load_config
from pamae.data.collect import collect, collection_env_kwargs
from pamae.data.store import read_store
from pamae.models.checkpoint import load_checkpoint
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ModelConfig
from pamae.models.vla import VLA
from pamae.tasks import get_task, make_env
from pamae.tasks.rollout import dart_perturbation, run_expert_episode
from pamae.training.ema import WeightAverage
from pamae.training.setup import parameter_groups

torch.set_num_threads(1)
TASK = "cup_upright"
METHODS = ["pi0", "pi0_labeled", "progressvla", "pamae_pi0", "pamae_pi0_no_phase", "pi05", "pamae_pi05"]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("full_finetune")
    demos, labels = make_stores(root, count=2, image_size=32)
    config = tiny_config(root / "config.yaml", pretrain_steps=4, finetune_steps=4, checkpoint_every=2)
    run_train(config, "pretrain", "pi0", root / "pre0", demos)
    run_train(config, "pretrain", "pi05", root / "pre05", demos)
    return {"root": root, "demos": demos, "labels": labels, "config": config}


def finetune(world, method, out, config=None, *extra):
    init = world["root"] / ("pre05" if method.endswith("pi05") else "pre0") / "model.pt"
    run_train(
        config or world["config"], "finetune", method, out, world["demos"], world["labels"], init, *extra
    )
    return load_checkpoint(out / "model.pt")["model"], load_checkpoint(init)["model"]


def backbone_of(weights: dict) -> dict:
    return {k: v for k, v in weights.items() if k.startswith("backbone.")}


@pytest.mark.parametrize("method", METHODS)
def test_every_method_kind_fine_tunes_its_backbone(world, method):
    trained, pretrained = finetune(world, method, world["root"] / f"ft_{method}")
    changed = [k for k, v in backbone_of(trained).items() if not torch.equal(v, pretrained[k])]
    # the backbone moved: its image CNNs, word embeddings and transformer blocks
    assert {k.split(".")[1] for k in changed} >= {"cameras", "blocks", "word_embed"}, changed
    assert len(changed) >= 0.8 * len(backbone_of(trained))


def test_phase_supervision_reaches_the_backbone(world):
    """-P differs from the full model only in lambda_phase = 0: with a frozen backbone the two
    backbones stayed equal; fine-tuned, L_phase's gradient makes them differ."""
    runs = {}
    for method in ("pamae_pi0", "pamae_pi0_no_phase"):
        out = world["root"] / f"phase_{method}"
        runs[method] = backbone_of(finetune(world, method, out)[0])
    full, no_phase = runs["pamae_pi0"], runs["pamae_pi0_no_phase"]
    assert any(not torch.equal(full[k], no_phase[k]) for k in full)


def test_backbone_gets_its_own_learning_rate(world):
    init = load_checkpoint(world["root"] / "pre0" / "model.pt")
    method = MethodConfig.from_config(load_config(world["config"]), "pamae_pi0")
    model = VLA(method, ModelConfig.from_dict(init["model_config"]), len(init["vocab"]))
    action, backbone, heads = parameter_groups(model, 1e-4, 1e-3, backbone_lr=3e-5)
    named = {id(p): n for n, p in model.named_parameters()}
    assert (action["lr"], backbone["lr"], heads["lr"]) == (1e-4, 3e-5, 1e-3)
    assert all(named[id(p)].startswith("backbone.") for p in backbone["params"])
    assert all(named[id(p)].startswith("action.") for p in action["params"] + heads["params"])
    assert len(action["params"]) + len(backbone["params"]) + len(heads["params"]) == len(named)
    # pretraining: one rate for everything but the heads
    (everything,) = parameter_groups(VLA(MethodConfig.backbone_only("pi0"), model.cfg, 8), 1e-4, 1e-3)
    assert everything["lr"] == 1e-4


def test_weight_average_is_deterministic_and_resumable(world, monkeypatch):
    config = tiny_config(
        world["root"] / "ema.yaml", pretrain_steps=4, finetune_steps=4, checkpoint_every=2, ema_decay=0.5
    )
    first, _ = finetune(world, "pi0", world["root"] / "ema_a", config)
    again, _ = finetune(world, "pi0", world["root"] / "ema_b", config)
    assert all(torch.equal(first[k], again[k]) for k in first)
    last = load_checkpoint(world["root"] / "ema_a" / "last.pt")
    assert "ema" in last and any(not torch.equal(first[k], last["model"][k]) for k in first)
    # killed after the first checkpoint, then resumed: the same average
    run_train(
        config, "finetune", "pi0", world["root"] / "ema_c", world["demos"], world["labels"],
        world["root"] / "pre0" / "model.pt", "--until", "2",
    )  # fmt: skip
    resumed, _ = finetune(world, "pi0", world["root"] / "ema_c", config, "--resume")
    assert all(torch.equal(first[k], resumed[k]) for k in first)


def test_weight_average_by_hand():
    layer = torch.nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        layer.weight.fill_(1.0)
    average = WeightAverage(layer, decay=0.5)
    for value in (3.0, 5.0):
        with torch.no_grad():
            layer.weight.fill_(value)
        average.update()
    # torch's EMA takes the first update as is: 3, then 0.5 * 3 + 0.5 * 5 = 4
    assert average.evaluated.weight.item() == pytest.approx(4.0)
    assert WeightAverage(layer, 0.0).evaluated is layer
    with pytest.raises(ValueError, match="ema_decay"):
        WeightAverage(layer, 1.0)


def test_dart_perturbs_the_arm_and_keeps_the_gripper():
    action = np.array([0.5, -0.2, 0.0, 0.1, 0.0, 0.0, -1.0], dtype=np.float32)
    executed = dart_perturbation(action, np.array([0.7, 0.1, -0.3, 0.0, 0.0, 0.2]))
    np.testing.assert_allclose(executed, [1.0, -0.1, -0.3, 0.1, 0.0, 0.2, -1.0], atol=1e-6)
    assert action[0] == np.float32(0.5)  # the recorded action is untouched


def test_dart_episodes_are_seeded_and_leave_the_plain_trajectory():
    env = make_env(TASK, **collection_env_kwargs(0.1), observations=False)
    expert = get_task(TASK).expert_cls(env)
    plain, noisy, again = (
        run_expert_episode(env, expert, seed=0, max_steps=30, action_noise=noise) for noise in (0.0, 0.3, 0.3)
    )
    env.close()
    np.testing.assert_array_equal(np.array(noisy.sim_states), np.array(again.sim_states))
    assert not np.array_equal(np.array(plain.sim_states), np.array(noisy.sim_states))
    # the recorded actions are the expert's own: within the controller's range, gripper untouched
    assert np.abs(np.array(noisy.actions)).max() <= 1.0


def test_dart_collection_records_its_noise(tmp_path):
    plain = collect(TASK, episodes=1, seed=0, out=tmp_path / "plain", show_progress=False, randomization=0.1)
    noisy = collect(TASK, 1, 0, tmp_path / "dart", show_progress=False, randomization=0.1, dart_noise=0.02)
    assert "dart_noise" not in plain["expert"] and noisy["expert"]["dart_noise"] == 0.02
    assert read_store(tmp_path / "dart").info["expert"]["dart_noise"] == 0.02
    with pytest.raises(ValueError, match="--dart-noise"):
        collect(TASK, episodes=1, seed=0, out=tmp_path / "bad", show_progress=False, dart_noise=float("nan"))


def test_a_dart_demo_replays_from_its_executed_actions(tmp_path):
    """A DART store keeps what the env executed beside the expert's labels, and the replay
    reference replays the executed actions: from the demo's own start state they retrace it."""
    from pamae.data.store import EXECUTED_ACTION_KEY
    from pamae.evaluation.references import demo_actions

    collect(TASK, 1, 0, tmp_path / "dart", show_progress=False, randomization=0.1, dart_noise=0.1)
    store = read_store(tmp_path / "dart")
    labels = np.stack(store.frames["action"].to_numpy())
    executed = np.stack(store.frames[EXECUTED_ACTION_KEY].to_numpy())
    assert executed.shape == labels.shape and not np.array_equal(executed, labels)
    np.testing.assert_array_equal(executed[:, 6], labels[:, 6])  # the gripper is never perturbed
    _, replayed = demo_actions(tmp_path / "dart")
    np.testing.assert_array_equal(replayed, executed)
    env = make_env(TASK, **collection_env_kwargs(0.1), observations=False)
    env.reset_episode(int(store.episodes["seed"].iloc[0]))
    recorded = np.stack(store.frames["sim_state"].to_numpy())
    for step, action in enumerate(replayed):
        np.testing.assert_array_equal(env.sim.get_state().flatten(), recorded[step], err_msg=f"step {step}")
        env.step(action)
    env.close()
    plain = collect(TASK, 1, 0, tmp_path / "plain", show_progress=False, randomization=0.1)
    assert plain and EXECUTED_ACTION_KEY not in read_store(tmp_path / "plain").frames.columns
