"""`pamae eval`: seeded closed-loop rollouts of one policy on one task (docs/design.md §9).

Trial i of training seed s starts from the env seed `eval_seed_start + s * trials + i`: disjoint
from the demo seeds, and the same for every method, so methods are compared on paired states.
The policy predicts an action chunk of H steps, the first E are executed, then it re-plans;
camera images are rendered only at re-plan steps and only for a policy that needs them. An
episode ends at success or at the task's time limit.

Failures. What the simulator does wrong ends that episode, recorded in its `failure` column, and
the job goes on: "reset: ..." (its scene failed to reset), "simulator: ..." (an exception from
the env: a step, a render, a state read) and "physics: <what>, step t" (pamae.physics: a MuJoCo
warning, a non-finite qpos/qvel or action, seen after env step t, 0-based; steps = t + 1).
Everything else is our own code and stops the job: an exception from the policy
(`new_episode`, `predict_chunks`) is raised as PolicyError naming the task, seed, trials and
env seeds, so a policy bug can never pass as a failed episode.

Settings (trials, E, time limit, batch, eval_seed_start, randomization, the labeler's thresholds)
come from the config's scale (`--config FILE --scale NAME`); each flag of SETTINGS overrides one.
A positive control (pamae.controls) runs a trained policy with --action-noise SIGMA: N(0, SIGMA^2)
on the arm dims of every executed action, from a generator of its own seeded by the env seed;
SIGMA defaults to the config's methods.<method>.action_noise (0 for a method that is no control).
--force-experts pins a PAMAE policy's routing to the given experts (an ablation of the router).

Outputs (Parquet, written atomically):
    --out          one row per episode: task, seed, trial, env_seed, success, steps, failure,
                   action_noise (SIGMA), forced_experts ("2,3,0"; "" when routing is free)
    --routing-out  one row per chunk: episode keys, chunk index, start step, router weights
                   averaged over flow steps, dominant expert, g_t, eef position and the
                   post-hoc phase label at the chunk's first step (same labeler as training)
"""

from __future__ import annotations

import argparse
import json
import math
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from pamae import controls  # noqa: E402
from pamae.atomic import atomic_files, check_file_outputs, with_step, written_by  # noqa: E402
from pamae.config import (  # noqa: E402
    RANDOMIZATION,
    Setting,
    add_config_arguments,
    check_trial_seeds,
    existing_file,
    non_negative_int,
    output_file,
    step_config,
)
from pamae.controls import ActionNoise  # noqa: E402
from pamae.data.labels import THRESHOLDS, phase_labels  # noqa: E402
from pamae.device import add_device_arguments  # noqa: E402
from pamae.heap import frozen_heap  # noqa: E402
from pamae.physics import mj_data, physics_fault, warning_counts  # noqa: E402
from pamae.tasks import get_task, make_env  # noqa: E402
from pamae.tasks.base import PamaeTask  # noqa: E402


class ChunkPolicy(Protocol):
    """What evaluation needs of a policy (pamae.models.policy.Policy satisfies it)."""

    needs_images: bool
    needs_env_state: bool  # a privileged diagnostic backbone reads the simulator's object state
    image_size: int

    def new_episode(self, seed: int) -> Any: ...

    def predict_chunks(
        self, observations: list[dict], histories: list[dict], episodes: list[Any]
    ) -> list[tuple[np.ndarray, dict | None]]: ...


@dataclass
class EpisodeLog:
    success: bool = False
    steps: int = 0
    failure: str = ""
    gripper: list[float] = field(default_factory=list)
    eef_pos: list[np.ndarray] = field(default_factory=list)
    chunks: list[dict] = field(default_factory=list)


def observe(env: PamaeTask, policy: ChunkPolicy) -> dict:
    obs = {"state": env.robot_state(), "instruction": env.instruction}
    if policy.needs_images:
        # robosuite's renderer (env 0's context, borrowed by the others): the shared renderer of
        # `render_cameras` gave batch-dependent tables in one test sequence, not yet understood
        views = env.robosuite_camera_images()
        obs["agentview"], obs["wrist"] = views["agentview"], views["robot0_eye_in_hand"]
    if policy.needs_env_state:
        obs["environment_state"] = env.environment_state()
    return obs


