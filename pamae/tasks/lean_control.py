"""robosuite's OSC_POSE arm and gripper control, per physics substep, without its Python layers.

Why: an env step of these tasks cost 9.5-13x the 10 `mj_step` calls it makes, and cProfile put
most of it in the layers around the control law, not in the law: per substep robosuite looks up
site ids by name four times, rebuilds the action-limit arrays three times (`robot.action_dim`),
re-reads the controllers' base pose and re-runs the gripper controller, whose output cannot
change within a control step.

The arithmetic is robosuite's own, on the same inputs in the same order: the controller's
`scale_action`, `compute_goal_pos` and `compute_goal_ori` set the goal once per control step, and
`opspace_matrices`, `nullspace_torques` and `orientation_error` give the torques every substep,
so the physics is bitwise what robosuite's path gives (tests/test_lean_control.py). The
controller objects are kept up to date (goal, reference pose, Jacobians, torques), so robosuite
code that reads them still works.

Only the configuration our tasks use is covered: one fixed-base arm under OSC_POSE (fixed
impedance, delta input in the base frame, no interpolator, no limits) and robosuite's simple
gripper controller. `LeanControl.supports(env)` says whether an env qualifies; any other
controller configuration keeps robosuite's own control path.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import mujoco
import numba
import numpy as np

import pamae.tasks.sim  # noqa: F401 - robosuite's settings must precede its import

# isort: split
from robosuite.controllers.parts.arm.osc import OperationalSpaceController
from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
from robosuite.robots.fixed_base_robot import FixedBaseRobot
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error

ARM = "right"


def _unsupported(env) -> str:
    """Why this env's control is not covered here ("" when it is)."""
    if len(env.robots) != 1 or not isinstance(env.robots[0], FixedBaseRobot):
        return "needs exactly one fixed-base robot"
    robot = env.robots[0]
    if list(robot.arms) != [ARM] or set(robot.part_controllers) != {ARM, f"{ARM}_gripper"}:
        return f"needs one arm {ARM!r} with a gripper, got parts {sorted(robot.part_controllers)}"
    arm, grip = robot.part_controllers[ARM], robot.part_controllers[f"{ARM}_gripper"]
    if type(arm) is not OperationalSpaceController or type(grip) is not SimpleGripController:
        return f"needs OSC + simple gripper, got {type(arm).__name__} + {type(grip).__name__}"
    checks = {
        "impedance_mode fixed": arm.impedance_mode == "fixed",
        "input_type delta": arm.input_type == "delta",
        "input_ref_frame base": arm.input_ref_frame == "base",
        "goal update mode achieved": arm._goal_update_mode == "achieved",
        "orientation control": arm.use_ori,
        "uncoupled pos/ori": arm.uncoupling,
        "no interpolator": not (arm.interpolator_pos or arm.interpolator_ori or grip.interpolator),
        "no position/orientation limits": arm.position_limits is None and not np.any(arm.orientation_limits),
        "lite physics": bool(env.lite_physics) and bool(arm.lite_physics),
        "a single reference site": arm.num_ref_sites == 1,
        "gripper action scaling": grip.use_action_scaling,
        "all parts enabled": all(robot._enabled_parts.get(part, False) for part in robot.part_controllers),
        "contiguous arm joints": all(
            isinstance(_as_index(index), slice) for index in (arm.qpos_index, arm.qvel_index)
        ),
    }
    failed = [name for name, ok in checks.items() if not ok]
    return "needs " + ", ".join(failed) if failed else ""


def _as_index(indices) -> slice | list[int]:
    """A slice for contiguous indices (a view, no fancy-indexing copy), else the list."""
    indices = [int(i) for i in indices]
    if indices == list(range(indices[0], indices[-1] + 1)):
        return slice(indices[0], indices[-1] + 1)
    return indices


@numba.njit(cache=True)
def _osc_update(jacp, jacr, qpos, qvel, mass_full, site_pos, site_mat, dofs, state):  # pragma: no cover
    """robosuite's `Controller.update`, into the controller's arrays (`state`)."""
    p0, p1, v0, v1 = dofs
    ref_pos, ref_ori_mat, ref_pos_vel, ref_ori_vel, j_pos, j_ori, j_full, mass, joint_pos, joint_vel = state
    ref_pos[:] = site_pos
    ref_ori_mat[:, :] = site_mat.reshape(3, 3)
    ref_pos_vel[:] = np.dot(jacp, qvel)
    ref_ori_vel[:] = np.dot(jacr, qvel)
    j_pos[:, :] = jacp[:, v0:v1]
    j_ori[:, :] = jacr[:, v0:v1]
    j_full[:3, :] = j_pos
    j_full[3:, :] = j_ori
    joint_pos[:] = qpos[p0:p1]
    joint_vel[:] = qvel[v0:v1]
    mass[:, :] = mass_full[v0:v1, v0:v1]


