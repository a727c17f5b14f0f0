"""Shelf-Insert (S.I.): grasp an upright block and lower it into a narrow top-opening shelf slot.

The shelf is a fixed fixture built from boxes: a base board and four walls that leave a slot
only a few millimetres wider than the block (8 mm across its thickness, 10 mm along its
length). The walls are collision geoms, so a misaligned block lands on a wall top instead of
going in. The expert grasps the block on its upper part (the fingers stay above the walls),
lifts it, aligns the block's bottom with the slot from the block's own pose in the hand (this
absorbs grasp offsets and small tilts), lowers it slowly along the slot axis (world -z),
opens the gripper and backs off upward.
"""

from __future__ import annotations

import numpy as np

from pamae.common.features import GRIPPER_CLOSE, GRIPPER_OPEN
from pamae.tasks.base import PamaeTask
from pamae.tasks.demonstrator import POS_FULL_SCALE, ScriptedExpert, servo_action, yaw_down
from pamae.tasks.registry import register
from pamae.tasks.rewards import reaching
from pamae.tasks.sim import robosuite  # before any robosuite module: sets MUJOCO_GL and robosuite's macros

BoxObject = robosuite.models.objects.BoxObject
CompositeObject = robosuite.models.objects.CompositeObject

# ----- geometry (m; "half" = half extent) -----------------------------------------------------
BLOCK_HALF = np.array([0.025, 0.0125, 0.05])  # length (slot axis), thickness (finger axis), height
SLOT_HALF = np.array([0.030, 0.0165])  # slot opening: 10 mm clearance along x, 8 mm across y
WALL_HEIGHT = 0.05  # slot depth above the base board
WALL_THICKNESS = 0.012
BASE_THICKNESS = 0.02
BASE_HALF = np.array([0.075, 0.06])  # the board the walls stand on

# ----- success predicate ----------------------------------------------------------------------
MIN_INSERT_DEPTH = 0.04  # the block's bottom is at least this far below the slot's top edge
MAX_TILT = np.deg2rad(10.0)  # block z axis vs world z
MAX_YAW_ERROR = np.deg2rad(10.0)  # block vs slot yaw, modulo the block's half-turn symmetry
RELEASE_CLEARANCE = 0.02  # gripper site at least this far above the block top (let go, backed off)

# ----- randomization (world frame; the table top centre is the origin in x, y) ----------------
BLOCK_CENTER_XY = np.array([-0.06, -0.13])
BLOCK_XY_RANGE = 0.05  # +- uniform in x and y
BLOCK_YAW_RANGE = np.deg2rad(40.0)  # +- uniform
SHELF_CENTER_XY = np.array([0.03, 0.12])
SHELF_XY_RANGE = 0.04
SHELF_YAW_RANGE = np.deg2rad(15.0)

# ----- expert ---------------------------------------------------------------------------------
GRASP_DEPTH = 0.02  # grip site this far below the block top: fingers grasp the upper part
HOVER_HEIGHT = 0.06  # above the block top before descending onto it
SLOT_HOVER = 0.015  # block bottom this far above the slot's top edge before inserting
INSERT_SPEED = 0.15  # action units (x 0.05 m); the arm then lowers the block ~2.5 mm per step
LATERAL_GAIN = 2.0  # centring gain during insertion
MAX_LATERAL = 0.2
FLOOR_GAP = 0.003  # stop lowering when the block bottom is this close to the slot floor


def yaw_of(mat: np.ndarray) -> float:
    """Heading of a frame's x axis about world z."""
    return float(np.arctan2(mat[1, 0], mat[0, 0]))


