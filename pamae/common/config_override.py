"""A copy of a config with one setting changed, for jobs that run a step at another value of it
than the workflow's (the competence ladder's shorter fine-tunes), so the step's own code reads
it as any other setting.

    python -m pamae.common.config_override --config IN --set scales.cpu.train.finetune.steps=1500 --out OUT
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import yaml

from pamae.common.atomic import atomic_file


def with_setting(config: dict, key: str, value: Any) -> dict:
    """`config` with the dotted `key` set to `value`; every mapping on the way must exist."""
    changed = yaml.safe_load(yaml.safe_dump(config, sort_keys=False))  # a deep copy of plain data
    *parents, last = key.split(".")
    node = changed
    for depth, part in enumerate(parents):
        if not isinstance(node.get(part), dict):
            raise KeyError(f"{'.'.join(parents[: depth + 1])}: no such mapping in the config (setting {key})")
        node = node[part]
    if last not in node:
        raise KeyError(f"{key}: no such setting in the config")
    node[last] = value
    return changed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, required=True)
    parser.add_argument("--set", required=True, metavar="KEY=VALUE", help="VALUE is read as YAML")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    key, sep, text = args.set.partition("=")
    if not sep:
        raise SystemExit(f"--set {args.set}: expected KEY=VALUE")
    changed = with_setting(yaml.safe_load(args.config.read_text()), key, yaml.safe_load(text))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(args.out, overwrite=True) as tmp:
        Path(tmp).write_text(yaml.safe_dump(changed, sort_keys=False))


if __name__ == "__main__":
    main()