@numba.njit(cache=True)
def _osc_torques(qvel, qfrc_bias, v0, v1, state, goal, gains, torques):  # pragma: no cover
    """robosuite's `OperationalSpaceController.run_controller` after its update: the torques
    (into `torques`) and the actuator commands clipped to their range (returned)."""
    ref_pos, ref_ori_mat, ref_pos_vel, ref_ori_vel, j_pos, j_ori, j_full, mass, joint_pos, joint_vel = state
    desired_pos, desired_ori, base_jacp, base_jacr = goal
    kp, kd, initial_joint, low, high = gains
    force = (desired_pos - ref_pos) * kp[0:3] - (ref_pos_vel - np.dot(base_jacp, qvel)) * kd[0:3]
    ori_error = orientation_error(desired_ori, ref_ori_mat)
    torque = ori_error * kp[3:6] - (ref_ori_vel - np.dot(base_jacr, qvel)) * kd[3:6]
    _, lambda_pos, lambda_ori, nullspace = opspace_matrices(mass, j_full, j_pos, j_ori)
    wrench = np.concatenate((np.dot(lambda_pos, force), np.dot(lambda_ori, torque)))
    torques[:] = np.dot(j_full.T, wrench) + qfrc_bias[v0:v1]
    torques += nullspace_torques(mass, nullspace, initial_joint, joint_pos, joint_vel)
    return np.minimum(np.maximum(torques, low), high)


@numba.njit(cache=True)
def _osc_substep(
    jacp, jacr, qpos, qvel, mass_full, qfrc_bias, site_pos, site_mat, dofs, state, goal, gains, torques
):  # pragma: no cover
    """A substep inside one compiled call: the update, then the torques."""
    _osc_update(jacp, jacr, qpos, qvel, mass_full, site_pos, site_mat, dofs, state)
    return _osc_torques(qvel, qfrc_bias, dofs[2], dofs[3], state, goal, gains, torques)


