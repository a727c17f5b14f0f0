"""The rollout engine of `pamae eval` (docs/design.md §9): trials of one policy on one task,
run in lockstep.

Trial i of training seed s starts from the env seed `eval_seed_start + s * trials + i`: disjoint
from the demo seeds, and the same for every method, so methods are compared on paired states.
The policy predicts an action chunk of H steps, the first E are executed, then it re-plans;
camera images are rendered only at re-plan steps and only for a policy that needs them. An
episode ends at success or at the task's time limit.

Failures. What the simulator does wrong ends that episode, recorded in its `failure` column, and
the job goes on: "reset: ..." (its scene failed to reset), "simulator: ..." (an exception from
the env: a step, a render, a state read) and "physics: <what>, step t" (pamae.tasks.physics: a MuJoCo
warning, a non-finite qpos/qvel or action, seen after env step t, 0-based; steps = t + 1).
Everything else is our own code and stops the job: an exception from the policy
(`new_episode`, `predict_chunks`) is raised as PolicyError naming the task, seed, trials and
env seeds, so a policy bug can never pass as a failed episode.
"""

from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pandas as pd
from tqdm import tqdm

from pamae.common.controls import ActionNoise
from pamae.common.heap import frozen_heap
from pamae.data.labels import phase_labels
from pamae.tasks import get_task, make_env
from pamae.tasks.base import PamaeTask
from pamae.tasks.physics import mj_data, physics_fault, warning_counts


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
    # the furthest point reached on the task's chain of sub-goals (`PamaeTask.shaped_reward`,
    # 1 at success): a graded closed-loop signal that still tells apart policies that all fail
    progress: float = 0.0
    gripper: list[float] = field(default_factory=list)
    eef_pos: list[np.ndarray] = field(default_factory=list)
    chunks: list[dict] = field(default_factory=list)


def observe(env: PamaeTask, policy: ChunkPolicy) -> dict:
    obs = {"state": env.robot_state(), "instruction": env.instruction}
    if policy.needs_images:
        views = env.render_cameras()
        obs["agentview"], obs["wrist"] = views["agentview"], views["robot0_eye_in_hand"]
    if policy.needs_env_state:
        obs["environment_state"] = env.environment_state()
    return obs


# on_step(trial index, env): called after a trial's reset and after each of its executed steps,
# to read the env (pamae.evaluation.video records the sim states of a trial); it must not change the env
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
        # MuJoCo's warning counters at the episode's start: a fault is a change (pamae.tasks.physics)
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
            log.progress = max(log.progress, env.progress(info["success"]))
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
    state it needs from the sim) and without robosuite's offscreen renderers: a policy's images
    come from `render_cameras`, whose one shared renderer draws every env's cameras (building a
    render context costs ~1 s on the software rasterizer)."""
    size = int(getattr(policy, "image_size", 84))
    return [
        make_env(task_id, camera_size=size, randomization=randomization, observations=False)
        for _ in range(count)
    ]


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
                "progress": float(log.progress),
                "action_noise": float(action_noise),
            }
        )
        chunks.extend(chunk_rows(log, keys, thresholds))
    return pd.DataFrame(episodes), pd.DataFrame(chunks)
