# Shared helpers: config validation, the selected scale, and the package files each job runs.
# Every job runs `pamae <step> --config {params.config} --scale {params.scale}` and reads its
# settings from that config; the settings it reads are also a param of its rule, `settings`
# (unused in the command; built by `reads` from pamae.common.step_reads.STEP_READS), so that
# changing one of them reruns exactly the jobs that read it.
import json
import sys

import yaml

sys.path.insert(0, workflow.basedir)
# Jobs run `pamae` and `python` from the environment snakemake itself runs in when pamae is
# installed there, so that `.venv/bin/snakemake ...` works from a shell that never activated the
# venv (with --software-deployment-method conda the job's own env provides them instead).
# The default prefix, bash strict mode, is kept.
_ENV_BIN = Path(sys.executable).parent
if (_ENV_BIN / "pamae").is_file():
    shell.prefix(f'set -euo pipefail; export PATH="{_ENV_BIN}:$PATH"; ')

from pamae.common import controls  # noqa: E402
from pamae.cli import COMMANDS  # noqa: E402
from pamae.common.code_inputs import code_inputs  # noqa: E402
from pamae.common.config import ConfigError, validate_config  # noqa: E402
from pamae.common.step_reads import settings_for  # noqa: E402
from pamae.models.model_config import VARIANTS, ModelConfig, grounding_weight_of, reads_env_state, variant_of  # noqa: E402

try:  # also fills in the schema's defaults: every default lives there
    validate_config(config, source="config (config.yaml + --config)")
except ConfigError as err:
    raise WorkflowError(str(err)) from None

SCALE = config["scale"]
SCALE_CFG = config["scales"][SCALE]
TASKS = config["tasks"]
RESULTS = f"results/{SCALE}"
# tables, figures and videos: reports/ for the published scale (committed), else beside the results
REPORTS = "reports" if SCALE == config["published_scale"] else f"{RESULTS}/reports"


def reported(path, caption, category):
    """An output that `snakemake --report report.html` shows, with its caption from workflow/report/."""
    return report(path, caption=str(REPO / "workflow" / "report" / f"{caption}.rst"), category=category)


def resources_of(rule_name):
    """What a job of `rule_name` asks a scheduler for at this scale: scales.<S>.resources."""
    table = SCALE_CFG["resources"]
    return {**table.get("default", {}), **table.get(rule_name, {})}


REPO = Path(workflow.basedir)
# used only with --software-deployment-method conda (e.g. on a cluster); local runs use the venv
CONDA_ENV = str(REPO / "workflow" / "envs" / "pamae.yaml")


def command_code(*commands):
    """Package files that `pamae <command>` runs or reads, as inputs, so that editing them reruns it.

    The import closure of the command's module (pamae.cli.COMMANDS), derived by pamae.common.code_inputs.
    """
    return code_inputs(*(COMMANDS[command][0] for command in commands))


def task_code(command):
    """Input function: command_code of a per-task job, with the task's own module."""
    return lambda wildcards: code_inputs(COMMANDS[command][0], f"pamae.tasks.{wildcards.task}")


TRAIN_CODE = command_code("train")
EVAL_CODE = command_code("eval")

# every method is evaluated and reported; the positive controls (kind control) are never trained
METHODS = list(config["methods"])
TRAINED_METHODS = controls.trained_methods(config)
SEEDS = [config["seed"] + i for i in range(SCALE_CFG["eval"]["seeds"])]


# diagnostic methods (docs/diagnostics.md): trained and evaluated by the rules of
# diagnostics.smk only, never in `all` or the tables; a method of `methods:` wins over one here
DIAGNOSTIC_METHODS = {
    name: entry
    for name, entry in config.get("diagnostics", {}).get("methods", {}).items()
    if name not in config["methods"]
}


def backbone_of(method):
    return {**DIAGNOSTIC_METHODS, **config["methods"]}[method]["backbone"]


def policy_method(method):
    """The method whose fine-tuned checkpoint `method` evaluates: `of` for a control, else itself."""
    return method if method in DIAGNOSTIC_METHODS else controls.policy_method(config, method)


def as_json(value):
    """A stable string of config blocks (mappings in key order: lists keep an order that matters);
    as a param, changing them reruns the jobs that use them."""
    return json.dumps(value, sort_keys=True)


def reads(step, method=None, split=None):
    """The `settings` param of `step`'s rule: the settings its job reads, and only those
    (pamae.common.step_reads.STEP_READS), so a changed setting reruns exactly the jobs that read it."""
    return as_json(settings_for(step, config, SCALE, method=method, split=split))


# The merged configuration (config.yaml + --config overrides, the schema's defaults filled in) that
# every job reads (--config). It is not an input: each job names the settings it reads in its
# params, so only the affected jobs rerun. Written in the config's own order, which the report's
# tables and the methods' order follow.
RESOLVED_CONFIG = Path(RESULTS) / "config.yaml"
_resolved = yaml.safe_dump(dict(config), sort_keys=False)


