"""Cup-Upright: env contract, success predicate, seeding, exact replay, and the expert."""

from __future__ import annotations

import numpy as np
import pytest

from pamae.tasks.cup_upright import (
    CUP_HEIGHT,
    TARGET_MAX_DIST,
    CupUpright,
    CupUprightExpert,
    axis_angle_matrix,
)
from pamae.tasks.rollout import restore_scene, run_expert_episode
from pamae.tasks.sim import robosuite  # before anything imports robosuite itself

ZERO_ACTION = np.r_[np.zeros(6), -1.0]


@pytest.fixture(scope="module")
def env() -> CupUpright:
    env = robosuite.make("CupUpright", robots="Panda")
    yield env
    env.close()


def _stand_cup(env: CupUpright, offset=(0.0, 0.0, 0.0), tilt: float = 0.0) -> None:
    """Put the cup on the target (its bottom centre at target + offset), tilted about world x."""
    mat = axis_angle_matrix(np.array([1.0, 0.0, 0.0]), tilt)
    bottom = np.r_[env.target_pos()[:2], env.table_top] + np.asarray(offset)
    centre = bottom + CUP_HEIGHT / 2 * mat[:, 2]
    transforms = robosuite.utils.transform_utils
    quat_wxyz = transforms.convert_quat(transforms.mat2quat(mat), to="wxyz")
    env.sim.data.set_joint_qpos(env.cup.joints[0], np.r_[centre, quat_wxyz])
    env.sim.data.set_joint_qvel(env.cup.joints[0], np.zeros(6))
    env.sim.forward()


def _run_until_stage(env: CupUpright, expert: CupUprightExpert, stage: str, max_steps: int = 240) -> None:
    for _ in range(max_steps):
        if expert.stage_name == stage:
            return
        env.step(expert.act())
    raise AssertionError(f"expert never reached stage {stage!r} (stuck in {expert.stage_name!r})")


def test_make_and_action_dim(env: CupUpright) -> None:
    assert env.action_dim == 7
    env.reset_episode(0)
    assert "cup" in env.instruction and "target" in env.instruction


def test_lying_cup_is_at_rest(env: CupUpright) -> None:
    for seed in (2, 9):
        env.reset_episode(seed)
        start = env.body_pos(env.cup.root_body)
        for _ in range(40):
            env.step(ZERO_ACTION)
        assert np.linalg.norm(env.body_pos(env.cup.root_body) - start) < 0.002
        assert abs(env.cup_axis()[2]) < 0.02  # still lying on its side


def test_success_predicate_on_constructed_states(env: CupUpright) -> None:
    env.reset_episode(1)
    assert not env._check_success()  # lying on its side
    _stand_cup(env)
    assert env._check_success()
    _stand_cup(env, offset=(TARGET_MAX_DIST + 0.01, 0.0, 0.0))
    assert not env._check_success()  # upright but beside the target
    _stand_cup(env, tilt=np.deg2rad(20.0))
    assert not env._check_success()  # tilted too far
    _stand_cup(env, tilt=np.pi)
    assert not env._check_success()  # upside down
    _stand_cup(env, offset=(0.0, 0.0, 0.03))
    assert not env._check_success()  # in the air above the target
    _stand_cup(env)
    env.sim.data.set_joint_qvel(env.cup.joints[0], np.r_[0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    env.sim.forward()
    assert not env._check_success()  # still sliding


def test_not_successful_while_held(env: CupUpright) -> None:
    """Right after lowering, the cup stands on the target but the fingers still hold it."""
    expert = CupUprightExpert(env)
    env.reset_episode(4)
    expert.reset()
    _run_until_stage(env, expert, "release")
    tilt = np.arccos(env.cup_axis()[2])
    bottom = env.cup_bottom_pos()
    assert tilt < np.deg2rad(10.0) and np.linalg.norm(bottom[:2] - env.target_pos()[:2]) < TARGET_MAX_DIST
    assert env.cup_held()
    assert not env._check_success()


def test_replay_from_recorded_model_and_state(env: CupUpright) -> None:
    expert = CupUprightExpert(env)
    record = run_expert_episode(env, expert, seed=11, max_steps=60)
    final_state = np.array(env.sim.get_state().flatten())
    target = env.target_pos()
    fresh = robosuite.make("CupUpright", robots="Panda")
    try:
        restore_scene(fresh, record.ep_meta, record.model_file, record.sim_states[0])
        np.testing.assert_allclose(fresh.target_pos(), target, atol=1e-6)  # placement kept (xml precision)
        for action in record.actions:
            fresh.step(action)
        np.testing.assert_allclose(np.array(fresh.sim.get_state().flatten()), final_state, atol=1e-5)
        assert fresh.get_ep_meta()["target_xy"] == record.ep_meta["target_xy"]
    finally:
        fresh.close()


def test_expert_succeeds_with_all_three_phases(env: CupUpright) -> None:
    expert = CupUprightExpert(env)
    for seed in (3, 17, 42):
        record = run_expert_episode(env, expert, seed)
        assert record.success, f"seed {seed} failed in stage {expert.stage_name}"
        assert record.mujoco_warnings == 0
        assert not env.cup_held()
        gripper = np.array(record.gripper)
        speed = np.r_[0.0, np.linalg.norm(np.diff(np.array(record.eef_pos), axis=0), axis=1)]
        closing = np.flatnonzero(np.diff(gripper) < -0.02)
        assert closing.size > 0, "the gripper never closed"
        contact_onset = closing[0] + 1
        moving_closed = (speed > 0.003) & (gripper < 0.85)
        assert moving_closed[contact_onset + 1 :].any(), "never moved with the gripper closed"
