"""The QD tasks: ``walker``, ``ant``, ``ant-omni`` (pybullet) and ``point-omni`` (numpy).

>>> task = get_task("ant-omni")
>>> env = make_env(task)          # a gymnasium.Env
"""

from __future__ import annotations

from bdlab.tasks.base import Task, TaskError
from bdlab.tasks.locomotion import TASKS as _LOCOMOTION
from bdlab.tasks.point import TASK as _POINT

TASKS: dict[str, Task] = {**_LOCOMOTION, _POINT.name: _POINT}
"""Every task bdlab knows, by name."""


def get_task(name: str, descriptor_bounds=None) -> Task:
    """The task called ``name``, optionally with other raw descriptor bounds."""
    if name not in TASKS:
        raise TaskError(f"unknown task {name!r}; choose one of {sorted(TASKS)}")
    task = TASKS[name]
    if descriptor_bounds is not None:
        task = task.with_descriptor_bounds(descriptor_bounds)
    return task


def make_env(task: Task | str):
    """A fresh gymnasium env of ``task`` (a Task or a task name)."""
    if isinstance(task, str):
        task = get_task(task)
    if task.name == _POINT.name:
        from bdlab.tasks.point import PointOmniEnv

        return PointOmniEnv(task)
    from bdlab.tasks.locomotion import QDLocomotionEnv

    return QDLocomotionEnv(task)


def _make_registered(name: str):
    return make_env(get_task(name))


def register_gym_ids() -> None:
    """Register every task under its ``bdlab/...`` gymnasium id (idempotent)."""
    import gymnasium

    for task in TASKS.values():
        if task.gym_id not in gymnasium.registry:
            gymnasium.register(
                id=task.gym_id,
                entry_point="bdlab.tasks:_make_registered",
                kwargs={"name": task.name},
                disable_env_checker=True,
            )


__all__ = ["TASKS", "Task", "TaskError", "get_task", "make_env", "register_gym_ids"]
