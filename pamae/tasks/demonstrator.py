"""Scripted experts: state machines on object poses that drive the OSC_POSE delta controller.

An expert owns a list of named stages and moves through them as their exit conditions hold.
`act()` returns the 7-D action for the current step and `stage` tells which stage produced it;
collection records that stage as the expert's own ground truth for the phase labeler.

`servo_action` turns a target pose into a delta action: position error scaled to the
controller's 0.05 m full-scale and clipped, orientation error as a world-frame axis-angle
scaled to its 0.5 rad full-scale.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from pamae.tasks.base import PamaeTask

POS_FULL_SCALE = 0.05  # m per control step at action 1.0 (OSC_POSE output_max)
ROT_FULL_SCALE = 0.5  # rad per control step at action 1.0

# eef frame of the Panda pointing straight down; the fingers open along the grip site's x axis,
# so at yaw 0 they close along world x (the home pose is about yaw_down(pi / 2))
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def yaw_down(yaw: float) -> np.ndarray:
    """Rotation of a top-down grasp rotated by `yaw` about world z."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ DOWN


def rotation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-frame axis-angle vector that rotates `current` onto `target`."""
    delta = target @ current.T
    cos = np.clip((np.trace(delta) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.array([delta[2, 1] - delta[1, 2], delta[0, 2] - delta[2, 0], delta[1, 0] - delta[0, 1]])
    norm = np.linalg.norm(axis)
    if angle < 1e-6:
        return np.zeros(3)
    if norm < 1e-8:  # angle ~ pi: any axis orthogonal to the shared one
        eigvals, eigvecs = np.linalg.eigh((delta + delta.T) / 2.0)
        axis = eigvecs[:, np.argmax(eigvals)]
        return axis * angle
    return axis / norm * angle


def servo_action(
    env: PamaeTask,
    target_pos: np.ndarray,
    target_rot: np.ndarray | None,
    gripper: float,
    max_speed: float = 1.0,
    pos_gain: float = 1.0,
    rot_gain: float = 1.0,
) -> np.ndarray:
    """Delta action that moves the eef toward `target_pos` / `target_rot` this control step."""
    pos_err = np.asarray(target_pos) - env.eef_pos_world()
    dpos = pos_gain * pos_err / POS_FULL_SCALE
    norm = np.linalg.norm(dpos)
    if norm > max_speed:
        dpos = dpos / norm * max_speed
    if target_rot is None:
        drot = np.zeros(3)
    else:
        drot = np.clip(rot_gain * rotation_error(env.eef_mat_world(), target_rot) / ROT_FULL_SCALE, -1, 1)
    return np.concatenate([dpos, drot, [gripper]]).astype(np.float64)


def wrap_yaw_for_gripper(yaw: float) -> float:
    """A parallel gripper is symmetric under a half turn: pick the equivalent yaw nearest 0."""
    return float((yaw + np.pi / 2) % np.pi - np.pi / 2)


class ScriptedExpert:
    """Base state machine. Subclasses set `stages` and implement `_step()`."""

    stages: ClassVar[tuple[str, ...]] = ()
    # coarse phase (0 pre-contact, 1 contact, 2 post-contact) that each stage belongs to; used
    # only to report how well the rule-based labeler agrees with the expert's own stages
    stage_phases: ClassVar[tuple[int, ...]] = ()

    def __init__(self, env: PamaeTask) -> None:
        self.env = env
        self.stage = 0
        self.steps_in_stage = 0

    def reset(self) -> None:
        """Call after every env reset."""
        self.stage = 0
        self.steps_in_stage = 0

    @property
    def stage_name(self) -> str:
        return self.stages[self.stage]

    def advance(self) -> None:
        """Move to the next stage. `steps_in_stage` then counts from the step that advanced, so a
        stage entered mid-step first sees 1 (only the first stage after reset starts at 0)."""
        self.stage = min(self.stage + 1, len(self.stages) - 1)
        self.steps_in_stage = 0

    def act(self) -> np.ndarray:
        """Action for this step; may advance the stage first. The returned stage is `self.stage`."""
        action = self._step()
        self.steps_in_stage += 1
        return np.clip(action, -1.0, 1.0)

    def _step(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def done(self) -> bool:
        """True once the final stage has finished its job (the task should then be solved)."""
        return False
