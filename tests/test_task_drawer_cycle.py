"""Drawer-Cycle: env contract, success predicate, seeding, exact replay, and the expert."""

from __future__ import annotations

import numpy as np
import pytest

from pamae.tasks.drawer_cycle import (
    CUBE_HALF,
    DRAWER_CLOSED_TOL,
    DrawerCycle,
    DrawerCycleExpert,
)
from pamae.tasks.rollout import restore_scene, run_expert_episode
from pamae.tasks.sim import robosuite  # before anything imports robosuite itself


@pytest.fixture(scope="module")
def env() -> DrawerCycle:
    env = robosuite.make("DrawerCycle", robots="Panda")
    yield env
    env.close()


def _place_cube_in_drawer(env: DrawerCycle, opening: float) -> None:
    """Set the drawer opening and put the cube on the drawer floor at the drop spot."""
    env.sim.data.qpos[env._slide_qpos_adr] = opening
    env.sim.forward()
    pos = env.drop_pos()
    env.sim.data.set_joint_qpos(env.cube.joints[0], np.array([*pos, 1.0, 0.0, 0.0, 0.0]))
    env.sim.forward()


def _run_until_stage(env: DrawerCycle, expert: DrawerCycleExpert, stage: str, max_steps: int = 400) -> None:
    for _ in range(max_steps):
        if expert.stage_name == stage:
            return
        env.step(expert.act())
    raise AssertionError(f"expert never reached stage {stage!r} (stuck in {expert.stage_name!r})")


def test_make_and_action_dim(env: DrawerCycle) -> None:
    assert env.action_dim == 7
    env.reset_episode(0)
    assert "drawer" in env.instruction and "cube" in env.instruction


def test_scene_is_at_rest(env: DrawerCycle) -> None:
    env.reset_episode(3)
    cube0, opening0 = env.cube_pos(), env.drawer_opening()
    for _ in range(40):
        env.step(np.r_[np.zeros(6), -1.0])
    assert np.linalg.norm(env.cube_pos() - cube0) < 0.002
    assert abs(env.drawer_opening() - opening0) < 0.002


def test_success_predicate_on_constructed_states(env: DrawerCycle) -> None:
    env.reset_episode(1)
    assert not env._check_success()  # cube on the table, drawer closed

    _place_cube_in_drawer(env, opening=0.0)
    assert env.cube_in_drawer() and env._check_success()

    _place_cube_in_drawer(env, opening=0.10)  # cube inside, drawer left open
    assert env.cube_in_drawer() and not env._check_success()

    _place_cube_in_drawer(env, opening=DRAWER_CLOSED_TOL + 0.005)  # almost, but not closed
    assert not env._check_success()

    _place_cube_in_drawer(env, opening=0.0)  # cube lifted above the drawer box: not inside
    cube = env.sim.data.get_joint_qpos(env.cube.joints[0]).copy()
    cube[2] += 0.08
    env.sim.data.set_joint_qpos(env.cube.joints[0], cube)
    env.sim.forward()
    assert not env.cube_in_drawer() and not env._check_success()


def test_success_requires_cube_released(env: DrawerCycle, monkeypatch: pytest.MonkeyPatch) -> None:
    """Cube held inside the open drawer: with the drawer treated as closed, only the grasp is wrong."""
    expert = DrawerCycleExpert(env)
    env.reset_episode(2)
    expert.reset()
    _run_until_stage(env, expert, "release_cube")
    monkeypatch.setattr(env, "drawer_opening", lambda: 0.0)
    assert env.cube_in_drawer() and env.is_grasping(env.cube)
    assert not env._check_success()
    _run_until_stage(env, expert, "retreat_from_drawer")
    assert not env.is_grasping(env.cube) and env._check_success()


def test_another_seed_moves_the_cube(env: DrawerCycle) -> None:
    """Seed determinism itself is tested for every task in test_task_registry.py."""
    env.reset_episode(7)
    cube_a = np.array(env.get_ep_meta()["cube_xy"])
    env.reset_episode(8)
    cube_c = np.array(env.get_ep_meta()["cube_xy"])
    assert np.linalg.norm(cube_a - cube_c) > 1e-3


def test_replay_from_model_file_is_exact(env: DrawerCycle) -> None:
    record = run_expert_episode(env, DrawerCycleExpert(env), seed=5, max_steps=60)
    assert record.length == 60
    final_state = env.sim.get_state().flatten().copy()
    cabinet_pos = env.body_pos(env.cabinet.root_body)
    env2 = robosuite.make("DrawerCycle", robots="Panda")
    try:
        restore_scene(env2, record.ep_meta, record.model_file, record.sim_states[0])
        assert np.allclose(env2.body_pos(env2.cabinet.root_body), cabinet_pos, atol=1e-9)
        for t, action in enumerate(record.actions):
            if t > 0:
                assert np.allclose(env2.sim.get_state().flatten(), record.sim_states[t], atol=1e-5), t
            env2.step(action)
        assert np.allclose(env2.sim.get_state().flatten(), final_state, atol=1e-5)
        assert env2.get_ep_meta() == record.ep_meta
    finally:
        env2.close()


@pytest.mark.parametrize("seed", [0, 11, 42])
def test_expert_succeeds(env: DrawerCycle, seed: int) -> None:
    record = run_expert_episode(env, DrawerCycleExpert(env), seed)
    assert record.success, f"seed {seed} failed"
    assert record.mujoco_warnings == 0
    assert env.drawer_opening() <= DRAWER_CLOSED_TOL and env.cube_in_drawer()
    assert env.cube_pos()[2] < env.drop_pos()[2] + CUBE_HALF
