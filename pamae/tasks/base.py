"""What every PAMAE task shares: the robot, the table, seeding, replayable resets, rendering.

A task subclasses `PamaeTask` and fills in four hooks:

- `_build_objects()` returns the MuJoCo objects/fixtures (called once per model load);
- `_sample_episode(rng)` draws the per-episode choices that are not part of the MuJoCo state
  (which object is the target, fixture placements, the instruction) and returns them as a
  JSON-able dict, kept as robosuite's `ep_meta`;
- `_apply_episode(meta, rng)` puts the scene in that episode's initial state (object poses,
  fixture `body_pos`, joint angles);
- `_check_success()`.

Randomization: every continuous range a task draws from goes through `draw_uniform`, which
shrinks it about its midpoint by the env's `randomization` factor (1 = the full task; scales
set it in config as `data.randomization`); discrete choices (which object, which bin) stay.

Seeds: `reset_episode(seed)` reseeds the env's generator *in place* (placement samplers hold a
reference to it) and resets, so an episode is a pure function of its seed. Replays go through
`reset_from_xml_string`, which sets `deterministic_reset`; then nothing is re-drawn and the
recorded `ep_meta` (set with `set_ep_meta` beforehand) is kept.

robosuite conventions (docs/tasks.md): the constructor takes robosuite's arguments (a caller's
value wins over our defaults); `reward()` is what `step` returns: 1 on success, or with
`reward_shaping` a staged progress in [0, 1) from the task's `reward_stages()`, times
`reward_scale`; with `use_object_obs` the objects' poses and the task's `task_observations()`
are robosuite "object" observables, so `robosuite.wrappers.GymWrapper` (or
`pamae.tasks.gym_wrapper.GymWrapper`, whose `reset(seed=s)` is `reset_episode(s)`) wraps a task.
Neither reward nor observables touch the physics.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections import OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, ClassVar

import numpy as np

from pamae.common.features import ACTION_DIM, ENV_STATE_DIM, finger_opening
from pamae.tasks.cameras import TaskCameras
from pamae.tasks.lean_control import LeanControl
from pamae.tasks.rewards import StagedReward
from pamae.tasks.sim import panda_osc_config  # first: robosuite's settings must precede its import

# isort: split
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.observables import Observable, sensor

CAMERAS = ("agentview", "robot0_eye_in_hand")
# robosuite's geom groups: 0 collision (not drawn), 1 visual (drawn); the offscreen renderer
# also draws group 2 and skips group 3
COLLISION_GROUP, VISUAL_GROUP, SHOWN_GROUP, HIDDEN_GROUP = 0, 1, 2, 3
# geometry the software rasterizer draws for almost no pixel (benchmarks/render_levers.py: 1.7-2.2x
# less CPU per frame pair on Shelf-Insert): MuJoCo's defaults are 28 slices, 16 stacks and a
# 0.125 m floor grid; the skybox is removed outright (no camera sees the sky)
PRIMITIVE_SLICES, PRIMITIVE_STACKS = 12, 6
FLOOR_GRID_SPACING = 0.5  # metres between the floor plane's rendering subdivisions


@contextmanager
def mujoco_default_geometry() -> Iterator[None]:
    """Envs built inside draw MuJoCo's default geometry, as the stores before 2026-12-22 were
    drawn (`PamaeTask.cheap_geometry` off): for benchmarks that time the way before."""
    saved = PamaeTask.cheap_geometry
    PamaeTask.cheap_geometry = False
    try:
        yield
    finally:
        PamaeTask.cheap_geometry = saved


def coarse_geometry(root: ET.Element) -> None:
    """Drop the geometry that buys almost no pixel (docs/rendering.md): the skybox, the floor's
    fine grid, the built-in primitives' fine tessellation. Physics is untouched."""
    quality = root.find("visual/quality")
    quality.set("numslices", str(PRIMITIVE_SLICES))
    quality.set("numstacks", str(PRIMITIVE_STACKS))
    for asset in root.iter("asset"):
        for texture in asset.findall("texture"):
            if texture.get("type") == "skybox":
                asset.remove(texture)
    for geom in root.iter("geom"):
        if geom.get("type") == "plane" and geom.get("size"):
            sizes = geom.get("size").split()
            geom.set("size", " ".join([*sizes[:2], str(FLOOR_GRID_SPACING)]))


