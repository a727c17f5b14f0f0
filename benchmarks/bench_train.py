"""Training throughput of the real `pamae train` on real stores, and where each step's time goes.

    python benchmarks/bench_train.py --pretrain-demos results/cpu/pretrain_rendered/* \
        --demos results/cpu/rendered/* --labels results/cpu/labels/*.parquet \
        --out /tmp/trainbench [--scale cpu] [--steps 200] [--methods pi0 pamae_pi0] [--threads 1] \
        [--cprofile 25] [--pretrained EARLIER_OUT]

Runs `pamae.training.train.run` (what `pamae train` runs) with the scale's settings but --steps steps:
first pretraining of each backbone the methods need (on --pretrain-demos, holding out no
episodes when they differ from --demos, as workflow/rules/train.smk does), then fine-tuning of
each method from it (on --demos with --labels; under full fine-tuning every fine-tune decodes
the stores and runs the backbone per batch; with `backbone: frozen` the first fine-tune of a
backbone computes the context cache of those stores and the later ones read it). --pretrained
EARLIER_OUT skips the pretraining and fine-tunes from that earlier run's models and cache instead.

Prints per run the frames/s that train.py itself reports (the step loop, with its validations
and checkpoints), the frames/s of the steps alone, the milliseconds per step spent in each part
(batch: gathering and collating the dataset rows; context: the context-cache lookup, or the
live backbone; forward: the loss without the context; backward; grad clip; optimizer; other:
the rest of the loop) and the seconds outside the steps (setup: reading the stores, PNG
decoding, the context cache; validation; checkpoints). The parts are timed by wrapping the
functions train.py calls (a wrapper costs about a microsecond per call); --cprofile N also
prints each run's N functions of highest own time. Output goes under --out (replaced).
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import functools
import io
import pstats
import re
import shutil
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch
import torch.optim.optimizer as optimizer_hooks
import yaml

import pamae.data.dataset as dataset_module
import pamae.training.context as context_module
import pamae.training.loop as loop
import pamae.training.setup as setup_module
import pamae.training.train as train
from pamae.common.config import DEFAULT_CONFIG, load_config
from pamae.models.methods import MethodConfig

RATE = re.compile(r"^(pretrain|finetune) \S+: ([0-9.]+) frames/s$", re.MULTILINE)
# (owner, attribute, label): what train.py calls, timed under a label
TIMED = [
    (loop, "setup_pretrain", "setup"),
    (loop, "setup_finetune", "setup"),
    (dataset_module.DemoData, "__init__", "read stores"),
    (dataset_module, "decode_images", "decode PNG"),
    (setup_module, "build_cache", "context cache"),
    (setup_module, "compute_contexts", "compute"),
    (setup_module, "load_cache", "load"),
    (dataset_module.FrameDataset, "__getitems__", "batch"),
    (dataset_module.PairDataset, "__getitems__", "batch"),
    (context_module.ContextCache, "__call__", "context"),
    (context_module.LiveContext, "__call__", "context"),
    (loop, "pretrain_loss", "forward"),
    (loop, "finetune_loss", "forward"),
    (torch.Tensor, "backward", "backward"),
    (torch.nn.utils, "clip_grad_norm_", "grad clip"),
    (loop, "frame_losses", "validation"),
    (loop, "frame_table", "validation table"),
    (loop, "save_checkpoint", "checkpoint"),
    (loop, "write_pretrain_cache", "pretrain cache"),
]
STEP_PARTS = ("batch", "context", "forward", "backward", "grad clip", "optimizer")


class Timers:
    """Inclusive seconds of each call, per call path ('setup/read stores', 'forward/context', ...)."""

    def __init__(self):
        self.calls: dict[str, list[float]] = defaultdict(list)
        self.stack: list[str] = []
        self.starts: list[float] = []
        self.undo: list = []

    def enter(self, label: str) -> None:
        self.stack.append(label)
        self.starts.append(time.perf_counter())

    def leave(self) -> None:
        self.calls["/".join(self.stack)].append(time.perf_counter() - self.starts.pop())
        self.stack.pop()

    @property
    def seconds(self) -> dict[str, float]:
        return {path: sum(times) for path, times in self.calls.items()}

    def wrap(self, owner, name: str, label: str) -> None:
        original = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)

        @functools.wraps(original)
        def timed(*args, **kwargs):
            self.enter(label)
            try:
                return original(*args, **kwargs)
            finally:
                self.leave()

        setattr(owner, name, timed)
        self.undo.append((owner, name, original))

    def __enter__(self) -> Timers:
        for owner, name, label in TIMED:
            self.wrap(owner, name, label)
        self.hooks = [
            optimizer_hooks.register_optimizer_step_pre_hook(lambda *_: self.enter("optimizer")),
            optimizer_hooks.register_optimizer_step_post_hook(lambda *_: self.leave()),
        ]
        return self

    def __exit__(self, *exc) -> None:
        for owner, name, original in reversed(self.undo):
            setattr(owner, name, original)
        for hook in self.hooks:
            hook.remove()

    def own(self, path: str) -> float:
        """Seconds of `path` less those of the timed calls directly inside it."""
        seconds, depth = self.seconds, path.count("/") + 1
        inner = sum(s for p, s in seconds.items() if p.startswith(path + "/") and p.count("/") == depth)
        return seconds.get(path, 0.0) - inner

    def tree(self, root: str) -> str:
        """'root 12.3 s (child 1.0 s, child 2.0 s (grandchild ...))'."""
        depth = root.count("/") + 1
        children = [p for p in self.seconds if p.startswith(root + "/") and p.count("/") == depth]
        text = f"{root.rsplit('/', 1)[-1]} {self.seconds.get(root, 0.0):.2f} s"
        return text + (f" ({', '.join(self.tree(c) for c in children)})" if children else "")


def bench_config(args: argparse.Namespace) -> Path:
    """The config with both stages' steps set to --steps (validated by load_config)."""
    config = yaml.safe_load(Path(args.config).read_text())
    config["scale"] = args.scale
    for stage in ("pretrain", "finetune"):
        config["scales"][args.scale]["train"][stage]["steps"] = args.steps
    path = args.out / "config.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    load_config(path, args.scale)
    return path


