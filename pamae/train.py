"""`pamae train`: pretrain a backbone + dense expert, or fine-tune a method with it frozen.

    pamae train --stage pretrain --method pi0 --seed 0 --out OUT --demos D1 .. D5
    pamae train --stage finetune --method pamae_pi0 --seed 0 --out OUT --demos D1 .. D5 \
        --labels L1 .. L5 --init PRETRAIN_OUT/model.pt

OUT receives config.yaml (the resolved configuration and arguments), losses.csv (every
log_every steps: the total, each loss term and its weight), validation.csv (held-out L_fm in
raw action units per task, before the first step and then at every checkpoint of a fine-tune,
at the end of a pretraining; see validation.py),
validation_frames.parquet (the final model's val_fm per held-out frame), last.pt (every
checkpoint_every steps, for --resume) and model.pt (written once, at the end: the run's product).

Held-out episodes: the last --holdout-episodes episodes of every store (default
scales.<S>.train.validation_episodes) are never trained on, nor used to fit the normalizer,
T95 or the phi statistics; fine-tuning and a pretraining on the same stores hold out the same
ones, so validation L_fm is clean in both.

Determinism: the model init, the batch order (a seeded permutation per epoch) and the noise
and flow times (a generator seeded per step) are all functions of --seed and the step, so a
resumed run reaches the same weights as an uninterrupted one. Fine-tuning reads the frozen
backbone's context from per-store cache files (default: PRETRAIN_OUT/context_cache/, written
at the end of pretraining; a missing file is computed and written once).

Devices and processes (docs/gpu.md): `--device auto|cpu|cuda` (auto = cuda when present) and
`--precision auto|fp32|bf16` (bf16 autocast of the training forward passes; auto = bf16 on
cuda); data, generators and checkpoints stay on the CPU, so the CPU path is bitwise unchanged.
Under torchrun (`torchrun --nproc-per-node N -m pamae train ...`) the N processes split every
batch (pamae.distributed); rank 0 writes everything. `--until STEP` stops with a checkpoint
(a time-limited cluster job), to be continued with --resume.

Same run or not: every checkpoint records the run's settings (stage, method, seed, sizes, the
stage's train block, content hashes of the demos, labels, init checkpoint and of the training
code); a resume whose settings differ is refused, naming the keys. `--work-dir W` (what the
workflow passes) trains in W and moves W to OUT only when the run is complete, so OUT is never
half-written, and a W left by a killed run is resumed if its settings match, else started over.
`--overwrite` of an existing OUT (only a directory pamae train wrote) works the same way, in the
sibling .OUT.partial: OUT stays as it was until the new run is complete.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml
from tqdm import tqdm

from pamae.code_inputs import code_inputs
from pamae.config import DEFAULT_CONFIG, load_config
from pamae.data.dataset import DemoData, FrameDataset, PairDataset, store_fingerprint
from pamae.data.store import atomic_file, check_replaceable
from pamae.data.tokenizer import WordTokenizer
from pamae.device import (
    add_device_arguments,
    autocast,
    describe,
    resolve_device,
    resolve_precision,
    to_device,
)
from pamae.distributed import World, init_world, shutdown
from pamae.models.checkpoint import CheckpointError, check_finished, load_checkpoint, save_checkpoint
from pamae.models.config import ACTION_DIM, BACKBONES, MethodConfig, ModelConfig
from pamae.models.context import (
    ContextCache,
    LiveContext,
    backbone_digest,
    cache_file,
    compute_contexts,
    concat_caches,
    load_cache,
    save_cache,
)
from pamae.models.normalize import Normalizer
from pamae.models.objective import draw_noise, finetune_loss, pretrain_loss
from pamae.models.schedule import loss_weights
from pamae.models.vla import VLA, fit_phi_standardization, load_pretrained
from pamae.validation import ValidationSet, frame_losses, frame_table, summary_rows

NORMALIZATION = {"pi0": "zscore", "pi05": "quantile"}
TERMS = ("fm", "phase", "route", "smooth", "lb", "progress", "forward")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", type=Path, default=DEFAULT_CONFIG, help="config file (default config.yaml)"
    )
    parser.add_argument("--scale", default=None, help="scale in the config (default: its `scale`)")
    parser.add_argument(
        "--method", required=True, help="a key of `methods:`, or pi0/pi05 with --stage pretrain"
    )
    parser.add_argument("--stage", choices=("pretrain", "finetune"), default="finetune")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="run directory to create")
    parser.add_argument("--demos", type=Path, nargs="+", required=True, help="rendered stores, one per task")
    parser.add_argument(
        "--labels", type=Path, nargs="+", default=None, help="phase labels, one per store, same order"
    )
    parser.add_argument("--init", type=Path, default=None, help="pretrained model.pt (fine-tuning)")
    parser.add_argument(
        "--holdout-episodes",
        type=int,
        default=None,
        help="validation episodes held out per store (default scales.<S>.train.validation_episodes)",
    )
    parser.add_argument(
        "--context-cache", type=Path, default=None, help="cache dir (default INIT_DIR/context_cache)"
    )
    parser.add_argument(
        "--live-context", action="store_true", help="run the frozen backbone every step, no cache"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing OUT (with --work-dir: once the run is done)",
    )
    parser.add_argument(
        "--work-dir",
        type=Path,
        default=None,
        help="train here, move to OUT when complete; a killed run left here is resumed if its settings match",
    )
    parser.add_argument(
        "--until",
        type=int,
        default=None,
        metavar="STEP",
        help="stop after STEP steps with a checkpoint, no model.pt (continue with --resume)",
    )
    add_device_arguments(parser)


# ----- deterministic streams ---------------------------------------------------------------


def stream_seed(seed: int, stream: int, index: int) -> int:
    return (seed * 1_000_003 + stream * 998_244_353 + index) % (2**63 - 1)


@functools.lru_cache(maxsize=2)
def epoch_order(seed: int, epoch: int, n: int) -> torch.Tensor:
    return torch.randperm(n, generator=torch.Generator().manual_seed(stream_seed(seed, 1, epoch)))


def batch_indices(seed: int, step: int, n: int, batch: int) -> torch.Tensor:
    """Batch `step`: a slice of the seeded permutation of epoch step // (n // batch)."""
    if n < batch:
        raise ValueError(f"the training set has {n} items, fewer than batch_size {batch}")
    epoch, position = divmod(step, n // batch)
    return epoch_order(seed, epoch, n)[position * batch : (position + 1) * batch]


def plain(value):
    """Paths (also inside lists) as strings, for the YAML dump."""
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return str(value) if isinstance(value, Path) else value


def learning_rate(step: int, total: int, base: float, warmup: int) -> float:
    """Linear warm-up, then cosine decay to 10% of the base rate."""
    if step < warmup:
        return base * (step + 1) / warmup
    progress = (step - warmup) / max(total - warmup, 1)
    return base * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0))))


