"""Policy speed on CPU (prints figures; not a test).

    python benchmarks/bench_models.py [--scale cpu] [--threads 1]

1. Inference latency per action chunk at batch 1 with N flow steps: PAMAE / dense
   (goal <= 1.3x), for the whole predict path (backbone + N expert calls) and for the
   action generation alone (context given).
2. Sparse top-k dispatch / computing all M experts (PAMAE's expert heads only run when picked).
3. Training throughput in frames/s: pretraining (backbone + dense expert on images; with the
   recipe's grounding head, model_common.grounding_weight > 0, its loss on the frames and on a
   batch of layouts as `pamae train --layouts` co-trains) and fine-tuning each method kind on a
   cached context (backbone frozen; the head's loss on the frames). Weights are random:
   speed does not depend on them. Every time is the best of --repeats runs: on a shared
   machine the minimum is the least noisy estimate.
"""

from __future__ import annotations

import argparse
import time

import torch

from pamae.common.config import load_config
from pamae.common.features import GROUNDING_DIM, PHI_DIM
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ACTION_DIM, NUM_PHASES, REPORTED_BACKBONES, STATE_DIM, ModelConfig
from pamae.models.normalize import Normalizer
from pamae.models.vla import VLA
from pamae.training.context import ContextCache
from pamae.training.objective import draw_noise, finetune_loss, pretrain_loss

VOCAB = 64


def best_seconds(fn, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def paired_best(fns: list, repeats: int) -> list[float]:
    """Best time of each function, calling them in turn so load changes hit all alike."""
    best = [float("inf")] * len(fns)
    for _ in range(3):
        for fn in fns:
            fn()
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            start = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - start)
    return best


def inputs(cfg: ModelConfig, image_size: int, batch: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "images": torch.randint(
            0, 255, (batch, 2, image_size, image_size, 3), dtype=torch.uint8, generator=g
        ),
        "tokens": torch.randint(2, VOCAB, (batch, cfg.max_tokens), generator=g),
        "state": torch.randn(batch, STATE_DIM, generator=g),
        "phi": torch.rand(batch, PHI_DIM, generator=g),
        "grounding": torch.randn(batch, GROUNDING_DIM, generator=g),  # read by a grounding head only
    }


def layouts_batch(cfg: ModelConfig, image_size: int, batch: int) -> dict:
    """A batch of random first frames with grounding targets, as the training loop draws them
    from the --layouts files."""
    x = inputs(cfg, image_size, batch, seed=1)
    return {key: x[key] for key in ("images", "tokens", "state", "grounding")}


def identity_normalizer() -> Normalizer:
    stats = {
        k: {"mean": torch.zeros(d), "std": torch.ones(d), "q01": -torch.ones(d), "q99": torch.ones(d)}
        for k, d in (("state", STATE_DIM), ("action", ACTION_DIM))
    }
    return Normalizer("zscore", stats)


def chunk_functions(model: VLA, x: dict, noise: torch.Tensor) -> tuple:
    """(backbone + sampling, sampling alone) of one chunk, as zero-argument callables."""
    steps = model.cfg.flow_steps
    with torch.no_grad():
        ctx, mask = model.encode(x["images"], x["tokens"], x["state"])
        cond = model.condition(ctx, mask, x["state"], x["phi"])

    @torch.no_grad()
    def full():
        c, m = model.encode(x["images"], x["tokens"], x["state"])
        model.sample(model.condition(c, m, x["state"], x["phi"]), noise, steps)

    return full, lambda: model.sample(cond, noise, steps)


def latency(config: dict, scale: str, repeats: int) -> None:
    cfg = ModelConfig.from_config(config, scale)
    x = inputs(cfg, config["scales"][scale]["data"]["image_size"], 1)
    noise = torch.randn(1, cfg.horizon, ACTION_DIM)
    print(f"inference latency per chunk (batch 1, {cfg.flow_steps} flow steps, H={cfg.horizon}), ms")
    for backbone in REPORTED_BACKBONES:
        torch.manual_seed(0)
        dense = VLA(MethodConfig.from_config(config, backbone), cfg, VOCAB).eval()
        pamae = VLA(MethodConfig.from_config(config, f"pamae_{backbone}"), cfg, VOCAB).eval()
        all_experts = VLA(pamae.method, cfg, VOCAB).eval()
        all_experts.load_state_dict(pamae.state_dict())
        all_experts.action.sparse_dispatch = False
        fns = [
            *chunk_functions(dense, x, noise),
            *chunk_functions(pamae, x, noise),
            chunk_functions(all_experts, x, noise)[1],
        ]
        df, da, pf, pa, aa = paired_best(fns, repeats)
        k, m = pamae.method.params.top_k, pamae.method.params.experts
        print(
            f"  {backbone:5s} full chunk: dense {df * 1e3:6.2f}  PAMAE {pf * 1e3:6.2f}  ratio {pf / df:.2f}x"
        )
        print(
            f"  {backbone:5s} action gen: dense {da * 1e3:6.2f}  PAMAE {pa * 1e3:6.2f}  ratio {pa / da:.2f}x"
        )
        print(
            f"  {backbone:5s} action gen: top-{k} sparse {pa * 1e3:6.2f}  all {m} experts "
            f"{aa * 1e3:6.2f}  ratio {pa / aa:.2f}x"
        )


