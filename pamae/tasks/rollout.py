"""Run a scripted expert for one seeded episode and record what the store keeps.

Frame t holds the state *before* action t is applied (sim_state, robot state, eef position,
gripper opening g_t, the expert's stage) and action t itself, as LeRobot frames do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pamae.tasks.base import PamaeTask
from pamae.tasks.demonstrator import ScriptedExpert
from pamae.tasks.model_xml import checked_model_xml, portable_model_xml
from pamae.tasks.physics import mj_data, warning_counts


@dataclass
class EpisodeRecord:
    seed: int
    instruction: str
    ep_meta: dict
    model_file: str
    success: bool
    sim_states: list[np.ndarray] = field(default_factory=list)
    robot_states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    # DART only: what the env executed (the expert's action plus the noise); empty otherwise
    executed_actions: list[np.ndarray] = field(default_factory=list)
    eef_pos: list[np.ndarray] = field(default_factory=list)
    gripper: list[float] = field(default_factory=list)
    stages: list[int] = field(default_factory=list)
    mujoco_warnings: int = 0

    @property
    def length(self) -> int:
        return len(self.actions)


def restore_scene(
    env: PamaeTask, ep_meta: dict, model_file: str, sim_state: np.ndarray | None = None
) -> None:
    """Rebuild a recorded episode's scene exactly: its episode meta, its MJCF (which holds the
    fixture placements the flattened state lacks) and, if given, a recorded sim state. The MJCF
    may only name robosuite's and our assets (pamae.tasks.model_xml)."""
    env.set_ep_meta(ep_meta)
    env.reset_from_xml_string(checked_model_xml(model_file))
    if sim_state is not None:
        env.sim.set_state_from_flattened(np.asarray(sim_state))
        env.sim.forward()


def mujoco_warning_count(env: PamaeTask) -> int:
    """Total MuJoCo warnings raised so far in this sim (contact overflow, bad qacc, ...)."""
    return int(warning_counts(mj_data(env.sim)).sum())


# the noise stream of DART collection: its own generator per episode seed
DART_STREAM = 0xDA27


def dart_perturbation(action: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """The executed action of DART collection: the expert's arm action (the 6 pose dims) plus
    `noise`, clipped to the controller's [-1, 1]; the gripper command is left as it is."""
    executed = np.array(action, dtype=np.float32)
    executed[:6] = np.clip(executed[:6] + noise, -1.0, 1.0)
    return executed


def run_expert_episode(
    env: PamaeTask,
    expert: ScriptedExpert,
    seed: int,
    max_steps: int | None = None,
    action_noise: float = 0.0,
    on_step: Callable[[dict], None] | None = None,
) -> EpisodeRecord:
    """Reset to `seed`, let the expert act until success or `max_steps`, record every frame;
    `on_step(info)`, if given, reads the env after each step (it must not change it).

    `action_noise` > 0 collects as DART does (Laskey et al. 2017): the env executes the expert's
    action plus N(0, action_noise^2) on the arm dims, while the frame records the expert's own
    action for the state it is in, so the demos show how the expert corrects drift, and
    `executed_actions` what the env did, so the episode can be replayed. The noise comes from a
    generator seeded by the episode seed; with 0 nothing is drawn."""
    rng = np.random.default_rng((int(seed), DART_STREAM)) if action_noise > 0 else None
    env.reset_episode(seed)
    expert.reset()
    warnings_before = mujoco_warning_count(env)
    record = EpisodeRecord(
        seed=int(seed),
        instruction=env.instruction,
        ep_meta=env.get_ep_meta(),
        model_file=portable_model_xml(env.sim.model.get_xml()),  # the same bytes in every clone
        success=False,
    )
    for _ in range(max_steps or env.horizon):
        record.sim_states.append(np.array(env.sim.get_state().flatten()))
        record.robot_states.append(env.robot_state())
        record.eef_pos.append(env.eef_pos_world())
        record.gripper.append(env.gripper_opening())
        # execute exactly what is stored (float32), so a replay of the stored actions is exact
        action = np.asarray(expert.act(), dtype=np.float32)
        record.stages.append(expert.stage)
        record.actions.append(action)
        if rng is not None:
            action = dart_perturbation(action, rng.normal(0.0, action_noise, size=6))
            record.executed_actions.append(action)
        _, _, _, info = env.step(action.astype(np.float64))
        if on_step is not None:
            on_step(info)
        if info["success"]:
            record.success = True
            break
    record.mujoco_warnings = mujoco_warning_count(env) - warnings_before
    return record
