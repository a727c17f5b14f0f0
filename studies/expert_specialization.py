"""Do PAMAE's experts specialize, and does the router's choice matter? (prints figures)

    python studies/expert_specialization.py --policy RUN/model.pt --init PRETRAIN/model.pt \
        --demos results/cpu/rendered/* --labels results/cpu/labels/* [--holdout-episodes 6]

On the held-out validation frames of the fine-tuning demos (the same frames, noise and tau as
the run's validation.csv), for a fine-tuned PAMAE checkpoint and, with --init, the upcycled
model it started from:
1. expert divergence: mean pairwise distance of the M experts' velocities, relative to their
   norm (pamae.models.methods.pamae.expert_divergence); 0 means interchangeable experts;
2. val_fm (the mean of the task means, as validation.csv's `all`) with the router's own top-k
   choice, and with the router forced, frame by frame, to
   the experts of the frame's own labelled phase y ({2y, 2y+1, 2y+2 mod M}) or of another
   phase (y+1, y+2 mod 3). If the experts specialized by phase, forcing another phase's
   experts is clearly worse than the router's own choice.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd
import torch

from pamae.data.dataset import DemoData, FrameDataset, store_fingerprint
from pamae.data.tokenizer import WordTokenizer
from pamae.models.checkpoint import load_checkpoint, model_from_checkpoint
from pamae.models.flow import interpolate
from pamae.models.methods.pamae import PamaeExpert, expert_divergence
from pamae.models.vla import VLA, load_pretrained
from pamae.training.context import LiveContext, backbone_digest, cache_file, load_cache
from pamae.training.streams import stream_seed
from pamae.training.validation import ValidationSet, frame_losses

PHASES = 3


def cache_files(model: VLA, data: DemoData, vocab: list[str], cache_dir: Path) -> list[Path]:
    """The context-cache files of this backbone (a frozen one's) for the stores of `data`."""
    key = backbone_digest(model, vocab)
    return [cache_file(cache_dir, key, store_fingerprint(Path(s.root))) for s in data.sources]


def contexts_for(model: VLA, data: DemoData, dataset: FrameDataset, normalizer, files: list[Path]):
    """h_t of every frame: the cache files when they exist (a frozen-backbone fine-tune), else
    the model's own backbone, run live (a fully fine-tuned model; `data` then holds the images)."""
    if all(f.exists() for f in files):
        parts = [load_cache(f, s.stop - s.start) for f, s in zip(files, data.sources, strict=True)]
        context = torch.cat([p.context for p in parts])
        mask = torch.cat([p.mask for p in parts])
        return lambda index: (context[index], mask[index])
    return LiveContext(model, dataset, normalizer)


def forced_set(phase: int, experts: int, k: int) -> list[int]:
    """Phase y's experts as the priors lay them out: 2y, 2y + 1, then the next ones mod M."""
    return [(2 * phase + i) % experts for i in range(k)]


def task_mean(losses: torch.Tensor, tasks: list[str]) -> float:
    """The mean of the per-task means, like validation.csv's `all` row."""
    frame = pd.DataFrame({"task": tasks, "val_fm": losses.numpy()})
    return float(frame.groupby("task")["val_fm"].mean().mean())


def measure(model: VLA, dataset: FrameDataset, vset: ValidationSet, contexts, normalizer, phases) -> dict:
    action = model.action
    assert isinstance(action, PamaeExpert)
    tasks = dataset.data.task_of(vset.index)
    own = task_mean(frame_losses(model, dataset, vset, contexts, normalizer), tasks)
    shifted = {}
    for shift in range(PHASES):
        losses = torch.empty(len(vset))
        for y in range(PHASES):
            rows = phases == y
            subset = ValidationSet(vset.index[rows], vset.noise[rows], vset.tau[rows])
            action.force_experts(forced_set((y + shift) % PHASES, len(action.experts), action.top_k))
            losses[rows] = frame_losses(model, dataset, subset, contexts, normalizer)
        action.force_experts(None)
        shifted[shift] = task_mean(losses, tasks)
    with torch.no_grad():
        model.eval()
        frames = dataset.frames(vset.index, images=False)
        state = normalizer.normalize("state", frames["state"])
        chunk = normalizer.normalize("action", frames["actions"])
        cond = model.condition(*contexts(vset.index), state, frames["phi"])
        divergence = expert_divergence(action, interpolate(chunk, vset.noise, vset.tau), vset.tau, cond)
    return {"divergence": divergence, "own": own, "shift": shifted}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, required=True, help="fine-tuned PAMAE model.pt")
    parser.add_argument("--init", type=Path, default=None, help="its pretraining model.pt (start figures)")
    parser.add_argument("--demos", type=Path, nargs="+", required=True)
    parser.add_argument("--labels", type=Path, nargs="+", required=True)
    parser.add_argument("--holdout-episodes", type=int, default=6)
    parser.add_argument("--context-cache", type=Path, default=None, help="default: INIT_DIR/context_cache")
    args = parser.parse_args()
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.policy)
    model, normalizer, tokenizer = model_from_checkpoint(ckpt)
    cache_dir = args.context_cache or Path(ckpt["init"]).parent / "context_cache"
    data = DemoData(args.demos, args.labels)
    files = cache_files(model, data, ckpt["vocab"], cache_dir)
    if not all(f.exists() for f in files):  # the backbone runs live: it needs the images
        data = DemoData(args.demos, args.labels, load_images=True)
    held = data.holdout(args.holdout_episodes)
    dataset = FrameDataset(
        data, WordTokenizer(ckpt["vocab"]), model.cfg.horizon, model.cfg.max_tokens, ckpt["t95"]
    )
    vset = ValidationSet.build(dataset, held)
    contexts = contexts_for(model, data, dataset, normalizer, files)
    phases = data.phase[vset.index]
    rows = [("fine-tuned", measure(model, dataset, vset, contexts, normalizer, phases))]
    if args.init is not None:  # the same model at step 0: upcycled from the pretrained dense expert
        torch.manual_seed(int(ckpt["seed"]))  # the router's and heads' init, as pamae train draws it
        start = VLA(model.method, model.cfg, len(tokenizer))
        generator = torch.Generator().manual_seed(stream_seed(int(ckpt["seed"]), 3, 0))  # as pamae train
        load_pretrained(start, load_checkpoint(args.init)["model"], generator)
        start.phi_mean.copy_(model.phi_mean)
        start.phi_std.copy_(model.phi_std)
        # its own (pretrained) backbone's context where the fine-tune trained the backbone
        start_contexts = (
            LiveContext(start, dataset, normalizer) if isinstance(contexts, LiveContext) else contexts
        )
        rows.insert(0, ("upcycled start", measure(start, dataset, vset, start_contexts, normalizer, phases)))
    shares = [round(float((phases == y).float().mean()), 3) for y in range(PHASES)]
    print(f"{len(vset)} held-out frames; phase shares {shares}")
    print(
        "model            divergence   val_fm own router   forced own phase   forced phase+1   forced phase+2"
    )
    for name, m in rows:
        print(
            f"{name:16s} {m['divergence']:10.4f}   {m['own']:17.5f}   {m['shift'][0]:16.5f}"
            f"   {m['shift'][1]:14.5f}   {m['shift'][2]:14.5f}"
        )


if __name__ == "__main__":
    main()
