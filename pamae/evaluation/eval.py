"""`pamae eval`: seeded closed-loop rollouts of one policy on one task (docs/design.md §9).

The rollouts themselves are pamae.evaluation.engine's; this module reads the job's settings,
loads the policy and writes the tables.

Settings (trials, E, time limit, batch, eval_seed_start, randomization, the labeler's thresholds)
come from the config's scale (`--config FILE --scale NAME`); each flag of SETTINGS overrides one.
A positive control (pamae.common.controls) runs a trained policy with --action-noise SIGMA: N(0, SIGMA^2)
on the arm dims of every executed action, from a generator of its own seeded by the env seed;
SIGMA defaults to the config's methods.<method>.action_noise (0 for a method that is no control).
--force-experts pins a PAMAE policy's routing to the given experts (an ablation of the router).

Outputs (Parquet, written atomically, with the sha256 of their values in their metadata):
    --out          one row per episode: task, seed, trial, env_seed, success, steps, failure,
                   progress (the furthest point of the task's sub-goal chain reached, 1 at
                   success), action_noise (SIGMA), forced_experts ("2,3,0"; "" when routing is free)
    --routing-out  one row per chunk: episode keys, chunk index, start step, router weights
                   averaged over flow steps, dominant expert, g_t, eef position and the
                   post-hoc phase label at the chunk's first step (same labeler as training)
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pandas as pd

from pamae.common import controls  # noqa: E402
from pamae.common.atomic import atomic_files, check_file_outputs, written_by  # noqa: E402
from pamae.common.device import add_device_arguments  # noqa: E402
from pamae.common.settings import (  # noqa: E402
    RANDOMIZATION,
    Setting,
    add_config_arguments,
    check_trial_seeds,
    existing_file,
    non_negative_int,
    output_file,
    step_config,
)
from pamae.common.table_digest import write_table  # noqa: E402
from pamae.data.labels import THRESHOLDS  # noqa: E402
from pamae.evaluation.engine import evaluate

STEP = "eval"  # recorded in the tables' Parquet metadata: what --overwrite may replace
WHAT = "an evaluation table"


def check_outputs(out: Path, routing_out: Path, overwrite: bool) -> None:
    """Refuse, before the first rollout, outputs that writing would refuse after the last."""
    if Path(out).resolve() == Path(routing_out).resolve():
        raise ValueError(f"--out and --routing-out are the same file {out}; give two paths")
    check_file_outputs([out, routing_out], overwrite, written_by(STEP), WHAT)


def write_tables(tables: dict[Path, pd.DataFrame], overwrite: bool) -> None:
    """Write the episodes and routing tables together: both are replaced, or neither. Each
    records the step and the sha256 of its values (pamae.common.table_digest)."""
    with atomic_files(list(tables), overwrite, written_by(STEP), WHAT) as temporaries:
        for tmp, frame in zip(temporaries, tables.values(), strict=True):
            write_table(frame, tmp, STEP)


def evaluate_trials(
    policy, task: str, seed: int, settings: dict, action_noise: float = 0.0
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The engine's rollouts under `pamae eval`'s resolved SETTINGS: one call, so that a policy
    evaluated outside this command (studies/lerobot_reference.py) gets the same trials."""
    return evaluate(
        policy,
        task,
        seed,
        settings["trials"],
        settings["eval_seed_start"],
        settings["execute"],
        {key: settings[key] for key in ("delta_g", "delta_v", "delta_c")},
        settings["randomization"],
        max_steps=settings["max_steps"],
        action_noise=action_noise,
        batch=settings["batch"],
    )


