"""What `torch.compile` buys a training step on this CPU: eager against compiled, in one run.

    python benchmarks/bench_compile.py [--scale cpu] [--method pi0] [--steps 30] [--rounds 3]
        [--threads 1]

One pretraining step of the scale's model (backbone + action expert on 84 px images, the loss
`pamae train` minimizes, with the recipe's grounding head co-trained on a batch of layouts where
the config has it; AdamW), on random inputs of the scale's batch size: the step's compute
is the same as full fine-tuning's, whose backbone trains too. The loss and its backward are
either eager or one `torch.compile`d function (inductor, default mode); the optimizer step stays
eager. Prints the compile time (the first compiled step), then frames/s of each way per round,
the ways taking turns (a shared machine's load hits them alike), the median ratio, and how far
the compiled loss is from the eager one on the same inputs and weights.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from bench_models import VOCAB, identity_normalizer, inputs, layouts_batch

from pamae.common.config import load_config
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ACTION_DIM, ModelConfig
from pamae.models.vla import VLA
from pamae.training.objective import draw_noise, pretrain_loss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", default="cpu")
    parser.add_argument("--method", default="pi0", help="a backbone variant: pi0, pi05, ...")
    parser.add_argument("--steps", type=int, default=30, help="timed steps per way per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = load_config(scale=args.scale)
    cfg = ModelConfig.from_config(config, args.scale)
    batch_size = config["scales"][args.scale]["train"]["pretrain"]["batch_size"]
    torch.manual_seed(0)
    model = VLA(MethodConfig.from_config(config, args.method), cfg, VOCAB).train()
    batch = inputs(cfg, config["scales"][args.scale]["data"]["image_size"], batch_size)
    batch.update(
        actions=torch.randn(batch_size, cfg.horizon, ACTION_DIM),
        action_mask=torch.ones(batch_size, cfg.horizon, dtype=torch.bool),
    )
    if model.backbone.grounding is not None:
        batch["layouts"] = layouts_batch(cfg, config["scales"][args.scale]["data"]["image_size"], batch_size)
    normalizer = identity_normalizer()
    optimizer = torch.optim.AdamW(model.parameters())

    def loss_and_backward(noise: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        loss, _ = pretrain_loss(model, batch, normalizer, noise, tau)
        loss.backward()
        return loss.detach()

    compiled = torch.compile(loss_and_backward)
    noise = draw_noise(batch_size, cfg.horizon, ACTION_DIM, torch.Generator().manual_seed(0))
    eager_loss = loss_and_backward(*noise)
    optimizer.zero_grad()
    started = time.perf_counter()
    compiled_loss = compiled(*noise)
    compile_s = time.perf_counter() - started
    optimizer.zero_grad()
    ways = {"eager": loss_and_backward, "compiled": compiled}
    rates: dict[str, list[float]] = {name: [] for name in ways}
    for _ in range(args.rounds):
        for name, step in ways.items():
            started = time.perf_counter()
            for _ in range(args.steps):
                step(*noise)
                optimizer.step()
                optimizer.zero_grad()
            rates[name].append(args.steps * batch_size / (time.perf_counter() - started))
    print(
        f"scale {args.scale}, {args.method}, batch {batch_size}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} thread(s); first compiled step {compile_s:.1f} s"
    )
    for name, values in rates.items():
        print(f"{name:9s} {statistics.median(values):8.1f} frames/s ({min(values):.1f}-{max(values):.1f})")
    ratios = [c / e for e, c in zip(rates["eager"], rates["compiled"], strict=True)]
    print(f"compiled / eager: {statistics.median(ratios):.2f}x (rounds {min(ratios):.2f}-{max(ratios):.2f})")
    print(f"loss, compiled - eager on the same weights: {float(compiled_loss - eager_loss):.2e}")


if __name__ == "__main__":
    main()
