"""The tasks follow robosuite's conventions: its constructor arguments, its reward interface
(sparse success, `reward_shaping`, `reward_scale`) and its `GymWrapper` (docs/tasks.md)."""

from __future__ import annotations

import numpy as np
import pytest

from pamae.tasks import TASK_IDS, get_task, make_env
from pamae.tasks.base import CAMERAS
from pamae.tasks.rewards import staged_progress
from pamae.tasks.sim import load_composite_controller_config, robosuite

STANDARD = {"has_renderer": False, "has_offscreen_renderer": False, "use_camera_obs": False}
PROPRIO_DIM = 50  # robosuite's robot0_proprio-state of a Panda


def basic_panda_config() -> dict:
    """The controller config exactly as a robosuite user writes it (with the unused parts)."""
    return load_composite_controller_config(controller="BASIC", robot="Panda")


def build(task: str, **kwargs):
    return robosuite.make(get_task(task).env_name, robots="Panda", **kwargs)


def test_our_defaults_hold_when_the_caller_passes_nothing():
    env = make_env("shelf_insert", observations=False)
    assert tuple(env.camera_names) == CAMERAS and env.camera_size == 84
    assert env.camera_views() == [(CAMERAS[0], 84, 84), (CAMERAS[1], 84, 84)]
    assert not env.has_renderer and not env.has_offscreen_renderer and env.renderer == "mujoco"
    assert not env.use_camera_obs and env.use_object_obs and env.ignore_done and not env.hard_reset
    assert env.reward_scale == 1.0 and not env.reward_shaping
    env.close()


