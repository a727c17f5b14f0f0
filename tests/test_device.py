"""Device and precision selection (pamae.common.device): what auto picks, clear errors, and the bf16
autocast path, which runs on the CPU too (torch's CPU autocast), so it is exercised here."""

import numpy as np
import pytest
import torch
from _policy_data import make_stores, run_train, tiny_config

from pamae.common.device import resolve_device, resolve_precision, to_device
from pamae.models.policy import load_policy

torch.set_num_threads(1)


def test_auto_picks_cuda_only_when_present(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu") == resolve_device("cpu")
    with pytest.raises(RuntimeError, match="--device cuda: torch sees no CUDA device"):
        resolve_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")
    with pytest.raises(ValueError, match="--device must be one of"):
        resolve_device("tpu")


def test_precision_auto_is_bf16_on_cuda_and_fp32_on_cpu():
    assert resolve_precision("auto", torch.device("cpu")) is None
    assert resolve_precision("auto", torch.device("cuda")) is torch.bfloat16
    assert resolve_precision("bf16", torch.device("cpu")) is torch.bfloat16
    assert resolve_precision("fp32", torch.device("cuda")) is None


def test_to_device_keeps_structure_and_leaves_cpu_tensors_as_they_are():
    t = torch.arange(3)
    moved = to_device({"a": t, "b": [t, (t, "x")], "c": 1}, torch.device("cpu"))
    assert moved["a"] is t and moved["b"][1][0] is t and moved["b"][1][1] == "x" and moved["c"] == 1
    assert isinstance(moved["b"][1], tuple)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("device")
    demos, labels = make_stores(root, count=2, image_size=32)
    config = tiny_config(root / "config.yaml", pretrain_steps=4, finetune_steps=4, checkpoint_every=2)
    run_train(config, "pretrain", "pi0", root / "fp32", demos, None, None, "--device", "cpu")
    return {"root": root, "demos": demos, "labels": labels, "config": config}


def test_bf16_autocast_trains_close_to_fp32(world):
    root = world["root"]
    run_train(
        world["config"], "pretrain", "pi0", root / "bf16", world["demos"], None, None, "--precision", "bf16"
    )
    fp32 = torch.load(root / "fp32" / "model.pt", weights_only=True)["model"]
    bf16 = torch.load(root / "bf16" / "model.pt", weights_only=True)["model"]
    assert all(v.dtype == fp32[k].dtype for k, v in bf16.items())  # master weights stay fp32
    differs = [k for k in fp32 if not torch.equal(fp32[k], bf16[k])]
    assert differs  # autocast really ran in bf16
    for key in fp32:  # 4 Adam steps of lr 1e-3 move a weight by at most ~4e-3
        torch.testing.assert_close(bf16[key], fp32[key], atol=1e-2, rtol=0, msg=key)


def test_a_policy_samples_in_bf16(world):
    policy = load_policy(world["root"] / "fp32" / "model.pt", precision="bf16")
    size = policy.image_size
    obs = {
        "agentview": np.zeros((size, size, 3), np.uint8),
        "wrist": np.zeros((size, size, 3), np.uint8),
        "state": np.zeros(11),
        "instruction": "open the drawer",
    }
    policy.reset(3)
    actions, _ = policy.predict_chunk(obs, {"t": 0})
    reference = load_policy(world["root"] / "fp32" / "model.pt")
    reference.reset(3)
    expected, _ = reference.predict_chunk(obs, {"t": 0})
    assert actions.dtype == np.float32 and actions.shape == expected.shape
    assert np.all(np.isfinite(actions)) and np.abs(actions - expected).max() < 0.1
