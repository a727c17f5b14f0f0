"""Table-Cleaning (T.C.): put the named object from a cluttered tabletop into the named bin.

Four small objects of distinct colour and shape stand between two open bins. Each episode
draws the target object, the target bin, which bin stands on which side and the object layout,
so the instruction ("put the red cube in the purple bin") is needed to solve the task.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from robosuite.models.objects import BallObject, BoxObject, CompositeObject, CylinderObject, MujocoObject

from pamae.common.features import GRIPPER_CLOSE, GRIPPER_OPEN
from pamae.tasks.base import PamaeTask
from pamae.tasks.demonstrator import DOWN, ScriptedExpert, servo_action, yaw_down
from pamae.tasks.registry import register
from pamae.tasks.rewards import reaching

# ----- scene geometry (metres, world frame; the table top is at z = TABLE_TOP) ---------------
TABLE_TOP = 0.8
BIN_HALF_OUTER = 0.065  # bins are 13 x 13 cm squares
BIN_WALL_HALF_THICKNESS = 0.004
BIN_HALF_HEIGHT = 0.0225  # walls 4.5 cm high
BIN_FLOOR_HALF_THICKNESS = 0.004
BIN_HALF_INNER = BIN_HALF_OUTER - 2 * BIN_WALL_HALF_THICKNESS  # 5.7 cm from centre to inner wall
BIN_FLOOR_TOP = TABLE_TOP + 2 * BIN_FLOOR_HALF_THICKNESS
BIN_RIM_Z = TABLE_TOP + 2 * BIN_HALF_HEIGHT

# ----- randomization ----------------------------------------------------------------------
OBJECT_X_RANGE = (-0.10, 0.10)  # object centres, uniform in this box
OBJECT_Y_RANGE = (-0.075, 0.075)
OBJECT_YAW_RANGE = (-0.6, 0.6)  # rad
OBJECT_MIN_SPACING = 0.10  # centre to centre: open fingers (+-5 cm) never touch a neighbour
BIN_NOMINAL_X = -0.04  # a little toward the robot, where the agentview camera sees wider
BIN_SIDE_Y = 0.23  # bins stand at y = +-0.23, which colour on which side is drawn per episode
BIN_X_JITTER = 0.025  # +- uniform
BIN_Y_JITTER = 0.02

# ----- success predicate ------------------------------------------------------------------
SUCCESS_MAX_HEIGHT = 0.05  # object centre above the bin floor (cylinder rests at 0.031, rim at 0.037)
SUCCESS_MAX_SPEED = 0.05  # m/s: the object has come to rest

OBJECT_DENSITY = 600.0  # kg/m^3: 4 cm cube ~ 38 g, bar ~ 57 g
OBJECT_FRICTION = (1.2, 0.005, 0.0001)  # sliding, torsional, rolling: a little firmer than the default


@dataclass(frozen=True)
class ObjectSpec:
    """A graspable object: what the instruction calls it and how to pick it up."""

    label: str  # words in the instruction
    shape: str  # "box" | "cylinder" | "ball"
    size: tuple[float, ...]  # robosuite size (half extents / radius, half length / radius)
    rgba: tuple[float, float, float, float]
    half_height: float  # centre above the table when resting
    grasp_symmetry: float  # yaw period of the top-down grasp (0: any yaw works)
    grasp_yaw_offset: float = 0.0  # gripper yaw minus object yaw for a grasp across the narrow side

    @property
    def key(self) -> str:
        return self.label.replace(" ", "_")


OBJECTS: tuple[ObjectSpec, ...] = (
    ObjectSpec("red cube", "box", (0.02, 0.02, 0.02), (0.85, 0.12, 0.1, 1.0), 0.02, np.pi / 2),
    # robosuite gives cylinders a 1 mm contact margin, so it rests 1 mm above its half length
    ObjectSpec("green cylinder", "cylinder", (0.02, 0.03), (0.15, 0.7, 0.2, 1.0), 0.031, 0.0),
    # the bar's long axis is its local x; yaw_down(yaw) closes the fingers along Rz(yaw) x, so the
    # grasp across its width is at object yaw + pi/2, near the Panda's home wrist yaw
    ObjectSpec("blue bar", "box", (0.035, 0.017, 0.02), (0.15, 0.3, 0.9, 1.0), 0.02, np.pi, np.pi / 2),
    ObjectSpec("yellow ball", "ball", (0.022,), (0.95, 0.85, 0.1, 1.0), 0.022, 0.0),
)
BINS: tuple[tuple[str, tuple[float, float, float, float]], ...] = (
    ("purple bin", (0.55, 0.2, 0.7, 1.0)),
    ("black bin", (0.12, 0.12, 0.12, 1.0)),
)


def make_bin(name: str, rgba: tuple[float, float, float, float]) -> CompositeObject:
    """An open square bin (floor + four walls, all boxes) without joints: a fixture placed per episode."""
    h, t, z, f = BIN_HALF_OUTER, BIN_WALL_HALF_THICKNESS, BIN_HALF_HEIGHT, BIN_FLOOR_HALF_THICKNESS
    inner = h - 2 * t
    return CompositeObject(
        name=name,
        total_size=(h, h, z),
        geom_types=["box"] * 5,
        geom_sizes=[(h, h, f), (t, h, z), (t, h, z), (inner, t, z), (inner, t, z)],
        geom_locations=[(0, 0, f - z), (h - t, 0, 0), (t - h, 0, 0), (0, h - t, 0), (0, t - h, 0)],
        geom_names=["floor", "wall_px", "wall_nx", "wall_py", "wall_ny"],
        rgba=rgba,
        density=500.0,
        locations_relative_to_center=True,
        joints=None,
    )


def make_object(spec: ObjectSpec) -> MujocoObject:
    """A free-floating primitive object (free joint), collision from the primitive itself."""
    factory = {"box": BoxObject, "cylinder": CylinderObject, "ball": BallObject}[spec.shape]
    return factory(
        name=spec.key,
        size=list(spec.size),
        rgba=list(spec.rgba),
        density=OBJECT_DENSITY,
        friction=OBJECT_FRICTION,
    )


def sample_layout(
    rng: np.random.Generator, count: int, spread: float = 1.0
) -> tuple[list[list[float]], list[float]]:
    """Object centres (x, y) at least OBJECT_MIN_SPACING apart, by rejection, and yaws.

    Each object gets its own corner of the object box (a random permutation); its centre is
    drawn from the box shrunk by `spread` toward that corner's point, so at spread 1 the
    corners play no part and at small spread the layout is "which object sits where" plus a
    small jitter (the box is too small to shrink four spaced objects toward one point).
    """
    corners = np.array([(x, y) for x in OBJECT_X_RANGE for y in OBJECT_Y_RANGE])
    if count > len(corners):
        raise ValueError(f"sample_layout places at most {len(corners)} objects, got {count}")
    while True:
        points: list[np.ndarray] = []
        for corner in rng.permutation(len(corners))[:count]:
            anchor = (1.0 - spread) * corners[corner]
            for _ in range(200):
                box = np.array([rng.uniform(*OBJECT_X_RANGE), rng.uniform(*OBJECT_Y_RANGE)])
                candidate = anchor + spread * box
                if all(np.linalg.norm(candidate - p) >= OBJECT_MIN_SPACING for p in points):
                    points.append(candidate)
                    break
            else:
                break  # this object found no room: draw the whole layout again
        if len(points) == count:
            yaws = spread * rng.uniform(*OBJECT_YAW_RANGE, size=count)
            return [p.round(6).tolist() for p in points], yaws.round(6).tolist()


class TableCleaning(PamaeTask):
    """Pick the named object out of the clutter and drop it into the named bin."""

    task_id: ClassVar[str] = "table_cleaning"
    short_name: ClassVar[str] = "T.C."
    default_horizon: ClassVar[int] = 150  # ~1.4 x the expert's longest episode (106 steps, seeds 0..99)

    def _build_objects(self) -> list:
        self.items = [make_object(spec) for spec in OBJECTS]
        self.bins = [make_bin(label.replace(" ", "_"), rgba) for label, rgba in BINS]
        return [*self.items, *self.bins]

    def _sample_episode(self, rng: np.random.Generator) -> dict:
        target = int(rng.integers(len(OBJECTS)))
        target_bin = int(rng.integers(len(BINS)))
        first_bin_left = bool(rng.random() < 0.5)  # left = +y as seen from the robot
        bin_xy = []
        for index in range(len(BINS)):
            side = 1.0 if (index == 0) == first_bin_left else -1.0
            x = BIN_NOMINAL_X + self.draw_uniform(rng, -BIN_X_JITTER, BIN_X_JITTER)
            y = side * BIN_SIDE_Y + self.draw_uniform(rng, -BIN_Y_JITTER, BIN_Y_JITTER)
            bin_xy.append([round(float(x), 6), round(float(y), 6)])
        object_xy, object_yaw = sample_layout(rng, len(OBJECTS), self.randomization)
        return {
            "instruction": f"put the {OBJECTS[target].label} in the {BINS[target_bin][0]}",
            "target": target,
            "target_bin": target_bin,
            "bin_xy": bin_xy,
            "object_xy": object_xy,
            "object_yaw": object_yaw,
        }

    def _apply_episode(self, meta: dict, rng: np.random.Generator) -> None:
        for fixture, (x, y) in zip(self.bins, meta["bin_xy"], strict=True):
            body_id = self.sim.model.body_name2id(fixture.root_body)
            self.sim.model.body_pos[body_id] = [x, y, TABLE_TOP + BIN_HALF_HEIGHT]
        poses = zip(self.items, OBJECTS, meta["object_xy"], meta["object_yaw"], strict=True)
        for item, spec, (x, y), yaw in poses:
            pose = [x, y, TABLE_TOP + spec.half_height, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
            self.sim.data.set_joint_qpos(item.joints[0], np.array(pose))

    # ----- task facts used by the predicate and the expert ----------------------------------
    @property
    def target_item(self) -> MujocoObject:
        return self.items[self._ep_meta["target"]]

    @property
    def target_spec(self) -> ObjectSpec:
        return OBJECTS[self._ep_meta["target"]]

    def bin_center(self, index: int) -> np.ndarray:
        return self.body_pos(self.bins[index].root_body)

    def in_bin(self, item: MujocoObject, bin_index: int) -> bool:
        """Object centre within the bin's inner walls (BIN_HALF_INNER) and low above its floor."""
        offset = self.body_pos(item.root_body) - self.bin_center(bin_index)
        inside = bool(np.all(np.abs(offset[:2]) < BIN_HALF_INNER))
        low = self.body_pos(item.root_body)[2] - BIN_FLOOR_TOP < SUCCESS_MAX_HEIGHT
        return inside and low

    def item_speed(self, item: MujocoObject) -> float:
        joint_id = self.sim.model.joint_name2id(item.joints[0])
        dof = self.sim.model.jnt_dofadr[joint_id]
        return float(np.linalg.norm(self.sim.data.qvel[dof : dof + 3]))

    def _check_success(self) -> bool:
        item = self.target_item
        return (
            self.in_bin(item, self._ep_meta["target_bin"])
            and not self.check_contact(self.robots[0].gripper["right"], item)
            and self.item_speed(item) < SUCCESS_MAX_SPEED
        )

    def stage_hint(self) -> dict:
        return {"target": self.target_spec.label, "bin": BINS[self._ep_meta["target_bin"]][0]}

    def reward_stages(self) -> list[float | None]:
        """Reach the target, lift it to the bins' rim, carry it over the named bin, leave it
        there (released and at rest: success)."""
        item, target_bin = self.target_item, self._ep_meta["target_bin"]
        pos = self.body_pos(item.root_body)
        bottom = pos[2] - self.target_spec.half_height
        over_bin = self.bin_center(target_bin)[:2] - pos[:2]
        held = self.is_grasping(item)
        carried = held and (bottom > BIN_RIM_Z or bool(np.all(np.abs(over_bin) < BIN_HALF_INNER)))
        placed = self.in_bin(item, target_bin)
        released = not self.check_contact(self.robots[0].gripper["right"], item)
        return [
            reaching(np.linalg.norm(self.eef_pos_world() - pos)),
            (bottom - TABLE_TOP) / (BIN_RIM_Z - TABLE_TOP) if held else None,
            reaching(np.linalg.norm(over_bin)) if carried else None,
            0.5 * released + 0.5 * (self.item_speed(item) < SUCCESS_MAX_SPEED) if placed else None,
        ]

    def grounding_target(self) -> np.ndarray:
        """The named object's position, then the named bin's."""
        target_bin = self.bins[self._ep_meta["target_bin"]]
        return np.concatenate(
            [self.body_pos(self.target_item.root_body), self.body_pos(target_bin.root_body)]
        ).astype(np.float32)

    def pointing_targets(self) -> dict[str, np.ndarray]:
        """Every object and bin by the words an instruction calls it."""
        named = {
            spec.label: self.body_pos(item.root_body) for spec, item in zip(OBJECTS, self.items, strict=True)
        }
        named.update(
            {
                label: self.body_pos(fixture.root_body)
                for (label, _), fixture in zip(BINS, self.bins, strict=True)
            }
        )
        return named

    def task_observations(self) -> dict:
        """Which object and which bin the instruction names, one-hot (the poses do not say)."""
        return {
            "target_object": lambda: np.eye(len(OBJECTS))[self._ep_meta["target"]],
            "target_bin": lambda: np.eye(len(BINS))[self._ep_meta["target_bin"]],
        }