def wrap_half_turn(angle: float) -> float:
    """Angle modulo pi, in [-pi/2, pi/2): the block and the slot look the same after a half turn."""
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class ShelfFixture(CompositeObject):
    """A fixed slotted shelf: base board plus four walls around the slot; origin at the board bottom."""

    def __init__(self, name: str) -> None:
        wall_z = BASE_THICKNESS + WALL_HEIGHT / 2
        outer = SLOT_HALF + WALL_THICKNESS
        wall_rgba = (0.25, 0.45, 0.8, 1.0)
        wood_rgba = (0.55, 0.38, 0.22, 1.0)
        low_friction = (0.5, 0.005, 0.0001)
        sizes = [
            (BASE_HALF[0], BASE_HALF[1], BASE_THICKNESS / 2),
            (outer[0], WALL_THICKNESS / 2, WALL_HEIGHT / 2),  # the two long walls along the slot
            (outer[0], WALL_THICKNESS / 2, WALL_HEIGHT / 2),
            (WALL_THICKNESS / 2, SLOT_HALF[1], WALL_HEIGHT / 2),  # the two end walls
            (WALL_THICKNESS / 2, SLOT_HALF[1], WALL_HEIGHT / 2),
        ]
        locations = [
            (0.0, 0.0, BASE_THICKNESS / 2),
            (0.0, SLOT_HALF[1] + WALL_THICKNESS / 2, wall_z),
            (0.0, -SLOT_HALF[1] - WALL_THICKNESS / 2, wall_z),
            (SLOT_HALF[0] + WALL_THICKNESS / 2, 0.0, wall_z),
            (-SLOT_HALF[0] - WALL_THICKNESS / 2, 0.0, wall_z),
        ]
        super().__init__(
            name=name,
            total_size=(BASE_HALF[0], BASE_HALF[1], (BASE_THICKNESS + WALL_HEIGHT) / 2),
            geom_types=["box"] * 5,
            geom_sizes=sizes,
            geom_locations=locations,
            geom_names=["base", "wall_left", "wall_right", "wall_far", "wall_near"],
            geom_rgbas=[wood_rgba] + [wall_rgba] * 4,
            geom_frictions=[None] + [low_friction] * 4,
            density=500.0,
            locations_relative_to_center=True,
            joints=None,
        )


