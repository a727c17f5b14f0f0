"""The shared camera renderer draws bitwise what robosuite's `sim.render` draws, on every task.

`render_cameras` (pamae.tasks.camera_renderer) skips geoms that cannot reach a pixel and keeps
one render context for every env and episode; `robosuite_camera_images` is the path it replaced
(one `sim.render` per camera through the env's own offscreen context), kept as the reference.
"""

import mujoco
import numpy as np
import pytest

from pamae.tasks import TASK_IDS, make_env
from pamae.tasks.camera_renderer import SceneBounds, SceneLayout, ViewVolume, scene_signature, skip_unseen
from pamae.tasks.rollout import restore_scene

SIZE = 84  # the images the cpu scale trains on


def assert_same_images(env) -> None:
    ours, theirs = env.render_cameras(), env.robosuite_camera_images()
    assert ours.keys() == theirs.keys() == {"agentview", "robot0_eye_in_hand"}
    for camera in theirs:
        assert ours[camera].shape == (SIZE, SIZE, 3) and ours[camera].dtype == np.uint8
        np.testing.assert_array_equal(ours[camera], theirs[camera], err_msg=camera)


@pytest.mark.parametrize("task", TASK_IDS)
def test_images_are_bitwise_robosuites_on_every_task(task):
    env = make_env(task, has_offscreen_renderer=True, camera_size=SIZE, observations=False)
    rng = np.random.default_rng(0)
    renderer = env.camera_renderer()
    skipped = 0
    for seed in (3,):
        env.reset_episode(seed)
        for _ in range(3):  # the arm, the gripper and what it pushes move between checks
            assert_same_images(env)
            skipped += sum(renderer.skipped.values())
            for _ in range(4):
                env.step(rng.uniform(-1, 1, 7))
    assert skipped > 0  # the comparison covers skipped geoms, not only a full scene
    env.close()


def test_one_context_serves_the_episodes_and_envs_of_a_task():
    task = "drawer_cycle"
    env = make_env(task, has_offscreen_renderer=True, camera_size=SIZE, observations=False)
    other = make_env(task, has_offscreen_renderer=True, camera_size=SIZE, observations=False)
    renderer = env.camera_renderer()
    assert other.camera_renderer() is renderer
    env.reset_episode(5)
    other.reset_episode(6)  # another scene: each env's own model and data are drawn
    assert_same_images(env)
    built = renderer.contexts_built
    assert_same_images(other)
    meta, xml = other.get_ep_meta(), other.sim.model.get_xml()
    restore_scene(env, meta, xml)  # a new sim, as `pamae render` makes per episode
    assert_same_images(env)
    assert renderer.contexts_built == built  # same meshes and textures: no new render context
    env.close()
    other.close()


def test_a_model_with_other_assets_gets_its_own_context():
    first = make_env("lid_open", camera_size=SIZE, observations=False)
    second = make_env("cup_upright", has_offscreen_renderer=True, camera_size=SIZE, observations=False)
    renderer = first.camera_renderer()
    assert second.camera_renderer() is renderer  # same cameras and groups: one renderer
    first.reset_episode(1)
    second.reset_episode(1)
    first.render_cameras()
    built = renderer.contexts_built
    assert_same_images(second)
    assert renderer.contexts_built == built + 1
    first.close()
    second.close()


XML = """<mujoco><visual><global offwidth="32" offheight="32"/></visual><worldbody>
<light pos="0 0 3" dir="0 0 -1" castshadow="{shadow}"/>
<camera name="eye" pos="0 0 0" fovy="90"/>
<geom name="seen" type="sphere" size="0.1" pos="0 0 -1"/>
<geom name="beside" type="sphere" size="0.5" pos="2 0 -1"/>
</worldbody></mujoco>"""


def scene_of(shadow: str) -> tuple[mujoco.MjModel, mujoco.MjData, mujoco.MjvScene]:
    model = mujoco.MjModel.from_xml_string(XML.format(shadow=shadow))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    scene = mujoco.MjvScene(model, maxgeom=10)
    camera = mujoco.MjvCamera()
    camera.type, camera.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, 0
    option = mujoco.MjvOption()
    mujoco.mjv_updateScene(model, data, option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
    return model, data, scene


def test_view_volume_misses_only_spheres_wholly_outside():
    """fovy 90 on a square image: the right plane is x = z in camera coordinates (x right, z the
    depth), so a sphere at x = 2, z = 1 is sqrt(2)/2 = 0.707 beyond it."""
    _, _, scene = scene_of("false")
    volume = ViewVolume(scene, 32, 32)
    centers = np.array([[2.0, 0, -1], [2.0, 0, -1], [0, 0, -1], [0, 0, 1]])
    misses = volume.misses(centers, np.array([0.70, 0.72, 0.1, 0.5]))
    assert misses.tolist() == [True, False, False, True]  # the last is behind the camera


def test_nothing_is_skipped_where_a_shadow_could_show_it():
    for shadow, skipped in (("false", 1), ("true", 0)):
        model, data, scene = scene_of(shadow)
        bounds = SceneBounds(model)
        layout = SceneLayout(scene, bounds, scene_signature(model, scene))
        assert skip_unseen(scene, data, ViewVolume(scene, 32, 32), layout) == skipped
        names = [mujoco.mj_id2name(model, g.objtype, g.objid) for g in scene.geoms[: scene.ngeom]]
        types = dict(zip(names, [g.type for g in scene.geoms[: scene.ngeom]], strict=True))
        assert types["seen"] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert (types["beside"] == mujoco.mjtGeom.mjGEOM_NONE) == bool(skipped)