# on_step(trial index, env): called after a trial's reset and after each of its executed steps,
# to read the env (pamae.video records the sim states of a trial); it must not change the env
StepHook = Callable[[int, PamaeTask], None]


def failure_text(err: Exception) -> str:
    text = f"{type(err).__name__}: {err}".splitlines()[0][:300]
    return text + " | " + traceback.format_exc(limit=2).splitlines()[-1][:200]


class PolicyError(RuntimeError):
    """The policy raised: our code, not the simulator, so the job stops (module doc)."""


def policy_error(err: Exception, trials: list[Trial]) -> PolicyError:
    where = ", ".join(f"trial {t.index} (env seed {t.env_seed}, step {t.log.steps})" for t in trials)
    return PolicyError(f"policy raised on {where}: {type(err).__name__}: {err}")


class Trial:
    """One running episode: its env, the policy's memory of it, its action noise and its log.

    Everything a trial draws is keyed by its env seed, never by its env or its batch: the
    scene (`reset_episode`), the flow noise (`policy.new_episode`) and the action noise.
    """

    def __init__(
        self,
        index: int,
        env: PamaeTask,
        policy: ChunkPolicy,
        env_seed: int,
        action_noise: float,
        on_step: StepHook | None = None,
    ):
        self.index, self.env, self.env_seed, self.on_step = index, env, env_seed, on_step
        self.log = EpisodeLog()
        self.prev_action: np.ndarray | None = None
        self.prev_gripper: float | None = None
        try:
            env.reset_episode(env_seed)
        except Exception as err:  # noqa: BLE001 - a scene that fails to reset is a failed episode
            self.fail(f"reset: {failure_text(err)}")
            return
        # MuJoCo's warning counters at the episode's start: a fault is a change (pamae.physics)
        self.warnings_at_reset = warning_counts(mj_data(env.sim))
        try:
            self.memory = policy.new_episode(env_seed)
        except Exception as err:
            raise policy_error(err, [self]) from err
        self.noise = ActionNoise(action_noise, env_seed)
        if on_step is not None:
            on_step(index, env)

    def fail(self, failure: str) -> None:
        self.log.success = False
        self.log.failure = failure

    def running(self, max_steps: int) -> bool:
        return not self.log.failure and not self.log.success and self.log.steps < max_steps

    def history(self) -> dict:
        return {
            "t": self.log.steps,
            "prev_action": self.prev_action,
            "prev_gripper": self.prev_gripper,
            "gripper": self.env.gripper_opening(),
        }

    def execute(self, actions: np.ndarray, routing: dict | None, execute: int, max_steps: int) -> None:
        """Run the first `execute` actions of a chunk (fewer at success or the time limit)."""
        env, log = self.env, self.log
        log.chunks.append({"start_step": log.steps, "routing": routing})
        for action in np.asarray(actions)[:execute]:
            action = self.noise(np.asarray(action, dtype=np.float64))
            log.gripper.append(env.gripper_opening())
            log.eef_pos.append(env.eef_pos_world())
            self.prev_gripper = log.gripper[-1]
            try:
                _, _, _, info = env.step(action)
            except Exception as err:  # noqa: BLE001 - what the env raises is a simulator failure
                self.fail(f"simulator: {failure_text(err)}")
                return
            self.prev_action = action.astype(np.float32)  # a_{t-1} as executed, noise included
            log.steps += 1
            if self.on_step is not None:
                self.on_step(self.index, env)
            fault = physics_fault(mj_data(env.sim), self.warnings_at_reset, action)
            if fault is not None:
                self.fail(f"physics: {fault}, step {log.steps - 1}")
                return
            if info["success"]:
                log.success = True
                break
            if log.steps >= max_steps:
                break


