"""Lid-Open (L.O.): open a hinged lid, take the cube out, put it on the target pad, close the lid.

The container (assets/lid_open_container.xml) is a fixed open box whose lid is hinged along its
back edge. The back edge faces the robot's left (+y) rather than away from the robot, so the
open lid stands beside the box and not between the agentview camera and the cube. The lid
carries a knob on its front edge: the gripper pinches the knob from above and drags it along
the lid's arc while the knob turns on its axle, so the grasp stays top-down from closed to
past vertical, with the fingers across the box's x-axis as for the cube (no wrist turns).
Past vertical the lid tips back onto its stop (joint limit, 120 deg); a little hinge friction
also keeps it from dropping shut if released above ~80 deg.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from robosuite.models.objects import BoxObject, MujocoXMLObject

from pamae.common.features import GRIPPER_CLOSE, GRIPPER_OPEN
from pamae.tasks.base import PamaeTask
from pamae.tasks.demonstrator import ScriptedExpert, rotation_error, servo_action, yaw_down
from pamae.tasks.registry import register
from pamae.tasks.rewards import reaching

ASSETS = Path(__file__).parent / "assets"
TABLE_TOP_Z = 0.8
CUBE_HALF = 0.0225  # the cube is 4.5 cm on a side
CONTAINER_FLOOR_TOP = 0.006  # container floor thickness, local z of the inner floor

# per-episode randomization (world frame, metres / radians)
CONTAINER_X_RANGE = (-0.04, 0.04)
CONTAINER_Y_RANGE = (0.0, 0.06)
CONTAINER_YAW_RANGE = (-0.15, 0.15)
CUBE_OFFSET_RANGE = 0.012  # cube centre within +-1.2 cm of the box centre (box frame)
CUBE_YAW_RANGE = (-0.35, 0.35)
PAD_X_RANGE = (-0.16, -0.06)
PAD_Y_RANGE = (-0.25, -0.18)

# success predicate
PAD_TOLERANCE = 0.035  # cube centre within 3.5 cm (xy) of the pad centre (pad is 9 x 9 cm)
CUBE_REST_MAX_Z = TABLE_TOP_Z + CUBE_HALF + 0.01  # cube resting on the table, not hovering
LID_CLOSED_MAX_ANGLE = 0.1  # rad (~6 deg); the lid is open beyond this
LID_OPEN_FOR_CUBE = 1.5  # rad (~86 deg); shaped reward: the lid counts as open for the cube


def yaw_quat(yaw: float) -> np.ndarray:
    """wxyz quaternion of a rotation by `yaw` about world z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class LidOpen(PamaeTask):
    """Open the lid, move the cube from the box onto the green pad, close the lid, let go."""

    task_id = "lid_open"
    short_name = "L.O."
    default_horizon = 420

    def _build_objects(self) -> list:
        self.container = MujocoXMLObject(
            str(ASSETS / "lid_open_container.xml"), name="container", joints=None, obj_type="all"
        )
        self.pad = MujocoXMLObject(
            str(ASSETS / "lid_open_pad.xml"), name="target", joints=None, obj_type="all"
        )
        self.cube = BoxObject(
            name="cube",
            size=[CUBE_HALF] * 3,
            rgba=[0.85, 0.1, 0.1, 1.0],
            density=800,
            friction=[1.0, 0.005, 0.0001],
        )
        return [self.container, self.pad, self.cube]

    def _load_model(self) -> None:
        """Let the closed lid rest on its hinge limit, not on the walls below it.

        MuJoCo skips parent-child contacts only when the parent moves; the box is welded to the
        world, so lid-wall contacts would otherwise fight the hinge limit.
        """
        super()._load_model()
        exclude = ET.SubElement(self.model.contact, "exclude")
        exclude.set("body1", self.container.root_body)
        exclude.set("body2", "container_lid")

    def _setup_references(self) -> None:
        super()._setup_references()
        model = self.sim.model
        self.container_body_id = model.body_name2id(self.container.root_body)
        self.pad_body_id = model.body_name2id(self.pad.root_body)
        self.lid_joint_id = model.joint_name2id("container_lid_hinge")
        self.lid_qpos_addr = int(model.jnt_qposadr[self.lid_joint_id])
        self.handle_site_id = model.site_name2id("container_handle")
        self.handle_geoms = ["container_knob"]

    # ----- episode ------------------------------------------------------------------------------
    def _sample_episode(self, rng: np.random.Generator) -> dict:
        draw = self.draw_uniform
        return {
            "instruction": "open the lid, put the red cube on the green pad, then close the lid",
            "container_xy": [float(draw(rng, *CONTAINER_X_RANGE)), float(draw(rng, *CONTAINER_Y_RANGE))],
            "container_yaw": float(draw(rng, *CONTAINER_YAW_RANGE)),
            "cube_offset": draw(rng, -CUBE_OFFSET_RANGE, CUBE_OFFSET_RANGE, 2).tolist(),
            "cube_yaw": float(draw(rng, *CUBE_YAW_RANGE)),
            "pad_xy": [float(draw(rng, *PAD_X_RANGE)), float(draw(rng, *PAD_Y_RANGE))],
        }

    def _apply_episode(self, meta: dict, rng: np.random.Generator) -> None:
        model, data = self.sim.model, self.sim.data
        cx, cy = meta["container_xy"]
        cyaw = meta["container_yaw"]
        model.body_pos[self.container_body_id] = [cx, cy, TABLE_TOP_Z]
        model.body_quat[self.container_body_id] = yaw_quat(cyaw)
        model.body_pos[self.pad_body_id] = [*meta["pad_xy"], TABLE_TOP_Z]
        data.qpos[self.lid_qpos_addr] = 0.0
        c, s = np.cos(cyaw), np.sin(cyaw)
        ox, oy = meta["cube_offset"]
        cube_xy = np.array([cx + c * ox - s * oy, cy + s * ox + c * oy])
        cube_z = TABLE_TOP_Z + CONTAINER_FLOOR_TOP + CUBE_HALF
        cube_quat = yaw_quat(cyaw + meta["cube_yaw"])
        data.set_joint_qpos(self.cube.joints[0], np.concatenate([cube_xy, [cube_z], cube_quat]))

    # ----- state the expert and the predicate read ---------------------------------------------
    def lid_angle(self) -> float:
        """Lid hinge angle (rad): 0 closed, 2.09 (120 deg) resting open on its stop."""
        return float(self.sim.data.qpos[self.lid_qpos_addr])

    def handle_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.handle_site_id])

    def hinge_anchor_and_axis(self) -> tuple[np.ndarray, np.ndarray]:
        """World point on the lid hinge and its (unit) axis."""
        data = self.sim.data
        return np.array(data.xanchor[self.lid_joint_id]), np.array(data.xaxis[self.lid_joint_id])

    def container_yaw(self) -> float:
        mat = self.sim.data.body_xmat[self.container_body_id].reshape(3, 3)
        return float(np.arctan2(mat[1, 0], mat[0, 0]))

    def cube_pos(self) -> np.ndarray:
        return self.body_pos(self.cube.root_body)

    def cube_yaw(self) -> float:
        mat = self.body_mat(self.cube.root_body)
        return float(np.arctan2(mat[1, 0], mat[0, 0]))

    def pad_pos(self) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[self.pad_body_id])

    def holding_anything(self) -> bool:
        return self.is_grasping(self.cube) or self.is_grasping(self.handle_geoms)

    def cube_on_pad(self) -> bool:
        """Cube centre within PAD_TOLERANCE (xy) of the pad centre and resting on the table."""
        cube = self.cube_pos()
        near = np.linalg.norm(cube[:2] - self.pad_pos()[:2]) < PAD_TOLERANCE
        return bool(near and cube[2] < CUBE_REST_MAX_Z)

    def _check_success(self) -> bool:
        on_pad = self.cube_on_pad()
        return bool(on_pad and self.lid_angle() < LID_CLOSED_MAX_ANGLE and not self.holding_anything())

    def stage_hint(self) -> dict:
        return {"lid_angle": self.lid_angle()}

    def reward_stages(self) -> list[float | None]:
        """Reach the knob, swing the lid open, reach the cube, carry it to its resting spot on
        the pad, close the lid with the cube on the pad (then let go: success)."""
        angle, eef, cube = self.lid_angle(), self.eef_pos_world(), self.cube_pos()
        lid_open = angle >= LID_OPEN_FOR_CUBE
        carrying = lid_open and self.is_grasping(self.cube)
        on_pad_spot = np.array([*self.pad_pos()[:2], TABLE_TOP_Z + CUBE_HALF])
        return [
            reaching(np.linalg.norm(eef - self.handle_pos())),
            angle / LID_OPEN_TARGET if angle > LID_CLOSED_MAX_ANGLE else None,
            reaching(np.linalg.norm(eef - cube)) if lid_open else None,
            reaching(np.linalg.norm(cube - on_pad_spot)) if carrying else None,
            1.0 - angle / LID_OPEN_TARGET if self.cube_on_pad() else None,
        ]

    def task_observations(self) -> dict:
        return {"lid_angle": self.lid_angle}


