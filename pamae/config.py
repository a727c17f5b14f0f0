"""Load and validate config.yaml against the JSON schema the Snakefile uses too.

Every `pamae` step takes `--config FILE --scale NAME` (add_config_arguments) and reads its
settings from that config (step_config), so each step runs the same way with or without
Snakemake; a step's flags only override single settings. Validation fills in the schema's
defaults, the one place a default is written down. Validation errors name the offending key
path, e.g. `config.yaml: scales.cpu.data.image_size: 'big' is not of type 'integer'`.
"""

from __future__ import annotations

import argparse
import copy
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import yaml

from pamae.controls import is_control, trained_methods


def _import_jsonschema() -> ModuleType:
    """jsonschema, imported without its optional `iri` format checker.

    Why: jupyter's dependencies install rfc3987-syntax, which jsonschema imports when present
    and which builds a parser grammar as it loads: importing `pamae.eval` took 3.8 s with it and
    1.7 s without, in every job and every test subprocess (`python -X importtime -c "import
    pamae.eval"`). Our schema checks no format. The block lasts for this one import: importing
    rfc3987_syntax afterwards works as usual, and an already imported jsonschema is kept.
    """
    blocked = "rfc3987_syntax" not in sys.modules
    if blocked:
        sys.modules["rfc3987_syntax"] = None  # makes `import rfc3987_syntax` raise ImportError
    try:
        import jsonschema
    finally:
        if blocked:
            del sys.modules["rfc3987_syntax"]
    return jsonschema


jsonschema = _import_jsonschema()


REPO_ROOT = Path(__file__).resolve().parent.parent
SCHEMA_FILE = REPO_ROOT / "workflow" / "schemas" / "config.schema.yaml"
DEFAULT_CONFIG = REPO_ROOT / "config.yaml"


class ConfigError(ValueError):
    """The configuration is invalid; the message names the file and the key."""


def _key_path(error: jsonschema.ValidationError) -> str:
    return ".".join(str(part) for part in error.absolute_path) or "<top level>"


def _filling_defaults(validator_class):
    """`validator_class` that also sets each absent property that has a `default` in the schema."""
    check_properties = validator_class.VALIDATORS["properties"]

    def properties(validator, properties, instance, schema):
        if isinstance(instance, dict):
            for name, subschema in properties.items():
                if isinstance(subschema, dict) and "default" in subschema:
                    instance.setdefault(name, copy.deepcopy(subschema["default"]))
        yield from check_properties(validator, properties, instance, schema)

    return jsonschema.validators.extend(validator_class, {"properties": properties})


DefaultsValidator = _filling_defaults(jsonschema.Draft202012Validator)


def validate_config(config: dict, source: str = "config") -> None:
    """Fill in the schema's defaults (in place), then raise ConfigError naming every offending
    key (unknown keys, wrong types, bad values)."""
    schema = yaml.safe_load(SCHEMA_FILE.read_text())
    validator = DefaultsValidator(schema)
    errors = sorted(validator.iter_errors(config), key=lambda e: list(map(str, e.absolute_path)))
    if errors:
        lines = [f"{source}: {_key_path(e)}: {e.message}" for e in errors]
        raise ConfigError("invalid configuration\n  " + "\n  ".join(lines))
    if config["scale"] not in config["scales"]:
        defined = ", ".join(config["scales"])
        raise ConfigError(f"{source}: scale: unknown scale {config['scale']!r}; defined scales: {defined}")
    for key, names in (
        ("report.table1", config["report"]["table1"]),
        ("report.table2", config["report"]["table2"]),
        ("videos.methods", config["videos"]["methods"]),
    ):
        for name in names:
            if name not in config["methods"]:
                raise ConfigError(f"{source}: {key}: {name!r} is not a method of `methods:`")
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
    elif "scale" not in config:
        defined = ", ".join(config.get("scales") or {})
        raise ConfigError(f"{path}: scale: not set; pass --scale NAME (defined scales: {defined})")
    validate_config(config, source=str(path))
    return config


def scale_settings(config: dict) -> dict[str, Any]:
    """The settings block of the selected scale."""
    return config["scales"][config["scale"]]


def methods_of_kind(config: dict, kind: str) -> list[str]:
    """The methods of `kind` (e.g. pamae: the PAMAE variants), in `methods:` order."""
    return [name for name, entry in config["methods"].items() if entry["kind"] == kind]


# ----- the settings of a step ---------------------------------------------------------------


@dataclass(frozen=True)
class Setting:
    """A setting a step reads from the config, at the dotted `key` (`scale.` is the selected
    scale's block, scales.<S>.), unless its flag gives another value. `type` parses the flag
    and converts the config's value too, so both give the step the same type."""

    key: str
    type: Callable[[Any], Any]
    help: str

    def path(self, scale: str = "<S>") -> str:
        """The key as written in config.yaml, e.g. scales.cpu.eval.trials."""
        head, _, rest = self.key.partition(".")
        return f"scales.{scale}.{rest}" if head == "scale" else self.key


# settings that several steps share
RANDOMIZATION = Setting(
    "scale.data.randomization", float, "task randomization factor in (0, 1], 1 = the full task"
)


def add_config_arguments(
    parser: argparse.ArgumentParser, settings: Mapping[str, Setting] | None = None
) -> None:
    """`--config FILE --scale NAME`, and for each of `settings` an optional flag that overrides
    the config's value (default None: take the config's)."""
    parser.add_argument(
        "--config", type=Path, default=DEFAULT_CONFIG, help="config file (default config.yaml)"
    )
    parser.add_argument("--scale", default=None, help="scale in the config (default: its `scale`)")
    for flag, setting in (settings or {}).items():
        parser.add_argument(
            flag, type=setting.type, default=None, help=f"{setting.help} (default: {setting.path()})"
        )


def dest(flag: str) -> str:
    """The attribute argparse stores a flag in: --max-steps -> max_steps."""
    return flag.removeprefix("--").replace("-", "_")


def lookup(config: dict, setting: Setting, source: str | Path) -> Any:
    """The config's value of `setting`: None where its last key is absent (an optional setting
    left out, e.g. eval.batch), an error naming the file and key where a block above it is."""
    parts = setting.path(config["scale"]).split(".")
    node = config
    for depth, part in enumerate(parts[:-1]):
        node = node.get(part)
        if not isinstance(node, dict):
            raise ConfigError(
                f"{source}: {'.'.join(parts[: depth + 1])}: not set (needed for {setting.path()})"
            )
    value = node.get(parts[-1])
    return None if value is None else setting.type(value)


def step_config(args: argparse.Namespace, settings: Mapping[str, Setting] | None = None) -> tuple[dict, dict]:
    """The validated config of --config/--scale, and each of `settings` by its attribute name:
    the flag's value where one was given, else the config's."""
    config = load_config(args.config, args.scale)
    values = {}
    for flag, setting in (settings or {}).items():
        given = getattr(args, dest(flag))
        values[dest(flag)] = lookup(config, setting, args.config) if given is None else given
    return config, values