def run_episodes(
    envs: list[PamaeTask],
    policy: ChunkPolicy,
    env_seeds: list[int],
    execute: int,
    max_steps: int,
    action_noise: float = 0.0,
    on_finished: Callable[[int, EpisodeLog], None] | None = None,
    on_step: StepHook | None = None,
) -> list[EpisodeLog]:
    """Closed-loop episodes of `env_seeds`, up to len(envs) of them in lockstep.

    Every re-plan asks the policy once for the chunks of all running trials; a finished trial
    frees its env for the next seed. A trial's result does not depend on the batch it ran in
    (tests/test_eval.py runs the same trials one at a time and in batches). A simulator failure
    ends its trial as a failure with the reason; a policy exception raises PolicyError (module
    doc). `on_finished(index, log)` is called as each trial ends (progress bars); `on_step`
    (see StepHook) after each trial's reset and executed steps (videos).
    """
    if not envs:
        raise ValueError("run_episodes needs at least one env")
    logs: list[EpisodeLog | None] = [None] * len(env_seeds)
    queue = list(range(len(env_seeds)))
    slots: list[Trial | None] = [None] * len(envs)

    def finish(trial: Trial) -> None:
        logs[trial.index] = trial.log
        if on_finished is not None:
            on_finished(trial.index, trial.log)

    def refill() -> None:
        for slot, env in enumerate(envs):
            while slots[slot] is None and queue:
                index = queue.pop(0)
                trial = Trial(index, env, policy, env_seeds[index], action_noise, on_step)
                if trial.running(max_steps):
                    slots[slot] = trial
                else:
                    finish(trial)

    refill()
    while any(slots):
        running = [trial for trial in slots if trial is not None]
        observations, histories, ready = [], [], []
        for trial in running:
            try:
                history, obs = trial.history(), observe(trial.env, policy)
            except Exception as err:  # noqa: BLE001 - reading or rendering the env: a simulator failure
                trial.fail(f"simulator: {failure_text(err)}")
                continue
            histories.append(history)
            observations.append(obs)
            ready.append(trial)
        if ready:
            try:
                chunks = policy.predict_chunks(observations, histories, [trial.memory for trial in ready])
            except Exception as err:
                raise policy_error(err, ready) from err
            for trial, (actions, routing) in zip(ready, chunks, strict=True):
                trial.execute(actions, routing, execute, max_steps)
        for slot, trial in enumerate(slots):
            if trial is not None and not trial.running(max_steps):
                finish(trial)
                slots[slot] = None
        refill()
    return [log for log in logs if log is not None]


def run_episode(
    env: PamaeTask,
    policy: ChunkPolicy,
    env_seed: int,
    execute: int,
    max_steps: int,
    action_noise: float = 0.0,
) -> EpisodeLog:
    """One closed-loop episode with chunked execution and re-planning (optionally noisy actions)."""
    return run_episodes([env], policy, [env_seed], execute, max_steps, action_noise)[0]


def chunk_rows(log: EpisodeLog, keys: dict, thresholds: dict) -> list[dict]:
    """Per-chunk routing rows with post-hoc phase labels of the executed trajectory."""
    if not log.gripper:
        return []
    phases = phase_labels(np.asarray(log.gripper), np.stack(log.eef_pos), **thresholds)
    rows = []
    for index, chunk in enumerate(log.chunks):
        start = min(chunk["start_step"], len(phases) - 1)
        routing = chunk["routing"]
        weights = None if routing is None else np.asarray(routing["weights"]).mean(axis=0)
        rows.append(
            {
                **keys,
                "chunk": index,
                "start_step": chunk["start_step"],
                "weights": None if weights is None else weights.astype(np.float32).tolist(),
                "dominant_expert": -1 if weights is None else int(np.argmax(weights)),
                "gripper": float(log.gripper[start]),
                "eef_pos": np.asarray(log.eef_pos[start], dtype=np.float32).tolist(),
                "phase": int(phases[start]),
                "progress": start / max(len(phases), 1),
            }
        )
    return rows


def make_eval_envs(task_id: str, count: int, policy: ChunkPolicy, randomization: float) -> list[PamaeTask]:
    """`count` envs for lockstep trials, without robosuite observables (evaluation reads the
    state it needs from the sim). For a policy that reads images the first env owns the one
    offscreen renderer and the others borrow it (a render context costs ~1 s to build)."""
    size = int(getattr(policy, "image_size", 84))
    envs = []
    for index in range(count):
        env = make_env(
            task_id,
            has_offscreen_renderer=policy.needs_images and index == 0,
            camera_size=size,
            randomization=randomization,
            observations=False,
        )
        if policy.needs_images and index > 0:
            env.borrow_renderer(envs[0])
        envs.append(env)
    return envs


