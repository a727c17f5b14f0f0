"""Cup-Upright (C.U.): a cup lies on its side; stand it upright on the green target and let go.

Scene: an orange open cup (an octagonal shell of box walls on a darker, denser base disk, so it
lies on a flat wall face instead of rolling) on the left of the table with its opening pointing
roughly toward +y, and a flat visual-only green pad on the right. The cup pose is MuJoCo state;
the pad is a fixture placed through `sim.model.body_pos` (kept in the recorded `model_file`).

Standing the cup up means turning the grasped cup by 90 deg about a horizontal axis. Near the
table the Panda can neither point its hand horizontally (the hand hits the table or joint 6
its limit) nor tilt it far, so the expert splits the swing: it grasps across the cup near the
rim with the hand leaning 30 deg toward the cup's base, lifts, and swings it up so that the
hand ends leaning 60 deg the other way; a turn about the vertical during the swing makes that
final pose the same for every cup yaw.
"""

from __future__ import annotations

import numpy as np

from pamae.common.features import GRIPPER_CLOSE, GRIPPER_OPEN
from pamae.tasks.base import PamaeTask
from pamae.tasks.demonstrator import POS_FULL_SCALE, ROT_FULL_SCALE, ScriptedExpert, rotation_error, yaw_down
from pamae.tasks.registry import register
from pamae.tasks.rewards import reaching
from pamae.tasks.sim import robosuite  # before any robosuite module: sets MUJOCO_GL and robosuite's macros

CompositeObject = robosuite.models.objects.CompositeObject
CylinderObject = robosuite.models.objects.CylinderObject
transforms = robosuite.utils.transform_utils

# ----- cup geometry (m) -----------------------------------------------------------------------
CUP_WALLS = 8  # octagonal shell: a flat face rests on the table, two flat faces meet the fingers
CUP_APOTHEM = 0.026  # centre to outer wall face: 5.2 cm across flats (the open gripper: 7.7 cm)
CUP_WALL_THICKNESS = 0.006
CUP_HEIGHT = 0.10
CUP_BASE_THICKNESS = 0.008
CUP_WALL_DENSITY = 600.0  # kg/m^3; the denser base keeps the centre of mass low when standing
CUP_BASE_DENSITY = 3000.0
CUP_FRICTION = (1.0, 0.01, 0.001)
CUP_RGBA = (0.95, 0.55, 0.1, 1.0)  # orange shell
CUP_BASE_RGBA = (0.45, 0.2, 0.05, 1.0)  # dark base: shows which end goes down
TARGET_RADIUS = 0.045
TARGET_HALF_THICKNESS = 0.0005
TARGET_RGBA = (0.1, 0.75, 0.2, 1.0)

# ----- randomization (world frame; table top at z = 0.8, robot base at x = -0.56) ---------------
CUP_X_RANGE = (-0.09, -0.01)  # centre of the lying cup (m)
CUP_Y_RANGE = (0.08, 0.16)
CUP_YAW_CENTER = np.pi / 2  # direction base -> opening of the lying cup: +y ...
CUP_YAW_RANGE = np.deg2rad(40.0)  # ... within +-40 deg
TARGET_X_RANGE = (-0.08, 0.0)  # centre of the target pad (m)
TARGET_Y_RANGE = (-0.16, -0.08)

# ----- success predicate -------------------------------------------------------------------------
UPRIGHT_MAX_TILT = np.deg2rad(10.0)  # cup axis within 10 deg of vertical
TARGET_MAX_DIST = 0.03  # centre of the cup's bottom within 3 cm (xy) of the target centre
REST_MAX_HEIGHT = 0.005  # bottom centre at most 5 mm above the table top: standing on it
REST_MAX_LIN_VEL = 0.02  # m/s: not sliding, falling or being carried
REST_MAX_ANG_VEL = 0.3  # rad/s: not tipping over
# and not held: no gripper geom touches the cup