# ----- scripted expert ----------------------------------------------------------------------
HOVER_CLEARANCE = 0.08  # eef above the object top before descending
GRASP_MIN_HEIGHT = 0.026  # eef above the table at the grasp: lower and the fingertips hit the table
CARRY_Z = BIN_RIM_Z + 0.11  # transport height: the held object clears the rims and the clutter
RELEASE_GAP = 0.015  # object bottom above the bin floor when the fingers open
RETREAT_Z = BIN_RIM_Z + 0.12
FREE_SPEED = 1.0  # fraction of the controller's 5 cm / step, in free space
NEAR_SPEED = 0.7  # close to the objects and the bins
POS_GAIN = 2.0  # proportional gain of the servo (the controller tracks ~1/4 of a delta per step)
GRASP_MIN_STEPS = 6  # keep squeezing at least this long, then until the fingers stop moving
RELEASE_STEPS = 6
DROPPED_BELOW = 0.03  # object this far below where the grasp held it: not in the hand any more


class TableCleaningExpert(ScriptedExpert):
    """Top-down pick of the target object, carry over the target bin, lower, open, back off."""

    stages: ClassVar[tuple[str, ...]] = (
        "approach",
        "descend",
        "grasp",
        "lift",
        "transport",
        "lower",
        "release",
        "retreat",
    )
    # coarse phase of each stage (0 pre-contact, 1 contact, 2 post-contact; a release that is
    # followed by another grasp starts a new segment), for the labeler-agreement report
    stage_phases = (0, 0, 1, 2, 2, 2, 2, 2)

    def __init__(self, env: TableCleaning) -> None:
        super().__init__(env)
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.grasp_rot: np.ndarray | None = None
        self.hold_pos = np.zeros(3)  # where the eef stays while the fingers close or open
        self.held_offset = np.zeros(3)  # eef minus object centre while held
        self.last_opening = 1.0

    def _grasp_rotation(self) -> np.ndarray:
        """Top-down grasp matching the object's symmetry, at the yaw nearest the wrist's current one.

        Nearest to the current yaw (not to yaw_down(0), a quarter turn from the Panda's home wrist)
        keeps the last joint far from its limit and the wrist turn small.
        """
        env: TableCleaning = self.env
        spec = env.target_spec
        eef = env.eef_mat_world() @ DOWN.T  # = Rz(current yaw)
        current = float(np.arctan2(eef[1, 0], eef[0, 0]))
        if spec.grasp_symmetry == 0.0:
            return yaw_down(current)
        mat = env.body_mat(env.target_item.root_body)
        yaw = float(np.arctan2(mat[1, 0], mat[0, 0])) + spec.grasp_yaw_offset
        period = spec.grasp_symmetry
        return yaw_down(current + (yaw - current + period / 2) % period - period / 2)

    def _restart(self) -> None:
        """The object slipped or was never caught: open up and go for it again from above."""
        self.stage = 0
        self.steps_in_stage = 0
        self.grasp_rot = None

    def _move(self, target: np.ndarray, gripper: float, speed: float) -> np.ndarray:
        return servo_action(self.env, target, self.grasp_rot, gripper, speed, pos_gain=POS_GAIN)

    def _step(self) -> np.ndarray:
        env: TableCleaning = self.env
        spec = env.target_spec
        obj = env.body_pos(env.target_item.root_body)
        eef = env.eef_pos_world()
        bin_xy = env.bin_center(env._ep_meta["target_bin"])[:2]
        if self.grasp_rot is None:
            self.grasp_rot = self._grasp_rotation()
        name = self.stage_name

        if name == "approach":
            target = obj + [0.0, 0.0, spec.half_height + HOVER_CLEARANCE]
            if np.linalg.norm(target[:2] - eef[:2]) < 0.008 and abs(target[2] - eef[2]) < 0.02:
                self.advance()
            return self._move(target, GRIPPER_OPEN, FREE_SPEED)
        if name == "descend":
            target = np.array([obj[0], obj[1], max(obj[2], TABLE_TOP + GRASP_MIN_HEIGHT)])
            if np.linalg.norm(target[:2] - eef[:2]) < 0.005 and abs(target[2] - eef[2]) < 0.005:
                self.hold_pos = target
                self.advance()
            return self._move(target, GRIPPER_OPEN, NEAR_SPEED)
        if name == "grasp":
            opening = env.gripper_opening()
            settled = abs(opening - self.last_opening) < 0.005
            self.last_opening = opening
            if self.steps_in_stage >= GRASP_MIN_STEPS and settled:
                self.held_offset = eef - obj
                self.advance()
            return self._move(self.hold_pos, GRIPPER_CLOSE, NEAR_SPEED)
        holding = obj[2] > eef[2] - self.held_offset[2] - DROPPED_BELOW
        if name in ("lift", "transport", "lower") and not holding:
            self._restart()
            return self._move(eef + [0.0, 0.0, 0.02], GRIPPER_OPEN, NEAR_SPEED)
        if name == "lift":
            if eef[2] > CARRY_Z - 0.03:
                self.advance()
            return self._move(np.array([*self.hold_pos[:2], CARRY_Z]), GRIPPER_CLOSE, FREE_SPEED)
        carry_xy = bin_xy + self.held_offset[:2]  # puts the object, not the eef, over the bin centre
        if name == "transport":
            if np.linalg.norm(obj[:2] - bin_xy) < 0.012 and abs(eef[2] - CARRY_Z) < 0.02:
                self.advance()
            return self._move(np.array([*carry_xy, CARRY_Z]), GRIPPER_CLOSE, FREE_SPEED)
        if name == "lower":
            release_z = BIN_FLOOR_TOP + spec.half_height + RELEASE_GAP + self.held_offset[2]
            if eef[2] < release_z + 0.006:
                self.hold_pos = eef.copy()
                self.advance()
            return self._move(np.array([*carry_xy, release_z]), GRIPPER_CLOSE, NEAR_SPEED)
        if name == "release":
            if self.steps_in_stage >= RELEASE_STEPS:
                self.advance()
            return self._move(self.hold_pos, GRIPPER_OPEN, NEAR_SPEED)
        return self._move(np.array([*self.hold_pos[:2], RETREAT_Z]), GRIPPER_OPEN, NEAR_SPEED)

    @property
    def done(self) -> bool:
        return self.stage_name == "retreat" and self.env.eef_pos_world()[2] > RETREAT_Z - 0.02


register(TableCleaning, TableCleaningExpert)
