"""Shelf-Insert: env construction, success predicate, seeding, exact replay, expert success."""

from __future__ import annotations

import numpy as np
import pytest

import pamae.tasks  # noqa: F401  (registers the envs with robosuite)
from pamae.tasks.rollout import restore_scene, run_expert_episode
from pamae.tasks.shelf_insert import (
    BLOCK_HALF,
    SLOT_HALF,
    WALL_HEIGHT,
    WALL_THICKNESS,
    ShelfInsert,
    ShelfInsertExpert,
)
from pamae.tasks.sim import robosuite

HOLD_STILL = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])


@pytest.fixture(scope="module")
def env() -> ShelfInsert:
    env = robosuite.make("ShelfInsert", robots="Panda")
    yield env
    env.close()


def place_block(env: ShelfInsert, local_xyz: np.ndarray, yaw_offset: float = 0.0) -> None:
    """Put the block's centre at `local_xyz` in the slot frame (origin at the slot floor)."""
    floor, slot_mat = env.slot_frame()
    yaw = np.arctan2(slot_mat[1, 0], slot_mat[0, 0]) + yaw_offset
    pos = floor + slot_mat @ np.asarray(local_xyz)
    env.sim.data.set_joint_qpos(env.block.joints[0], np.array([*pos, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))
    env.sim.data.set_joint_qvel(env.block.joints[0], np.zeros(6))
    env.sim.forward()


def test_make_and_action_dim(env: ShelfInsert) -> None:
    assert env.action_dim == 7
    assert env.instruction == "insert the red block into the shelf slot"


def test_block_rests_still(env: ShelfInsert) -> None:
    env.reset_episode(3)
    start = env.body_pos(env.block.root_body)
    for _ in range(40):
        env.step(HOLD_STILL)
    assert np.linalg.norm(env.body_pos(env.block.root_body) - start) < 0.002


def test_success_predicate(env: ShelfInsert) -> None:
    env.reset_episode(1)
    assert not env._check_success()  # block standing on the table

    place_block(env, [0.0, 0.0, BLOCK_HALF[2]])  # upright on the slot floor, gripper far above
    assert env._check_success()

    place_block(env, [0.0, 0.0, BLOCK_HALF[2]], yaw_offset=np.deg2rad(30))
    assert not env._check_success()  # wrong orientation

    place_block(env, [0.0, 0.0, BLOCK_HALF[2] + WALL_HEIGHT - 0.02])  # only 2 cm deep
    assert not env._check_success()


def test_slot_walls_block_a_misaligned_block(env: ShelfInsert) -> None:
    """Released over a wall instead of the opening, the block stays on top of the wall."""
    env.reset_episode(2)
    on_wall = SLOT_HALF[1] + WALL_THICKNESS / 2
    place_block(env, [0.0, on_wall, WALL_HEIGHT + BLOCK_HALF[2] + 0.005])
    for _ in range(30):
        env.step(HOLD_STILL)
    assert env.insertion_state()["depth"] < 0.001  # resting on the wall top (soft-contact sink only)
    assert not env._check_success()


def test_held_block_is_not_success(env: ShelfInsert) -> None:
    """At the end of the insertion the block is in place but still grasped: not yet a success."""
    expert = ShelfInsertExpert(env)
    env.reset_episode(4)
    expert.reset()
    for _ in range(env.horizon):
        if expert.stage_name == "release":
            break
        env.step(expert.act())
    assert expert.stage_name == "release"
    assert env.is_grasping(env.block)
    assert env.insertion_state()["depth"] > 0.04
    assert not env._check_success()


def test_replay_from_record_is_exact(env: ShelfInsert) -> None:
    record = run_expert_episode(env, ShelfInsertExpert(env), seed=5, max_steps=60)
    final = np.array(env.sim.get_state().flatten())
    shelf_pos = env.body_pos(env.shelf.root_body)

    replay = robosuite.make("ShelfInsert", robots="Panda")
    try:
        restore_scene(replay, record.ep_meta, record.model_file, record.sim_states[0])
        # the saved MJCF keeps ~6 significant digits of the placement
        np.testing.assert_allclose(replay.body_pos(replay.shelf.root_body), shelf_pos, atol=1e-6)
        for action in record.actions:
            replay.step(action)
        np.testing.assert_allclose(np.array(replay.sim.get_state().flatten()), final, atol=1e-5)
        assert replay.get_ep_meta()["shelf_xy"] == record.ep_meta["shelf_xy"]
    finally:
        replay.close()


@pytest.mark.parametrize("seed", [11, 42, 97])
def test_expert_succeeds(env: ShelfInsert, seed: int) -> None:
    record = run_expert_episode(env, ShelfInsertExpert(env), seed)
    assert record.success
    assert record.mujoco_warnings == 0
    assert record.length < env.horizon