class CupObject(CompositeObject):
    """Open cup along its body z axis: CUP_WALLS box walls and a base disk at -z."""

    def __init__(self, name: str) -> None:
        step = 2.0 * np.pi / CUP_WALLS
        wall_radius = CUP_APOTHEM - CUP_WALL_THICKNESS / 2
        wall_size = (CUP_WALL_THICKNESS / 2, CUP_APOTHEM * np.tan(step / 2), CUP_HEIGHT / 2)
        angles = [i * step for i in range(CUP_WALLS)]  # outward face normals; wall 0 along body x
        n = CUP_WALLS + 1
        super().__init__(
            name=name,
            total_size=(CUP_APOTHEM, CUP_APOTHEM, CUP_HEIGHT / 2),
            geom_types=["box"] * CUP_WALLS + ["cylinder"],
            geom_sizes=[wall_size] * CUP_WALLS + [(wall_radius, CUP_BASE_THICKNESS / 2)],
            geom_locations=[(wall_radius * np.cos(a), wall_radius * np.sin(a), 0.0) for a in angles]
            + [(0.0, 0.0, (CUP_BASE_THICKNESS - CUP_HEIGHT) / 2)],
            geom_quats=[(np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)) for a in angles] + [(1.0, 0.0, 0.0, 0.0)],
            geom_names=[f"wall{i}" for i in range(CUP_WALLS)] + ["base"],
            geom_rgbas=[CUP_RGBA] * CUP_WALLS + [CUP_BASE_RGBA],
            geom_frictions=[CUP_FRICTION] * n,
            geom_condims=[4] * n,
            density=[CUP_WALL_DENSITY] * CUP_WALLS + [CUP_BASE_DENSITY],
            solref=(0.01, 1.0),
            locations_relative_to_center=True,
            joints=[{"type": "free", "damping": "0.0005"}],
        )


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by `angle` about `axis` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k


def lying_quat(yaw: float) -> np.ndarray:
    """wxyz orientation of the cup on its side: axis horizontal at `yaw`, wall 0 facing up."""
    axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    mat = np.column_stack([up, np.cross(axis, up), axis])  # body x up, body z along the cup axis
    return transforms.convert_quat(transforms.mat2quat(mat), to="wxyz")


class CupUpright(PamaeTask):
    """Reorient a lying cup upright and leave it standing on the target pad."""

    task_id = "cup_upright"
    short_name = "C.U."
    default_horizon = 240  # ~1.4x the expert's longest episode (170 steps over seeds 0..99)

    def _build_objects(self) -> list:
        self.cup = CupObject("cup")
        self.target = CylinderObject(
            name="target",
            size=(TARGET_RADIUS, TARGET_HALF_THICKNESS),
            rgba=TARGET_RGBA,
            obj_type="visual",
            joints=None,
        )
        return [self.cup, self.target]

    @property
    def table_top(self) -> float:
        return float(self.table_offset[2])

    def _sample_episode(self, rng: np.random.Generator) -> dict:
        draw = self.draw_uniform
        return {
            "instruction": "stand the orange cup upright on the green target",
            "cup_xy": [float(draw(rng, *CUP_X_RANGE)), float(draw(rng, *CUP_Y_RANGE))],
            "cup_yaw": float(CUP_YAW_CENTER + draw(rng, -CUP_YAW_RANGE, CUP_YAW_RANGE)),
            "target_xy": [float(draw(rng, *TARGET_X_RANGE)), float(draw(rng, *TARGET_Y_RANGE))],
        }

    def _apply_episode(self, meta: dict, rng: np.random.Generator) -> None:
        x, y = meta["cup_xy"]
        pose = np.concatenate([[x, y, self.table_top + CUP_APOTHEM], lying_quat(meta["cup_yaw"])])
        self.sim.data.set_joint_qpos(self.cup.joints[0], pose)
        target_id = self.sim.model.body_name2id(self.target.root_body)
        self.sim.model.body_pos[target_id] = [*meta["target_xy"], self.table_top + TARGET_HALF_THICKNESS]

    # ----- facts read from the sim by the predicate and the expert ----------------------------
    def cup_axis(self) -> np.ndarray:
        """Unit vector from the cup's base toward its opening."""
        return self.body_mat(self.cup.root_body)[:, 2]

    def cup_bottom_pos(self) -> np.ndarray:
        """Centre of the cup's bottom face."""
        return self.body_pos(self.cup.root_body) - CUP_HEIGHT / 2 * self.cup_axis()

    def target_pos(self) -> np.ndarray:
        return self.body_pos(self.target.root_body)

    def cup_held(self) -> bool:
        """Any gripper geom touching the cup counts as held."""
        return bool(self.check_contact(self.robots[0].gripper["right"], self.cup))

    def cup_upright(self) -> bool:
        """The cup's axis within UPRIGHT_MAX_TILT of vertical (opening up)."""
        return bool(np.arccos(np.clip(self.cup_axis()[2], -1.0, 1.0)) <= UPRIGHT_MAX_TILT)

    def cup_on_target(self) -> bool:
        """The bottom's centre within TARGET_MAX_DIST (xy) of the pad and standing on the table."""
        bottom = self.cup_bottom_pos()
        on_target = np.linalg.norm(bottom[:2] - self.target_pos()[:2]) <= TARGET_MAX_DIST
        return bool(on_target and bottom[2] - self.table_top <= REST_MAX_HEIGHT)

    def cup_at_rest(self) -> bool:
        velocity = self.sim.data.get_joint_qvel(self.cup.joints[0])
        return bool(
            np.linalg.norm(velocity[:3]) <= REST_MAX_LIN_VEL
            and np.linalg.norm(velocity[3:]) <= REST_MAX_ANG_VEL
        )

    def _check_success(self) -> bool:
        return self.cup_upright() and self.cup_on_target() and self.cup_at_rest() and not self.cup_held()

    def reward_stages(self) -> list[float | None]:
        """Reach the cup, turn it upright while holding it, bring its base onto the pad, leave
        it there (released and at rest: success)."""
        held, upright = self.cup_held(), self.cup_upright()
        on_pad_spot = np.array([*self.target_pos()[:2], self.table_top])
        return [
            reaching(np.linalg.norm(self.eef_pos_world() - self.body_pos(self.cup.root_body))),
            self.cup_axis()[2] if held else None,
            reaching(np.linalg.norm(self.cup_bottom_pos() - on_pad_spot)) if upright else None,
            0.5 * (not held) + 0.5 * self.cup_at_rest() if upright and self.cup_on_target() else None,
        ]