def evaluate(
    policy: ChunkPolicy,
    task_id: str,
    seed: int,
    trials: int,
    eval_seed_start: int,
    execute: int,
    thresholds: dict,
    randomization: float,
    show_progress: bool = True,
    max_steps: int | None = None,
    action_noise: float = 0.0,
    batch: int | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Episode table and per-chunk routing table for `trials` rollouts (time limit: the task's),
    run `batch` at a time in lockstep (default: all of them)."""
    spec = get_task(task_id)
    if trials <= 0:
        raise ValueError(f"--trials must be positive, got {trials}")
    if execute <= 0:
        raise ValueError(f"--execute must be positive, got {execute}")
    if not action_noise >= 0:
        raise ValueError(f"--action-noise must be >= 0, got {action_noise}")
    batch = trials if batch is None else batch
    if batch <= 0:
        raise ValueError(f"--batch must be positive, got {batch}")
    max_steps = max_steps or spec.env_cls.default_horizon
    env_seeds = [eval_seed_start + seed * trials + trial for trial in range(trials)]
    with frozen_heap():
        envs = make_eval_envs(task_id, min(batch, trials), policy, randomization)
        bar = tqdm(total=trials, desc=f"eval {task_id} seed {seed}", disable=not show_progress)
        try:
            logs = run_episodes(
                envs, policy, env_seeds, execute, max_steps, action_noise, lambda *_: bar.update(1)
            )
        except PolicyError as err:
            raise PolicyError(f"eval {task_id} seed {seed}: {err}") from err.__cause__
        finally:
            bar.close()
            for env in envs:
                env.close()
    episodes, chunks = [], []
    for trial, (env_seed, log) in enumerate(zip(env_seeds, logs, strict=True)):
        keys = {"task": task_id, "seed": seed, "trial": trial, "env_seed": env_seed}
        episodes.append(
            {
                **keys,
                "success": log.success,
                "steps": log.steps,
                "failure": log.failure,
                "action_noise": float(action_noise),
            }
        )
        chunks.extend(chunk_rows(log, keys, thresholds))
    return pd.DataFrame(episodes), pd.DataFrame(chunks)


STEP = "eval"  # recorded in the tables' Parquet metadata: what --overwrite may replace
WHAT = "an evaluation table"


def check_outputs(out: Path, routing_out: Path, overwrite: bool) -> None:
    """Refuse, before the first rollout, outputs that writing would refuse after the last."""
    if Path(out).resolve() == Path(routing_out).resolve():
        raise ValueError(f"--out and --routing-out are the same file {out}; give two paths")
    check_file_outputs([out, routing_out], overwrite, written_by(STEP), WHAT)


def write_tables(tables: dict[Path, pd.DataFrame], overwrite: bool) -> None:
    """Write the episodes and routing tables together: both are replaced, or neither."""
    with atomic_files(list(tables), overwrite, written_by(STEP), WHAT) as temporaries:
        for tmp, frame in zip(temporaries, tables.values(), strict=True):
            pq.write_table(with_step(pa.Table.from_pandas(frame, preserve_index=False), STEP), tmp)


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
    episodes, chunks = evaluate(
        policy,
        args.task,
        args.seed,
        settings["trials"],
        settings["eval_seed_start"],
        settings["execute"],
        {key: settings[key] for key in ("delta_g", "delta_v", "delta_c")},
        settings["randomization"],
        max_steps=settings["max_steps"],
        action_noise=noise,
        batch=settings["batch"],
    )
    episodes.insert(0, "method", args.method)
    episodes["forced_experts"] = ",".join(map(str, args.force_experts or []))
    if len(chunks):
        chunks.insert(0, "method", args.method)
    write_tables({args.routing_out: chunks, args.out: episodes}, args.overwrite)
    failures = episodes.loc[episodes["failure"] != "", "failure"].tolist()
    print(
        json.dumps({"task": args.task, "seed": args.seed, "success_rate": float(episodes["success"].mean())})
        + (f"; {len(failures)} simulator failures, first: {failures[0]}" if failures else "")
    )