def train_rate(step, frames: int, repeats: int) -> float:
    return frames / best_seconds(step, repeats, warmup=2)


def pretrain_rate(config: dict, scale: str, backbone: str, repeats: int) -> float:
    cfg = ModelConfig.from_config(config, scale)
    b = config["scales"][scale]["train"]["pretrain"]["batch_size"]
    torch.manual_seed(0)
    model = VLA(MethodConfig.from_config(config, backbone), cfg, VOCAB).train()
    batch = inputs(cfg, config["scales"][scale]["data"]["image_size"], b)
    batch.update(
        actions=torch.randn(b, cfg.horizon, ACTION_DIM),
        action_mask=torch.ones(b, cfg.horizon, dtype=torch.bool),
    )
    if model.backbone.grounding is not None:
        batch["layouts"] = layouts_batch(cfg, config["scales"][scale]["data"]["image_size"], b)
    opt = torch.optim.AdamW(model.parameters())
    norm = identity_normalizer()

    def step():
        noise = draw_noise(b, cfg.horizon, ACTION_DIM, torch.Generator().manual_seed(0))
        loss, _ = pretrain_loss(model, batch, norm, *noise)
        opt.zero_grad()
        loss.backward()
        opt.step()

    return train_rate(step, b, repeats)


def fake_frames(index: torch.Tensor, horizon: int, g: torch.Generator) -> dict:
    b = len(index)
    return {
        "index": index,
        "state": torch.randn(b, STATE_DIM, generator=g),
        "actions": torch.randn(b, horizon, ACTION_DIM, generator=g),
        "action_mask": torch.ones(b, horizon, dtype=torch.bool),
        "phi": torch.rand(b, PHI_DIM, generator=g),
        "phase": torch.randint(0, NUM_PHASES, (b,), generator=g),
        "grounding": torch.randn(b, GROUNDING_DIM, generator=g),
        "progress": torch.rand(b, generator=g),
        "future_progress": torch.rand(b, generator=g),
        "first_index": torch.zeros(b, dtype=torch.long),
        "future_index": index + 1,
    }


def finetune_rate(config: dict, scale: str, name: str, repeats: int, n_frames: int = 4096) -> float:
    cfg = ModelConfig.from_config(config, scale)
    b = config["scales"][scale]["train"]["finetune"]["batch_size"]
    method = MethodConfig.from_config(config, name)
    torch.manual_seed(0)
    model = VLA(method, cfg, VOCAB)
    model.freeze_backbone()
    model.train()
    tokens = model.backbone.num_tokens
    cache = ContextCache(
        torch.randn(n_frames, tokens, cfg.width), torch.ones(n_frames, tokens, dtype=torch.bool)
    )
    g = torch.Generator().manual_seed(0)
    cur = torch.randint(1, n_frames - 1, (b,), generator=g)
    pair = {"prev": fake_frames(cur - 1, cfg.horizon, g), "cur": fake_frames(cur, cfg.horizon, g)}
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad])
    weights, norm = method.loss_weights(50, 100), identity_normalizer()

    def step():
        noise = draw_noise(b, cfg.horizon, ACTION_DIM, torch.Generator().manual_seed(0))
        loss, _ = finetune_loss(model, pair, cache, norm, weights, *noise)
        opt.zero_grad()
        loss.backward()
        opt.step()

    return train_rate(step, 2 * b, repeats)


def throughput(config: dict, scale: str, repeats: int) -> None:
    train = config["scales"][scale]["train"]
    pre, fine = train["pretrain"]["batch_size"], train["finetune"]["batch_size"]
    print(
        f"training throughput, frames/s (pretrain batch {pre} frames; "
        f"fine-tune batch {fine} pairs = {2 * fine} frames)"
    )
    for backbone in REPORTED_BACKBONES:
        print(f"  pretrain  {backbone:18s} {pretrain_rate(config, scale, backbone, repeats):8.1f}")
    for name in ("pi0", "pi0_labeled", "progressvla", "pamae_pi0", "pi05", "pamae_pi05"):
        print(f"  fine-tune {name:18s} {finetune_rate(config, scale, name, repeats):8.1f}  (cached context)")


def main() -> None:
    parser = argparse.ArgumentParser(description="policy latency and training throughput on CPU")
    parser.add_argument("--config", default=None)
    parser.add_argument("--scale", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--train-steps", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = load_config(args.config, args.scale) if args.config else load_config(scale=args.scale)
    print(f"scale {args.scale}, torch {torch.__version__}, {torch.get_num_threads()} thread(s)")
    latency(config, args.scale, args.repeats)
    throughput(config, args.scale, args.train_steps)


if __name__ == "__main__":
    main()