class LeanControl:
    """The control law of one env's current controllers (rebuild it when they are reloaded)."""

    @staticmethod
    def supports(env) -> bool:
        return not _unsupported(env)

    def __init__(self, env) -> None:
        reason = _unsupported(env)
        if reason:
            raise ValueError(f"{type(env).__name__}: lean control {reason}")
        robot = env.robots[0]
        self.arm = robot.part_controllers[ARM]
        self.grip = robot.part_controllers[f"{ARM}_gripper"]
        self.gripper_model = robot.gripper[ARM]
        self._model = env.sim.model._model
        self._data = env.sim.data._data
        model = env.sim.model
        self._ref_site = model.site_name2id(self.arm.ref_name)
        self._base_site = model.site_name2id(f"{self.arm.naming_prefix}{self.arm.part_name}_center")
        self._arm_actuators = _as_index(robot._ref_actuators_indexes_dict[ARM])
        self._grip_actuators = _as_index(robot._ref_actuators_indexes_dict[f"{ARM}_gripper"])
        ctrlrange = model.actuator_ctrlrange
        self._arm_low, self._arm_high = ctrlrange[self._arm_actuators].T
        self._grip_low, self._grip_high = ctrlrange[self._grip_actuators].T
        nv = model.nv
        self._jacp, self._jacr = np.zeros((3, nv)), np.zeros((3, nv))
        self._base_jacp, self._base_jacr = np.zeros((3, nv)), np.zeros((3, nv))
        self._mass_full = np.zeros((nv, nv))
        self._arm_dim = self.arm.control_dim
        self._grip_ctrl: np.ndarray | None = None
        arm, dof = self.arm, len(self.arm.qvel_index)
        # the controller's state lives in arrays the compiled substep fills in place; the mass
        # matrix is Fortran-ordered as robosuite's fancy indexing leaves it, because the jitted
        # matrix products round differently for another memory layout
        self._mass = np.zeros((dof, dof), order="F")
        self._joint_pos, self._joint_vel, self._torques = np.zeros(dof), np.zeros(dof), np.zeros(dof)
        self._state = (
            arm.ref_pos, arm.ref_ori_mat, arm.ref_pos_vel, arm.ref_ori_vel,
            arm.J_pos, arm.J_ori, arm.J_full, self._mass, self._joint_pos, self._joint_vel,
        )  # fmt: skip
        qpos, qvel = _as_index(arm.qpos_index), _as_index(arm.qvel_index)  # slices (supported)
        self._dofs = (qpos.start, qpos.stop, qvel.start, qvel.stop)
        # views into mjData (fixed buffers): reading an attribute of MjData builds a new view
        data = self._data
        self._qpos, self._qvel, self._qM = data.qpos, data.qvel, data.qM
        self._qfrc_bias, self._ctrl = data.qfrc_bias, data.ctrl
        self._site_pos, self._site_mat = data.site_xpos[self._ref_site], data.site_xmat[self._ref_site]

    def _adopt_controller_state(self) -> None:
        """Move the controller's mass matrix and joint state into our arrays, once: after a
        reset robosuite's first control step uses what its reset computed."""
        arm = self.arm
        if arm.mass_matrix is self._mass:
            return
        self._mass[:, :] = arm.mass_matrix
        self._joint_pos[:] = arm.joint_pos
        self._joint_vel[:] = arm.joint_vel
        arm.mass_matrix, arm.joint_pos, arm.joint_vel = self._mass, self._joint_pos, self._joint_vel

    def _jacobians(self) -> None:
        mujoco.mj_jacSite(self._model, self._data, self._jacp, self._jacr, self._ref_site)
        mujoco.mj_fullM(self._model, self._mass_full, self._qM)

    def set_goal(self, action: np.ndarray) -> None:
        """A new control step: the arm's pose goal and the gripper command from `action`."""
        arm, grip, data = self.arm, self.grip, self._data
        base = self._base_site
        arm.update_origin(data.site_xpos[base].copy(), data.site_xmat[base].reshape(3, 3).copy())
        self._adopt_controller_state()
        if arm.new_update:
            self._jacobians()
            _osc_update(
                self._jacp, self._jacr, self._qpos, self._qvel, self._mass_full,
                self._site_pos, self._site_mat, self._dofs, self._state,
            )  # fmt: skip
            arm.new_update = False
        scaled = arm.scale_action(action[: self._arm_dim])
        arm.goal_pos = arm.compute_goal_pos(scaled[0:3])
        arm.goal_ori = arm.compute_goal_ori(scaled[3:6])
        # fixed over the control step: the desired pose in the world, the gains, and the base's
        # Jacobian (a fixed base has no joint above it)
        mujoco.mj_jacSite(self._model, data, self._base_jacp, self._base_jacr, base)
        self._goal = (
            arm.origin_pos + np.dot(arm.origin_ori, arm.goal_pos),
            np.dot(arm.origin_ori, arm.goal_ori),
            self._base_jacp,
            self._base_jacr,
        )
        self._gains = (
            np.ascontiguousarray(arm.kp, dtype=np.float64),
            np.ascontiguousarray(arm.kd, dtype=np.float64),
            np.ascontiguousarray(arm.initial_joint, dtype=np.float64),
            self._arm_low,
            self._arm_high,
        )
        grip.goal_qvel = grip.scale_action(self.gripper_model.format_action(action[self._arm_dim :]))
        # the simple gripper's output depends on its goal only: constant over the control step
        lower, upper = grip.actuator_min, grip.actuator_max
        grip.vels = 0.5 * (upper + lower) + 0.5 * (upper - lower) * np.array(grip.goal_qvel)
        self._grip_ctrl = np.minimum(np.maximum(grip.vels, self._grip_low), self._grip_high)

    def apply(self, new_goal: bool) -> None:
        """Write this substep's actuator commands (after `mj_step1`, before `mj_step2`)."""
        if self._grip_ctrl is None:
            raise RuntimeError("LeanControl.apply before the first set_goal")
        if new_goal:  # set_goal has just updated the state
            ctrl = _osc_torques(
                self._qvel, self._qfrc_bias, self._dofs[2], self._dofs[3],
                self._state, self._goal, self._gains, self._torques,
            )  # fmt: skip
        else:
            self._jacobians()
            ctrl = _osc_substep(
                self._jacp, self._jacr, self._qpos, self._qvel, self._mass_full, self._qfrc_bias,
                self._site_pos, self._site_mat, self._dofs, self._state, self._goal, self._gains,
                self._torques,
            )  # fmt: skip
        self.arm.torques = self._torques
        self.arm.new_update = True
        self._ctrl[self._arm_actuators] = ctrl
        self._ctrl[self._grip_actuators] = self._grip_ctrl


@contextmanager
def robosuite_control() -> Iterator[None]:
    """Envs stepped inside run robosuite's own per-substep control (`robot.control`): the
    reference that benchmarks and the parity tests compare the lean path with. The path is
    chosen at the first step after each reset, so step inside the block, not only build."""
    supports = LeanControl.supports
    LeanControl.supports = staticmethod(lambda env: False)
    try:
        yield
    finally:
        LeanControl.supports = supports
