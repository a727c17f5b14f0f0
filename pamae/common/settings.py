"""The settings of a `pamae` step: `--config FILE --scale NAME` (add_config_arguments), the
settings the step reads from that config (step_config), each overridable by one flag whose
value passes the checks its config value must pass (check_flags), and the argument types the
steps share (existing_file, output_file, non_negative_int ...).
"""

from __future__ import annotations

import argparse
import copy
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from pamae.common.config import (
    DEFAULT_CONFIG,
    SCHEMA_FILE,
    ConfigError,
    DefaultsValidator,
    check_seed_ranges,
    cross_field_problems,
    key_path,
    load_config,
    seed_ranges,
)

if TYPE_CHECKING:
    import jsonschema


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
    values, given = {}, {}
    for flag, setting in (settings or {}).items():
        value = getattr(args, dest(flag))
        if value is not None:
            given[flag] = (setting, value)
        values[dest(flag)] = lookup(config, setting, args.config) if value is None else value
    check_flags(config, given, args.config)
    return config, values


def check_flags(config: dict, given: Mapping[str, tuple[Setting, Any]], source: str | Path) -> None:
    """A flag's value must pass the rules its setting's config value must pass: the schema's
    type and range, finiteness, the rules across settings that name its key, and disjoint seed
    ranges, checked on the config with every given flag's value in place. ConfigError names the
    flag."""
    if not given:
        return
    merged, flag_of = copy.deepcopy(config), {}
    for flag, (setting, value) in given.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{flag} must be a finite number, got {value}")
        key = setting.path(config["scale"])
        flag_of[key] = flag
        *parents, last = key.split(".")
        node = merged
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    validator = DefaultsValidator(yaml.safe_load(SCHEMA_FILE.read_text()))
    for error in validator.iter_errors(merged):
        key = key_path(error)
        if key in flag_of:
            raise ConfigError(
                f"{flag_of[key]} must be {_expected(error)}, got {error.instance!r} (the range of {key})"
            )
    flags = " ".join(f"{flag} {value}" for flag, (_, value) in given.items())
    # the rules across settings that a flag's own key breaks (a step's flag changes that step's
    # value only: `collect --episodes 1` is no fine-tuning split that validation must leave
    # episodes in), and the env seeds of the selected scale
    problems = [p for p in cross_field_problems(merged) if p.partition(":")[0] in flag_of]
    if problems:
        raise ConfigError(f"{flags}: " + "; ".join(problems))
    try:
        check_seed_ranges(merged, config["scale"], str(source))
    except ConfigError as err:
        raise ConfigError(f"{flags}: {err}") from None


def _expected(error: jsonschema.ValidationError) -> str:
    """What a schema keyword asks of a value, in words: "positive", "<= 1", ..."""
    bound = error.validator_value
    words = {
        "minimum": "positive" if bound == 1 and error.schema.get("type") == "integer" else f">= {bound}",
        "exclusiveMinimum": "positive" if bound == 0 else f"> {bound}",
        "maximum": f"<= {bound}",
        "exclusiveMaximum": f"< {bound}",
        "type": f"of type {bound}",
        "enum": f"one of {bound}",
    }
    return words.get(error.validator, f"valid ({error.message})")


def non_negative_int(text: str) -> int:
    """argparse type of a seed: an integer >= 0, the range the schema gives `seed`."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 (the range of seeds in config.yaml), got {value}")
    return value


def check_trial_seeds(config: dict, seed: int, trials: int, eval_seed_start: int) -> range:
    """The env seeds of training seed `seed`'s trials; ConfigError where they meet a training
    split's demos or layouts (a trial state trained on would measure memorization, not the policy)."""
    trial_seeds = range(eval_seed_start + seed * trials, eval_seed_start + (seed + 1) * trials)
    for name, split in seed_ranges(config, config["scale"]).items():
        if name != "eval_seed_start" and trial_seeds.start < split.stop and split.start < trial_seeds.stop:
            raise ConfigError(
                f"--seed {seed}: its trials' env seeds {trial_seeds.start}..{trial_seeds.stop - 1} overlap"
                f" {name}'s env seeds {split.start}..{split.stop - 1}"
            )
    return trial_seeds


def existing_file(path: Path, flag: str) -> Path:
    """`path`, which must be an existing file; the error says what it is instead."""
    return _existing(Path(path), flag, folder=False)


def existing_dir(path: Path, flag: str) -> Path:
    """`path`, which must be an existing folder; the error says what it is instead."""
    return _existing(Path(path), flag, folder=True)


def _existing(path: Path, flag: str, folder: bool) -> Path:
    wrong_kind = (path.exists() and not path.is_dir()) if folder else path.is_dir()
    if wrong_kind:
        found, expected = ("file", "folder") if folder else ("folder", "file")
        raise ValueError(f"{flag} {path}: is a {found}; expected a {expected}")
    if not (path.is_dir() if folder else path.is_file()):
        raise FileNotFoundError(f"{flag} {path} does not exist")
    return path


def output_file(path: Path, flag: str) -> Path:
    """`path`, a file to write: it may not exist yet, but where it does it must be a file."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path}: is a folder; expected a file to write")
    return path
