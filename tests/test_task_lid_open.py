"""Lid-Open: construction, success predicate, seeding, exact replay and the scripted expert."""

from __future__ import annotations

import numpy as np
import pytest

import pamae.tasks  # noqa: F401  (registers the tasks with robosuite)
from pamae.common.features import GRIPPER_CLOSE, GRIPPER_OPEN
from pamae.tasks import get_task
from pamae.tasks.demonstrator import servo_action, yaw_down
from pamae.tasks.lid_open import CUBE_HALF, LID_CLOSED_MAX_ANGLE, TABLE_TOP_Z, LidOpen, LidOpenExpert
from pamae.tasks.rollout import restore_scene, run_expert_episode
from pamae.tasks.sim import robosuite

IDLE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, GRIPPER_OPEN])


@pytest.fixture(scope="module")
def env() -> LidOpen:
    env = robosuite.make("LidOpen", robots="Panda")
    yield env
    env.close()


def place_cube(env: LidOpen, xy: np.ndarray, yaw: float = 0.0) -> None:
    """Put the cube at rest on the table at `xy`."""
    quat = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    env.sim.data.set_joint_qpos(env.cube.joints[0], np.array([*xy, TABLE_TOP_Z + CUBE_HALF, *quat]))
    env.sim.forward()


def set_lid(env: LidOpen, angle: float) -> None:
    env.sim.data.qpos[env.lid_qpos_addr] = angle
    env.sim.forward()


def test_make_and_registry(env: LidOpen) -> None:
    assert env.action_dim == 7
    spec = get_task("lid_open")
    assert spec.env_cls is LidOpen and spec.expert_cls is LidOpenExpert and spec.short_name == "L.O."


def test_success_needs_cube_on_pad_lid_closed(env: LidOpen) -> None:
    env.reset_episode(0)
    assert not env._check_success()  # cube starts inside the closed box
    pad = env.pad_pos()[:2]
    place_cube(env, pad)
    assert env._check_success()
    set_lid(env, LID_CLOSED_MAX_ANGLE + 0.05)
    assert not env._check_success()  # lid still (slightly) open
    set_lid(env, 1.5)
    assert not env._check_success()
    set_lid(env, 0.0)
    place_cube(env, pad + np.array([0.06, 0.0]))
    assert not env._check_success()  # next to the pad, not on it
    env.sim.data.set_joint_qpos(env.cube.joints[0], np.array([*pad, TABLE_TOP_Z + 0.1, 1.0, 0.0, 0.0, 0.0]))
    env.sim.forward()
    assert not env._check_success()  # above the pad, not resting on it


def test_success_needs_cube_released(env: LidOpen) -> None:
    """Cube on the pad and lid closed, but the fingers still pinch it: no success until they open."""
    env.reset_episode(1)
    pad = env.pad_pos()[:2]
    place_cube(env, pad)
    grasp = np.array([*pad, TABLE_TOP_Z + CUBE_HALF + 0.006])
    for _ in range(60):
        env.step(servo_action(env, grasp + np.array([0.0, 0.0, 0.05]), yaw_down(np.pi), GRIPPER_OPEN))
    for _ in range(30):
        env.step(servo_action(env, grasp, yaw_down(np.pi), GRIPPER_OPEN))
    for _ in range(10):
        env.step(servo_action(env, grasp, yaw_down(np.pi), GRIPPER_CLOSE))
    assert env.is_grasping(env.cube)
    assert env.lid_angle() < LID_CLOSED_MAX_ANGLE
    assert not env._check_success()
    for _ in range(6):
        env.step(servo_action(env, grasp, yaw_down(np.pi), GRIPPER_OPEN))
    assert not env.is_grasping(env.cube)
    assert env._check_success()


def test_lid_rests_open_and_falls_shut(env: LidOpen) -> None:
    """Open on its stop the lid stays put; released low it drops shut; the scene is still at rest."""
    env.reset_episode(2)
    cube0 = env.cube_pos()
    for _ in range(40):
        env.step(IDLE)
    assert np.linalg.norm(env.cube_pos() - cube0) < 0.002
    assert abs(env.lid_angle()) < 0.01
    set_lid(env, 2.0)
    for _ in range(30):
        env.step(IDLE)
    assert env.lid_angle() > 2.0
    set_lid(env, 0.5)
    for _ in range(30):
        env.step(IDLE)
    assert env.lid_angle() < LID_CLOSED_MAX_ANGLE


def test_replay_from_record_is_exact(env: LidOpen) -> None:
    record = run_expert_episode(env, LidOpenExpert(env), seed=3, max_steps=60)
    final_state = np.array(env.sim.get_state().flatten())
    replay = robosuite.make("LidOpen", robots="Panda")
    try:
        restore_scene(replay, record.ep_meta, record.model_file, record.sim_states[0])
        np.testing.assert_allclose(replay.pad_pos(), env.pad_pos(), atol=1e-6)  # MJCF keeps ~7 digits
        for t, action in enumerate(record.actions):
            if t in (30, 59):
                np.testing.assert_allclose(replay.sim.get_state().flatten(), record.sim_states[t], atol=1e-5)
            replay.step(action)
        np.testing.assert_allclose(replay.sim.get_state().flatten(), final_state, atol=1e-5)
        assert replay.lid_angle() > 0.2  # the replayed expert has started lifting the lid
    finally:
        replay.close()


@pytest.mark.parametrize("seed", [0, 41, 97])
def test_expert_solves_with_grasp_and_transport(env: LidOpen, seed: int) -> None:
    record = run_expert_episode(env, LidOpenExpert(env), seed)
    assert record.success and record.mujoco_warnings == 0
    gripper = np.array(record.gripper)
    speed = np.linalg.norm(np.diff(np.array(record.eef_pos), axis=0), axis=1)
    closing = np.flatnonzero(np.diff(gripper) < -0.02)
    assert closing.size > 0
    after_close = np.arange(len(speed)) > closing[0]
    assert np.any(after_close & (speed > 0.003) & (gripper[1:] < 0.85))  # moves with the gripper closed