# ----- expert ------------------------------------------------------------------------------------
LID_OPEN_TARGET = 1.98  # rad (~113 deg); past vertical, so the lid tips back onto its stop when let go
LID_CLOSE_TARGET = 0.02  # rad; drive the lid down to this before letting go
ARC_LEAD = 0.30  # rad the commanded handle position runs ahead of the lid on its arc
HOVER = 0.07  # m above a grasp point before descending
CLEAR_LID_RISE = 0.05  # m straight up from the released knob before heading for the cube
FUNNEL_SLOPE, FUNNEL_CAP = 0.8, 0.08  # approach paths rise by slope * xy distance (at most cap)
CUBE_GRASP_ABOVE_CENTRE = 0.006  # m; pinch the cube's upper part so the hand stays above the walls
CARRY_Z = TABLE_TOP_Z + 0.14  # m; eef height while carrying, well clear of the box walls
WALL_TOP_Z = TABLE_TOP_Z + 0.056  # m; top of the box walls (asset)
LIFT_CLEARANCE = 0.02  # m the cube's bottom rises above the walls before moving sideways
PLACE_HOVER = 0.03  # m above the resting height where the transport ends
TRANSPORT_SLOPE = 1.2  # the carry path's height above the pad per metre of xy distance
GRASP_STEPS = 8  # steps with the gripper closing before moving on
MAX_MOVE_CHANGE = 0.4  # largest change of a translation action component from one step to the next
RELEASE_STEPS = 6
UP = np.array([0.0, 0.0, 1.0])
SECOND_VISIT = {
    "approach_open_handle": "approach_handle",
    "descend_open_handle": "descend_handle",
    "grasp_open_handle": "grasp_handle",
}


