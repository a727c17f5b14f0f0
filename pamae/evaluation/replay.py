"""The exact replay of one evaluation trial, for `pamae video` (pamae.evaluation.video).

`replay_trial` runs the trial through `pamae.evaluation.engine.run_episodes` itself, alone
(results do not depend on the batch), with a step hook (`Recording`) that keeps the sim state
after the reset and after every executed step; `render_states` renders those states at another
image size by a separate env rebuilt from the trial's MJCF, as `pamae render` does, so the
video size never touches the trial.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from pamae.data.labels import phase_labels
from pamae.evaluation.engine import ChunkPolicy, EpisodeLog, chunk_rows, make_eval_envs, run_episodes
from pamae.tasks import get_task, make_env
from pamae.tasks.base import PamaeTask
from pamae.tasks.model_xml import portable_model_xml
from pamae.tasks.rollout import restore_scene

INDEX_COLUMNS = [
    "method",
    "task",
    "outcome",
    "seed",
    "trial_seed",
    "file",
    "replay_success",
    "replay_matches",
    "note",
]


@dataclass
class Recording:
    """What the step hook reads from the trial's env: its scene and each state's g_t."""

    ep_meta: dict | None = None
    model_file: str = ""
    states: list[np.ndarray] = field(default_factory=list)
    gripper: list[float] = field(default_factory=list)

    def __call__(self, index: int, env: PamaeTask) -> None:
        if self.ep_meta is None:
            self.ep_meta, self.model_file = env.get_ep_meta(), portable_model_xml(env.sim.model.get_xml())
        self.states.append(np.array(env.sim.get_state().flatten()))
        self.gripper.append(env.gripper_opening())


@dataclass
class Replay:
    log: EpisodeLog
    recording: Recording
    chunks: pd.DataFrame  # the routing-table rows of the trial (pamae.evaluation.engine.chunk_rows)
    phases: np.ndarray  # post-hoc phase label per executed step


def replay_trial(
    policy: ChunkPolicy,
    task_id: str,
    trial_seed: int,
    execute: int,
    thresholds: dict,
    max_steps: int | None,
    randomization: float,
    action_noise: float = 0.0,
    keys: dict | None = None,
) -> Replay:
    """Run trial `trial_seed` exactly as `pamae.evaluation.engine.evaluate` does, recording its states."""
    if trial_seed < 0:
        raise ValueError(f"--trial-seed must be >= 0, got {trial_seed}")
    if execute <= 0:
        raise ValueError(f"--execute must be positive, got {execute}")
    max_steps = max_steps or get_task(task_id).env_cls.default_horizon  # as evaluate()
    recording = Recording()
    envs = make_eval_envs(task_id, 1, policy, randomization)
    try:
        (log,) = run_episodes(envs, policy, [trial_seed], execute, max_steps, action_noise, on_step=recording)
    finally:
        envs[0].close()
    if not recording.states:
        raise ValueError(
            f"trial seed {trial_seed} failed at its reset, there is nothing to show: {log.failure}"
        )
    keys = keys or {"task": task_id, "env_seed": trial_seed}
    chunks = pd.DataFrame(chunk_rows(log, keys, thresholds))
    phases = (
        phase_labels(np.asarray(log.gripper), np.stack(log.eef_pos), **thresholds)
        if log.steps
        else np.zeros(1)
    )
    return Replay(log, recording, chunks, np.asarray(phases, dtype=int))


def render_states(task_id: str, recording: Recording, size: int, randomization: float) -> list[np.ndarray]:
    """(size, 2 * size, 3) agentview | wrist images of every recorded state (`pamae render`'s way:
    the shared renderer of `render_cameras`, no offscreen renderer of robosuite's)."""
    env = make_env(task_id, camera_size=size, randomization=randomization, observations=False)
    try:
        restore_scene(env, recording.ep_meta, recording.model_file)
        frames = []
        for state in recording.states:
            env.sim.set_state_from_flattened(state)
            env.sim.forward()
            views = env.render_cameras()
            frames.append(np.concatenate([views["agentview"], views["robot0_eye_in_hand"]], axis=1))
    finally:
        env.close()
    return frames