HEADS = ("router.", "phase_head.", "progress_head.", "forward_model.")


def parameter_groups(model: VLA, lr: float, head_lr: float) -> list[dict]:
    """Trainable parameters in two groups: those that start from pretrained weights (lr) and the
    freshly initialized router and heads (head_lr), which have further to travel."""
    pretrained, heads = [], []
    for name, param in model.action.named_parameters():
        if param.requires_grad:
            (heads if name.startswith(HEADS) else pretrained).append(param)
    if next(model.backbone.parameters()).requires_grad:
        pretrained = list(model.backbone.parameters()) + pretrained
    groups = [{"params": pretrained, "lr": lr, "base_lr": lr}]
    if heads:
        groups.append({"params": heads, "lr": head_lr, "base_lr": head_lr})
    return groups


# ----- setup -------------------------------------------------------------------------------


def resolve(args: argparse.Namespace) -> tuple[dict, str, MethodConfig, dict]:
    """Config, scale, method and the stage's train settings; errors name the flag or key."""
    config = load_config(args.config, args.scale)
    scale = config["scale"]
    settings = config["scales"][scale]
    if "model" not in settings or "train" not in settings:
        raise KeyError(f"{args.config}: scales.{scale} needs `model:` and `train:` blocks")
    if args.stage == "pretrain":
        if args.method not in BACKBONES:
            raise ValueError(
                f"--method {args.method!r}: pretraining takes a backbone variant, one of {BACKBONES}"
            )
        if args.init is not None:
            raise ValueError("--init is for --stage finetune; pretraining starts from scratch")
        method = MethodConfig.backbone_only(args.method)
    else:
        entry = config.get("methods", {}).get(args.method, {})
        if entry.get("kind") == "control":
            raise ValueError(
                f"methods.{args.method} is a positive control of {entry['of']!r}: it is never trained; "
                f"evaluate {entry['of']}'s checkpoint with pamae eval --action-noise {entry['action_noise']}"
            )
        method = MethodConfig.from_config(config, args.method)
        if args.init is None:
            raise ValueError(f"--stage finetune --method {args.method} needs --init (a pretrained model.pt)")
        if args.labels is None:
            raise ValueError(
                f"--stage finetune --method {args.method} needs --labels, one file per --demos store"
            )
    if args.labels is not None and len(args.labels) != len(args.demos):
        raise ValueError(f"--labels: got {len(args.labels)} files for {len(args.demos)} --demos stores")
    train = {**settings["train"], **settings["train"][args.stage]}
    if args.holdout_episodes is not None:
        if args.holdout_episodes < 0:
            raise ValueError(f"--holdout-episodes must be >= 0, got {args.holdout_episodes}")
        train["validation_episodes"] = args.holdout_episodes
    return config, scale, method, train


