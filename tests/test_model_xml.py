"""A recorded MJCF may make MuJoCo read only robosuite's and our assets, from this install."""

import pytest

from pamae.tasks.model_xml import ASSET_ROOTS, checked_model_xml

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
