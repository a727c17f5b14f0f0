"""Load and validate config.yaml against the JSON schema the Snakefile uses too.

Every CLI step accepts `--config FILE --scale NAME`, so each step runs the same way with or
without Snakemake. Validation errors name the offending key path, e.g.
`config.yaml: scales.cpu.data.image_size: 'big' is not of type 'integer'`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jsonschema
import yaml

from pamae.controls import is_control, trained_methods

REPO_ROOT = Path(__file__).resolve().parent.parent
SCHEMA_FILE = REPO_ROOT / "workflow" / "schemas" / "config.schema.yaml"
DEFAULT_CONFIG = REPO_ROOT / "config.yaml"


class ConfigError(ValueError):
    """The configuration is invalid; the message names the file and the key."""


def _key_path(error: jsonschema.ValidationError) -> str:
    return ".".join(str(part) for part in error.absolute_path) or "<top level>"


def validate_config(config: dict, source: str = "config") -> None:
    """Raise ConfigError naming every offending key (unknown keys, wrong types, bad values)."""
    schema = yaml.safe_load(SCHEMA_FILE.read_text())
    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(config), key=lambda e: list(map(str, e.absolute_path)))
    if errors:
        lines = [f"{source}: {_key_path(e)}: {e.message}" for e in errors]
        raise ConfigError("invalid configuration\n  " + "\n  ".join(lines))
    if config["scale"] not in config["scales"]:
        defined = ", ".join(config["scales"])
        raise ConfigError(f"{source}: scale: unknown scale {config['scale']!r}; defined scales: {defined}")
    trained = trained_methods(config)
    for name, entry in config["methods"].items():
        if is_control(config, name) and entry["of"] not in trained:
            raise ConfigError(
                f"{source}: methods.{name}.of: {entry['of']!r} is not a trained method of `methods:`;"
                f" trained methods: {', '.join(trained)}"
            )
    for scale in config["scales"]:
        check_seed_ranges(config, scale, source)


def seed_ranges(config: dict, scale: str) -> dict[str, range]:
    """The env seeds each split of a scale can draw: demos (with their spare attempts), the
    pretraining split's, and the evaluation trials of every training seed."""
    settings = config["scales"][scale]
    data, factor = settings["data"], settings["data"]["max_attempts_factor"]

    def demos(block: dict) -> range:
        return range(
            block["demo_seed_start"], block["demo_seed_start"] + int(block["demos_per_task"] * factor)
        )

    trials, seeds = settings["eval"]["trials"], settings["eval"]["seeds"]
    first = config["eval_seed_start"] + config["seed"] * trials
    ranges = {f"scales.{scale}.data": demos(data), "eval_seed_start": range(first, first + seeds * trials)}
    if "pretrain" in data:
        ranges[f"scales.{scale}.data.pretrain"] = demos(data["pretrain"])
    return ranges


def check_seed_ranges(config: dict, scale: str, source: str) -> None:
    """Demos, pretraining demos and evaluation trials must come from disjoint env seeds: a trial
    state that is also a demo would measure memorization, not the policy."""
    ranges = list(seed_ranges(config, scale).items())
    for i, (name_a, a) in enumerate(ranges):
        for name_b, b in ranges[i + 1 :]:
            if a.start < b.stop and b.start < a.stop:
                raise ConfigError(
                    f"{source}: {name_a} (env seeds {a.start}..{a.stop - 1}) and {name_b} "
                    f"(env seeds {b.start}..{b.stop - 1}) overlap; their seeds must be disjoint"
                )


def load_config(path: str | Path = DEFAULT_CONFIG, scale: str | None = None) -> dict:
    """Read, optionally switch scale, validate; returns the whole config dict."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        config = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path} is not valid YAML: {err}") from None
    if not isinstance(config, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    if scale is not None:
        config["scale"] = scale
    validate_config(config, source=str(path))
    return config


def scale_settings(config: dict) -> dict[str, Any]:
    """The settings block of the selected scale."""
    return config["scales"][config["scale"]]
