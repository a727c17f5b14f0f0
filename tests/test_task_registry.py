"""All five tasks are registered, buildable by name, and their experts describe their stages."""

import pytest

import pamae.tasks
from pamae.sim import robosuite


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


def test_unknown_task_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown task 'dishes'; known tasks: cup_upright, drawer_cycle"):
        pamae.tasks.get_task("dishes")