def rotate_about_axis(vec: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation of `vec` about the unit `axis`."""
    c, s = np.cos(angle), np.sin(angle)
    return vec * c + np.cross(axis, vec) * s + axis * np.dot(axis, vec) * (1 - c)


def nearest_equivalent_yaw(yaw: float, reference: float, period: float) -> float:
    """The yaw + k * period closest to `reference`."""
    return float(reference + (yaw - reference + period / 2) % period - period / 2)


class LidOpenExpert(ScriptedExpert):
    """Lid open on its arc -> cube out onto the pad -> lid shut on its arc -> let go.

    Each stage method returns (action, finished); the stage advances once `finished` holds.
    """

    stages = (
        "approach_handle",
        "descend_handle",
        "grasp_handle",
        "swing_open",
        "release_handle",
        "clear_lid",
        "approach_cube",
        "descend_cube",
        "grasp_cube",
        "lift_cube",
        "transport",
        "lower_cube",
        "release_cube",
        "retreat",
        "approach_open_handle",
        "descend_open_handle",
        "grasp_open_handle",
        "swing_closed",
        "release_lid",
        "retreat_final",
    )
    # coarse phase of each stage (0 pre-contact, 1 contact, 2 post-contact; a release that is
    # followed by another grasp starts a new segment), for the labeler-agreement report
    stage_phases = (0, 0, 1, 2, 0, 0, 0, 0, 1, 2, 2, 2, 0, 0, 0, 0, 1, 2, 2, 2)

    def reset(self) -> None:
        super().reset()
        self.anchor: np.ndarray | None = None  # eef position where a hold/retreat stage began
        self.last_move = np.zeros(3)

    def _step(self) -> np.ndarray:
        if self.anchor is None:
            self.anchor = self.env.eef_pos_world()
        # the second visit to the handle reuses the first visit's stage logic
        method = SECOND_VISIT.get(self.stage_name, self.stage_name)
        action, finished = getattr(self, "_" + method)()
        if finished:
            self.advance()
            self.anchor = None
        # ease the step changes at stage boundaries: the translation command changes by a bounded amount
        action[:3] = self.last_move + np.clip(action[:3] - self.last_move, -MAX_MOVE_CHANGE, MAX_MOVE_CHANGE)
        self.last_move = np.clip(action[:3], -1.0, 1.0)
        return action

    # ----- helpers --------------------------------------------------------------------------
    def _handle_rot(self) -> np.ndarray:
        """Fingers on the knob's faces, spread along the box's x-axis.

        yaw_down(yaw) spreads the fingers along (cos yaw, sin yaw); box yaw + pi rather than + 0
        keeps the Panda's last joint mid-range (near + 0 it is close to its limit).
        """
        return yaw_down(self.env.container_yaw() + np.pi)

    def _cube_rot(self) -> np.ndarray:
        """Fingers on the two cube faces nearest the box's x-axis, so the hand spans the box lengthwise."""
        env = self.env
        return yaw_down(nearest_equivalent_yaw(env.cube_yaw(), env.container_yaw() + np.pi, np.pi / 2))

    def _near(self, target: np.ndarray, tol: float) -> bool:
        return bool(np.linalg.norm(self.env.eef_pos_world() - target) < tol)

    def _aligned(self, rot: np.ndarray, tol: float = 0.05) -> bool:
        return bool(np.linalg.norm(rotation_error(self.env.eef_mat_world(), rot)) < tol)

    def _approach(self, hover: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, bool]:
        """Servo to `hover` through a funnel: the farther off in xy, the higher the path runs."""
        xy_error = float(np.linalg.norm(hover[:2] - self.env.eef_pos_world()[:2]))
        target = hover + min(FUNNEL_SLOPE * xy_error, FUNNEL_CAP) * UP
        action = servo_action(self.env, target, rot, GRIPPER_OPEN, pos_gain=1.5, rot_gain=2.0)
        return action, self._near(hover, 0.012) and self._aligned(rot)

    def _grasp_point(self) -> np.ndarray:
        return self.env.cube_pos() + CUBE_GRASP_ABOVE_CENTRE * UP

    def _swing(self, goal_angle: float) -> tuple[np.ndarray, bool]:
        """Drag the handle along the lid's arc toward `goal_angle`, ARC_LEAD ahead of the lid."""
        env = self.env
        angle = env.lid_angle()
        anchor, axis = env.hinge_anchor_and_axis()
        lead = float(np.clip(goal_angle - angle, -ARC_LEAD, ARC_LEAD))
        target = anchor + rotate_about_axis(env.handle_pos() - anchor, axis, lead)
        action = servo_action(env, target, self._handle_rot(), GRIPPER_CLOSE)
        return action, abs(goal_angle - angle) < 0.03

    # ----- stages ---------------------------------------------------------------------------
    def _approach_handle(self) -> tuple[np.ndarray, bool]:
        return self._approach(self.env.handle_pos() + HOVER * UP, self._handle_rot())

    def _descend_handle(self) -> tuple[np.ndarray, bool]:
        target = self.env.handle_pos()
        action = servo_action(self.env, target, self._handle_rot(), GRIPPER_OPEN, max_speed=0.6)
        return action, self._near(target, 0.006)

    def _grasp_handle(self) -> tuple[np.ndarray, bool]:
        action = servo_action(self.env, self.env.handle_pos(), self._handle_rot(), GRIPPER_CLOSE)
        return action, self.steps_in_stage >= GRASP_STEPS

    def _swing_open(self) -> tuple[np.ndarray, bool]:
        return self._swing(LID_OPEN_TARGET)

    def _swing_closed(self) -> tuple[np.ndarray, bool]:
        return self._swing(LID_CLOSE_TARGET)

    def _release_handle(self) -> tuple[np.ndarray, bool]:
        action = servo_action(self.env, self.anchor, self._handle_rot(), GRIPPER_OPEN)
        return action, self.steps_in_stage >= RELEASE_STEPS

    def _release_lid(self) -> tuple[np.ndarray, bool]:
        return self._release_handle()

    def _clear_lid(self) -> tuple[np.ndarray, bool]:
        target = self.anchor + CLEAR_LID_RISE * UP
        return servo_action(self.env, target, self._handle_rot(), GRIPPER_OPEN), self._near(target, 0.015)

    def _approach_cube(self) -> tuple[np.ndarray, bool]:
        return self._approach(self._grasp_point() + HOVER * UP, self._cube_rot())

    def _descend_cube(self) -> tuple[np.ndarray, bool]:
        target = self._grasp_point()
        action = servo_action(self.env, target, self._cube_rot(), GRIPPER_OPEN, max_speed=0.6)
        return action, self._near(target, 0.006)

    def _grasp_cube(self) -> tuple[np.ndarray, bool]:
        action = servo_action(self.env, self._grasp_point(), self._cube_rot(), GRIPPER_CLOSE)
        return action, self.steps_in_stage >= GRASP_STEPS

    def _lift_cube(self) -> tuple[np.ndarray, bool]:
        """Straight up until the cube's bottom is clear of the walls."""
        target = np.array([*self.anchor[:2], CARRY_Z])
        action = servo_action(self.env, target, self._cube_rot(), GRIPPER_CLOSE, max_speed=0.8)
        return action, self.env.cube_pos()[2] - CUBE_HALF > WALL_TOP_Z + LIFT_CLEARANCE

    def _transport(self) -> tuple[np.ndarray, bool]:
        """Carry the cube over the pad on a path that sinks toward the pad as it gets close."""
        pad = self.env.pad_pos()
        hover = np.array([pad[0], pad[1], TABLE_TOP_Z + CUBE_HALF + CUBE_GRASP_ABOVE_CENTRE + PLACE_HOVER])
        xy_error = float(np.linalg.norm(hover[:2] - self.env.eef_pos_world()[:2]))
        target = hover.copy()
        target[2] = min(hover[2] + TRANSPORT_SLOPE * xy_error, CARRY_Z)
        action = servo_action(self.env, target, self._cube_rot(), GRIPPER_CLOSE)
        return action, self._near(hover, 0.012)

    def _lower_cube(self) -> tuple[np.ndarray, bool]:
        env = self.env
        pad = env.pad_pos()
        # aim a little below the resting height so the last centimetres do not crawl
        place = np.array([pad[0], pad[1], TABLE_TOP_Z + CUBE_HALF + CUBE_GRASP_ABOVE_CENTRE - 0.01])
        action = servo_action(env, place, self._cube_rot(), GRIPPER_CLOSE, max_speed=0.7)
        return action, env.cube_pos()[2] < TABLE_TOP_Z + CUBE_HALF + 0.006

    def _release_cube(self) -> tuple[np.ndarray, bool]:
        action = servo_action(self.env, self.anchor, self._cube_rot(), GRIPPER_OPEN)
        return action, self.steps_in_stage >= RELEASE_STEPS

    def _retreat(self) -> tuple[np.ndarray, bool]:
        target = self.anchor + 0.08 * UP
        return servo_action(self.env, target, self._cube_rot(), GRIPPER_OPEN), self._near(target, 0.02)

    def _retreat_final(self) -> tuple[np.ndarray, bool]:
        target = self.anchor + 0.08 * UP
        return servo_action(self.env, target, self._handle_rot(), GRIPPER_OPEN), False


register(LidOpen, LidOpenExpert)
