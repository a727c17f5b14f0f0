"""Task registry: task id -> (robosuite env class, scripted expert class).

Each task module calls `register()` at import; `import pamae.tasks` imports all of them, which
also registers the env classes with robosuite (its metaclass does that on class creation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pamae.tasks.base import PamaeTask
from pamae.tasks.demonstrator import ScriptedExpert
from pamae.tasks.sim import robosuite


@dataclass(frozen=True)
class TaskSpec:
    task_id: str
    env_cls: type[PamaeTask]
    expert_cls: type[ScriptedExpert]

    @property
    def env_name(self) -> str:
        return self.env_cls.__name__

    @property
    def short_name(self) -> str:
        return self.env_cls.short_name


TASKS: dict[str, TaskSpec] = {}


def register(env_cls: type[PamaeTask], expert_cls: type[ScriptedExpert]) -> None:
    if not env_cls.task_id:
        raise ValueError(f"{env_cls.__name__} has no task_id")
    TASKS[env_cls.task_id] = TaskSpec(env_cls.task_id, env_cls, expert_cls)


def get_task(task_id: str) -> TaskSpec:
    """Look up a task by id, with an error that lists the known ids."""
    try:
        return TASKS[task_id]
    except KeyError:
        raise ValueError(f"unknown task {task_id!r}; known tasks: {', '.join(sorted(TASKS))}") from None


def make_env(task_id: str, **env_kwargs: Any) -> PamaeTask:
    """Build a task env through robosuite.make, the same path a user takes."""
    spec = get_task(task_id)
    return robosuite.make(spec.env_name, **env_kwargs)