def file_digest(path: Path) -> str:
    with Path(path).open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()[:16]


@functools.cache
def code_digest() -> str:
    """Hash of the sources `pamae train` runs: a resume must not mix two versions of the code."""
    digest = hashlib.sha256()
    for path in code_inputs("pamae.train"):
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:16]


def run_settings(
    args: argparse.Namespace, scale: str, method: MethodConfig, cfg: ModelConfig, train: dict
) -> dict:
    """What makes two invocations the same run (the device and process count do not)."""
    return {
        "stage": args.stage,
        "method": method.to_dict(),
        "seed": args.seed,
        "scale": scale,
        "model": cfg.to_dict(),
        "train": {k: v for k, v in train.items() if k not in ("pretrain", "finetune")},
        "demos": [store_fingerprint(root) for root in args.demos],
        "labels": [file_digest(path) for path in args.labels or []],
        "init": file_digest(args.init) if args.init else "",
        "live_context": bool(args.live_context),
        "code": code_digest(),
    }


def flat(settings: dict, prefix: str = "") -> dict:
    """Nested settings as dotted keys (`train.lr`), for naming what differs."""
    out = {}
    for key, value in settings.items():
        if isinstance(value, dict):
            out.update(flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = json.dumps(value, sort_keys=True, default=str)
    return out


def changed_settings(recorded: dict | None, current: dict) -> list[str]:
    """Dotted keys whose values differ between a checkpoint's settings and this run's."""
    if recorded is None:
        return ["<no settings recorded: written by an older pamae>"]
    a, b = flat(recorded), flat(current)
    return [key for key in sorted(set(a) | set(b)) if a.get(key) != b.get(key)]


def resume_point(out: Path) -> Path | None:
    """The checkpoint a --resume of OUT starts from: model.pt (complete), last.pt or none."""
    for name in ("model.pt", "last.pt"):
        if (out / name).exists():
            return out / name
    return None


def is_training_run(path: Path) -> bool:
    """A directory `pamae train` wrote (what --overwrite may replace)."""
    return any((Path(path) / name).exists() for name in ("last.pt", "model.pt", "losses.csv"))


def work_dir_of(args: argparse.Namespace) -> Path | None:
    """Where the run is written before it is moved to OUT: --work-dir, or for an --overwrite of
    an existing OUT a sibling, so OUT stays as it is until the new run is complete."""
    if args.work_dir is not None:
        if args.work_dir.resolve() == args.out.resolve():
            raise ValueError(f"--work-dir {args.work_dir} is --out itself; give a separate directory")
        return args.work_dir
    if args.overwrite and not args.resume and args.out.exists():
        return args.out.parent / f".{args.out.name}.partial"
    return None


def prepare_work_dir(args: argparse.Namespace, work: Path, settings: dict) -> Path | None:
    """Refuse an existing OUT unless --overwrite/--resume; resume the work dir's last.pt when
    its settings match this run's, else start it over. Returns the checkpoint."""
    out = args.out
    if args.resume and (out / "model.pt").exists():
        print(f"{out}/model.pt exists: the run is complete, nothing to resume", file=sys.stderr)
        return out / "model.pt"
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"{out} already exists; pass --resume to keep it or --overwrite to replace it")
    if (work / "last.pt").exists():
        changed = changed_settings(load_checkpoint(work / "last.pt").get("settings"), settings)
        if not changed:
            return work / "last.pt"
        print(
            f"{work}: not resumed, its settings differ in {', '.join(changed)}; starting over",
            file=sys.stderr,
        )
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    return None