class ShelfInsert(PamaeTask):
    """Pick the red block from the table and insert it upright into the shelf slot."""

    task_id = "shelf_insert"
    short_name = "S.I."
    default_horizon = 240

    def _build_objects(self) -> list:
        self.block = BoxObject(
            name="block",
            size=BLOCK_HALF.tolist(),
            rgba=[0.85, 0.15, 0.1, 1.0],
            density=800.0,
            friction=[1.0, 0.005, 0.0001],
        )
        self.shelf = ShelfFixture(name="shelf")
        return [self.block, self.shelf]

    def _setup_references(self) -> None:
        super()._setup_references()
        self._shelf_body_id = self.sim.model.body_name2id(self.shelf.root_body)

    def _sample_episode(self, rng: np.random.Generator) -> dict:
        draw = self.draw_uniform
        block_xy = BLOCK_CENTER_XY + draw(rng, -BLOCK_XY_RANGE, BLOCK_XY_RANGE, 2)
        shelf_xy = SHELF_CENTER_XY + draw(rng, -SHELF_XY_RANGE, SHELF_XY_RANGE, 2)
        return {
            "instruction": "insert the red block into the shelf slot",
            "block_xy": block_xy.tolist(),
            "block_yaw": float(draw(rng, -BLOCK_YAW_RANGE, BLOCK_YAW_RANGE)),
            "shelf_xy": shelf_xy.tolist(),
            "shelf_yaw": float(draw(rng, -SHELF_YAW_RANGE, SHELF_YAW_RANGE)),
        }

    def _apply_episode(self, meta: dict, rng: np.random.Generator) -> None:
        table_z = self.table_offset[2]
        yaw = meta["shelf_yaw"]
        self.sim.model.body_pos[self._shelf_body_id] = [*meta["shelf_xy"], table_z]
        self.sim.model.body_quat[self._shelf_body_id] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        yaw = meta["block_yaw"]
        block_qpos = [*meta["block_xy"], table_z + BLOCK_HALF[2], np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        self.sim.data.set_joint_qpos(self.block.joints[0], np.array(block_qpos))

    # ----- geometry read from the sim -------------------------------------------------------
    def slot_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre of the slot floor (world) and the shelf's rotation."""
        mat = self.body_mat(self.shelf.root_body)
        return self.body_pos(self.shelf.root_body) + mat[:, 2] * BASE_THICKNESS, mat

    def block_bottom(self) -> np.ndarray:
        """Centre of the block's bottom face (world)."""
        return self.body_pos(self.block.root_body) - self.body_mat(self.block.root_body)[:, 2] * BLOCK_HALF[2]

    def insertion_state(self) -> dict:
        """The quantities the success predicate thresholds, in the slot frame."""
        floor, slot_mat = self.slot_frame()
        block_mat = self.body_mat(self.block.root_body)
        center_local = slot_mat.T @ (self.body_pos(self.block.root_body) - floor)
        bottom_local = slot_mat.T @ (self.block_bottom() - floor)
        return {
            "center_local": center_local,
            "depth": WALL_HEIGHT - bottom_local[2],
            "tilt": float(np.arccos(np.clip(block_mat[2, 2], -1.0, 1.0))),
            "yaw_error": abs(wrap_half_turn(yaw_of(block_mat) - yaw_of(slot_mat))),
        }

    def gripper_clear_of_block(self) -> bool:
        """Not held: no gripper contact with the block and the fingers backed off above it."""
        gripper = self.robots[0].gripper["right"]
        block_top = self.body_pos(self.block.root_body)[2] + BLOCK_HALF[2]
        return (
            not self.check_contact(gripper, self.block)
            and self.eef_pos_world()[2] >= block_top + RELEASE_CLEARANCE
        )

    @staticmethod
    def _inserted(state: dict) -> bool:
        """Block inside the slot opening, deep enough, upright and turned to the slot."""
        return bool(
            np.all(np.abs(state["center_local"][:2]) <= SLOT_HALF)
            and state["depth"] >= MIN_INSERT_DEPTH
            and state["tilt"] <= MAX_TILT
            and state["yaw_error"] <= MAX_YAW_ERROR
        )

    def _check_success(self) -> bool:
        return self._inserted(self.insertion_state()) and self.gripper_clear_of_block()

    def reward_stages(self) -> list[float | None]:
        """Reach the block, carry it to the slot's mouth, lower it into the slot, let go and
        back off (success)."""
        state = self.insertion_state()
        floor, slot_mat = self.slot_frame()
        mouth = floor + slot_mat[:, 2] * WALL_HEIGHT
        in_slot = bool(np.all(np.abs(state["center_local"][:2]) <= SLOT_HALF)) and state["depth"] > 0.0
        block_top = self.body_pos(self.block.root_body)[2] + BLOCK_HALF[2]
        backed_off = (self.eef_pos_world()[2] - block_top) / RELEASE_CLEARANCE
        untouched = not self.check_contact(self.robots[0].gripper["right"], self.block)
        return [
            reaching(np.linalg.norm(self.eef_pos_world() - self.body_pos(self.block.root_body))),
            reaching(np.linalg.norm(self.block_bottom() - mouth)) if self.is_grasping(self.block) else None,
            state["depth"] / MIN_INSERT_DEPTH if in_slot else None,
            0.5 * untouched + 0.5 * min(max(backed_off, 0.0), 1.0) if self._inserted(state) else None,
        ]

    def stage_hint(self) -> dict:
        state = self.insertion_state()
        return {"insert_depth": float(state["depth"]), "grasping": self.is_grasping(self.block)}


class ShelfInsertExpert(ScriptedExpert):
    """approach -> descend -> grasp -> lift -> align -> insert -> release -> retreat."""

    stages = ("approach", "descend", "grasp", "lift", "align", "insert", "release", "retreat")
    # coarse phase of each stage (0 pre-contact, 1 contact, 2 post-contact; a release that is
    # followed by another grasp starts a new segment), for the labeler-agreement report
    stage_phases = (0, 0, 1, 2, 2, 2, 2, 2)

    def _grasp_rot(self) -> np.ndarray:
        """Top-down grasp with the fingers across the block's thickness (its local y).

        The Panda fingers open along the grip site's x axis, so the site's heading is the block's
        heading plus a quarter turn; of the two equivalent headings take the one nearest the
        robot's home heading (pi/2) to keep the wrist rotation short.
        """
        return yaw_down(np.pi / 2 + wrap_half_turn(yaw_of(self.env.body_mat(self.env.block.root_body))))

    def _carry_targets(self, bottom_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gripper pose that puts the held block's bottom centre at `bottom_target`, upright and
        at the slot's yaw, computed from where the block actually sits in the hand."""
        env = self.env
        block_mat = env.body_mat(env.block.root_body)
        _, slot_mat = env.slot_frame()
        slot_yaw = yaw_of(slot_mat)
        target_yaw = slot_yaw + np.round((yaw_of(block_mat) - slot_yaw) / np.pi) * np.pi
        hand_in_block = block_mat.T @ env.eef_mat_world()
        target_rot = rot_z(target_yaw) @ hand_in_block
        target_pos = env.eef_pos_world() + (bottom_target - env.block_bottom())
        return target_pos, target_rot

    def _insert_action(self, target: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Slow descent along the slot axis with its own, stiffer lateral correction, so the
        speed limit on the descent does not starve the centring."""
        action = servo_action(self.env, target, rot, GRIPPER_CLOSE)
        error = (target - self.env.eef_pos_world()) / POS_FULL_SCALE
        lateral = LATERAL_GAIN * error[:2]
        norm = np.linalg.norm(lateral)
        if norm > MAX_LATERAL:
            lateral *= MAX_LATERAL / norm
        action[:3] = [*lateral, np.clip(error[2], -INSERT_SPEED, INSERT_SPEED)]
        return action

    def _step(self) -> np.ndarray:
        env = self.env
        eef = env.eef_pos_world()
        block = env.body_pos(env.block.root_body)
        block_top = block + np.array([0.0, 0.0, BLOCK_HALF[2]])
        floor, slot_mat = env.slot_frame()
        slot_top_z = floor[2] + WALL_HEIGHT
        name = self.stage_name

        if name == "approach":
            target = block_top + np.array([0.0, 0.0, HOVER_HEIGHT])
            rot = self._grasp_rot()
            if np.linalg.norm(target - eef) < 0.01 and np.linalg.norm(env.eef_mat_world() - rot) < 0.05:
                self.advance()
            return servo_action(env, target, rot, GRIPPER_OPEN, max_speed=0.6)
        if name == "descend":
            target = block_top - np.array([0.0, 0.0, GRASP_DEPTH])
            if np.linalg.norm(target - eef) < 0.004:
                self.advance()
            return servo_action(env, target, self._grasp_rot(), GRIPPER_OPEN, max_speed=0.4)
        if name == "grasp":
            target = block_top - np.array([0.0, 0.0, GRASP_DEPTH])
            if self.steps_in_stage >= 8:
                self.advance()
            return servo_action(env, target, self._grasp_rot(), GRIPPER_CLOSE, max_speed=0.2)
        if name == "lift":
            bottom_z = env.block_bottom()[2]
            target = eef + np.array([0.0, 0.0, slot_top_z + SLOT_HOVER + 0.01 - bottom_z])
            if bottom_z > slot_top_z + SLOT_HOVER:
                self.advance()
            return servo_action(env, target, None, GRIPPER_CLOSE, max_speed=0.6)
        if name == "align":
            bottom_target = floor + slot_mat[:, 2] * (WALL_HEIGHT + SLOT_HOVER)
            target, rot = self._carry_targets(bottom_target)
            error = np.linalg.norm((bottom_target - env.block_bottom())[:2])
            yaw_error = env.insertion_state()["yaw_error"]
            if error < 0.0015 and yaw_error < np.deg2rad(1.5) and self.steps_in_stage > 5:
                self.advance()
            return servo_action(env, target, rot, GRIPPER_CLOSE, max_speed=0.6)
        if name == "insert":
            bottom_target = floor + slot_mat[:, 2] * FLOOR_GAP
            target, rot = self._carry_targets(bottom_target)
            if env.block_bottom()[2] - floor[2] < FLOOR_GAP + 0.002 or self.steps_in_stage > 60:
                self.advance()
            return self._insert_action(target, rot)
        if name == "release":
            if env.gripper_opening() > 0.7 or self.steps_in_stage > 15:
                self.advance()
            return servo_action(env, eef, None, GRIPPER_OPEN)
        target = np.array([eef[0], eef[1], block_top[2] + RELEASE_CLEARANCE + 0.03])
        return servo_action(env, target, None, GRIPPER_OPEN, max_speed=0.4)


register(ShelfInsert, ShelfInsertExpert)