def train_once(argv: list[str], profile: int) -> tuple[float, Timers, str]:
    """`pamae train ARGV` in this process: train.py's frames/s, the timers and the profile's
    top `profile` functions (empty when 0)."""
    parser = argparse.ArgumentParser()
    train.add_arguments(parser)
    targs = parser.parse_args(argv)
    stderr = io.StringIO()
    profiler = cProfile.Profile() if profile else None
    with Timers() as timers, contextlib.redirect_stderr(stderr):
        if profiler:
            profiler.enable()
        train.run(targs)
        if profiler:
            profiler.disable()
    found = RATE.findall(stderr.getvalue())
    if not found:
        raise RuntimeError(f"pamae train {' '.join(argv)} printed no frames/s:\n{stderr.getvalue()}")
    text = io.StringIO()
    if profiler:
        pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(profile)
    return float(found[-1][1]), timers, text.getvalue()


def report(name: str, stage: str, steps: int, frames_per_step: int, rate: float, timers: Timers) -> None:
    """One run's figures (see the module docstring)."""
    loop = steps * frames_per_step / rate
    parts = {part: timers.own(part) for part in STEP_PARTS}
    parts["forward"] = timers.own("forward")  # the context inside the loss is its own part
    parts["context"] = timers.seconds.get("forward/context", 0.0)
    # inside the loop: every validation but the one before the first step, every checkpoint but
    # the final model.pt
    outside = {
        "validation": timers.calls["validation"][1:],
        "validation table": timers.calls["validation table"][1:],
        "checkpoint": timers.calls["checkpoint"][:-1],
    }
    outside = {key: sum(times) for key, times in outside.items()}
    parts["other"] = loop - sum(parts.values()) - sum(outside.values())
    step_seconds = sum(parts.values())
    print(
        f"{stage:8s} {name}: {steps} steps x {frames_per_step} frames: {rate:.1f} frames/s (train.py), "
        f"{steps * frames_per_step / step_seconds:.1f} frames/s (steps alone)"
    )
    print("  per step, ms: " + "  ".join(f"{k} {v / steps * 1e3:.2f}" for k, v in parts.items()))
    tail = [timers.tree("setup"), *(f"{k} {timers.seconds.get(k, 0.0):.2f} s" for k in outside)]
    if "pretrain cache" in timers.seconds:
        tail.append(timers.tree("pretrain cache"))
    print("  outside the steps: " + "; ".join(tail))
    sys.stdout.flush()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--scale", default="cpu")
    parser.add_argument("--demos", type=Path, nargs="+", required=True, help="fine-tuning stores")
    parser.add_argument("--labels", type=Path, nargs="+", required=True, help="their phase labels")
    parser.add_argument(
        "--pretrain-demos", type=Path, nargs="+", default=None, help="pretraining stores (default --demos)"
    )
    parser.add_argument("--out", type=Path, required=True, help="scratch directory (replaced)")
    parser.add_argument("--steps", type=int, default=200, help="steps of every run")
    parser.add_argument("--methods", nargs="+", default=["pi0", "pamae_pi0"], help="methods to fine-tune")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the DAG's default: 1)")
    parser.add_argument("--cprofile", type=int, default=0, help="print each run's top N functions")
    parser.add_argument(
        "--pretrained",
        type=Path,
        default=None,
        help="an earlier --out: skip pretraining, fine-tune from its BACKBONE/model.pt (and its cache)",
    )
    args = parser.parse_args()
    if args.pretrained is not None and args.pretrained.resolve() == args.out.resolve():
        parser.error("--pretrained must be another directory than --out (which is replaced)")
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    config_path = bench_config(args)
    config = load_config(config_path, args.scale)
    batch = {s: int(config["scales"][args.scale]["train"][s]["batch_size"]) for s in ("pretrain", "finetune")}
    pre_demos = args.pretrain_demos or args.demos
    distinct = [p.resolve() for p in pre_demos] != [p.resolve() for p in args.demos]
    common = ["--config", str(config_path), "--scale", args.scale, "--seed", str(args.seed)]
    common += ["--threads", str(args.threads)]
    print(
        f"scale {args.scale}, {args.steps} steps per run, torch {torch.__version__}, "
        f"{args.threads} thread(s); pretraining on {len(pre_demos)} stores"
        f"{' (a split of their own: nothing held out)' if distinct else ''}, fine-tuning on {len(args.demos)}"
    )
    backbones = list(dict.fromkeys(MethodConfig.from_config(config, m).backbone for m in args.methods))
    for backbone in backbones if args.pretrained is None else []:
        argv = [*common, "--stage", "pretrain", "--method", backbone, "--out", str(args.out / backbone)]
        argv += ["--demos", *map(str, pre_demos), *(["--holdout-episodes", "0"] if distinct else [])]
        rate, timers, profile = train_once(argv, args.cprofile)
        report(backbone, "pretrain", args.steps, batch["pretrain"], rate, timers)
        print(profile, end="")
    for name in args.methods:
        backbone = MethodConfig.from_config(config, name).backbone
        argv = [*common, "--stage", "finetune", "--method", name, "--out", str(args.out / f"ft-{name}")]
        init = (args.pretrained or args.out) / backbone / "model.pt"
        argv += ["--init", str(init), "--demos", *map(str, args.demos)]
        argv += ["--labels", *map(str, args.labels)]
        rate, timers, profile = train_once(argv, args.cprofile)
        report(name, "finetune", args.steps, 2 * batch["finetune"], rate, timers)
        print(profile, end="")


if __name__ == "__main__":
    main()