def finish_work_dir(work: Path, out: Path) -> None:
    """Move the complete run from the work dir to OUT (replacing an OUT that --overwrite allowed)."""
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    os.replace(work, out)


def prepare_out(args: argparse.Namespace) -> Path | None:
    """Refuse an existing OUT unless --resume/--overwrite; returns the checkpoint to resume from."""
    out = args.out
    if out.exists():
        if args.resume:
            if (out / "model.pt").exists():
                print(f"{out}/model.pt exists: the run is complete, nothing to resume", file=sys.stderr)
            return resume_point(out)
        raise FileExistsError(
            f"{out} already exists; pass --resume to continue it or --overwrite to replace it"
        )
    out.mkdir(parents=True)
    return None


class CsvLog:
    """A CSV log whose rows are buffered and written with each checkpoint, so the file never
    runs ahead of the checkpoint a resume starts from; a resume keeps the rows with step below
    `keep_below`."""

    def __init__(self, path: Path, columns: list[str], keep_below: int):
        self.path = path
        self.columns = columns
        self.rows: list[dict] = []
        kept = []
        if keep_below > 0 and path.exists():
            with path.open() as f:
                kept = [row for row in csv.DictReader(f) if int(row["step"]) < keep_below]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, self.columns)
            writer.writeheader()
            writer.writerows(kept)

    def flush(self) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.columns).writerows(self.rows)
        self.rows = []


class LossLog(CsvLog):
    """OUT/losses.csv: the total, each loss term and its weight, every log_every steps."""

    def __init__(self, path: Path, resume_step: int):
        super().__init__(path, ["step", "lr", "loss", *TERMS, *(f"w_{t}" for t in TERMS[1:])], resume_step)

    def add(self, step: int, lr: float, loss: float, terms: dict, weights: dict) -> None:
        row = {"step": step, "lr": f"{lr:.6g}", "loss": f"{loss:.6g}"}
        row.update({t: f"{v.item():.6g}" for t, v in terms.items()})
        row.update({f"w_{t}": f"{w:.6g}" for t, w in weights.items()})
        self.rows.append(row)


class ValidationLog(CsvLog):
    """OUT/validation.csv: held-out val_fm per task after `step` training steps (0 = the start).
    A resume from step S keeps the rows up to S (the row at S was written with its checkpoint)."""

    def __init__(self, path: Path, resume_step: int):
        super().__init__(path, ["step", "task", "val_fm", "frames"], resume_step + 1 if resume_step else 0)

    def add(self, step: int, table) -> None:
        for row in summary_rows(step, table):
            self.rows.append({**row, "val_fm": f"{row['val_fm']:.6g}"})


def build_cache(live: LiveContext, data: DemoData, files: list[Path]) -> ContextCache:
    """h_t of every frame: read each store's cache file, computing (and writing) missing ones."""
    parts = []
    with tqdm(total=data.num_frames, desc="context cache", mininterval=5.0) as bar:
        for source, path in zip(data.sources, files, strict=True):
            if path.exists():
                parts.append(load_cache(path, source.stop - source.start))
                bar.update(source.stop - source.start)
                continue
            part = compute_contexts(live, source.start, source.stop, progress=bar.update)
            save_cache(path, part)
            parts.append(part)
    return concat_caches(parts)


