"""The settings each workflow job reads (STEP_READS), as dotted config keys; its rule's params
hold their values (settings_for), so a changed setting reruns exactly the jobs that read it.
"""

from __future__ import annotations

from typing import Any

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
_FINETUNE = ("methods.{method}", *_TRAINING, "scale.train.finetune", "scale.train.validation_episodes")
_EVALUATE = (*_TRIAL, "scale.eval.trials", "scale.eval.batch", "eval_seed_start")
STEP_READS: dict[str, tuple[str, ...]] = {
    "collect": (
        "{split}.demos_per_task",
        "{split}.demo_seed_start",
        "{split}.randomization",
        "{split}.dart_noise",
        "scale.data.max_attempts_factor",
    ),
    "render": ("scale.data.image_size",),
    # the first frames of the split's layouts seeds, at its randomization and the image size
    "layouts": ("{split}.layouts", "{split}.randomization", "scale.data.image_size"),
    "label": ("phase_labels",),
    "data_summary": (),
    "contact_sheet": (),
    # validation_episodes only where pretraining reads the fine-tuning demos (settings_for)
    "pretrain": ("seed", *_TRAINING, "scale.train.pretrain", "scale.train.validation_episodes"),
    "finetune": _FINETUNE,
    "evaluate": _EVALUATE,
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
    # the competence ladder: the same fine-tuning (its steps a wildcard of the output path) and
    # evaluation at lower budgets; the claimed gain it tests against is the paper's table's
    # difference of these two labels
    "ladder_finetune": _FINETUNE,
    "ladder_evaluate": _EVALUATE,
    "competence_table": ("report.table1", "report.table2"),
    "validation_report": (),
    "video": (*_TRIAL, "videos.size", "videos.fps"),
    # the diagnostic studies (workflow/rules/diagnostics.smk): the same steps on other inputs
    "env_state": (),
    "pretrain_privileged": ("seed", *_TRAINING, "scale.train.pretrain", "scale.train.validation_episodes"),
    "finetune_diagnostic": (
        "diagnostics.methods.{method}",
        *_TRAINING,
        "scale.train.finetune",
        "scale.train.validation_episodes",
    ),
    "pi05_config": ("diagnostics.pi05_pretrain_steps",),  # the rest: the config it copies
    "pi05_pretrain": ("seed", *_TRAINING, "scale.train.pretrain", "scale.train.validation_episodes"),
    "pi05_finetune": (
        "methods.{method}",
        "diagnostics.methods.{method}",
        *_TRAINING,
        "scale.train.finetune",
        "scale.train.validation_episodes",
    ),
    "pi05_evaluate": (*_TRIAL, "scale.eval.trials", "scale.eval.batch", "eval_seed_start"),
}


_ORDERED = ("report.table1", "report.table2", "report.references", "methods.*.kind")


PRETRAINING = ("pretrain", "pretrain_privileged", "pi05_pretrain")
# a demo split (`--split` of collect and layouts, `split` here) -> its block of the config
SPLIT_BLOCKS = {"demos": "scale.data", "pretrain": "scale.data.pretrain"}


def settings_for(
    step: str, config: dict, scale: str, method: str | None = None, split: str | None = None
) -> dict[str, Any]:
    """The values of the settings `step` reads (STEP_READS), by their key in config.yaml
    (e.g. scales.smoke.train.pretrain); None for a key the config leaves out."""
    keys = list(STEP_READS[step])
    if step in PRETRAINING and config["scales"][scale]["data"].get("pretrain"):
        # pretraining on its own split holds nothing out (the workflow passes --holdout-episodes 0)
        keys.remove("scale.train.validation_episodes")
    values = {}
    for template in keys:
        key = template.format(split=SPLIT_BLOCKS.get(split or "demos"), method=method)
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
