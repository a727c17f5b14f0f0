"""The render-only model edits (`coarse_geometry`) drop geometry for the rasterizer and never touch
the physics: the same actions give the same states with and without them."""

import xml.etree.ElementTree as ET

import numpy as np

from pamae.tasks import make_env
from pamae.tasks.base import (
    FLOOR_GRID_SPACING,
    PRIMITIVE_SLICES,
    PRIMITIVE_STACKS,
    PamaeTask,
    coarse_geometry,
)

SCENE = (
    "<mujoco><visual><quality offsamples='0'/></visual><asset>"
    "<texture name='sky' type='skybox' builtin='gradient' width='8' height='8'/>"
    "<texture name='wood' type='2d' builtin='checker' width='8' height='8'/></asset>"
    "<worldbody><geom name='floor' type='plane' size='3 3 .125'/>"
    "<geom name='ball' type='sphere' size='.02'/></worldbody></mujoco>"
)


def edited(xml: str) -> str:
    root = ET.fromstring(xml)
    coarse_geometry(root)
    return ET.tostring(root, encoding="unicode")


def test_coarse_geometry_drops_the_skybox_and_coarsens_the_floor_grid_and_primitives():
    root = ET.fromstring(edited(SCENE))
    assert [t.get("name") for t in root.iter("texture")] == ["wood"]
    quality = root.find("visual/quality")
    assert quality.get("numslices") == str(PRIMITIVE_SLICES)
    assert quality.get("numstacks") == str(PRIMITIVE_STACKS)
    assert quality.get("offsamples") == "0"
    sizes = {g.get("name"): g.get("size") for g in root.iter("geom")}
    assert sizes == {"floor": f"3 3 {FLOOR_GRID_SPACING}", "ball": ".02"}


def test_coarse_geometry_is_idempotent_so_a_stored_episodes_xml_can_be_edited_again():
    once = edited(SCENE)
    assert edited(once) == once


def random_walk(cheap_geometry: bool, monkeypatch) -> tuple[np.ndarray, int, int]:
    """qpos after ten seeded random steps, the primitives' slices and the number of textures."""
    monkeypatch.setattr(PamaeTask, "cheap_geometry", cheap_geometry)
    env = make_env("table_cleaning", camera_size=16, observations=False)
    try:
        env.reset_episode(7)
        rng = np.random.default_rng(0)
        for _ in range(10):
            env.step(rng.uniform(-1, 1, 7))
        model = env.sim.model._model
        return env.sim.data.qpos.copy(), int(model.vis.quality.numslices), int(model.ntex)
    finally:
        env.close()


def test_the_same_actions_give_the_same_states_with_and_without_the_edits(monkeypatch):
    coarse, coarse_slices, coarse_textures = random_walk(True, monkeypatch)
    fine, fine_slices, fine_textures = random_walk(False, monkeypatch)
    np.testing.assert_array_equal(coarse, fine)
    assert (coarse_slices, fine_slices) == (PRIMITIVE_SLICES, 28)  # 28: MuJoCo's default
    assert coarse_textures == fine_textures - 1  # the skybox
