"""Table-Cleaning: construction, success predicate, seeding, replay and the scripted expert."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import pamae.tasks  # noqa: F401  (registers the envs with robosuite)
from pamae.common.features import GRIPPER_CLOSE
from pamae.tasks import get_task
from pamae.tasks.demonstrator import servo_action
from pamae.tasks.rollout import restore_scene, run_expert_episode
from pamae.tasks.sim import robosuite
from pamae.tasks.table_cleaning import (
    BIN_FLOOR_TOP,
    BIN_RIM_Z,
    BINS,
    OBJECT_MIN_SPACING,
    OBJECT_X_RANGE,
    OBJECT_Y_RANGE,
    OBJECT_YAW_RANGE,
    OBJECTS,
    SUCCESS_MAX_SPEED,
    TABLE_TOP,
    TableCleaning,
    TableCleaningExpert,
    sample_layout,
)

TASK = "table_cleaning"


@pytest.fixture(scope="module")
def env() -> TableCleaning:
    made = robosuite.make("TableCleaning", robots="Panda")
    yield made
    made.close()


def place(env: TableCleaning, index: int, xy: np.ndarray, z: float) -> None:
    """Put object `index` at rest at (xy, z), upright with zero yaw."""
    item = env.items[index]
    env.sim.data.set_joint_qpos(item.joints[0], np.array([xy[0], xy[1], z, 1.0, 0.0, 0.0, 0.0]))
    env.sim.data.set_joint_qvel(item.joints[0], np.zeros(6))
    env.sim.forward()


def resting_z(index: int) -> float:
    return BIN_FLOOR_TOP + OBJECTS[index].half_height


def test_make_and_action_dim(env: TableCleaning) -> None:
    assert env.action_dim == 7
    assert get_task(TASK).env_cls is TableCleaning
    assert get_task(TASK).expert_cls is TableCleaningExpert


def test_instruction_names_target_and_bin(env: TableCleaning) -> None:
    seen = set()
    for seed in range(12):
        env.reset_episode(seed)
        meta = env.get_ep_meta()
        target, target_bin = OBJECTS[meta["target"]].label, BINS[meta["target_bin"]][0]
        assert env.instruction == f"put the {target} in the {target_bin}"
        seen.add((meta["target"], meta["target_bin"]))
        for a, b in itertools.combinations(meta["object_xy"], 2):
            assert np.linalg.norm(np.subtract(a, b)) >= OBJECT_MIN_SPACING
        left_right = sorted(np.sign(xy[1]) for xy in meta["bin_xy"])
        assert left_right == [-1.0, 1.0]  # one bin on each side
    assert len(seen) >= 4, "target object and bin must vary across seeds"


def test_success_predicate(env: TableCleaning) -> None:
    env.reset_episode(3)
    meta = env.get_ep_meta()
    target, target_bin, other_bin = meta["target"], meta["target_bin"], 1 - meta["target_bin"]
    distractor = (target + 1) % len(OBJECTS)
    start = env.sim.get_state()
    assert not env._check_success(), "initial state must not count as solved"

    place(env, target, env.bin_center(target_bin)[:2], resting_z(target))
    assert env._check_success(), "target resting in the named bin, released"

    place(env, target, env.bin_center(target_bin)[:2] + [0.03, -0.03], resting_z(target))
    assert env._check_success(), "anywhere inside the walls counts"

    place(env, target, env.bin_center(target_bin)[:2], BIN_RIM_Z + 0.05)
    assert not env._check_success(), "hovering above the bin is not inside it"

    place(env, target, env.bin_center(target_bin)[:2], resting_z(target))
    env.sim.data.set_joint_qvel(env.items[target].joints[0], np.array([0.0, 0.0, -0.3, 0.0, 0.0, 0.0]))
    env.sim.forward()
    assert not env._check_success(), "still falling / moving"

    place(env, target, env.bin_center(target_bin)[:2] + [0.12, 0.0], TABLE_TOP + OBJECTS[target].half_height)
    assert not env._check_success(), "next to the bin"

    env.sim.set_state(start)
    env.sim.forward()
    place(env, target, env.bin_center(other_bin)[:2], resting_z(target))
    assert not env._check_success(), "target in the other bin"

    env.sim.set_state(start)
    env.sim.forward()
    place(env, distractor, env.bin_center(target_bin)[:2], resting_z(distractor))
    assert not env._check_success(), "wrong object in the named bin"


def test_held_in_bin_is_not_success() -> None:
    """Where the expert is about to open the fingers the object is in the bin but still held."""
    env = robosuite.make("TableCleaning", robots="Panda")
    expert = TableCleaningExpert(env)
    env.reset_episode(1)
    expert.reset()
    for _ in range(env.horizon):
        action = expert.act()
        if expert.stage_name == "release":
            break
        env.step(action)
    assert expert.stage_name == "release"
    for _ in range(10):  # keep the fingers closed and the hand still until the object is at rest
        env.step(servo_action(env, expert.hold_pos, expert.grasp_rot, GRIPPER_CLOSE))
    assert env.in_bin(env.target_item, env.get_ep_meta()["target_bin"])
    assert env.item_speed(env.target_item) < SUCCESS_MAX_SPEED
    assert env.is_grasping(env.target_item)
    assert not env._check_success(), "in the bin and at rest, but still in the hand"
    env.close()


def test_objects_rest_still(env: TableCleaning) -> None:
    env.reset_episode(5)
    before = np.array([env.body_pos(item.root_body) for item in env.items])
    for _ in range(40):
        env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    after = np.array([env.body_pos(item.root_body) for item in env.items])
    assert np.max(np.linalg.norm(after - before, axis=1)) < 0.002


def test_replay_from_record(env: TableCleaning) -> None:
    record = run_expert_episode(env, TableCleaningExpert(env), seed=11, max_steps=60)
    final = np.array(env.sim.get_state().flatten())
    fresh = robosuite.make("TableCleaning", robots="Panda")
    restore_scene(fresh, record.ep_meta, record.model_file, record.sim_states[0])
    assert fresh.get_ep_meta()["instruction"] == record.instruction
    for index in (0, 1):  # the bins are placed through body_pos: the model file must carry it
        np.testing.assert_allclose(fresh.bin_center(index), env.bin_center(index), atol=1e-9)
    for t, action in enumerate(record.actions):
        np.testing.assert_allclose(fresh.sim.get_state().flatten(), record.sim_states[t], atol=1e-5)
        fresh.step(action)
    np.testing.assert_allclose(fresh.sim.get_state().flatten(), final, atol=1e-5)
    fresh.close()


@pytest.mark.parametrize("seed", [0, 4, 9])
def test_expert_succeeds(env: TableCleaning, seed: int) -> None:
    record = run_expert_episode(env, TableCleaningExpert(env), seed)
    assert record.success, f"seed {seed} failed: {record.instruction}"
    assert record.mujoco_warnings == 0
    gripper = np.array(record.gripper)
    assert np.any(np.diff(gripper) < -0.02), "the gripper must close on the object"
    assert gripper[-1] > gripper.min() + 0.02, "and open again before success"


@pytest.mark.parametrize("spread", [1.0, 0.2])
def test_layout_keeps_spacing_and_shrinks_toward_corners(spread: float) -> None:
    rng = np.random.default_rng(3)
    corners = np.array(list(itertools.product(OBJECT_X_RANGE, OBJECT_Y_RANGE)))
    half_box = np.array([OBJECT_X_RANGE[1], OBJECT_Y_RANGE[1]])
    for _ in range(20):
        xy, yaw = sample_layout(rng, len(OBJECTS), spread)
        points = np.array(xy)
        for a, b in itertools.combinations(points, 2):
            assert np.linalg.norm(a - b) >= OBJECT_MIN_SPACING - 1e-6
        # every object lies in the box shrunk by `spread` toward one of the corners' points
        offsets = np.abs(points[:, None, :] - (1.0 - spread) * corners[None, :, :])
        assert (offsets <= spread * half_box + 1e-6).all(axis=2).any(axis=1).all()
        assert np.all(np.abs(yaw) <= spread * OBJECT_YAW_RANGE[1] + 1e-6)