@dataclass
class Setup:
    """What the training loop needs, built differently by the two stages."""

    model: VLA
    normalizer: Normalizer
    tokenizer: WordTokenizer
    data: DemoData
    dataset: FrameDataset
    t95: float
    image_size: int
    contexts: Callable | None = None  # fine-tuning: global frame index -> (h_t, mask)
    validation: ValidationSet | None = None  # held-out frames, fixed noise and tau
    val_contexts: Callable | None = None  # h_t of the validation frames (live in pretraining)


def setup_pretrain(
    args: argparse.Namespace, method: MethodConfig, cfg: ModelConfig, holdout: int, device: torch.device
) -> Setup:
    """Fresh backbone + dense expert; vocabulary, normalizer and T95 fitted on the training
    episodes of these demos."""
    data = DemoData(args.demos, args.labels, load_images=True)
    held = data.holdout(holdout)
    tokenizer = WordTokenizer.build(data.instructions)
    train_frames = data.frames_of(~held)
    normalizer = Normalizer.fit(
        NORMALIZATION[method.backbone], data.state[train_frames].numpy(), data.action[train_frames].numpy()
    )
    model = VLA(method, cfg, len(tokenizer)).to(device)
    t95 = data.t95(~held)
    dataset = FrameDataset(data, tokenizer, cfg.horizon, cfg.max_tokens, t95, episodes=~held)
    setup = Setup(model, normalizer, tokenizer, data, dataset, t95, int(data.images.shape[2]))
    if held.any():
        setup.validation = ValidationSet.build(dataset, held)
        setup.val_contexts = LiveContext(model, dataset, normalizer)
    return setup


def check_init(
    args: argparse.Namespace, init: dict, method: MethodConfig, cfg: ModelConfig, scale: str
) -> None:
    where = f"--init {args.init}"
    check_finished(init, where)
    if init.get("stage") != "pretrain":
        raise CheckpointError(f"{where}: expected a pretraining checkpoint, got stage {init.get('stage')!r}")
    if init["method"]["backbone"] != method.backbone:
        raise CheckpointError(
            f"{where}: backbone {init['method']['backbone']!r}, "
            f"but methods.{method.name}.backbone is {method.backbone!r}"
        )
    if init["model_config"] != cfg.to_dict():
        raise CheckpointError(f"{where}: model sizes differ from scales.{scale}.model in {args.config}")


def setup_finetune(
    args: argparse.Namespace,
    method: MethodConfig,
    cfg: ModelConfig,
    init: dict,
    train: dict,
    holdout: int,
    device: torch.device,
) -> Setup:
    """The pretrained VLA with its action module replaced by the method's, backbone frozen;
    vocabulary and normalizer come from pretraining, T95 from these demos' training episodes.
    `action_init: fresh` keeps only the backbone: the action module starts from its own init."""
    tokenizer = WordTokenizer(init["vocab"])
    normalizer = Normalizer.from_dict(init["normalizer"])
    model = VLA(method, cfg, len(tokenizer))
    if train.get("action_init", "pretrained") == "fresh":
        backbone = {
            k.removeprefix("backbone."): v for k, v in init["model"].items() if k.startswith("backbone.")
        }
        model.backbone.load_state_dict(backbone)
    else:
        load_pretrained(
            model,
            init["model"],
            method.upcycle_noise,
            torch.Generator().manual_seed(stream_seed(args.seed, 3, 0)),
        )
    model.freeze_backbone()
    model.to(device)  # the context cache below is computed on the device
    files = None
    if not args.live_context:
        cache_dir = args.context_cache or Path(args.init).parent / "context_cache"
        key = backbone_digest(model, tokenizer.vocab)
        files = [cache_file(cache_dir, key, store_fingerprint(root)) for root in args.demos]
    data = DemoData(args.demos, args.labels, load_images=files is None or not all(f.exists() for f in files))
    if not data.has_labels:
        raise ValueError("fine-tuning needs a phase label for every frame (--labels)")
    held = data.holdout(holdout)
    t95 = data.t95(~held)
    dataset = PairDataset(data, tokenizer, cfg.horizon, cfg.max_tokens, t95, episodes=~held)
    fit_phi_standardization(model, dataset.phi[dataset.items])  # phi mean/std of the training frames
    live = LiveContext(model, dataset, normalizer) if data.images is not None else None
    if files is None:
        contexts = live
    else:
        contexts = build_cache(live, data, files)
        data.images = None  # the cache replaces the images; free them
    setup = Setup(model, normalizer, tokenizer, data, dataset, t95, int(init["image_size"]), contexts)
    if held.any():
        setup.validation = ValidationSet.build(dataset, held)
        setup.val_contexts = contexts
    return setup


