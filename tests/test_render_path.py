"""The shared camera renderer draws bitwise what robosuite's `sim.render` draws, on every task.

`render_cameras` (pamae.tasks.camera_renderer) skips geoms that cannot reach a pixel and keeps
one render context for every env and episode; `robosuite_camera_images` is the path it replaced
(one `sim.render` per camera through the env's own offscreen context), kept as the reference.
"""

import gc
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from pamae.tasks import TASK_IDS, make_env
from pamae.tasks.camera_renderer import (
    SceneBounds,
    SceneLayout,
    ViewVolume,
    render_assets,
    same_render_assets,
    scene_signature,
    skip_unseen,
)
from pamae.tasks.rollout import restore_scene

SIZE = 84  # the images the cpu scale trains on


def assert_same_images(env) -> None:
    ours, theirs = env.render_cameras(), env.robosuite_camera_images()
    assert ours.keys() == theirs.keys() == {"agentview", "robot0_eye_in_hand"}
    for camera in theirs:
        assert ours[camera].shape == (SIZE, SIZE, 3) and ours[camera].dtype == np.uint8
        np.testing.assert_array_equal(ours[camera], theirs[camera], err_msg=camera)


@pytest.mark.parametrize("task", TASK_IDS)
def test_images_are_bitwise_robosuites_on_every_task_and_in_a_batch(task):
    """Two envs in other episodes take turns, as a batch of lockstep trials in evaluation does:
    each env's images are robosuite's of its own state, whatever the other drew before."""
    env = make_env(task, has_offscreen_renderer=True, camera_size=SIZE, observations=False)
    other = make_env(task, camera_size=SIZE, observations=False)
    other.borrow_renderer(env)  # robosuite's reference for `other`, without a second context
    rng = np.random.default_rng(0)
    renderer = env.camera_renderer()
    skipped = 0
    env.reset_episode(3)
    other.reset_episode(4)
    for _ in range(3):  # the arm, the gripper and what it pushes move between checks
        for each in (env, other):
            assert_same_images(each)
            skipped += sum(renderer.skipped.values())
            for _ in range(4):
                each.step(rng.uniform(-1, 1, 7))
    assert skipped > 0  # the comparison covers skipped geoms, not only a full scene
    env.close()
    other.close()


def test_a_freed_robosuite_renderer_leaves_the_shared_renderers_images_alone():
    """robosuite frees its render context in whatever GL context is current, and GL object
    names are per context: freed while the shared renderer's context was current, it deleted
    that context's framebuffer, meshes and textures (same names), and every image after was
    garbage (the cause of the batch-dependent evaluation, docs/rendering.md). pamae.tasks.sim
    makes robosuite free in its own context."""
    task = "shelf_insert"
    ours = make_env(task, camera_size=SIZE, observations=False)  # no robosuite renderer
    ours.reset_episode(3)
    before = ours.render_cameras()  # leaves the shared context current
    doomed = make_env(task, has_offscreen_renderer=True, camera_size=SIZE, observations=False)
    doomed.robosuite_camera_images()
    ours.render_cameras()  # the shared context current again
    doomed.close()  # robosuite's MjSim.free: the render context's __del__, then a collection
    del doomed
    gc.collect()
    after = ours.render_cameras()
    for camera in before:
        np.testing.assert_array_equal(after[camera], before[camera], err_msg=camera)
    ours.close()


IMPORTED_MUJOCO_FIRST = """
import mujoco  # binds mujoco.GLContext before pamae.tasks.sim sets MUJOCO_GL
import numpy as np
from pamae.tasks import make_env
env = make_env("shelf_insert", has_offscreen_renderer=True, camera_size=32, observations=False)
env.reset_episode(3)
ours, theirs = env.render_cameras(), env.robosuite_camera_images()
print(type(env.camera_renderer()._gl).__module__, all(np.array_equal(ours[k], theirs[k]) for k in ours))
"""


def test_the_shared_renderer_has_its_own_context_when_mujoco_was_imported_first():
    """A process that imports mujoco before pamae (as this module does) without MUJOCO_GL in its
    environment: the shared renderer still makes an EGL context of its own, and robosuite's
    images, drawn in robosuite's context, stay what the shared renderer draws."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    result = subprocess.run(
        [sys.executable, "-c", IMPORTED_MUJOCO_FIRST], env=env, capture_output=True, text=True, check=True
    )
    assert result.stdout.split() == ["mujoco.egl", "True"]


def test_a_borrowed_renderer_draws_what_an_own_renderer_draws():
    own = make_env("shelf_insert", has_offscreen_renderer=True, camera_size=32, observations=False)
    owner = make_env("shelf_insert", has_offscreen_renderer=True, camera_size=32, observations=False)
    borrower = make_env("shelf_insert", has_offscreen_renderer=False, camera_size=32, observations=False)
    borrower.borrow_renderer(owner)
    owner.reset_episode(1)  # another scene: only the borrower's model and data may be drawn
    for env in (own, borrower):
        env.reset_episode(7)
        env.step(np.full(7, 0.5))
    mine, borrowed = own.robosuite_camera_images(), borrower.robosuite_camera_images()
    assert mine.keys() == borrowed.keys() == {"agentview", "robot0_eye_in_hand"}
    for camera in mine:
        np.testing.assert_array_equal(borrowed[camera], mine[camera])
    with pytest.raises(ValueError, match="camera size must match"):
        make_env("shelf_insert", has_offscreen_renderer=False, camera_size=64).borrow_renderer(owner)
    with pytest.raises(ValueError, match="no offscreen renderer to lend"):
        own.borrow_renderer(borrower)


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


def test_a_moved_vertex_another_texel_or_quality_are_other_render_assets():
    env = make_env("lid_open", camera_size=SIZE, observations=False)
    model = env.sim.model._model
    assets = render_assets(model)
    assert same_render_assets(model, assets)
    for array, index in ((model.mesh_vert, (0, 0)), (model.tex_data, (0,))):
        kept = array[index]
        array[index] = kept + 1
        assert not same_render_assets(model, assets)
        array[index] = kept
    model.vis.quality.numslices += 1
    assert not same_render_assets(model, assets)
    model.vis.quality.numslices -= 1
    assert same_render_assets(model, assets)
    env.close()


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
