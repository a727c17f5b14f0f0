"""Drawer-Cycle (D.C.): open a drawer by its handle, put the red cube inside, push it closed.

Scene: a low cabinet on the left of the table (front facing the robot's centre line, -y) with
one drawer on a damped slide joint, and a red cube on the right. The cabinet is a static
fixture, so its per-episode placement goes through `sim.model.body_pos/body_quat` (kept in the
recorded `model_file`); the cube and the drawer opening are MuJoCo state.

The expert grasps the handle bar top-down with the fingers closing along the slide axis, so
the bar is held by form closure while pulling and pushing; each of its three grasps (handle,
cube, handle again) is a close-then-move segment for the phase labeler.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np

from pamae.common.features import GRIPPER_CLOSE, GRIPPER_OPEN
from pamae.tasks.base import PamaeTask
from pamae.tasks.demonstrator import ScriptedExpert, rotation_error, servo_action, yaw_down
from pamae.tasks.registry import register
from pamae.tasks.rewards import reaching
from pamae.tasks.sim import robosuite  # first: pamae.tasks.sim sets robosuite's options before its import

ASSET = Path(__file__).parent / "assets" / "drawer_cycle_cabinet.xml"
INSTRUCTION = "open the drawer, put the red cube inside and close the drawer"

TABLE_TOP_Z = 0.8
CUBE_HALF = 0.025  # cube half edge (m): 5 cm, a few pixels even at 84 px

# randomization (world frame, metres / radians); nominal cabinet yaw pi/2 puts its front at -y
CABINET_XY_NOMINAL = (0.0, 0.24)
CABINET_XY_RANGE = 0.03  # +- on x and on y
CABINET_YAW_NOMINAL = np.pi / 2
CABINET_YAW_RANGE = 0.10  # +- rad
CUBE_X_RANGE = (-0.08, 0.04)
CUBE_Y_RANGE = (-0.22, -0.14)  # keeps >= 2 cm between the hand and the pulled-out handle
CUBE_YAW_RANGE = 0.5  # +- rad

# success predicate (drawer frame: x along the slide into the cabinet, origin at the front plane)
DRAWER_CLOSED_TOL = 0.01  # drawer counts as closed when its slide joint is within 1 cm of 0
DRAWER_INNER_X = (-0.003, 0.180)  # cube centre must lie in the drawer box along the slide axis
DRAWER_INNER_HALF_Y = 0.095  # ... across it
DRAWER_INNER_Z = (0.020, 0.080)  # ... and between the drawer floor and 6 cm above it
DRAWER_OPEN_FOR_CUBE = 0.10  # shaped reward: the drawer counts as open for the cube from 10 cm


def _nearest_equivalent_yaw(yaw: float, reference: float, period: float) -> float:
    """The yaw equal to `yaw` modulo `period` that lies closest to `reference`."""
    return float(reference + (yaw - reference + period / 2) % period - period / 2)


def _yaw_of(mat: np.ndarray) -> float:
    return float(np.arctan2(mat[1, 0], mat[0, 0]))


class DrawerCycle(PamaeTask):
    """Open the drawer, place the red cube inside, close the drawer."""

    task_id: ClassVar[str] = "drawer_cycle"
    short_name: ClassVar[str] = "D.C."
    default_horizon: ClassVar[int] = 380  # ~1.4x the longest expert episode (279 steps, seeds 0..199)

    def _build_objects(self) -> list:
        self.cabinet = robosuite.models.objects.MujocoXMLObject(
            str(ASSET), name="cabinet", joints=None, obj_type="all", duplicate_collision_geoms=True
        )
        self.cube = robosuite.models.objects.BoxObject(
            name="cube",
            size=[CUBE_HALF] * 3,
            rgba=[0.85, 0.1, 0.1, 1.0],
            density=500.0,
            friction=[1.0, 0.005, 0.0001],
        )
        return [self.cabinet, self.cube]

    def _setup_references(self) -> None:
        super()._setup_references()
        model = self.sim.model
        self._cabinet_body_id = model.body_name2id(self.cabinet.root_body)
        self._drawer_body_id = model.body_name2id("cabinet_drawer")
        self._slide_qpos_adr = model.get_joint_qpos_addr("cabinet_drawer_slide")
        self._slide_qvel_adr = model.get_joint_qvel_addr("cabinet_drawer_slide")
        self._handle_site_id = model.site_name2id("cabinet_handle_site")
        self._drop_site_id = model.site_name2id("cabinet_drop_site")

    # ----- episode sampling -----------------------------------------------------------------
    def _sample_episode(self, rng: np.random.Generator) -> dict:
        draw = self.draw_uniform
        cabinet_xy = np.array(CABINET_XY_NOMINAL) + draw(rng, -CABINET_XY_RANGE, CABINET_XY_RANGE, 2)
        cabinet_yaw = CABINET_YAW_NOMINAL + draw(rng, -CABINET_YAW_RANGE, CABINET_YAW_RANGE)
        cube_xy = np.array([draw(rng, *CUBE_X_RANGE), draw(rng, *CUBE_Y_RANGE)])
        cube_yaw = draw(rng, -CUBE_YAW_RANGE, CUBE_YAW_RANGE)
        return {
            "instruction": INSTRUCTION,
            "cabinet_xy": cabinet_xy.tolist(),
            "cabinet_yaw": float(cabinet_yaw),
            "cube_xy": cube_xy.tolist(),
            "cube_yaw": float(cube_yaw),
        }

    def _apply_episode(self, meta: dict, rng: np.random.Generator) -> None:
        half_yaw = meta["cabinet_yaw"] / 2
        self.sim.model.body_pos[self._cabinet_body_id] = [*meta["cabinet_xy"], TABLE_TOP_Z]
        self.sim.model.body_quat[self._cabinet_body_id] = [np.cos(half_yaw), 0.0, 0.0, np.sin(half_yaw)]
        self.sim.data.qpos[self._slide_qpos_adr] = 0.0
        self.sim.data.qvel[self._slide_qvel_adr] = 0.0
        half_cube_yaw = meta["cube_yaw"] / 2
        cube_quat = [np.cos(half_cube_yaw), 0.0, 0.0, np.sin(half_cube_yaw)]
        cube_qpos = np.array([*meta["cube_xy"], TABLE_TOP_Z + CUBE_HALF, *cube_quat])
        self.sim.data.set_joint_qpos(self.cube.joints[0], cube_qpos)
        self.sim.data.set_joint_qvel(self.cube.joints[0], np.zeros(6))

    # ----- scene queries used by the predicate and the expert --------------------------------
    def drawer_opening(self) -> float:
        """Slide joint value: 0 closed, positive = pulled out (m)."""
        return float(self.sim.data.qpos[self._slide_qpos_adr])

    def drawer_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and rotation of the drawer body (x axis points into the cabinet)."""
        data, body = self.sim.data, self._drawer_body_id
        return np.array(data.body_xpos[body]), np.array(data.body_xmat[body]).reshape(3, 3)

    def handle_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self._handle_site_id])

    def drop_pos(self) -> np.ndarray:
        """Where the cube centre rests on the drawer floor, 6 cm behind the front panel."""
        return np.array(self.sim.data.site_xpos[self._drop_site_id])

    def cube_pos(self) -> np.ndarray:
        return self.body_pos(self.cube.root_body)

    def cube_in_drawer(self) -> bool:
        origin, rot = self.drawer_frame()
        x, y, z = rot.T @ (self.cube_pos() - origin)
        return bool(
            DRAWER_INNER_X[0] <= x <= DRAWER_INNER_X[1]
            and abs(y) <= DRAWER_INNER_HALF_Y
            and DRAWER_INNER_Z[0] <= z <= DRAWER_INNER_Z[1]
        )

    def _check_success(self) -> bool:
        """Cube inside the drawer box, drawer closed to within DRAWER_CLOSED_TOL, cube released."""
        return (
            self.drawer_opening() <= DRAWER_CLOSED_TOL
            and self.cube_in_drawer()
            and not self.is_grasping(self.cube)
        )

    def stage_hint(self) -> dict:
        return {"drawer_opening": self.drawer_opening(), "cube_in_drawer": self.cube_in_drawer()}

    def reward_stages(self) -> list[float | None]:
        """Reach the handle, pull the drawer open, reach the cube, carry it to the drop spot,
        push the drawer closed with the cube inside (then release it: success)."""
        opening, eef, cube = self.drawer_opening(), self.eef_pos_world(), self.cube_pos()
        drawer_open = opening >= DRAWER_OPEN_FOR_CUBE
        carrying = drawer_open and self.is_grasping(self.cube)
        return [
            reaching(np.linalg.norm(eef - self.handle_pos())),
            opening / OPEN_TARGET if opening > DRAWER_CLOSED_TOL else None,
            reaching(np.linalg.norm(eef - cube)) if drawer_open else None,
            reaching(np.linalg.norm(cube - self.drop_pos())) if carrying else None,
            1.0 - opening / OPEN_TARGET if self.cube_in_drawer() else None,
        ]

    def task_observations(self) -> dict:
        return {"drawer_opening": self.drawer_opening}