def restore(path: Path, settings: dict, setup: Setup, optimizer) -> int:
    """Load model, optimizer and RNG from a checkpoint of this same run; returns its step."""
    state = load_checkpoint(path)
    changed = changed_settings(state.get("settings"), settings)
    if changed:
        raise CheckpointError(
            f"{path} belongs to another run: its settings differ in {', '.join(changed)}; "
            "pass --overwrite to start over"
        )
    setup.model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["rng"]["torch"])
    return int(state["step"])


# ----- the run -----------------------------------------------------------------------------


class StageLoss(torch.nn.Module):
    """The stage's loss as a module's forward, so DistributedDataParallel can wrap it (its
    gradient hooks are armed by the forward call); without torchrun it is called directly.

    Under torchrun, L_fm's gradient is reweighted by this slice's share of the batch's valid
    chunk steps (a masked mean is not the mean of the slices' masked means), so the averaged
    gradient of L_fm is the whole batch's (and the logged L_fm, a mean over the processes, too)."""

    def __init__(self, model: VLA, setup: Setup, finetuning: bool, world: World):
        super().__init__()
        self.model, self.setup, self.finetuning, self.world = model, setup, finetuning, world

    def forward(self, batch: dict, noise: torch.Tensor, tau: torch.Tensor, weights: dict):
        if not self.finetuning:
            loss, terms = pretrain_loss(self.model, batch, self.setup.normalizer, noise, tau)
            mask = batch["action_mask"]
        else:
            loss, terms = finetune_loss(
                self.model, batch, self.setup.contexts, self.setup.normalizer, weights, noise, tau
            )
            mask = torch.cat([batch["prev"]["action_mask"], batch["cur"]["action_mask"]])
        if self.world.distributed:
            share = self.world.share(mask.sum().float().clamp_min(1.0))
            loss = loss + (share - 1.0) * terms["fm"]
            terms = {**terms, "fm": share * terms["fm"]}  # its mean over the processes: the batch's L_fm
        return loss, terms


def distribute(loss_fn: StageLoss, world: World, device: torch.device) -> torch.nn.Module:
    if not world.distributed:
        return loss_fn
    # sparse experts leave the unselected ones without gradient: find_unused_parameters
    return torch.nn.parallel.DistributedDataParallel(
        loss_fn,
        device_ids=[device.index] if device.type == "cuda" else None,
        find_unused_parameters=True,
        broadcast_buffers=False,
    )


def run(args: argparse.Namespace) -> None:
    if args.threads:
        torch.set_num_threads(args.threads)
    config, scale, method, train = resolve(args)
    if args.until is not None and args.until < 1:
        raise ValueError(f"--until must be >= 1, got {args.until}")
    device = resolve_device(args.device)
    world = init_world(device)
    try:
        if world.distributed and device.type == "cuda":
            device = torch.device("cuda", world.local_rank)
        train_run(
            args, config, scale, method, train, device, resolve_precision(args.precision, device), world
        )
    finally:
        shutdown(world)


