"""Load and validate config.yaml against the JSON schema the Snakefile uses too.

Every `pamae` step takes `--config FILE --scale NAME` (add_config_arguments) and reads its
settings from that config (step_config), so each step runs the same way with or without
Snakemake; a step's flags only override single settings. Validation fills in the schema's
defaults, the one place a default is written down, and refuses what no run could do: what the
schema forbids, numbers that are not finite, and the rules across settings
(cross_field_problems); a flag's value passes the same checks (check_flags). Errors name the
offending key path, e.g. `config.yaml: scales.cpu.data.image_size: 'big' is not of type 'integer'`.
STEP_READS lists the settings each workflow job reads; its rule's params hold them
(settings_for). docs/configuration.md says what is refused and how to add a setting.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import yaml

from pamae.controls import is_control, trained_methods
from pamae.features import NUM_PHASES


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
    lines = [f"{source}: {_key_path(e)}: {e.message}" for e in errors]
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
        key = _key_path(error)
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
    """The env seeds of training seed `seed`'s trials; ConfigError where they meet a demo split's
    (a trial state that is also a demo would measure memorization, not the policy)."""
    trial_seeds = range(eval_seed_start + seed * trials, eval_seed_start + (seed + 1) * trials)
    for name, demos in seed_ranges(config, config["scale"]).items():
        if name != "eval_seed_start" and trial_seeds.start < demos.stop and demos.start < trial_seeds.stop:
            raise ConfigError(
                f"--seed {seed}: its trials' env seeds {trial_seeds.start}..{trial_seeds.stop - 1} overlap"
                f" {name}'s demo seeds {demos.start}..{demos.stop - 1}"
            )
    return trial_seeds


# ----- paths given on the command line -----------------------------------------------------


def existing_file(path: Path, flag: str) -> Path:
    """`path`, which must be an existing file; the error says what it is instead."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path}: is a folder; expected a file")
    if not path.is_file():
        raise FileNotFoundError(f"{flag} {path} does not exist")
    return path


def existing_dir(path: Path, flag: str) -> Path:
    """`path`, which must be an existing folder; the error says what it is instead."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path}: is a file; expected a folder")
    if not path.is_dir():
        raise FileNotFoundError(f"{flag} {path} does not exist")
    return path


def output_file(path: Path, flag: str) -> Path:
    """`path`, a file to write: it may not exist yet, but where it does it must be a file."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path}: is a folder; expected a file to write")
    return path


# ----- the settings each workflow job reads -------------------------------------------------

_TRAINING = (
    "model_common",
    "scale.model",
    "scale.train.weight_decay",
    "scale.train.grad_clip",
    "scale.train.checkpoint_every",
    "scale.train.log_every",
)
_TRIAL = (  # what a rollout reads (evaluation, and the videos that replay its trials)
    "scale.eval.execute",
    "scale.eval.max_steps",
    "scale.data.randomization",
    "phase_labels",
    "methods.{method}.of",
    "methods.{method}.action_noise",
)

# The config keys the job of each workflow rule reads, as dotted paths: `scale.` is the selected
# scale's block, `{split}` the demo split's block (scale.data or scale.data.pretrain), `{method}`
# the job's method and `*` every key of a mapping. The one list of what a job depends on: the
# rules' params are built from it (settings_for), so a changed setting reruns exactly the jobs
# that read it. Where order matters (the report's tables; the methods' order, which is that of
# the routing table's and params.csv's rows) a mapping is kept as ordered pairs.
STEP_READS: dict[str, tuple[str, ...]] = {
    "collect": (
        "{split}.demos_per_task",
        "{split}.demo_seed_start",
        "{split}.randomization",
        "{split}.dart_noise",
        "scale.data.max_attempts_factor",
    ),
    "render": ("scale.data.image_size",),
    "label": ("phase_labels",),
    "data_summary": (),
    "contact_sheet": (),
    # validation_episodes only where pretraining reads the fine-tuning demos (settings_for)
    "pretrain": ("seed", *_TRAINING, "scale.train.pretrain", "scale.train.validation_episodes"),
    "finetune": ("methods.{method}", *_TRAINING, "scale.train.finetune", "scale.train.validation_episodes"),
    "evaluate": (*_TRIAL, "scale.eval.trials", "scale.eval.batch", "eval_seed_start"),
    # Table I's reference rows: the methods' trial states, no policy
    "reference": ("scale.eval.trials", "scale.eval.max_steps", "eval_seed_start", "scale.data.randomization"),
    "method_summary": (),
    "report": ("report.table1", "report.table2", "report.references", "methods.*.kind"),
    # the modules each trained method builds: sizes, backbone, kind and the PAMAE experts
    "params_table": (
        "model_common",
        "scale.model",
        *(f"methods.*.{key}" for key in ("backbone", "kind", "experts", "top_k", "param_ratio")),
    ),
    "figures": ("methods.*.kind",),
    "validation_report": (),
    "video": (*_TRIAL, "videos.size", "videos.fps"),
}
_ORDERED = ("report.table1", "report.table2", "report.references", "methods.*.kind")
_SPLIT_BLOCKS = {"demos": "scale.data", "pretrain": "scale.data.pretrain"}


def settings_for(
    step: str, config: dict, scale: str, method: str | None = None, split: str | None = None
) -> dict[str, Any]:
    """The values of the settings `step` reads (STEP_READS), by their key in config.yaml
    (e.g. scales.smoke.train.pretrain); None for a key the config leaves out."""
    keys = list(STEP_READS[step])
    if step == "pretrain" and config["scales"][scale]["data"].get("pretrain"):
        # pretraining on its own split holds nothing out (the workflow passes --holdout-episodes 0)
        keys.remove("scale.train.validation_episodes")
    values = {}
    for template in keys:
        key = template.format(split=_SPLIT_BLOCKS.get(split or "demos"), method=method)
        key = f"scales.{scale}.{key.removeprefix('scale.')}" if key.startswith("scale.") else key
        value = _read(config, key.split("."))
        values[key] = list(value.items()) if template in _ORDERED and isinstance(value, dict) else value
    return values


def _read(node: Any, parts: list[str]) -> Any:
    """The value at the dotted `parts` (None where absent); `*` maps every key of a mapping."""
    for index, part in enumerate(parts):
        if not isinstance(node, dict):
            return None
        if part == "*":
            return {key: _read(value, parts[index + 1 :]) for key, value in node.items()}
        node = node.get(part)
    return node
