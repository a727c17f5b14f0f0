"""A recorded MJCF names no path of the install that wrote it, and may make MuJoCo read only
robosuite's and our assets, from this install."""

import sys
from pathlib import Path

import numpy as np
import pytest

from pamae.tasks.model_xml import ASSET_ROOTS, checked_model_xml, portable_model_xml

REPO = Path(__file__).resolve().parent.parent
ROBOSUITE = ASSET_ROOTS["robosuite/models/assets"]


def mjcf(*elements: str) -> str:
    return f"<mujoco><asset>{''.join(elements)}</asset></mujoco>"


def test_assets_of_another_install_are_moved_to_this_one():
    other = (
        "/elsewhere/.venv/lib/python3.11/site-packages/robosuite/models/assets/robots/panda/meshes/link0.stl"
    )
    xml = checked_model_xml(mjcf(f'<mesh name="l0" file="{other}"/>', '<texture name="t" file="grid.png"/>'))
    assert f'file="{ROBOSUITE}/robots/panda/meshes/link0.stl"' in xml and 'file="grid.png"' in xml
    here = mjcf(f'<mesh name="l0" file="{ROBOSUITE}/robots/panda/meshes/link0.stl"/>')
    assert checked_model_xml(here) == here  # already this install's: the string is left as it is


@pytest.mark.parametrize(
    "element",
    [
        '<mesh name="x" file="/etc/passwd"/>',
        '<mesh name="x" file="../../secret.stl"/>',
        f'<mesh name="x" file="{ROBOSUITE}/../../../../secret.stl"/>',
        '<include file="/home/user/other.xml"/>',
    ],
)
def test_paths_outside_the_assets_are_refused(element):
    with pytest.raises(
        ValueError, match="store.*(outside robosuite's and pamae's asset directories|include)"
    ):
        checked_model_xml(mjcf(element), source="store")


def test_a_recorded_demo_scene_passes_unchanged():
    from pamae.tasks import make_env
    from pamae.tasks.rollout import restore_scene

    env = make_env("drawer_cycle")
    env.reset_episode(3)
    xml = env.sim.model.get_xml()
    assert checked_model_xml(xml) == xml
    restore_scene(env, env.get_ep_meta(), xml)
    env.close()


def scene_under(root: str) -> str:
    """A recorded MJCF as an install at `root` writes it: robosuite's and our assets, absolute."""
    robosuite_assets = f"{root}/.venv/lib/python3.11/site-packages/robosuite/models/assets"
    return (
        f'<mujoco><compiler meshdir="{robosuite_assets}/robots/panda/meshes"'
        f' texturedir="{root}/pamae/tasks/assets"/>'
        f'<asset><mesh name="l0" file="{robosuite_assets}/robots/panda/meshes/link0.stl"/>'
        f'<texture name="t" type="2d" file="{root}/pamae/tasks/assets/textures/wood.png"/>'
        '<texture name="g" type="2d" file="grid.png"/></asset></mujoco>'
    )


def test_the_recorded_form_is_the_same_from_every_install_root():
    here, there = scene_under("/home/a/pamae-repro"), scene_under("/scratch/b c/clone")
    assert here != there
    recorded = portable_model_xml(here)
    assert recorded == portable_model_xml(there)
    assert "/home/a" not in recorded and 'file="grid.png"' in recorded  # a relative path stays as it is
    assert 'file="/robosuite/models/assets/robots/panda/meshes/link0.stl"' in recorded
    assert 'texturedir="/pamae/tasks/assets"' in recorded
    assert portable_model_xml(recorded) == recorded
    # the last asset directory in a path is the one it lies in, whatever the clone's own path holds
    odd = scene_under("/data/robosuite/models/assets/clone")
    assert portable_model_xml(odd) == recorded


def test_the_recorded_form_refuses_what_reading_refuses():
    with pytest.raises(ValueError, match="outside robosuite's and pamae's asset directories"):
        portable_model_xml(mjcf('<mesh name="x" file="/etc/passwd"/>'))
    with pytest.raises(ValueError, match="include"):
        portable_model_xml(mjcf('<include file="/home/user/other.xml"/>'))


def test_a_recorded_model_loads_in_mujoco_from_this_install():
    import mujoco

    mesh = "/robosuite/models/assets/robots/panda/meshes/link0.stl"
    assert not Path(mesh).exists()  # the recorded form alone names no file MuJoCo could open
    xml = (
        f'<mujoco><asset><mesh name="l0" file="{mesh}"/></asset>'
        '<worldbody><geom type="mesh" mesh="l0"/></worldbody></mujoco>'
    )
    assert portable_model_xml(xml) == xml
    checked = checked_model_xml(xml)
    assert f'file="{ROBOSUITE}/robots/panda/meshes/link0.stl"' in checked
    model = mujoco.MjModel.from_xml_string(checked)
    assert model.nmesh == 1 and model.mesh_vertnum[0] > 0


def test_recordings_hold_no_path_of_this_checkout():
    from pamae.evaluation.replay import Recording
    from pamae.tasks import get_task, make_env
    from pamae.tasks.rollout import restore_scene, run_expert_episode

    env = make_env("drawer_cycle")
    try:
        record = run_expert_episode(env, get_task("drawer_cycle").expert_cls(env), seed=3, max_steps=1)
        recording = Recording()
        recording(0, env)
        written = env.sim.model.get_xml()
        install = [str(REPO), sys.prefix, str(Path(sys.prefix).resolve()), *map(str, ASSET_ROOTS.values())]
        assert str(ROBOSUITE) in written  # what robosuite writes names this install
        for xml in (record.model_file, recording.model_file):
            assert not [path for path in install if path in xml]
            assert 'file="/robosuite/models/assets/' in xml
            assert checked_model_xml(xml) == written  # re-rooted on reading: the very same scene
        restore_scene(env, record.ep_meta, record.model_file, record.sim_states[0])
        assert np.allclose(env.sim.get_state().flatten(), record.sim_states[0])
    finally:
        env.close()
