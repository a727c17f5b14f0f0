"""benchmarks/bench_train.py at a tiny size: it trains through `pamae train`'s own functions and
prints frames/s and the time breakdown of every run."""

import re
import subprocess
import sys
from pathlib import Path

import torch
from _policy_data import make_store, make_stores, tiny_config

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_train.py"
NUMBER = r"([0-9]+\.[0-9]+)"
PARTS = ("batch", "context", "forward", "backward", "grad clip", "optimizer", "other")


def test_bench_train_prints_rates_and_breakdown(tmp_path):
    demos, labels = make_stores(tmp_path / "finetune", count=2)
    pretrain = [make_store(tmp_path / "pretrain" / f"task{k}", k, seed=10 + k)[0] for k in range(2)]
    config = tiny_config(tmp_path / "config.yaml")
    out = tmp_path / "bench"
    command = [sys.executable, str(SCRIPT), "--config", config, "--scale", "smoke", "--steps", "4"]
    command += ["--pretrain-demos", *pretrain, "--demos", *demos, "--labels", *labels, "--out", out]
    command += ["--methods", "pi0", "pamae_pi0"]
    result = subprocess.run(list(map(str, command)), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    lines = result.stdout.splitlines()
    assert lines[0].startswith("scale smoke, 4 steps per run") and "nothing held out" in lines[0]
    runs = {}
    for i, line in enumerate(lines):
        found = re.fullmatch(
            rf"(pretrain|finetune) +(\S+): 4 steps x (\d+) frames: {NUMBER} frames/s \(train.py\), "
            rf"{NUMBER} frames/s \(steps alone\)",
            line,
        )
        if found:
            stage, name, frames, rate, steps_rate = found.groups()
            runs[stage, name] = (int(frames), float(rate), float(steps_rate), lines[i + 1], lines[i + 2])
    assert list(runs) == [("pretrain", "pi0"), ("finetune", "pi0"), ("finetune", "pamae_pi0")]
    for (stage, name), (frames, rate, steps_rate, per_step, outside) in runs.items():
        assert frames == (4 if stage == "pretrain" else 8), (stage, name)  # a pair is two frames
        assert 0 < rate <= steps_rate * 1.001, (stage, name)  # the steps alone leave validation out
        shown = re.findall(r"([a-z ]+?) (-?[0-9]+\.[0-9]+)", per_step.removeprefix("  per step, ms: "))
        assert [part.strip() for part, _ in shown] == list(PARTS), per_step
        assert float(shown[PARTS.index("forward")][1]) > 0 and float(shown[PARTS.index("backward")][1]) > 0
        assert outside.startswith("  outside the steps: setup "), outside
    assert "decode PNG" in runs["pretrain", "pi0"][4] and "pretrain cache" in runs["pretrain", "pi0"][4]
    # full fine-tuning: each fine-tune decodes its stores (not those of the pretraining) and runs
    # the backbone per batch, no context cache
    for name in ("pi0", "pamae_pi0"):
        outside = runs["finetune", name][4]
        assert "decode PNG" in outside and "compute" not in outside and "load" not in outside, outside
    assert torch.load(out / "ft-pamae_pi0" / "model.pt", weights_only=True)["step"] == 4
