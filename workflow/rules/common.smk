# Shared helpers: config validation, the selected scale, and code dependencies of each rule.
import sys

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
