"""The tasks' lean control path gives robosuite's physics bit for bit, and falls back when it must."""

import numpy as np
import pytest

from pamae.tasks import TASK_IDS, get_task, make_env
from pamae.tasks.lean_control import LeanControl, robosuite_control
from pamae.tasks.sim import panda_osc_config


def expert_states(task: str, seed: int, steps: int) -> tuple[np.ndarray, bool]:
    """The flattened sim state after each of `steps` expert actions, and whether lean ran."""
    env = make_env(task, has_offscreen_renderer=False)
    expert = get_task(task).expert_cls(env)
    env.reset_episode(seed)
    expert.reset()
    states = []
    for _ in range(steps):
        env.step(np.asarray(expert.act(), dtype=np.float64))
        states.append(np.array(env.sim.get_state().flatten()))
    used = env._lean is not None
    env.close()
    return np.stack(states), used


@pytest.mark.parametrize("task", TASK_IDS)
def test_expert_rollout_is_bitwise_robosuites(task):
    lean, used = expert_states(task, seed=11, steps=60)
    with robosuite_control():
        reference, used_there = expert_states(task, seed=11, steps=60)
    assert used and not used_there
    np.testing.assert_array_equal(lean, reference)


def random_rollout(seed: int, steps: int) -> np.ndarray:
    env = make_env("drawer_cycle", has_offscreen_renderer=False)
    rng = np.random.default_rng(seed)
    env.reset_episode(seed)
    states = []
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, 7)
        action[6] = np.sign(action[6])  # the gripper opens and closes
        env.step(action)
        states.append(np.array(env.sim.get_state().flatten()))
    return np.stack(states)


def test_random_actions_are_bitwise_robosuites_across_resets():
    lean = np.concatenate([random_rollout(seed, 25) for seed in (3, 4)])
    with robosuite_control():
        reference = np.concatenate([random_rollout(seed, 25) for seed in (3, 4)])
    np.testing.assert_array_equal(lean, reference)


def test_a_controller_it_does_not_cover_runs_robosuites_path():
    config = panda_osc_config()
    config["body_parts"]["right"]["interpolation"] = "linear"
    env = make_env("shelf_insert", has_offscreen_renderer=False, controller_configs=config)
    assert not LeanControl.supports(env)
    with pytest.raises(ValueError, match="lean control needs no interpolator"):
        LeanControl(env)
    env.reset_episode(0)
    env.step(np.zeros(7))
    assert env._lean is None


def test_observations_off_skips_them_and_info_reports_success():
    env = make_env("cup_upright", has_offscreen_renderer=False, observations=False)
    assert env.reset_episode(0) == {}
    observations, reward, done, info = env.step(np.zeros(7))
    assert observations == {} and info == {"success": False} and reward == 0.0 and not done
    full = make_env("cup_upright", has_offscreen_renderer=False)
    assert "robot0_eef_pos" in full.reset_episode(0)
    with pytest.raises(ValueError, match="use_camera_obs=True needs observations=True"):
        make_env("cup_upright", use_camera_obs=True, observations=False)
