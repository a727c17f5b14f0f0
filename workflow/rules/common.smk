# Shared helpers: config validation, the selected scale, and code dependencies of each rule.
import json
import sys

import yaml

sys.path.insert(0, workflow.basedir)

from pamae.config import ConfigError, validate_config  # noqa: E402

try:
    validate_config(config, source="config (config.yaml + --config)")
except ConfigError as err:
    raise WorkflowError(str(err)) from None

SCALE = config["scale"]
SCALE_CFG = config["scales"][SCALE]
TASKS = config["tasks"]
RESULTS = f"results/{SCALE}"
REPO = Path(workflow.basedir)
# used only with --software-deployment-method conda (e.g. on a cluster); local runs use the venv
CONDA_ENV = str(REPO / "workflow" / "envs" / "pamae.yaml")


wildcard_constraints:
    task="|".join(TASKS),


def code(*paths):
    """Package sources a rule runs, as inputs, so editing them reruns the rule."""
    return [str(REPO / "pamae" / p) for p in paths]


TASK_CODE = ["sim.py", "tasks/__init__.py", "tasks/registry.py", "tasks/base.py", "tasks/expert.py"]


def task_code(*extra):
    """Input function: the task's own module, the shared task framework and `extra` sources."""
    return lambda wildcards: code(*TASK_CODE, f"tasks/{wildcards.task}.py", *extra)


MODEL_CODE = [f"models/{p.name}" for p in sorted((REPO / "pamae" / "models").glob("*.py"))]
TRAIN_CODE = code("train.py", "config.py", "data/dataset.py", "data/tokenizer.py", *MODEL_CODE)
EVAL_CODE = code("eval.py", "data/labels.py", *MODEL_CODE, *TASK_CODE)
METHODS = list(config["methods"])
SEEDS = list(range(SCALE_CFG["eval"]["seeds"]))


def backbone_of(method):
    return config["methods"][method]["backbone"]


def as_json(value):
    """A stable string of a config block, used as a rule param so that changing it reruns the rule."""
    return json.dumps(value, sort_keys=True)


# The merged configuration (config.yaml + --config overrides) that `pamae train` reads. It is not
# a rule input: each rule's params name the blocks it uses, so only the affected jobs rerun.
RESOLVED_CONFIG = Path(RESULTS) / "config.yaml"
_resolved = yaml.safe_dump(dict(config), sort_keys=True)
if not RESOLVED_CONFIG.exists() or RESOLVED_CONFIG.read_text() != _resolved:
    RESOLVED_CONFIG.parent.mkdir(parents=True, exist_ok=True)
    RESOLVED_CONFIG.write_text(_resolved)
