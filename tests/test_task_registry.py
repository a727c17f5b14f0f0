"""All five tasks are registered, buildable by name, and their experts describe their stages."""

import numpy as np
import pytest

import pamae.tasks
from pamae.common.features import gripper_opening
from pamae.models.model_config import STATE_DIM
from pamae.tasks.base import HIDDEN_GROUP, SHOWN_GROUP
from pamae.tasks.rollout import run_expert_episode
from pamae.tasks.sim import SIMULATION_TIMESTEP, macros, robosuite


@pytest.mark.parametrize("task_id", pamae.tasks.TASK_IDS)
def test_task_is_registered_and_built_through_robosuite_make(task_id):
    spec = pamae.tasks.get_task(task_id)
    env = robosuite.make(spec.env_name, robots="Panda")
    assert env.action_dim == 7 and env.task_id == task_id
    env.close()


@pytest.mark.parametrize("task_id", pamae.tasks.TASK_IDS)
def test_every_expert_stage_has_a_coarse_phase(task_id):
    expert = pamae.tasks.get_task(task_id).expert_cls
    assert len(expert.stage_phases) == len(expert.stages)
    assert set(expert.stage_phases) == {0, 1, 2}


def test_physics_step_divides_the_control_step():
    env = pamae.tasks.make_env("shelf_insert")
    assert env.model_timestep == SIMULATION_TIMESTEP == env.sim.model.opt.timestep
    assert env.control_timestep / env.model_timestep == 10
    env.close()


def test_a_physics_step_that_does_not_divide_the_control_step_is_refused(monkeypatch):
    monkeypatch.setattr(macros, "SIMULATION_TIMESTEP", 0.004)  # 50 ms / 4 ms = 12.5 substeps
    with pytest.raises(ValueError, match="physics step 0.004 s does not divide the control step 0.05 s"):
        pamae.tasks.make_env("shelf_insert")


def test_robot_state_is_continuous_along_an_expert_episode():
    """Position, the eef rotation's first two matrix columns, the fingers; no sign flips."""
    env = pamae.tasks.make_env("table_cleaning")
    record = run_expert_episode(env, pamae.tasks.get_task("table_cleaning").expert_cls(env), seed=3)
    states = np.array(record.robot_states)
    assert states.shape[1] == STATE_DIM
    columns = states[:, 3:9].reshape(-1, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(columns, axis=2), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.einsum("ti,ti->t", columns[:, 0], columns[:, 1]), 0.0, atol=1e-5)
    assert np.abs(np.diff(states[:, 3:9], axis=0)).max() < 0.2  # one 50 ms step turns the hand little
    state = env.robot_state()
    np.testing.assert_allclose(state[3:9], env.eef_mat_world()[:, :2].T.ravel(), atol=1e-6)
    assert gripper_opening(state) == pytest.approx(env.gripper_opening(), abs=1e-6)
    env.close()


def _first_steps(env, expert, seed: int, steps: int = 30) -> tuple[np.ndarray, dict, np.ndarray]:
    """The initial MuJoCo state, the episode's meta, and the expert's first actions."""
    env.reset_episode(seed)
    expert.reset()
    state, meta = np.array(env.sim.get_state().flatten()), dict(env.get_ep_meta())
    actions = []
    for _ in range(steps):
        actions.append(expert.act())
        env.step(actions[-1])
    return state, meta, np.array(actions)


@pytest.mark.parametrize("task_id", pamae.tasks.TASK_IDS)
def test_an_episode_is_a_pure_function_of_its_seed(task_id):
    env = pamae.tasks.make_env(task_id)
    expert = pamae.tasks.get_task(task_id).expert_cls(env)
    state_a, meta_a, actions_a = _first_steps(env, expert, 7)
    state_b, meta_b, actions_b = _first_steps(env, expert, 7)
    state_c, meta_c, _ = _first_steps(env, expert, 8)
    env.close()
    np.testing.assert_array_equal(state_a, state_b)
    np.testing.assert_array_equal(actions_a, actions_b)
    assert meta_a == meta_b
    assert meta_a != meta_c
    assert np.abs(state_a - state_c).max() > 1e-3  # another seed starts the objects elsewhere


def test_unknown_task_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown task 'dishes'; known tasks: cup_upright, drawer_cycle"):
        pamae.tasks.get_task("dishes")


def meta_values(env, seeds, skip: tuple[str, ...] = ()) -> np.ndarray:
    """Every continuous number of each episode's meta (but `skip`), one row per seed."""
    rows = []
    for seed in seeds:
        env.reset_episode(seed)
        meta = env.get_ep_meta()
        kept = [v for k, v in sorted(meta.items()) if isinstance(v, list | float) and k not in skip]
        rows.append(np.concatenate([np.ravel(value) for value in kept]))
    return np.array(rows, dtype=float)


@pytest.mark.parametrize("task_id", pamae.tasks.TASK_IDS)
def test_randomization_factor_shrinks_the_continuous_ranges(task_id):
    seeds = range(12)
    full = pamae.tasks.make_env(task_id)
    narrow = pamae.tasks.make_env(task_id, randomization=0.2)
    skip = ("object_xy",)  # T.C.'s layout keeps its corner permutation: see its own test
    spread_full = meta_values(full, seeds, skip).std(axis=0)
    spread_narrow = meta_values(narrow, seeds, skip).std(axis=0)
    full.close()
    narrow.close()
    varied = spread_full > 1e-6
    assert varied.any()
    # a fifth of each range: about a fifth of the spread
    assert np.median(spread_narrow[varied] / spread_full[varied]) < 0.5


@pytest.mark.parametrize("value", [0.0, 1.5])
def test_randomization_outside_unit_interval_is_refused(value):
    with pytest.raises(ValueError, match=f"randomization must be in \\(0, 1\\], got {value}"):
        pamae.tasks.make_env("shelf_insert", randomization=value)


def test_cameras_draw_the_robot_with_its_collision_geoms():
    env = pamae.tasks.make_env("shelf_insert")
    model = env.sim.model
    robot_root = model.body_rootid[model.body_name2id(env.robots[0].robot_model.root_body)]
    groups = set(model.geom_group[model.body_rootid[model.geom_bodyid] == robot_root].tolist())
    env.close()
    assert groups == {HIDDEN_GROUP, SHOWN_GROUP}  # visual meshes hidden, collision shapes drawn
