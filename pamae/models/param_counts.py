"""`python -m pamae.models.param_counts --scale S`: parameter counts of every method at a scale.

Columns: total parameters, parameters trained in fine-tuning (all of them, unless the scale's
`train.finetune.backbone` is `frozen`, a diagnostic: then the backbone's are not), the action
module (expert + its heads/router), and that module's size relative to the dense expert of
the same backbone: PAMAE targets ~1.5x, as the paper's 300M -> 450M. The vocabulary size
(instruction words) is not known without the data; --vocab sets it (default 64).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from pamae.common.config import load_config
from pamae.common.controls import trained_methods
from pamae.common.settings import add_config_arguments
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ModelConfig
from pamae.models.vla import VLA


def count(module: torch.nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def summary_rows(config: dict, scale: str, vocab: int) -> list[dict]:
    cfg = ModelConfig.from_config(config, scale)
    methods = [MethodConfig.from_config(config, name) for name in trained_methods(config)]  # no controls
    dense = {b: count(VLA(MethodConfig.backbone_only(b), cfg, vocab).action) for b in ("pi0", "pi05")}
    rows = []
    for method in methods:
        model = VLA(method, cfg, vocab)
        if config["scales"][scale]["train"]["finetune"]["backbone"] == "frozen":
            model.freeze_backbone()
        action = count(model.action)
        rows.append(
            {
                "method": method.name,
                "backbone": method.backbone,
                "kind": method.kind,
                "total": count(model),
                "trainable": count(model, trainable_only=True),
                "action": action,
                "ratio": action / dense[method.backbone],
            }
        )
    return rows


def format_table(rows: list[dict]) -> str:
    names = ("total", "trainable", "action")
    header = (
        f"{'method':<20} {'backbone':<8} {'kind':<9} " + " ".join(f"{n:>12}" for n in names) + " vs dense"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(
            f"{r['method']:<20} {r['backbone']:<8} {r['kind']:<9} {r['total']:>12,} {r['trainable']:>12,} "
            f"{r['action']:>12,} {r['ratio']:>7.2f}x"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_config_arguments(parser)
    parser.add_argument("--vocab", type=int, default=64, help="instruction vocabulary size")
    parser.add_argument("--csv", type=Path, default=None, help="also write the table as CSV")
    args = parser.parse_args(argv)
    config = load_config(args.config, args.scale)
    rows = summary_rows(config, config["scale"], args.vocab)
    print(f"scale {config['scale']} (vocabulary {args.vocab} words)")
    print(format_table(rows))
    if args.csv is not None:
        import pandas as pd

        from pamae.common.atomic import atomic_file

        with atomic_file(args.csv, overwrite=True) as tmp:
            pd.DataFrame(rows).assign(scale=config["scale"]).to_csv(tmp, index=False, float_format="%.4f")


if __name__ == "__main__":
    main()