# ----- scripted expert ------------------------------------------------------------------------
OPEN_TARGET = 0.125  # how far the expert pulls the drawer out (m); joint limit is 0.15
HANDLE_GRIP_DZ = -0.003  # grip site below the bar centre, so the finger pads centre on the bar
HOVER_DZ = 0.06  # hover height above a grasp point before descending
CARRY_Z = 1.01  # grip-site height for free moves and carrying the cube over the handle (bar top 0.936)
RELEASE_DZ = 0.012  # cube centre this far above its resting height when released
FREE_SPEED = 1.0  # servo speed for free-space moves (OSC then moves ~1.3 cm per step)
SLIDE_SPEED = 0.6  # servo speed while pulling / pushing the drawer
REACH_TOL = 0.015  # waypoint reached (m)
GRASP_TOL = 0.006  # grasp / release pose reached (m)
ROT_TOL = 0.08  # orientation reached at a grasp / release pose (rad)
WAYPOINT_ROT_TOL = 0.2  # ... at a hover waypoint; the descent finishes the turn
GRIPPER_STEPS = 8  # control steps for the fingers to close on the handle or cube
RELEASED_OPENING = 0.75  # g_t above which the fingers are off the handle / cube


class DrawerCycleExpert(ScriptedExpert):
    """Handle -> pull open -> cube -> into the drawer -> handle -> push closed."""

    stages: ClassVar[tuple[str, ...]] = (
        "approach_handle",
        "descend_to_handle",
        "grasp_handle",
        "pull_open",
        "release_handle",
        "lift_off_handle",
        "approach_cube",
        "descend_to_cube",
        "grasp_cube",
        "lift_cube",
        "transport_to_drawer",
        "lower_into_drawer",
        "release_cube",
        "retreat_from_drawer",
        "approach_handle_again",
        "descend_to_handle_again",
        "regrasp_handle",
        "push_closed",
        "retreat",
    )
    # coarse phase of each stage (0 pre-contact, 1 contact, 2 post-contact; a release that is
    # followed by another grasp starts a new segment), for the labeler-agreement report
    stage_phases = (0, 0, 1, 2, 0, 0, 0, 0, 1, 2, 2, 2, 0, 0, 0, 0, 1, 2, 2)

    env: DrawerCycle

    def reset(self) -> None:
        super().reset()
        self._cube_grasp_yaw = 0.0

    # yaw of a top-down grasp whose fingers close along the slide axis (yaw_down(a): fingers along a)
    def _handle_rot(self) -> np.ndarray:
        return yaw_down(_yaw_of(self.env.drawer_frame()[1]))

    def _place_yaw(self) -> float:
        """Fingers across the drawer when the cube goes in: slide-axis yaw + 90 deg, kept near 0."""
        return _nearest_equivalent_yaw(_yaw_of(self.env.drawer_frame()[1]) + np.pi / 2, 0.0, np.pi)

    def _reached(self, target: np.ndarray, rot: np.ndarray, tol: float, rot_tol: float) -> bool:
        env = self.env
        pos_ok = np.linalg.norm(env.eef_pos_world() - target) <= tol
        return bool(pos_ok and np.linalg.norm(rotation_error(env.eef_mat_world(), rot)) <= rot_tol)

    def _move(self, target: np.ndarray, rot: np.ndarray, gripper: float, fine: bool = False) -> np.ndarray:
        """Servo toward a hover waypoint (or, with `fine`, a grasp/release pose); advance on arrival."""
        tol, rot_tol = (GRASP_TOL, ROT_TOL) if fine else (REACH_TOL, WAYPOINT_ROT_TOL)
        if self._reached(target, rot, tol, rot_tol):
            self.advance()
        return servo_action(self.env, target, rot, gripper, max_speed=FREE_SPEED)

    def _move_until(
        self, target: np.ndarray, rot: np.ndarray, gripper: float, done: bool, speed: float = FREE_SPEED
    ) -> np.ndarray:
        """Servo toward `target`; advance as soon as `done` holds (a clearance or joint condition)."""
        if done:
            self.advance()
        return servo_action(self.env, target, rot, gripper, max_speed=speed)

    def _step(self) -> np.ndarray:
        env = self.env
        name = self.stage_name
        eef = env.eef_pos_world()
        opening = env.drawer_opening()
        handle = env.handle_pos() + [0.0, 0.0, HANDLE_GRIP_DZ]
        above_handle = handle + [0.0, 0.0, HOVER_DZ]
        handle_rot = self._handle_rot()
        out_dir = -env.drawer_frame()[1][:, 0]  # world direction in which the drawer opens

        # --- handle: open the drawer, and later push it closed ---------------------------------
        if name in ("approach_handle", "approach_handle_again"):
            return self._move(above_handle, handle_rot, GRIPPER_OPEN)
        if name in ("descend_to_handle", "descend_to_handle_again"):
            return self._move(handle, handle_rot, GRIPPER_OPEN, fine=True)
        if name in ("grasp_handle", "regrasp_handle"):
            return self._move_until(handle, handle_rot, GRIPPER_CLOSE, self.steps_in_stage >= GRIPPER_STEPS)
        if name == "pull_open":
            open_handle = handle + out_dir * (OPEN_TARGET - opening)  # the bar's place when fully open
            done = opening >= OPEN_TARGET - 0.004
            return self._move_until(open_handle, handle_rot, GRIPPER_CLOSE, done, speed=SLIDE_SPEED)
        if name == "release_handle":
            done = env.gripper_opening() > RELEASED_OPENING
            return self._move_until(handle, handle_rot, GRIPPER_OPEN, done)
        if name == "lift_off_handle":  # straight up until the fingertips clear the bar
            return self._move_until(above_handle, handle_rot, GRIPPER_OPEN, eef[2] > handle[2] + 0.045)
        if name == "push_closed":
            closed_handle = handle - out_dir * (opening + 0.005)  # 5 mm past closed: the push does not stall
            done = opening <= 0.003
            return self._move_until(closed_handle, handle_rot, GRIPPER_CLOSE, done, speed=SLIDE_SPEED)
        if name == "retreat":  # only reached if the push ended without success: let go and back off
            return servo_action(env, above_handle, handle_rot, GRIPPER_OPEN, max_speed=FREE_SPEED)

        # --- cube: pick it up beside the cabinet ------------------------------------------------
        cube = env.cube_pos()
        above_cube = np.array([cube[0], cube[1], CARRY_Z])  # high: open fingers would catch the handle
        if name == "approach_cube":
            cube_yaw = _yaw_of(env.body_mat(env.cube.root_body))
            self._cube_grasp_yaw = _nearest_equivalent_yaw(cube_yaw, self._place_yaw(), np.pi / 2)
        cube_rot = yaw_down(self._cube_grasp_yaw)
        if name == "approach_cube":
            return self._move(above_cube, cube_rot, GRIPPER_OPEN)
        if name == "descend_to_cube":
            return self._move(cube, cube_rot, GRIPPER_OPEN, fine=True)
        if name == "grasp_cube":
            return self._move_until(cube, cube_rot, GRIPPER_CLOSE, self.steps_in_stage >= GRIPPER_STEPS)
        if name == "lift_cube":  # straight up until the cube clears the handle bar
            return self._move_until(above_cube, cube_rot, GRIPPER_CLOSE, eef[2] > CARRY_Z - 0.02)

        # --- place: into the open drawer --------------------------------------------------------
        drop = env.drop_pos() + [0.0, 0.0, RELEASE_DZ]
        place_rot = yaw_down(self._place_yaw())
        if name == "transport_to_drawer":
            return self._move(np.array([drop[0], drop[1], CARRY_Z]), place_rot, GRIPPER_CLOSE)
        if name == "lower_into_drawer":
            return self._move(drop, place_rot, GRIPPER_CLOSE, fine=True)
        if name == "release_cube":
            return self._move_until(drop, place_rot, GRIPPER_OPEN, env.gripper_opening() > RELEASED_OPENING)
        if name == "retreat_from_drawer":  # straight up until the fingers clear panel and bar
            above_drop = np.array([drop[0], drop[1], above_handle[2]])
            return self._move_until(above_drop, place_rot, GRIPPER_OPEN, eef[2] > handle[2] + 0.03)
        raise RuntimeError(f"unhandled stage {name}")


register(DrawerCycle, DrawerCycleExpert)
