"""What a training stage starts from: the model, normalizer, tokenizer, datasets and where the
backbone context comes from (computed per batch; cached only for a frozen-backbone diagnostic),
for pretraining and for fine-tuning."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from tqdm import tqdm

from pamae.common.features import POINTING_MAX
from pamae.data.dataset import DemoData, FrameDataset, PairDataset, source_fingerprint
from pamae.data.layouts import Layouts, layouts_instructions, read_layouts_files
from pamae.data.tokenizer import WordTokenizer
from pamae.models.checkpoint import CheckpointError, check_finished, load_checkpoint
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ModelConfig, reads_env_state, variant_of
from pamae.models.normalize import Normalizer
from pamae.models.vla import VLA, fit_phi_standardization, load_pretrained
from pamae.training.context import (
    ContextCache,
    LiveContext,
    backbone_digest,
    cache_file,
    compute_contexts,
    concat_caches,
    load_cache,
    save_cache,
)
from pamae.training.streams import stream_seed
from pamae.training.validation import ValidationSet


def env_state_files(args: argparse.Namespace, method: MethodConfig, cfg: ModelConfig) -> list[Path] | None:
    """--env-state files for a backbone that reads them (privileged, grounded; one per --demos
    store), else None."""
    if not reads_env_state(variant_of(method.backbone), cfg):
        return None
    files = getattr(args, "env_state", None)
    if not files or len(files) != len(args.demos):
        raise ValueError(
            f"backbone {method.backbone!r} reads the object state or grounding targets: give --env-state, "
            f"one `pamae env-state` file per --demos store ({len(args.demos)})"
        )
    return list(files)


def parameter_groups(model: VLA, lr: float, head_lr: float, backbone_lr: float | None = None) -> list[dict]:
    """Trainable parameters in up to three groups: the action module's pretrained weights (lr),
    the freshly initialized router and heads (head_lr), which have further to travel, and a
    trainable backbone (backbone_lr; None: lr, as pretraining trains everything at one rate)."""
    pretrained, heads = [], []
    new_heads = model.method.spec.new_heads
    for name, param in model.action.named_parameters():
        if param.requires_grad:
            (heads if name.startswith(new_heads) else pretrained).append(param)
    backbone = [p for p in model.backbone.parameters() if p.requires_grad]
    if backbone_lr is None:
        pretrained, backbone = backbone + pretrained, []
    groups = [{"params": pretrained, "lr": lr, "base_lr": lr}]
    if backbone:
        groups.append({"params": backbone, "lr": backbone_lr, "base_lr": backbone_lr})
    if heads:
        groups.append({"params": heads, "lr": head_lr, "base_lr": head_lr})
    return groups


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
    layouts: Layouts | None = None  # first frames co-trained on by the grounding head (--layouts)


def setup_pretrain(
    args: argparse.Namespace, method: MethodConfig, cfg: ModelConfig, holdout: int, device: torch.device
) -> Setup:
    """Fresh backbone + dense expert; normalizer and T95 fitted on the training episodes of these
    demos, the vocabulary on their instructions and those of the --layouts files."""
    env_files = env_state_files(args, method, cfg)
    data = DemoData(args.demos, args.labels, load_images=True, env_state_files=env_files)
    held = data.holdout(holdout)
    tokenizer = WordTokenizer.build(data.instructions + layouts_instructions(getattr(args, "layouts", None)))
    train_frames = data.frames_of(~held)
    design = variant_of(method.backbone)
    normalizer = Normalizer.fit(
        design.state_norm,
        data.state[train_frames].numpy(),
        data.action[train_frames].numpy(),
        action_mode=design.action_norm,
    )
    model = VLA(method, cfg, len(tokenizer))
    if model.backbone.grounding is not None:
        if data.grounding is None:
            raise ValueError(
                f"backbone {method.backbone!r} learns to locate the named object: its --env-state files "
                "lack observation.grounding_target; rerun `pamae env-state`"
            )
        model.backbone.grounding.fit_standardization(data.grounding[train_frames])
    if model.backbone.pointing is not None:
        if data.pointing is None:
            raise ValueError(
                f"backbone {method.backbone!r} learns to point at named things: its --env-state files "
                "lack observation.pointing_target; rerun `pamae env-state`"
            )
        named = torch.tensor([[j < len(n) for j in range(POINTING_MAX)] for n in data.pointing_names])
        model.backbone.pointing.fit_standardization(
            data.pointing[train_frames], named[data.task[train_frames]]
        )
    if getattr(args, "init_backbone", None) is not None:
        start_backbone(model, tokenizer, cfg, args.init_backbone)
    model.to(device)
    t95 = data.t95(~held)
    dataset = FrameDataset(data, tokenizer, cfg.horizon, cfg.max_tokens, t95, episodes=~held)
    setup = Setup(model, normalizer, tokenizer, data, dataset, t95, int(data.images.shape[2]))
    attach_layouts(args, setup, cfg)
    if held.any():
        setup.validation = ValidationSet.build(dataset, held)
        setup.val_contexts = LiveContext(model, dataset, normalizer)
    return setup


def attach_layouts(args: argparse.Namespace, setup: Setup, cfg: ModelConfig) -> None:
    """--layouts: the rendered first frames the grounding head co-trains on, read for this run's
    vocabulary and image size; refused where nothing could learn from them."""
    if getattr(args, "layouts", None) is None:
        return
    backbone = setup.model.backbone
    if backbone.grounding is None:
        raise ValueError(
            f"--layouts co-trains a grounding head; backbone {backbone.variant!r} has none "
            "(model_common.grounding_weight is 0)"
        )
    if not next(backbone.parameters()).requires_grad:
        raise ValueError("--layouts trains the backbone, which `backbone: frozen` keeps fixed")
    setup.layouts = read_layouts_files(args.layouts, setup.tokenizer, cfg.max_tokens, setup.image_size)


def start_backbone(model: VLA, tokenizer: WordTokenizer, cfg: ModelConfig, path: Path) -> None:
    """Pretraining from a trained backbone (--init-backbone: any pamae checkpoint of the same
    backbone variant, sizes and vocabulary, e.g. one taught to locate things on rendered layouts,
    docs/protocol.md): its backbone weights, auxiliary heads and their standardization replace the
    fresh ones; the action expert and the normalizer start as in any pretraining."""
    where = f"--init-backbone {path}"
    init = load_checkpoint(path)
    variant = init.get("method", {}).get("backbone")
    if variant != model.method.backbone:
        raise CheckpointError(f"{where}: backbone {variant!r}, but this run trains {model.method.backbone!r}")
    if init.get("model_config") != cfg.to_dict():
        raise CheckpointError(f"{where}: model sizes differ from this scale's `model:` block")
    if init.get("vocab") != tokenizer.vocab:
        theirs, ours = set(init.get("vocab", [])), set(tokenizer.vocab)
        raise CheckpointError(
            f"{where}: its vocabulary differs from the one built from --demos and --layouts (only in "
            f"the file: {sorted(theirs - ours)}; only in this run's: {sorted(ours - theirs)})"
        )
    weights = {k.removeprefix("backbone."): v for k, v in init["model"].items() if k.startswith("backbone.")}
    model.backbone.load_state_dict(weights)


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
    """The pretrained VLA with its action module replaced by the method's; vocabulary and
    normalizer come from pretraining, T95 from these demos' training episodes.
    `backbone: train` (the protocol) computes h_t per batch with gradients, so the backbone
    fine-tunes with the action module; `backbone: frozen` (a diagnostic) computes h_t once per
    frame into a cache. `action_init: fresh` keeps only the backbone: the action module starts
    from its own init."""
    tokenizer = WordTokenizer(init["vocab"])
    normalizer = Normalizer.from_dict(init["normalizer"])
    model = VLA(method, cfg, len(tokenizer))
    if train["action_init"] == "fresh":
        backbone = {
            k.removeprefix("backbone."): v for k, v in init["model"].items() if k.startswith("backbone.")
        }
        model.backbone.load_state_dict(backbone)
    else:
        load_pretrained(model, init["model"], torch.Generator().manual_seed(stream_seed(args.seed, 3, 0)))
    frozen = train["backbone"] == "frozen"
    if frozen:
        model.freeze_backbone()
    model.to(device)  # the context cache below is computed on the device
    env_files = env_state_files(args, method, cfg)
    files = None
    if frozen and not args.live_context:
        cache_dir = args.context_cache or Path(args.init).parent / "context_cache"
        key = backbone_digest(model, tokenizer.vocab)
        files = [
            cache_file(cache_dir, key, source_fingerprint(root, env))
            for root, env in zip(args.demos, env_files or [None] * len(args.demos), strict=True)
        ]
    data = DemoData(
        args.demos,
        args.labels,
        load_images=files is None or not all(f.exists() for f in files),
        env_state_files=env_files,
    )
    if not data.has_labels:
        raise ValueError("fine-tuning needs a phase label for every frame (--labels)")
    held = data.holdout(holdout)
    t95 = data.t95(~held)
    dataset = PairDataset(data, tokenizer, cfg.horizon, cfg.max_tokens, t95, episodes=~held)
    fit_phi_standardization(model, dataset.phi[dataset.items])  # phi mean/std of the training frames
    live = LiveContext(model, dataset, normalizer) if data.images is not None else None
    if not frozen:
        contexts = LiveContext(model, dataset, normalizer, grad=True)
    elif files is None:
        contexts = live
    else:
        contexts = build_cache(live, data, files)
        data.images = None  # the cache replaces the images; free them
    setup = Setup(model, normalizer, tokenizer, data, dataset, t95, int(init["image_size"]), contexts)
    attach_layouts(args, setup, cfg)
    if held.any():
        setup.validation = ValidationSet.build(dataset, held)
        setup.val_contexts = live if not frozen else contexts
    return setup


def write_pretrain_cache(setup: Setup, cache_dir: Path) -> None:
    """After pretraining, write the backbone's context for the training stores, for the
    frozen-backbone diagnostics that fine-tune on them (fully fine-tuned runs never read it)."""
    setup.model.freeze_backbone()
    key = backbone_digest(setup.model, setup.tokenizer.vocab)
    files = [cache_file(cache_dir, key, source.fingerprint) for source in setup.data.sources]
    build_cache(LiveContext(setup.model, setup.dataset, setup.normalizer), setup.data, files)