# Written when a run starts, not when the Snakefile is parsed: a dry run
# (`snakemake -n --configfile other.yaml`) must not change what running jobs read.
onstart:
    if not RESOLVED_CONFIG.exists() or RESOLVED_CONFIG.read_text() != _resolved:
        RESOLVED_CONFIG.parent.mkdir(parents=True, exist_ok=True)
        RESOLVED_CONFIG.write_text(_resolved)


def eval_outputs(suffix):
    """Every evaluation output of the protocol (methods x seeds x tasks) with the given suffix."""
    return expand(
        f"{RESULTS}/methods/{{method}}/seed{{seed}}/eval/{{task}}{suffix}", method=METHODS, seed=SEEDS, task=TASKS
    )


# Two demo splits: `demos` (fine-tuning and validation; scales.<S>.data) and, when
# scales.<S>.data.pretrain is set, `pretrain_demos`, a disjoint and broader split that only
# pretraining reads (the stand-in for pi0's broad pretraining data).
def split_name(wildcards):
    """`pamae collect --split` of a demo folder: demos | pretrain (the latter only where it is set)."""
    split = wildcards.split.removesuffix("_demos")
    if split == "pretrain" and not SCALE_CFG["data"].get("pretrain"):
        raise WorkflowError(f"scales.{SCALE}.data.pretrain is not set: there is no pretraining split")
    return split


# What a training reads beside the stores: a backbone with a grounding head
# (model_common.grounding_weight > 0: every backbone) or privileged object state reads the
# split's `pamae env-state` files, and a grounding head co-trains on the split's layouts where
# scales.<S>.data[.pretrain].layouts is set (docs/protocol.md, "Teaching the binding on rendered
# layouts").
MODEL_CFG = ModelConfig.from_config(config, SCALE)


def split_block(split):
    """The config block of a demo split (demos | pretrain_demos)."""
    return SCALE_CFG["data"] if split == "demos" else SCALE_CFG["data"].get("pretrain") or {}


def env_state_files(split):
    return expand(f"{RESULTS}/env_state/{split}/{{task}}.parquet", task=TASKS)


def layouts_files(split):
    return expand(f"{RESULTS}/layouts/{split}/{{task}}.npz", task=TASKS)


def training_inputs(split, backbone):
    """The env_state and layouts inputs of a training of `backbone` on the demo split `split`
    (empty lists where it reads none), for `unpack`."""
    design = variant_of(backbone)
    grounded = grounding_weight_of(design, MODEL_CFG) > 0 and split_block(split).get("layouts")
    return {
        "env_state": env_state_files(split) if reads_env_state(design, MODEL_CFG) else [],
        "layouts": layouts_files(split) if grounded else [],
    }


def env_state_flag(wildcards, input):
    return f"--env-state {' '.join(input.env_state)}" if input.get("env_state") else ""


def layouts_flag(wildcards, input):
    return f"--layouts {' '.join(input.layouts)}" if input.get("layouts") else ""


# ----- the diagnostic studies (diagnostics.smk) -----


def pi05_config_text(wildcards):
    """The resolved config with every pretraining `steps` of the scale set to the study's."""
    study = yaml.safe_load(_resolved)
    study["scales"][SCALE]["train"]["pretrain"]["steps"] = int(wildcards.steps)
    return yaml.safe_dump(study, sort_keys=False)


# the competence ladder (competence.smk): its levels and the episode files at each
LADDER_METHODS = ["pamae_pi0", "pi0"]  # the claim pamae.reporting.competence tests
LADDER_SEED = config["seed"]
FULL_STEPS = SCALE_CFG["train"]["finetune"]["steps"]
LADDER_STEPS = sorted(
    {max(1, round(f * FULL_STEPS)) for f in config["report"]["competence_fractions"]} - {FULL_STEPS}
)
LADDER_ROOT = f"{RESULTS}/competence/finetune_steps{{steps}}"


def ladder_episodes(steps):
    """The episode files of both methods at a level: the workflow's own at the full budget."""
    root = RESULTS if steps == FULL_STEPS else LADDER_ROOT.format(steps=steps)
    return expand(
        f"{root}/methods/{{method}}/seed{LADDER_SEED}/eval/{{task}}.parquet", method=LADDER_METHODS, task=TASKS
    )


def ladder_levels(wildcards, input):
    """--level STEPS FILES... for each level, lowest first (the last is the one the growth is measured from)."""
    levels = sorted([*LADDER_STEPS, FULL_STEPS])
    return " ".join(f"--level {steps} {' '.join(ladder_episodes(steps))}" for steps in levels)