def labelled_tables(
    episodes: pd.DataFrame, chunks: pd.DataFrame, method: str, force_experts: list[int] | None = None
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The engine's tables as `pamae eval` writes them: `method` first, the episodes'
    `forced_experts` ("2,3,0", "" when routing is free) last. One place, so that a policy
    evaluated outside this command (studies/lerobot_reference.py) writes the same columns."""
    episodes, chunks = episodes.copy(), chunks.copy()
    episodes.insert(0, "method", method)
    episodes["forced_experts"] = ",".join(map(str, force_experts or []))
    if len(chunks):
        chunks.insert(0, "method", method)
    return episodes, chunks


def expert_ids(text: str) -> list[int]:
    """--force-experts "2,3,0" -> [2, 3, 0]."""
    try:
        ids = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated expert ids like 2,3,0, got {text!r}"
        ) from None
    if any(i < 0 for i in ids):
        raise argparse.ArgumentTypeError(f"expert ids must be >= 0, got {text!r}")
    return ids


SETTINGS = {
    "--trials": Setting("scale.eval.trials", int, "episodes to run"),
    "--execute": Setting("scale.eval.execute", int, "actions executed per chunk (E)"),
    "--max-steps": Setting("scale.eval.max_steps", int, "time limit per episode; null: the task's horizon"),
    "--batch": Setting(
        "scale.eval.batch",
        int,
        "trials run in lockstep, one policy call per re-plan for all of them; null: all",
    ),
    "--eval-seed-start": Setting("eval_seed_start", int, "first evaluation env seed"),
    "--randomization": RANDOMIZATION,
    **THRESHOLDS,
}


def method_action_noise(config: dict, method: str) -> float:
    """The executed-action noise of `method`: a control's action_noise, 0 for any other method
    and for a name that is not in `methods:` (a --force-experts variant)."""
    return controls.action_noise(config, method) if method in config["methods"] else 0.0


def check_method_name(config: dict, args: argparse.Namespace, checkpoint_method: str, variant: bool) -> None:
    """The rows are written as --method, so it must name what ran: a method of the config (or
    its diagnostics) evaluates its own checkpoint (a control: its `of`'s), whatever the noise;
    a name the config does not define is taken only by a variant (--action-noise, --force-experts)
    of the checkpoint's method. Otherwise one method's rows would be counted as another's."""
    methods = {**config.get("diagnostics", {}).get("methods", {}), **config["methods"]}
    if args.method in methods:
        own = args.method in config["methods"]
        expected = controls.policy_method(config, args.method) if own else args.method
        if expected != checkpoint_method:
            whose = "" if expected == args.method else f" (a control of {expected})"
            raise ValueError(
                f"--method {args.method}: {args.policy} is a {checkpoint_method} checkpoint, but "
                f"{args.method}{whose} evaluates a {expected} checkpoint; its rows would be written as "
                f"{args.method}"
            )
    elif not variant and args.method != checkpoint_method:
        raise ValueError(
            f"--method {args.method}: {args.policy} is a {checkpoint_method} checkpoint, whose rows "
            f"would be written as {args.method}; only a variant (--action-noise, --force-experts) "
            "takes a name that is no method of the config"
        )


def add_action_noise_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--action-noise",
        type=float,
        default=None,
        metavar="SIGMA",
        help="std of Gaussian noise on the arm dims of every executed action"
        " (default: methods.<method>.action_noise of a positive control, else 0)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, SETTINGS)
    parser.add_argument("--policy", type=Path, required=True, help="checkpoint written by `pamae train`")
    parser.add_argument("--method", required=True, help="method id written into the tables")
    parser.add_argument("--task", required=True, help="task id")
    parser.add_argument(
        "--seed", type=non_negative_int, required=True, help="training seed index (selects trial states)"
    )
    add_action_noise_argument(parser)
    parser.add_argument(
        "--force-experts",
        type=expert_ids,
        default=None,
        metavar="IDS",
        help="comma-separated expert ids a PAMAE policy must use, e.g. 2,3,0 (default: its router's choice)",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    add_device_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, help="episodes parquet to write")
    parser.add_argument("--routing-out", type=Path, required=True, help="per-chunk routing parquet")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace existing --out / --routing-out files"
    )


def run(args: argparse.Namespace) -> None:
    import torch

    from pamae.models.policy import load_policy

    if args.threads < 1:
        raise ValueError(f"--threads must be positive, got {args.threads}")
    torch.set_num_threads(args.threads)
    config, settings = step_config(args, SETTINGS)
    noise = method_action_noise(config, args.method) if args.action_noise is None else args.action_noise
    if not math.isfinite(noise) or noise < 0:
        raise ValueError(f"--action-noise must be a finite number >= 0, got {noise}")
    check_trial_seeds(config, args.seed, settings["trials"], settings["eval_seed_start"])
    existing_file(args.policy, "--policy")
    for flag, out in (("--out", args.out), ("--routing-out", args.routing_out)):
        output_file(out, flag)
    check_outputs(args.out, args.routing_out, args.overwrite)
    policy = load_policy(
        args.policy, force_experts=args.force_experts, device=args.device, precision=args.precision
    )
    check_method_name(config, args, policy.method.name, variant=noise != 0 or bool(args.force_experts))
    episodes, chunks = evaluate_trials(policy, args.task, args.seed, settings, action_noise=noise)
    episodes, chunks = labelled_tables(episodes, chunks, args.method, args.force_experts)
    write_tables({args.routing_out: chunks, args.out: episodes}, args.overwrite)
    failures = episodes.loc[episodes["failure"] != "", "failure"].tolist()
    print(
        json.dumps({"task": args.task, "seed": args.seed, "success_rate": float(episodes["success"].mean())})
        + (f"; {len(failures)} simulator failures, first: {failures[0]}" if failures else "")
    )