@pytest.mark.parametrize("task", TASK_IDS)
@pytest.mark.filterwarnings("ignore:.*precision lowered by casting to float32")  # robosuite's float64 Box
def test_robosuite_make_with_its_standard_arguments_and_a_gym_wrapper(task):
    gymnasium = pytest.importorskip("gymnasium")
    from robosuite.wrappers import GymWrapper as RobosuiteGymWrapper

    from pamae.tasks.gym_wrapper import GymWrapper

    env = build(task, controller_configs=basic_panda_config(), **STANDARD)
    assert env.action_dim == 7 and not env.has_renderer and not env.has_offscreen_renderer
    obs = env.reset()
    assert obs["robot0_proprio-state"].shape == (PROPRIO_DIM,)
    object_dim = obs["object-state"].shape[0]
    assert object_dim >= 7 * len(env.objects) and not any(key.endswith("_image") for key in obs)
    assert env.reward() == 0.0  # robosuite's reward(action) signature; the action is unused

    plain = RobosuiteGymWrapper(env)  # robosuite's own wrapper: spaces, reset, step
    assert plain.reward_range == (0, 1.0)
    assert plain.action_space.shape == (7,)
    np.testing.assert_array_equal(plain.action_space.low, -1.0)
    np.testing.assert_array_equal(plain.action_space.high, 1.0)
    assert plain.observation_space.shape == (object_dim + PROPRIO_DIM,)
    first, info = plain.reset(seed=0)
    assert first.shape == plain.observation_space.shape and info == {}
    rng = np.random.default_rng(0)
    for action in (np.zeros(7), rng.uniform(-1.0, 1.0, 7), plain.action_space.sample()):
        obs, reward, terminated, truncated, info = plain.step(action)
        assert obs.shape == plain.observation_space.shape and np.all(np.isfinite(obs))
        assert reward == 0.0 and not terminated and not truncated and info == {"success": False}
    assert env._lean is not None  # the user's controller config runs the same lean control path

    seeded = GymWrapper(env)  # ours: reset(seed=s) is the episode of seed s
    assert isinstance(seeded, gymnasium.Env)
    a, _ = seeded.reset(seed=5)
    seeded.step(np.full(7, 0.3))
    b, _ = seeded.reset(seed=5)
    c, _ = seeded.reset(seed=6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(a, seeded._flatten_obs(env.reset_episode(5)))
    env.close()


@pytest.mark.parametrize("task", TASK_IDS)
def test_camera_sizes_give_images_of_that_size(task):
    env = build(
        task,
        controller_configs=basic_panda_config(),
        has_renderer=False,
        has_offscreen_renderer=True,
        use_camera_obs=True,
        camera_heights=64,
        camera_widths=64,
    )
    assert env.camera_size == 64 and tuple(env.camera_names) == CAMERAS
    obs = env.reset()
    for camera in CAMERAS:
        assert obs[f"{camera}_image"].shape == (64, 64, 3) and obs[f"{camera}_image"].dtype == np.uint8
    assert {image.shape for image in env.render_cameras().values()} == {(64, 64, 3)}
    env.close()


def test_a_users_camera_sizes_and_names_win_over_ours():
    env = make_env(
        "cup_upright",
        camera_names="agentview",
        camera_size=32,
        camera_heights=48,
        camera_widths=64,
        use_camera_obs=True,
    )
    assert env.has_offscreen_renderer and env.camera_size is None  # not square: no single size
    assert env.camera_views() == [("agentview", 48, 64)]
    assert env.reset()["agentview_image"].shape == (48, 64, 3)
    assert env.render_cameras()["agentview"].shape == (48, 64, 3)
    env.close()


def test_has_renderer_is_passed_to_robosuite():
    """Opens MuJoCo's viewer at the first step, where a display exists (none here: no step)."""
    env = make_env("shelf_insert", has_renderer=True, observations=False)
    assert env.has_renderer and env.renderer == "mjviewer" and not env.has_offscreen_renderer
    assert type(env.viewer).__name__ == "MjviewerRenderer" and env.viewer.viewer is None
    env.close()


def test_staged_progress():
    assert staged_progress([]) == 0.0
    assert staged_progress([0.5, None, None]) == pytest.approx(0.5 / 4)
    assert staged_progress([1.0, 0.25, None]) == pytest.approx(1.25 / 4)  # the later stage wins
    assert staged_progress([1.0, 0.0, 1.0]) == pytest.approx(3 / 4)  # below success (1)
    assert staged_progress([2.0, None]) == pytest.approx(1 / 3)  # each progress is clipped to [0, 1]


@pytest.mark.parametrize("task", TASK_IDS)
def test_reward_sparse_scaled_and_shaped_over_an_expert_demo(task):
    scale = 2.0
    env = make_env(task, reward_scale=scale, reward_shaping=True, observations=False)
    expert = get_task(task).expert_cls(env)
    env.reset_episode(0)
    expert.reset()

    def sparse() -> float:
        env.reward_shaping = False
        try:
            return env.reward()
        finally:
            env.reward_shaping = True

    assert sparse() == 0.0
    rewards, stages, success = [env.reward()], [expert.stage], False
    for _ in range(env.horizon):
        _, reward, _, info = env.step(np.asarray(expert.act(), dtype=np.float32).astype(np.float64))
        assert reward == env.reward()  # step returns reward() of the state it reached
        rewards.append(reward)
        stages.append(expert.stage)
        success = info["success"]
        if success:
            break
    assert success
    rewards, stages = np.array(rewards), np.array(stages)
    assert rewards[-1] == sparse() == scale
    assert np.all(rewards >= 0.0) and np.all(rewards[:-1] < scale)
    # the shaped reward follows the expert's progress: it ends each expert stage at least where
    # it ended the one before, and never falls more than half a reward stage below its best
    half_stage = 0.5 / (len(env.reward_stages()) + 1) * scale
    assert np.all(np.maximum.accumulate(rewards) - rewards <= half_stage + 1e-9)
    stage_ends = [rewards[stages == stage][-1] for stage in np.unique(stages)]
    assert np.all(np.diff(stage_ends) >= -0.01 * scale)
    assert rewards[0] < 0.1 * scale and rewards[-2] > 0.5 * scale
    env.reward_scale = None  # robosuite's "unnormalized": our reward is already in [0, 1]
    assert env.reward() == 1.0
    env.close()


def test_the_users_controller_config_gives_the_same_physics_as_ours():
    actions = np.random.default_rng(3).uniform(-1.0, 1.0, (12, 7))
    states = []
    for env in (
        build("drawer_cycle", controller_configs=basic_panda_config(), **STANDARD),
        make_env("drawer_cycle"),
    ):
        env.reset_episode(3)
        rollout = []
        for action in actions:
            env.step(action)
            rollout.append(np.array(env.sim.get_state().flatten()))
        states.append(np.stack(rollout))
        env.close()
    np.testing.assert_array_equal(states[0], states[1])
