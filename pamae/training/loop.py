"""The training loop of both stages: batches, noise, loss, optimizer steps, logs, checkpoints,
validation, and the final model.pt."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

import torch
import yaml
from tqdm import tqdm

from pamae.common.atomic import atomic_file, check_replaceable
from pamae.common.device import autocast, describe, to_device
from pamae.common.distributed import World
from pamae.common.table_digest import write_table
from pamae.models.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ACTION_DIM, ModelConfig
from pamae.models.vla import VLA
from pamae.training.context import ContextCache, LiveContext
from pamae.training.ema import WeightAverage
from pamae.training.failures import UnfinishedRun, write_failure
from pamae.training.logs import LossLog, ValidationLog
from pamae.training.objective import auxiliary_term_names, draw_noise, finetune_loss, pretrain_loss
from pamae.training.run_dir import (
    OPTIONAL_FILES,
    changed_settings,
    finish_work_dir,
    is_training_run,
    plain,
    prepare_out,
    prepare_work_dir,
    resume_point,
    run_locks,
    run_settings,
    work_dir_of,
)
from pamae.training.setup import (
    Setup,
    check_init,
    parameter_groups,
    setup_finetune,
    setup_pretrain,
    write_pretrain_cache,
)
from pamae.training.streams import batch_indices, learning_rate, stream_seed
from pamae.training.validation import frame_losses, frame_table


def restore(path: Path, settings: dict, setup: Setup, optimizer, average: WeightAverage) -> int:
    """Load model, weight average, optimizer and RNG from a checkpoint of this same run; returns
    its step."""
    state = load_checkpoint(path)
    changed = changed_settings(state.get("settings"), settings)
    if changed:
        raise CheckpointError(
            f"{path} belongs to another run: its settings differ in {', '.join(changed)}; "
            "pass --overwrite to start over"
        )
    setup.model.load_state_dict(state["model"])
    average.load_state_dict(state.get("ema"))
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["rng"]["torch"])
    return int(state["step"])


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


def write_checkpoint(path: Path, payload: dict) -> None:
    """save_checkpoint, a failed write raised as an OSError that names the file, the errno and
    the free space (torch's writer raises a RuntimeError that says none of them)."""
    try:
        save_checkpoint(path, payload)
    except (OSError, RuntimeError) as err:
        raise write_failure(path, err) from err


@contextmanager
def guarded_run(args: argparse.Namespace, world: World) -> Iterator[UnfinishedRun]:
    """The main process holds the locks of OUT (and --work-dir) throughout, so a second writer
    of OUT is refused before it removes or stages anything; a run that fails leaves its
    checkpoint or nothing (failures). Yields the record of what the run has staged."""
    unfinished = UnfinishedRun()
    with run_locks(args) if world.main else nullcontext():
        try:
            yield unfinished
        except BaseException as err:
            if world.main:
                unfinished.discard(err)
            raise


def train_run(
    args: argparse.Namespace,
    config: dict,
    scale: str,
    method: MethodConfig,
    train: dict,
    device: torch.device,
    dtype: torch.dtype | None,
    world: World,
    unfinished: UnfinishedRun,
) -> None:
    """Train inside guarded_run, which gives `unfinished`."""
    cfg = ModelConfig.from_config(config, scale)
    init = load_checkpoint(args.init) if args.stage == "finetune" else None
    if init is not None:
        check_init(args, init, method, cfg, scale)
    settings = run_settings(args, scale, method, cfg, train)
    if args.overwrite and args.out.exists():
        check_replaceable(args.out, is_training_run, "a training run")
        singles = [path for path in (args.init, *(getattr(args, k, None) for k in OPTIONAL_FILES)) if path]
        inputs = [*args.demos, *(args.labels or []), *singles]
        inside = [path for path in inputs if Path(path).resolve().is_relative_to(args.out.resolve())]
        if inside:
            raise ValueError(
                f"--overwrite refuses to replace {args.out}: it holds {inside[0]}, an input of this run"
            )
    out_existed = args.out.exists()
    with world.main_first():  # rank 0 prepares OUT (and writes context caches) before the others read
        work_dir = work_dir_of(args, world.main)
        work = work_dir or args.out  # where this run writes; moved to OUT at the end
        owned = work_dir is not None or not out_existed  # a folder this run makes (or remakes) itself
        if world.main:
            resume_from = prepare_out(args) if work_dir is None else prepare_work_dir(args, work, settings)
        else:
            resume_from = resume_point(work) if args.resume or work_dir else None
        if resume_from is not None and resume_from.name == "model.pt":
            return
        unfinished.start(work, owned and resume_from is None)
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
    # fine-tuning trains the backbone at its own rate; pretraining trains everything at lr
    backbone_lr = train["backbone_lr"] if init is not None else None
    groups = parameter_groups(model, train["lr"], train.get("head_lr", train["lr"]), backbone_lr)
    optimizer = torch.optim.AdamW(groups, weight_decay=train["weight_decay"])
    average = WeightAverage(model, float(train["ema_decay"]))
    total, batch_size = int(train["steps"]), int(train["batch_size"])
    stop = total if args.until is None else min(args.until, total)
    rows = world.rows(batch_size)
    start = 0 if resume_from is None else restore(resume_from, settings, setup, optimizer, average)
    if world.main:
        print(f"{describe(device, dtype)}, {world.size} process(es)", file=sys.stderr)
        if start:
            print(f"resuming {work} at step {start}/{total}", file=sys.stderr)
        run_args = {k: plain(v) for k, v in vars(args).items() if not callable(v)}
        (work / "config.yaml").write_text(
            yaml.safe_dump({"args": run_args, "config": config}, sort_keys=False)
        )

    def payload(step: int, final: bool = False) -> dict:
        """last.pt: the trained weights and their average; model.pt (final): the evaluated ones."""
        weights = average.evaluated_state() if final else {k: v.cpu() for k, v in model.state_dict().items()}
        return {
            "model": weights,
            **({} if final or average.average is None else {"ema": average.state_dict()}),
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
            **{key: str(getattr(args, key)) for key in OPTIONAL_FILES if getattr(args, key, None)},
            "settings": settings,
        }

    extra = auxiliary_term_names(setup.model, with_layouts=setup.layouts is not None)
    log = LossLog(work / "losses.csv", start, extra) if world.main else None
    val_log = ValidationLog(work / "validation.csv", start) if world.main else None

    def score():
        """val_fm of every held-out frame, as a table (None without held-out episodes)."""
        if setup.validation is None:
            return None
        scored = average.evaluated
        contexts = setup.val_contexts
        if isinstance(contexts, LiveContext) and scored is not model:  # the average's own backbone
            contexts = LiveContext(scored, setup.dataset, setup.normalizer)
        losses = frame_losses(scored, setup.dataset, setup.validation, contexts, setup.normalizer)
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
        batch = setup.dataset.__getitems__(index.tolist())
        if setup.layouts is not None:
            picks = torch.randint(
                len(setup.layouts),
                (batch_size,),
                generator=torch.Generator().manual_seed(stream_seed(args.seed, 4, step)),
            )
            batch["layouts"] = setup.layouts.batch(picks[rows])
        batch = to_device(batch, device)
        weights = {} if init is None else method.loss_weights(step, total)
        with autocast(device, dtype):
            loss, terms = engine(batch, noise[rows].to(device), tau[rows].to(device), weights)
        if not torch.isfinite(loss):
            if world.main:
                log.add(step, lr, loss.item(), terms, weights)
                log.flush()
            values = ", ".join(f"{k}={v.item():.4g}" for k, v in terms.items())
            kept = (
                f"The last good checkpoint, {work / 'last.pt'} (step {last_good}), is untouched."
                if (work / "last.pt").exists()
                else "No checkpoint had been written yet."
            )
            raise FloatingPointError(
                f"{work}: non-finite loss at step {step} ({values}); training stopped. {kept}"
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, train["grad_clip"])
        optimizer.step()
        average.update()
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
            write_checkpoint(work / "last.pt", payload(step + 1))
            last_good = step + 1
    bar.close()
    if not world.main:
        return
    frames = (stop - start) * batch_size * (1 if init is None else 2)
    print(f"{args.stage} {method.name}: {frames / max(time.time() - t0, 1e-9):.1f} frames/s", file=sys.stderr)
    if stop < total:
        print(f"stopped at step {stop}/{total} (--until); continue with --resume", file=sys.stderr)
        return
    final = payload(total, final=True)
    if setup.validation is not None:
        if start == total:  # resumed a finished run: score the final model once more
            final_table = score()
        with atomic_file(work / "validation_frames.parquet", overwrite=True) as tmp:
            write_table(final_table, tmp, "train")
    if init is None:
        write_pretrain_cache(setup, work / "context_cache")
    write_checkpoint(work / "model.pt", final)
    if work_dir is not None:
        finish_work_dir(work, args.out)
