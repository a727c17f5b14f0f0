"""The five multi-stage tasks. Importing this package registers them with robosuite."""

import pamae.tasks.sim  # noqa: F401 - robosuite's settings must be in place before any task imports it
from pamae.tasks import cup_upright, drawer_cycle, lid_open, shelf_insert, table_cleaning  # noqa: F401
from pamae.tasks.registry import TASKS, TaskSpec, get_task, make_env

TASK_IDS = ("table_cleaning", "drawer_cycle", "lid_open", "shelf_insert", "cup_upright")

__all__ = ["TASKS", "TASK_IDS", "TaskSpec", "get_task", "make_env"]