def train_run(
    args: argparse.Namespace,
    config: dict,
    scale: str,
    method: MethodConfig,
    train: dict,
    device: torch.device,
    dtype: torch.dtype | None,
    world: World,
) -> None:
    cfg = ModelConfig.from_config(config, scale)
    init = load_checkpoint(args.init) if args.stage == "finetune" else None
    if init is not None:
        check_init(args, init, method, cfg, scale)
    settings = run_settings(args, scale, method, cfg, train)
    if args.overwrite and args.out.exists():
        check_replaceable(args.out, is_training_run, "a training run")
        inputs = [*args.demos, *(args.labels or []), *([args.init] if args.init else [])]
        inside = [path for path in inputs if Path(path).resolve().is_relative_to(args.out.resolve())]
        if inside:
            raise ValueError(
                f"--overwrite refuses to replace {args.out}: it holds {inside[0]}, an input of this run"
            )
    work_dir = work_dir_of(args)
    work = work_dir or args.out  # where this run writes; moved to OUT at the end
    with world.main_first():  # rank 0 prepares OUT (and writes context caches) before the others read
        if world.main:
            resume_from = prepare_out(args) if work_dir is None else prepare_work_dir(args, work, settings)
        else:
            resume_from = resume_point(work) if args.resume or work_dir else None
        if resume_from is not None and resume_from.name == "model.pt":
            return
        torch.manual_seed(args.seed)
        holdout = int(train["validation_episodes"])  # required by the schema; --holdout-episodes overrides
        try:
            if init is None:
                setup = setup_pretrain(args, method, cfg, holdout, device)
            else:
                setup = setup_finetune(args, method, cfg, init, train, holdout, device)
        except BaseException:
            if world.main and resume_from is None and work.is_dir() and not any(work.iterdir()):
                work.rmdir()  # an input error leaves no empty OUT that a rerun would call "already exists"
            raise
    model = setup.model
    if isinstance(setup.contexts, ContextCache):
        setup.contexts = setup.contexts.on(device)
    if isinstance(setup.val_contexts, ContextCache):
        setup.val_contexts = setup.val_contexts.on(device)
    trainable = [p for p in model.parameters() if p.requires_grad]
    groups = parameter_groups(model, train["lr"], train.get("head_lr", train["lr"]))
    optimizer = torch.optim.AdamW(groups, weight_decay=train["weight_decay"])
    total, batch_size = int(train["steps"]), int(train["batch_size"])
    stop = total if args.until is None else min(args.until, total)
    rows = world.rows(batch_size)
    start = 0 if resume_from is None else restore(resume_from, settings, setup, optimizer)
    if world.main:
        print(f"{describe(device, dtype)}, {world.size} process(es)", file=sys.stderr)
        if start:
            print(f"resuming {work} at step {start}/{total}", file=sys.stderr)
        run_args = {k: plain(v) for k, v in vars(args).items() if not callable(v)}
        (work / "config.yaml").write_text(
            yaml.safe_dump({"args": run_args, "config": config}, sort_keys=False)
        )

    def payload(step: int) -> dict:
        return {
            "model": {key: value.cpu() for key, value in model.state_dict().items()},
            "optimizer": optimizer.state_dict(),
            "step": step,
            "total_steps": total,
            "rng": {"torch": torch.get_rng_state()},
            "config": config,
            "scale": scale,
            "stage": args.stage,
            "seed": args.seed,
            "method": method.to_dict(),
            "model_config": cfg.to_dict(),
            "normalizer": setup.normalizer.to_dict(),
            "t95": setup.t95,
            "vocab": setup.tokenizer.vocab,
            "image_size": setup.image_size,
            "demos": plain(args.demos),
            "labels": plain(args.labels or []),
            "init": str(args.init or ""),
            "settings": settings,
        }

    log = LossLog(work / "losses.csv", start) if world.main else None
    val_log = ValidationLog(work / "validation.csv", start) if world.main else None

    def score():
        """val_fm of every held-out frame, as a table (None without held-out episodes)."""
        if setup.validation is None:
            return None
        losses = frame_losses(model, setup.dataset, setup.validation, setup.val_contexts, setup.normalizer)
        return frame_table(setup.dataset, setup.validation, losses)

    def validate(step: int):
        """Score the held-out frames and log their per-task means at `step` (rank 0 only)."""
        table = score() if world.main else None
        if table is not None:
            val_log.add(step, table)
        return table

    if start == 0:
        validate(0)
    model.train()
    engine = distribute(StageLoss(model, setup, init is not None, world), world, device)
    last_good, t0, final_table = start, time.time(), None
    bar = tqdm(
        range(start, stop),
        initial=start,
        total=total,
        desc=f"{args.stage} {method.name}",
        mininterval=2.0,
        disable=not world.main,
    )
    for step in bar:
        factor = learning_rate(step, total, 1.0, int(train["warmup_steps"]))
        for group in optimizer.param_groups:
            group["lr"] = group["base_lr"] * factor
        lr = train["lr"] * factor
        # the global batch and its noise, the same in every process; this process takes `rows`
        index = batch_indices(args.seed, step, len(setup.dataset), batch_size)[rows]
        noise, tau = draw_noise(
            batch_size,
            cfg.horizon,
            ACTION_DIM,
            torch.Generator().manual_seed(stream_seed(args.seed, 2, step)),
        )
        batch = to_device(setup.dataset.__getitems__(index.tolist()), device)
        weights = {} if init is None else loss_weights(method, step, total)
        with autocast(device, dtype):
            loss, terms = engine(batch, noise[rows].to(device), tau[rows].to(device), weights)
        if not torch.isfinite(loss):
            if world.main:
                log.add(step, lr, loss.item(), terms, weights)
                log.flush()
            values = ", ".join(f"{k}={v.item():.4g}" for k, v in terms.items())
            raise FloatingPointError(
                f"{work}: non-finite loss at step {step} ({values}); training stopped. "
                f"The last good checkpoint, {work / 'last.pt'} (step {last_good}), is untouched."
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, train["grad_clip"])
        optimizer.step()
        if step % train["log_every"] == 0 or step + 1 == total:
            logged = world.mean(torch.stack([loss.detach(), *(v.detach() for v in terms.values())]))
            if world.main:
                log.add(step, lr, logged[0].item(), dict(zip(terms, logged[1:], strict=True)), weights)
                bar.set_postfix(loss=f"{logged[0].item():.4f}", refresh=False)
        regular = (step + 1) % train["checkpoint_every"] == 0 or step + 1 == total
        if (regular or step + 1 == stop) and world.main:
            # fine-tuning validates at every checkpoint (cached context: about a second);
            # pretraining, whose validation runs the backbone on the images, at the end only
            if regular and (init is not None or step + 1 == total):
                final_table = validate(step + 1)
            log.flush()
            val_log.flush()
            save_checkpoint(work / "last.pt", payload(step + 1))
            last_good = step + 1
    bar.close()
    if not world.main:
        return
    frames = (stop - start) * batch_size * (1 if init is None else 2)
    print(f"{args.stage} {method.name}: {frames / max(time.time() - t0, 1e-9):.1f} frames/s", file=sys.stderr)
    if stop < total:
        print(f"stopped at step {stop}/{total} (--until); continue with --resume", file=sys.stderr)
        return
    final = payload(total)
    if setup.validation is not None:
        if start == total:  # resumed a finished run: score the final model once more
            final_table = score()
        with atomic_file(work / "validation_frames.parquet", overwrite=True) as tmp:
            final_table.to_parquet(tmp, index=False)
    if init is None:
        write_pretrain_cache(setup, work / "context_cache")
    save_checkpoint(work / "model.pt", final)
    if work_dir is not None:
        finish_work_dir(work, args.out)


def write_pretrain_cache(setup: Setup, cache_dir: Path) -> None:
    """After pretraining, write the now-frozen backbone's context for the training stores, so
    the fine-tuning runs of this backbone read it instead of recomputing it."""
    setup.model.freeze_backbone()
    key = backbone_digest(setup.model, setup.tokenizer.vocab)
    files = [cache_file(cache_dir, key, source.fingerprint) for source in setup.data.sources]
    build_cache(LiveContext(setup.model, setup.dataset, setup.normalizer), setup.data, files)