# ----- expert ------------------------------------------------------------------------------------
GRASP_FROM_RIM = 0.016  # grasp near the rim: the leaning palm then passes above the lying cup
GRASP_HEIGHT = CUP_APOTHEM + 0.003  # tcp above the table at the grasp, just above the cup's axis
GRASP_LEAN = np.deg2rad(30.0)  # the hand leans toward the cup's base at the grasp ...
PLACE_LEAN_YAW = np.deg2rad(120.0)  # ... and after the 90 deg swing 60 deg toward this direction
# The fingers close along the eef x axis, put along the swing axis; of the two ways to do that,
# this one keeps joint 7 inside its range (the other runs it into its limit while approaching).
FINGER_YAW = np.pi
HOVER_HEIGHT = 0.07  # above the grasp point before descending
LIFT_HEIGHT = 0.15  # tcp above the table during the swing: the cup's base clears the table
PLACE_CLEARANCE = 0.015  # cup bottom above the table when arriving over the target
MAX_ROT_STEP = 0.45  # rad of orientation change commanded per step (the OSC turns ~0.055 rad/step)
ROT_GAIN = 2.0  # commanded rotation per rad of error below that cap


def pose_action(
    env: PamaeTask, target_pos: np.ndarray, target_rot: np.ndarray, gripper: float, max_speed: float = 1.0
) -> np.ndarray:
    """Delta action toward a pose, with bounded translation speed and rotation step."""
    dpos = (np.asarray(target_pos) - env.eef_pos_world()) / POS_FULL_SCALE
    norm = np.linalg.norm(dpos)
    if norm > max_speed:
        dpos *= max_speed / norm
    drot = ROT_GAIN * rotation_error(env.eef_mat_world(), target_rot)
    angle = np.linalg.norm(drot)
    if angle > MAX_ROT_STEP:
        drot *= MAX_ROT_STEP / angle
    return np.concatenate([dpos, drot / ROT_FULL_SCALE, [gripper]])


def rot_distance(current: np.ndarray, target: np.ndarray) -> float:
    return float(np.linalg.norm(rotation_error(current, target)))


