"""Data-parallel training under torchrun with the gloo backend on CPU (pamae.common.distributed).

Two processes, each on half of every batch, must take the steps one process takes on the
whole batch. Not bitwise: the processes' gradients are summed in another order (and PAMAE's
load-balancing term is a function of each half's mean routing). The tolerance is set against
what a real difference looks like: training on half the batch, or with another seed.
"""

import csv
import subprocess
import sys

import pytest
import torch
import yaml
from _policy_data import make_stores, tiny_config

pytestmark = pytest.mark.skipif(not torch.distributed.is_available(), reason="torch without distributed")


def train(processes: int, config, stage, method, out, demos, labels=None, init=None, *extra):
    """`pamae train` as a command: in one process, or under torchrun with `processes`."""
    argv = ["train", "--config", str(config), "--stage", stage, "--method", method, "--out", str(out)]
    argv += ["--demos", *map(str, demos), "--device", "cpu", *extra]
    if labels:
        argv += ["--labels", *map(str, labels)]
    if init:
        argv += ["--init", str(init)]
    launcher = [sys.executable, "-m", "pamae"]
    if processes > 1:
        launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
        launcher += ["--nproc-per-node", str(processes), "-m", "pamae"]
    done = subprocess.run(launcher + argv, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp")
    demos, labels = make_stores(root, count=2, image_size=32)
    config = tiny_config(root / "config.yaml", pretrain_steps=6, finetune_steps=6, checkpoint_every=3)
    train(1, config, "pretrain", "pi0", root / "pre1", demos)
    train(2, config, "pretrain", "pi0", root / "pre2", demos)
    return {"root": root, "demos": demos, "labels": labels, "config": config}


def read_log(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def weights(path):
    return torch.load(path, weights_only=True)["model"]


def distance(a: dict, b: dict, prefix: str = "") -> float:
    """Relative L2 distance between two state dicts, over the float tensors named `prefix`*."""
    keys = [k for k in a if k.startswith(prefix) and a[k].is_floating_point()]
    num = sum((a[k] - b[k]).pow(2).sum() for k in keys)
    den = sum(a[k].pow(2).sum() for k in keys)
    return float((num / den).sqrt())


def half_batch_config(world):
    """The test config with half the batch: what a process training on its slice alone (no
    gradient averaging, or every process on the same slice) would amount to."""
    config = yaml.safe_load(world["config"].read_text())
    config["scales"]["smoke"]["train"]["pretrain"]["batch_size"] = 2
    path = world["root"] / "half.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def test_two_processes_take_the_whole_batch_step(world):
    root, demos = world["root"], world["demos"]
    one, two = weights(root / "pre1" / "model.pt"), weights(root / "pre2" / "model.pt")
    train(1, world["config"], "pretrain", "pi0", root / "seed1", demos, None, None, "--seed", "1")
    train(1, half_batch_config(world), "pretrain", "pi0", root / "half", demos)
    gap = distance(one, two)
    seed_spread = distance(one, weights(root / "seed1" / "model.pt"))
    half_batch = distance(one, weights(root / "half" / "model.pt"))
    # measured 2026-12-17 (docs/measurements.md), 20 steps: gap 3e-5 of the weights' norm
    assert gap < 1e-3 and gap < half_batch / 20 and gap < seed_spread / 1000, (gap, half_batch, seed_spread)
    # rank 0 alone logged every step; the logged loss is the whole batch's
    log1, log2 = (read_log(root / name / "losses.csv") for name in ("pre1", "pre2"))
    assert [r["step"] for r in log1] == [r["step"] for r in log2]
    for a, b in zip(log1, log2, strict=True):
        assert float(a["loss"]) == pytest.approx(float(b["loss"]), rel=1e-4), (a, b)


def test_sparse_experts_fine_tune_under_ddp(world):
    """PAMAE's top-k experts leave some parameters without gradient in a step: DDP must cope
    (find_unused_parameters) and still match the single process."""
    root, config, demos, labels = world["root"], world["config"], world["demos"], world["labels"]
    init = root / "pre1" / "model.pt"
    for name, processes, seed in (("ft1", 1, "0"), ("ft2", 2, "0"), ("ft_seed1", 1, "1")):
        train(processes, config, "finetune", "pamae_pi0", root / name, demos, labels, init, "--seed", seed)
    one, two, other_seed = (weights(root / name / "model.pt") for name in ("ft1", "ft2", "ft_seed1"))
    gap, spread = distance(one, two, "action."), distance(one, other_seed, "action.")  # backbone frozen
    assert gap < spread / 100, (gap, spread)


def test_resume_under_ddp_reaches_the_uninterrupted_weights(world):
    root, config, demos = world["root"], world["config"], world["demos"]
    out = root / "stopped"
    done = train(2, config, "pretrain", "pi0", out, demos, None, None, "--until", "3")
    assert "stopped at step 3/6" in done.stderr and not (out / "model.pt").exists()
    assert torch.load(out / "last.pt", weights_only=True)["step"] == 3
    train(2, config, "pretrain", "pi0", out, demos, None, None, "--resume")
    full, resumed = weights(root / "pre2" / "model.pt"), weights(out / "model.pt")
    for key in full:
        assert torch.equal(full[key], resumed[key]), key
    assert (out / "losses.csv").read_text() == (root / "pre2" / "losses.csv").read_text()
