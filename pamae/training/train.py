"""`pamae train`: pretrain a backbone + dense expert, or fine-tune a method from it (all of it).

    pamae train --stage pretrain --method pi0 --seed 0 --out OUT --demos D1 .. D5
    pamae train --stage finetune --method pamae_pi0 --seed 0 --out OUT --demos D1 .. D5 \
        --labels L1 .. L5 --init PRETRAIN_OUT/model.pt

OUT receives config.yaml (the resolved configuration and arguments), losses.csv (every
log_every steps: the total, each loss term and its weight), validation.csv (held-out L_fm in
raw action units per task, before the first step and then at every checkpoint of a fine-tune,
at the end of a pretraining; see pamae.training.validation),
validation_frames.parquet (the final model's val_fm per held-out frame), last.pt (every
checkpoint_every steps, for --resume) and model.pt (written once, at the end: the run's product).

`--init-backbone CKPT` starts a pretraining's backbone (and its auxiliary heads) from another
checkpoint's, of the same variant, sizes and vocabulary (a study: a backbone taught to locate
things on rendered layouts, docs/protocol.md); everything else starts as in any pretraining.
`--layouts FILE...` (a backbone with a grounding head, either stage: every backbone when
model_common.grounding_weight > 0, as in the workflow) adds, at every step, the grounding loss on
batch_size first frames drawn from `pamae layouts` files (one per task; seeded per step), beside
the demos' terms; logged as `ground_layouts`.

Held-out episodes: the last --holdout-episodes episodes of every store (default
scales.<S>.train.validation_episodes) are never trained on, nor used to fit the normalizer,
T95 or the phi statistics; fine-tuning and a pretraining on the same stores hold out the same
ones, so validation L_fm is clean in both.

Determinism: the model init, the batch order (a seeded permutation per epoch) and the noise
and flow times (a generator seeded per step) are all functions of --seed and the step, so a
resumed run reaches the same weights as an uninterrupted one. Fine-tuning trains the backbone
at train.finetune.backbone_lr and computes its context per batch; with `backbone: frozen` (a
diagnostic) it reads the context from per-store cache files instead (default:
PRETRAIN_OUT/context_cache/, written at the end of pretraining; a missing file is computed and
written once).

Devices and processes (docs/gpu.md): `--device auto|cpu|cuda` (auto = cuda when present) and
`--precision auto|fp32|bf16` (bf16 autocast of the training forward passes; auto = bf16 on
cuda); data, generators and checkpoints stay on the CPU, so the CPU path is bitwise unchanged.
Under torchrun (`torchrun --nproc-per-node N -m pamae train ...`) the N processes split every
batch (pamae.common.distributed); rank 0 writes everything. `--until STEP` stops with a checkpoint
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
from pathlib import Path

import torch

from pamae.common.config import load_config
from pamae.common.device import add_device_arguments, resolve_device, resolve_precision
from pamae.common.distributed import init_world, shutdown
from pamae.common.settings import add_config_arguments, existing_dir, existing_file, non_negative_int
from pamae.models.methods import MethodConfig
from pamae.models.model_config import BACKBONES
from pamae.training.loop import guarded_run, train_run


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument(
        "--method", required=True, help="a key of `methods:`, or pi0/pi05 with --stage pretrain"
    )
    parser.add_argument("--stage", choices=("pretrain", "finetune"), default="finetune")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="run directory to create")
    parser.add_argument("--demos", type=Path, nargs="+", required=True, help="rendered stores, one per task")
    parser.add_argument(
        "--labels", type=Path, nargs="+", default=None, help="phase labels, one per store, same order"
    )
    parser.add_argument(
        "--env-state",
        type=Path,
        nargs="+",
        default=None,
        help="`pamae env-state` files, one per store, same order (privileged diagnostic backbones only)",
    )
    parser.add_argument("--init", type=Path, default=None, help="pretrained model.pt (fine-tuning)")
    parser.add_argument(
        "--init-backbone",
        type=Path,
        default=None,
        help="pretraining only: start the backbone from this checkpoint's (same variant, sizes, vocabulary)",
    )
    parser.add_argument(
        "--layouts",
        type=Path,
        nargs="+",
        default=None,
        help="`pamae layouts` files (one per task) whose first frames co-train the grounding head",
    )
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
        "--live-context", action="store_true", help="backbone: frozen: run it every step, no cache"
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


SINGLE_FILES = ("--init", "--init-backbone")


def check_paths(args: argparse.Namespace) -> None:
    """Every path flag names what it should (a store folder, a file), before anything is read or
    written; the error says what was given instead."""
    for store in args.demos:
        existing_dir(store, "--demos")
    singles = [(flag, [getattr(args, flag[2:].replace("-", "_"), None)]) for flag in SINGLE_FILES]
    multiple = (("--labels", args.labels), ("--env-state", args.env_state), ("--layouts", args.layouts))
    for flag, files in (*multiple, *singles):
        for path in files or []:
            if path is not None:
                existing_file(path, flag)
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out}: is a file; expected a run folder")
    if args.context_cache is not None and args.context_cache.exists() and not args.context_cache.is_dir():
        raise ValueError(f"--context-cache {args.context_cache}: is a file; expected a folder")


def resolve(args: argparse.Namespace) -> tuple[dict, str, MethodConfig, dict]:
    """Config, scale, method and the stage's train settings; errors name the flag or key."""
    config = load_config(args.config, args.scale)
    check_paths(args)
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
            raise ValueError(
                "--init is for --stage finetune; pretraining starts from scratch (or its backbone from "
                "--init-backbone)"
            )
        method = MethodConfig.backbone_only(args.method)
    else:
        entry = config.get("methods", {}).get(args.method, {})
        if entry.get("kind") == "control":
            raise ValueError(
                f"methods.{args.method} is a positive control of {entry['of']!r}: it is never trained; "
                f"evaluate {entry['of']}'s checkpoint with pamae eval --action-noise {entry['action_noise']}"
            )
        method = MethodConfig.from_config(config, args.method)
        if getattr(args, "init_backbone", None) is not None:
            raise ValueError("--init-backbone is for --stage pretrain; fine-tuning starts from --init")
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


def run(args: argparse.Namespace) -> None:
    if args.threads < 1:
        raise ValueError(f"--threads must be positive, got {args.threads}")
    torch.set_num_threads(args.threads)
    config, scale, method, train = resolve(args)
    if args.until is not None and args.until < 1:
        raise ValueError(f"--until must be >= 1, got {args.until}")
    device = resolve_device(args.device)
    world = init_world(device)
    try:
        if world.distributed and device.type == "cuda":
            device = torch.device("cuda", world.local_rank)
        with guarded_run(args, world) as unfinished:
            dtype = resolve_precision(args.precision, device)
            train_run(args, config, scale, method, train, device, dtype, world, unfinished)
    finally:
        shutdown(world)
