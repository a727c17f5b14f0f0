"""Load and validate config.yaml against the JSON schema the Snakefile uses too.

Every `pamae` step takes `--config FILE --scale NAME` and reads its settings from that config
(pamae.common.settings), so each step runs the same way with or without Snakemake. Validation
fills in the schema's defaults, the one place a default is written down, and refuses what no run
could do: what the schema forbids, numbers that are not finite, and the rules across settings
(cross_field_problems); a flag's value passes the same checks (settings.check_flags). Errors
name the offending key path, e.g. `config.yaml: scales.cpu.data.image_size: 'big' is not of type
'integer'`. pamae.common.step_reads lists the settings each workflow job reads.
docs/configuration.md says what is refused and how to add a setting.
"""

from __future__ import annotations

import copy
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import yaml

from pamae.common.controls import is_control, trained_methods
from pamae.common.features import NUM_PHASES


def _import_jsonschema() -> ModuleType:
    """jsonschema, imported without its optional `iri` format checker.

    Why: jupyter's dependencies install rfc3987-syntax, which jsonschema imports when present
    and which builds a parser grammar as it loads: importing `pamae.evaluation.eval` took 3.8 s with it and
    1.7 s without, in every job and every test subprocess (`python -X importtime -c "import
    pamae.evaluation.eval"`). Our schema checks no format. The block lasts for this one import: importing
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


REPO_ROOT = Path(__file__).resolve().parents[2]
SCHEMA_FILE = REPO_ROOT / "workflow" / "schemas" / "config.schema.yaml"
DEFAULT_CONFIG = REPO_ROOT / "config.yaml"


class ConfigError(ValueError):
    """The configuration is invalid; the message names the file and the key."""


def key_path(error: jsonschema.ValidationError) -> str:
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
    lines = [f"{source}: {key_path(e)}: {e.message}" for e in errors]
    lines += [f"{source}: {key}: {value} is not a finite number" for key, value in non_finite(config)]
    if lines:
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
    problems = cross_field_problems(config)
    if problems:
        raise ConfigError("invalid configuration\n  " + "\n  ".join(f"{source}: {p}" for p in problems))


def non_finite(node: Any, path: str = "") -> Iterator[tuple[str, float]]:
    """(dotted key, value) of every NaN or infinite number in the config. JSON Schema's bounds
    compare false against NaN, so `lr: .nan` would pass them; no setting means anything infinite."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield from non_finite(value, f"{path}.{key}" if path else str(key))
    elif isinstance(node, list):
        for index, value in enumerate(node):
            yield from non_finite(value, f"{path}.{index}")
    elif isinstance(node, float) and not math.isfinite(node):
        yield path, node


def seed_ranges(config: dict, scale: str) -> dict[str, range]:
    """The env seeds each split of a scale can draw: demos (with their spare attempts), the
    pretraining split's, each split's layouts, and the evaluation trials of every training seed."""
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
    splits = {f"scales.{scale}.data": data, f"scales.{scale}.data.pretrain": data.get("pretrain", {})}
    for where, block in splits.items():
        if "layouts" in block:  # a layout is an episode's first frame: a trial's would leak its scene
            start, count = block["layouts"]["seed_start"], block["layouts"]["count"]
            ranges[f"{where}.layouts"] = range(start, start + count)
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


# ----- rules across settings (JSON Schema checks one value at a time) -----------------------


def cross_field_problems(config: dict) -> list[str]:
    """What no run of this config could do, each as "key: why", for every scale and method
    (not only the selected ones: a mistake is found before any job of any scale starts)."""
    problems = []
    if config["published_scale"] not in config["scales"]:
        problems.append(
            f"published_scale: {config['published_scale']!r} is not a scale of `scales:`"
            f" ({', '.join(config['scales'])}); no run would write the published reports/"
        )
    for scale, settings in config["scales"].items():
        problems += _scale_problems(config, f"scales.{scale}", settings)
    methods = {f"methods.{name}": entry for name, entry in config["methods"].items()}
    for name, entry in config.get("diagnostics", {}).get("methods", {}).items():
        methods[f"diagnostics.methods.{name}"] = entry
    for where, entry in methods.items():
        if entry["kind"] == "pamae":
            problems += _pamae_problems(where, entry)
    return problems


def _scale_problems(config: dict, where: str, settings: dict) -> list[str]:
    problems = []
    model, train, data = settings["model"], settings["train"], settings["data"]
    for key in ("width", "expert_width"):
        if model[key] % model["heads"]:
            problems.append(
                f"{where}.model.{key}: {model[key]} is not divisible by {where}.model.heads ="
                f" {model['heads']} (attention splits the width between the heads)"
            )
    for stage in ("pretrain", "finetune"):
        batch = train[stage]["batch_size"]
        if batch % train["processes"]:
            problems.append(
                f"{where}.train.{stage}.batch_size: {batch} does not split evenly between "
                f"{where}.train.processes = {train['processes']} processes (each takes an equal share)"
            )
    if train["validation_episodes"] >= data["demos_per_task"]:
        problems.append(
            f"{where}.train.validation_episodes: {train['validation_episodes']} held out of "
            f"{where}.data.demos_per_task = {data['demos_per_task']} leaves no episode to train on"
        )
    horizon = config["model_common"]["horizon"]
    if settings["eval"]["execute"] > horizon:
        problems.append(
            f"{where}.eval.execute: {settings['eval']['execute']} actions executed per chunk, but a chunk"
            f" holds model_common.horizon = {horizon}"
        )
    return problems


def _pamae_problems(where: str, entry: dict) -> list[str]:
    """top-k within the experts, and phase priors p^(y) that make expert m y the unique argmax of
    row y: a primary and a secondary expert per phase, 0 < secondary < primary,
    primary + secondary < 1, and the other experts' equal share below primary."""
    experts, top_k = entry["experts"], entry["top_k"]
    primary, secondary = entry["prior_primary"], entry["prior_secondary"]
    problems = []
    if top_k > experts:
        problems.append(f"{where}.top_k: {top_k} is more than {where}.experts = {experts}")
    if experts < 2 * NUM_PHASES:
        problems.append(
            f"{where}.experts: {experts}; the phase priors need at least {2 * NUM_PHASES}"
            f" (a primary and a secondary expert for each of the {NUM_PHASES} phases)"
        )
        return problems
    rest = (1.0 - primary - secondary) / (experts - 2)
    if not secondary < primary:
        problems.append(
            f"{where}.prior_secondary: {secondary} is not below {where}.prior_primary = {primary}"
        )
    elif not primary + secondary < 1.0:
        problems.append(
            f"{where}.prior_primary + prior_secondary: {primary} + {secondary} is not below 1"
            " (the other experts need a share of the prior)"
        )
    elif not rest < primary:
        problems.append(
            f"{where}.prior_primary: {primary} is not above the other {experts - 2} experts' share"
            f" {rest:.4g} each, so the phase's primary expert is not its prior's argmax"
        )
    return problems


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


# ----- paths given on the command line -----------------------------------------------------


# ----- the settings each workflow job reads -------------------------------------------------