class CupUprightExpert(ScriptedExpert):
    """Grasp across the lying cup, lift, swing it upright, lower it onto the target, let go."""

    stages = ("approach", "descend", "grasp", "lift", "rotate", "transport", "lower", "release", "retreat")
    # coarse phase of each stage (0 pre-contact, 1 contact, 2 post-contact; a release that is
    # followed by another grasp starts a new segment), for the labeler-agreement report
    stage_phases = (0, 0, 1, 2, 2, 2, 2, 2, 2)

    def reset(self) -> None:
        super().reset()
        self.grasp_pos = np.zeros(3)
        self.grasp_rot = np.eye(3)
        self.upright_rot = np.eye(3)
        self.lift_pos = np.zeros(3)
        self.release_pos = np.zeros(3)

    def plan_grasp(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grasp point, grasp rotation and upright rotation for the cup as it lies now."""
        env: CupUpright = self.env
        axis = env.cup_axis()
        flat = np.array([axis[0], axis[1], 0.0]) / np.linalg.norm(axis[:2])
        cup_yaw = float(np.arctan2(flat[1], flat[0]))
        point = env.body_pos(env.cup.root_body) + (CUP_HEIGHT / 2 - GRASP_FROM_RIM) * flat
        point[2] = env.table_top + GRASP_HEIGHT
        swing_axis = np.cross(flat, [0.0, 0.0, 1.0])  # +90 deg about it takes the cup axis to +z
        top_down = yaw_down(float(np.arctan2(swing_axis[1], swing_axis[0])) + FINGER_YAW)
        grasp = axis_angle_matrix(swing_axis, -GRASP_LEAN) @ top_down
        # the swing may end with any turn about the vertical: turn to the common place pose
        twist = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), PLACE_LEAN_YAW - cup_yaw)
        upright = twist @ axis_angle_matrix(swing_axis, np.pi / 2) @ grasp
        return point, grasp, upright

    @property
    def done(self) -> bool:
        return self.stage_name == "retreat" and self.steps_in_stage >= 10

    def _step(self) -> np.ndarray:
        env: CupUpright = self.env
        tcp = env.eef_pos_world()
        name = self.stage_name
        if name == "approach":
            self.grasp_pos, self.grasp_rot, self.upright_rot = self.plan_grasp()
            goal = self.grasp_pos + [0.0, 0.0, HOVER_HEIGHT]
            aligned = np.linalg.norm((goal - tcp)[:2]) < 0.003 and abs(goal[2] - tcp[2]) < 0.01
            if aligned and rot_distance(env.eef_mat_world(), self.grasp_rot) < 0.04:
                self.advance()
            return pose_action(env, goal, self.grasp_rot, GRIPPER_OPEN)
        if name == "descend":
            self.grasp_pos, self.grasp_rot, self.upright_rot = self.plan_grasp()
            if np.linalg.norm(self.grasp_pos - tcp) < 0.004 or self.steps_in_stage >= 40:
                self.advance()
            return pose_action(env, self.grasp_pos, self.grasp_rot, GRIPPER_OPEN, max_speed=0.6)
        if name == "grasp":
            if self.steps_in_stage >= 8:
                self.lift_pos = np.array([tcp[0], tcp[1], env.table_top + LIFT_HEIGHT])
                self.advance()
            return pose_action(env, self.grasp_pos, self.grasp_rot, GRIPPER_CLOSE)
        if name == "lift":
            if abs(self.lift_pos[2] - tcp[2]) < 0.01:
                self.advance()
            return pose_action(env, self.lift_pos, self.grasp_rot, GRIPPER_CLOSE, max_speed=0.7)
        if name == "rotate":
            if rot_distance(env.eef_mat_world(), self.upright_rot) < 0.05:
                self.advance()
            return pose_action(env, self.lift_pos, self.upright_rot, GRIPPER_CLOSE)
        bottom = env.cup_bottom_pos()
        shift = np.r_[env.target_pos()[:2] - bottom[:2], 0.0]  # moves the cup over the target centre
        if name == "transport":
            goal = tcp + shift + [0.0, 0.0, env.table_top + PLACE_CLEARANCE - bottom[2]]
            if np.linalg.norm(goal - tcp) < 0.006:
                self.advance()
            return pose_action(env, goal, self.upright_rot, GRIPPER_CLOSE)
        if name == "lower":  # aim 3 mm into the table: stop on contact
            goal = tcp + shift + [0.0, 0.0, env.table_top - 0.003 - bottom[2]]
            if bottom[2] - env.table_top < 0.002 or self.steps_in_stage >= 40:
                self.release_pos = tcp
                self.advance()
            return pose_action(env, goal, self.upright_rot, GRIPPER_CLOSE, max_speed=0.3)
        if name == "release":
            if env.gripper_opening() > 0.95 or self.steps_in_stage >= 15:
                self.advance()
            return pose_action(env, self.release_pos, self.upright_rot, GRIPPER_OPEN)
        # retreat: back out along the fingers and up, clear of the standing cup
        goal = self.release_pos - 0.08 * self.upright_rot[:, 2] + [0.0, 0.0, 0.04]
        return pose_action(env, goal, self.upright_rot, GRIPPER_OPEN, max_speed=0.5)


register(CupUpright, CupUprightExpert)