class PamaeTask(TaskCameras, StagedReward, ManipulationEnv):
    """Base class of the five multi-stage tasks (one Panda, OSC_POSE delta, 20 Hz)."""

    # False draws MuJoCo's default geometry (before 2026-12-22's stores): for benchmarks only
    cheap_geometry: ClassVar[bool] = True

    task_id: ClassVar[str] = ""
    short_name: ClassVar[str] = ""
    default_horizon: ClassVar[int] = 400
    table_full_size: ClassVar[tuple[float, float, float]] = (0.8, 0.8, 0.05)
    table_offset: ClassVar[tuple[float, float, float]] = (0.0, 0.0, 0.8)

    def __init__(
        self,
        robots: str = "Panda",
        controller_configs: dict | None = None,
        camera_names: str | tuple[str, ...] | list[str] = CAMERAS,
        camera_size: int = 84,
        camera_heights: int | list[int] | None = None,
        camera_widths: int | list[int] | None = None,
        use_camera_obs: bool = False,
        use_object_obs: bool = True,
        reward_scale: float | None = 1.0,
        reward_shaping: bool = False,
        has_renderer: bool = False,
        has_offscreen_renderer: bool | None = None,
        renderer: str | None = None,
        horizon: int | None = None,
        ignore_done: bool = True,
        hard_reset: bool = False,
        seed: int = 0,
        randomization: float = 1.0,
        observations: bool = True,
        **kwargs: Any,
    ) -> None:
        """robosuite's constructor arguments, with this project's defaults.

        Every argument of robosuite's `ManipulationEnv` is accepted (the rest go through
        `kwargs`); a value the caller passes always wins. Our own defaults differ from
        robosuite's: both cameras, square images of `camera_size` px (`camera_heights` /
        `camera_widths` win over it), no camera observations, an offscreen renderer only when
        camera observations need it, no on-screen viewer, `ignore_done=True`,
        `hard_reset=False`, seed 0. `has_renderer=True` opens MuJoCo's own viewer
        (robosuite's "mjviewer" renderer unless `renderer` says otherwise; it needs a display).

        Our own arguments: `camera_size`, `randomization` (see the module doc) and
        `observations=False`, which skips robosuite's observables for callers that read the
        sim themselves (a GymWrapper needs them). `reward_scale` and `reward_shaping` are
        robosuite's reward arguments (`reward`).
        """
        if not 0.0 < float(randomization) <= 1.0:
            raise ValueError(f"{type(self).__name__}: randomization must be in (0, 1], got {randomization}")
        if use_camera_obs and not observations:
            raise ValueError(f"{type(self).__name__}: use_camera_obs=True needs observations=True")
        # False: reset() and step() return an empty observation dict and robosuite's observable
        # sampling (every physics substep) is skipped; for callers that read the state directly
        self.observations = bool(observations)
        self.randomization = float(randomization)
        self.use_object_obs = bool(use_object_obs)
        self.reward_scale = reward_scale
        self.reward_shaping = bool(reward_shaping)
        self._known_success: bool | None = None
        self._lean: LeanControl | None = None
        self._renderer_owner: PamaeTask | None = None
        self._episode_rng_seed = seed
        if isinstance(camera_names, str):
            camera_names = [camera_names]
        if has_offscreen_renderer is None:
            has_offscreen_renderer = use_camera_obs
        if renderer is None:  # "mujoco" opens no window; "mjviewer" is MuJoCo's own viewer
            renderer = "mjviewer" if has_renderer else "mujoco"
        super().__init__(
            robots=robots,
            controller_configs=controller_configs or panda_osc_config(),
            camera_names=list(camera_names),
            camera_heights=camera_size if camera_heights is None else camera_heights,
            camera_widths=camera_size if camera_widths is None else camera_widths,
            use_camera_obs=use_camera_obs,
            has_renderer=has_renderer,
            has_offscreen_renderer=has_offscreen_renderer,
            horizon=horizon or self.default_horizon,
            ignore_done=ignore_done,
            hard_reset=hard_reset,
            renderer=renderer,
            seed=seed,
            **kwargs,
        )
        if self.action_dim != ACTION_DIM:
            raise RuntimeError(
                f"{type(self).__name__}: expected a {ACTION_DIM}-D action, got {self.action_dim}"
            )
        substeps = self.control_timestep / self.model_timestep
        if abs(substeps - round(substeps)) > 1e-9:  # robosuite would silently run int(substeps)
            raise ValueError(
                f"{type(self).__name__}: physics step {self.model_timestep} s does not divide the "
                f"control step {self.control_timestep} s (pamae.tasks.sim.SIMULATION_TIMESTEP)"
            )

    @property
    def camera_size(self) -> int | None:
        """The side of every camera's square image, or None when the cameras' sizes differ."""
        sizes = set(self.camera_heights) | set(self.camera_widths)
        return int(sizes.pop()) if len(sizes) == 1 else None

    # ----- hooks for subclasses -------------------------------------------------------------
    def _build_objects(self) -> list:
        """MuJoCo objects (robosuite MujocoObject) placed on the table."""
        raise NotImplementedError

    def _sample_episode(self, rng: np.random.Generator) -> dict:
        """Per-episode choices outside the MuJoCo state; must include "instruction"."""
        raise NotImplementedError

    def _apply_episode(self, meta: dict, rng: np.random.Generator) -> None:
        """Set the initial scene of the episode described by `meta`."""
        raise NotImplementedError

    def _check_success(self) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    def stage_hint(self) -> dict:
        """Extra per-step facts that a task wants logged (optional)."""
        return {}

    def draw_uniform(self, rng: np.random.Generator, low: float, high: float, size: int | None = None) -> Any:
        """Uniform draw from [low, high] shrunk about its midpoint by `randomization`.

        One draw per call at any factor, so a seed keeps the same sequence of choices; a
        smaller factor makes the scenes of a scale closer to each other (an easier task).
        """
        middle, half = (low + high) / 2.0, (high - low) / 2.0 * self.randomization
        return rng.uniform(middle - half, middle + half, size)

    # ----- robosuite plumbing ---------------------------------------------------------------
    def _load_model(self) -> None:
        super()._load_model()
        robot_model = self.robots[0].robot_model
        robot_model.set_base_xpos(robot_model.base_xpos_offset["table"](self.table_full_size[0]))
        arena = TableArena(table_full_size=self.table_full_size, table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        self.objects = self._build_objects()
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot.robot_model for robot in self.robots],
            mujoco_objects=self.objects,
        )

    def _reset_internal(self) -> None:
        super()._reset_internal()
        self._lean = None  # robosuite builds new controllers at every reset
        if not self.deterministic_reset:
            self._ep_meta = self._sample_episode(self.rng)
            if "instruction" not in self._ep_meta:
                raise KeyError(f"{type(self).__name__}._sample_episode must set 'instruction'")
            json.dumps(self._ep_meta)  # fail early if the meta cannot be stored
            self._apply_episode(self._ep_meta, self.rng)
        self.sim.forward()

    def _pre_action(self, action, policy_step: bool = False) -> None:
        """The arm and gripper commands of one physics substep, through `LeanControl`.

        The same control law as robosuite's `robot.control` (bitwise), at about a quarter of
        the cost of an env step. Not kept: the robot's history buffers (`recent_qpos`,
        `recent_ee_*`, ...) that only robosuite's energy/force-integral properties read; no
        observable or reward of these tasks uses them. A controller configuration that
        `LeanControl` does not cover runs robosuite's own path.
        """
        if self._lean is None:
            if not LeanControl.supports(self):
                super()._pre_action(action, policy_step)
                return
            self._lean = LeanControl(self)
        if policy_step:
            if len(action) != ACTION_DIM:
                raise ValueError(
                    f"{type(self).__name__}: expected a {ACTION_DIM}-D action, got {len(action)}"
                )
            self._lean.set_goal(action)
        self._lean.apply(new_goal=policy_step)

    def _update_observables(self, force: bool = False) -> None:
        if self.observations:
            super()._update_observables(force)

    def _get_observations(self, force_update: bool = False) -> OrderedDict:
        if not self.observations:
            return OrderedDict()
        return super()._get_observations(force_update)

    def _post_action(self, action) -> tuple[float, bool, dict]:
        """Reward (`reward`), done and info of a step; the success predicate runs once, and
        info["success"] carries it, so a rollout loop need not evaluate it again."""
        success = bool(self._check_success())
        self._known_success = success  # reward() reads it instead of running the predicate again
        try:
            reward = self.reward(action)
        finally:
            self._known_success = None
        self.done = (self.timestep >= self.horizon) and not self.ignore_done
        return reward, self.done, {"success": success}

    def _setup_observables(self) -> OrderedDict:
        """robosuite's robot (and camera) observables, and with `use_object_obs` the scene's
        ("object" modality, so a GymWrapper's default keys include it): each object's world
        position and xyzw quaternion (robosuite's order), then the task's `task_observations`."""
        observables = super()._setup_observables()
        if not self.use_object_obs:
            return observables
        sensors = {}
        for obj in self.objects:
            sensors[f"{obj.name}_pos"] = lambda body=obj.root_body: self.body_pos(body)
            sensors[f"{obj.name}_quat"] = lambda body=obj.root_body: self.body_quat(body)[[1, 2, 3, 0]]
        for name, value in self.task_observations().items():
            sensors[name] = value
        for name, value in sensors.items():
            read = sensor(modality="object")(lambda obs_cache, value=value: np.atleast_1d(value()))
            read.__name__ = name
            observables[name] = Observable(name=name, sensor=read, sampling_rate=self.control_freq)
        return observables

    def edit_model_xml(self, xml_str: str) -> str:
        """Cheap software rendering (docs/rendering.md): no MSAA, small shadow maps, no reflections,
        a tight buffer, and no geometry that buys no pixel: no skybox (no camera sees the sky), a
        coarse floor grid, coarser spheres and cylinders. Idempotent: a stored episode's XML,
        edited once at collection, is edited again when it is restored."""
        xml_str = super().edit_model_xml(xml_str)
        root = ET.fromstring(xml_str)
        visual = root.find("visual")
        if visual is None:
            visual = ET.SubElement(root, "visual")
        quality = visual.find("quality")
        if quality is None:
            quality = ET.SubElement(visual, "quality")
        quality.set("offsamples", "0")
        quality.set("shadowsize", "1024")
        if self.cheap_geometry:
            coarse_geometry(root)
        global_ = visual.find("global")
        if global_ is None:
            global_ = ET.SubElement(visual, "global")
        # robosuite sets the image sizes before it loads the model; the buffer holds the largest
        size = str(max(*self.camera_heights, *self.camera_widths, 64))
        global_.set("offwidth", size)
        global_.set("offheight", size)
        for material in root.iter("material"):
            material.set("reflectance", "0")
        return ET.tostring(root, encoding="unicode")

    def _setup_references(self) -> None:
        super()._setup_references()
        self._finger_qpos_idx = list(self.robots[0]._ref_gripper_joint_pos_indexes["right"])
        self._draw_robot_with_collision_meshes()

    def _draw_robot_with_collision_meshes(self) -> None:
        """Cameras see the robot's simple collision shapes instead of its detailed visual meshes.

        Software rendering is geometry-bound: the Panda's visual meshes (with gripper and mount)
        hold ~90% of the scene's triangles, and swapping them makes a camera pair about 4x
        faster (84 px, llvmpipe) while objects and fixtures look the same. Only geom groups
        change, never contacts; collection, rendering and evaluation all build the env through
        this class, so training and rollout images match.
        """
        model = self.sim.model
        robot_root = model.body_rootid[model.body_name2id(self.robots[0].robot_model.root_body)]
        on_robot = model.body_rootid[model.geom_bodyid] == robot_root
        visual = on_robot & (model.geom_group == VISUAL_GROUP)
        collision = on_robot & (model.geom_group == COLLISION_GROUP)
        model.geom_group[visual] = HIDDEN_GROUP
        model.geom_group[collision] = SHOWN_GROUP

    # ----- public API used by experts, collection and evaluation ---------------------------
    def reset_episode(self, seed: int) -> dict:
        """Reset to the initial state of episode `seed` (a pure function of the seed)."""
        fresh = np.random.default_rng(int(seed))
        self.rng.bit_generator.state = fresh.bit_generator.state
        self._episode_rng_seed = int(seed)
        return self.reset()

    @property
    def instruction(self) -> str:
        return str(self._ep_meta["instruction"])

    def gripper_opening(self) -> float:
        """g_t from the finger joints (`pamae.common.features.finger_opening`)."""
        return finger_opening(*self.sim.data.qpos[self._finger_qpos_idx])

    def eef_pos_world(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.robots[0].eef_site_id["right"]])

    def eef_mat_world(self) -> np.ndarray:
        return np.array(self.sim.data.site_xmat[self.robots[0].eef_site_id["right"]]).reshape(3, 3)

    def robot_state(self) -> np.ndarray:
        """Proprioceptive state s_t: eef pos (3), eef rotation (6), finger qpos (2).

        The rotation is the first two columns of the eef rotation matrix, which is continuous
        in the pose. A quaternion is not: q and -q are the same hand, and with the hand
        pointing down its sign flipped between neighbouring frames in about 6% of the
        Drawer-Cycle demo frames, a jump of two units in a state the policies read.
        """
        rotation = self.eef_mat_world()[:, :2].T.ravel()  # column 0, then column 1
        fingers = self.sim.data.qpos[self._finger_qpos_idx]
        return np.concatenate([self.eef_pos_world(), rotation, fingers]).astype(np.float32)

    def is_grasping(self, obj) -> bool:
        return bool(self._check_grasp(gripper=self.robots[0].gripper, object_geoms=obj))

    def body_pos(self, name: str) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[self.sim.model.body_name2id(name)])

    def body_quat(self, name: str) -> np.ndarray:
        """World orientation of a body as a wxyz quaternion (MuJoCo order)."""
        return np.array(self.sim.data.body_xquat[self.sim.model.body_name2id(name)])

    def body_mat(self, name: str) -> np.ndarray:
        return np.array(self.sim.data.body_xmat[self.sim.model.body_name2id(name)]).reshape(3, 3)

    def task_observations(self) -> dict[str, Callable[[], Any]]:
        """Task facts beyond the objects' poses for the "object" observables (name -> reader)."""
        return {}

    def grounding_target(self) -> np.ndarray:
        """(GROUNDING_DIM,) float32: the world position of the object the instruction is about,
        then of the place it goes; the label of the grounding auxiliary objective (a study:
        docs/protocol.md, "Teaching the binding"). Here: the first object's position, twice;
        a task whose instruction names one of several objects says which."""
        pos = self.body_pos(self.objects[0].root_body)
        return np.concatenate([pos, pos]).astype(np.float32)

    def pointing_targets(self) -> dict[str, np.ndarray]:
        """Name -> world position of each thing this task's instructions can name, in a fixed
        order: the labels of the pointing objective (pi0_pointing, a study: docs/protocol.md,
        "Teaching the binding"). None here; a task whose instruction picks among objects lists them."""
        return {}

    def environment_state(self) -> np.ndarray:
        """The privileged object state, zero-padded to ENV_STATE_DIM (float32): what the "object"
        observables hold (each object's world position and xyzw quaternion, then the task's
        `task_observations`), read from the sim directly. Only diagnostic variants see it."""
        parts = []
        for obj in self.objects:
            parts += [self.body_pos(obj.root_body), self.body_quat(obj.root_body)[[1, 2, 3, 0]]]
        parts += [np.atleast_1d(read()).astype(np.float64) for read in self.task_observations().values()]
        values = np.concatenate(parts) if parts else np.zeros(0)
        if len(values) > ENV_STATE_DIM:
            raise ValueError(
                f"{type(self).__name__}: {len(values)} object-state numbers exceed "
                f"ENV_STATE_DIM = {ENV_STATE_DIM}"
            )
        out = np.zeros(ENV_STATE_DIM, dtype=np.float32)
        out[: len(values)] = values
        return out
