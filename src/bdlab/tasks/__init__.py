"""The QD tasks: ``walker``, ``ant``, ``ant-omni``, ``halfcheetah``, ``hopper``
(pybullet) and ``point-omni`` (numpy).

>>> task = get_task("ant-omni")
>>> env = make_env(task)          # a gymnasium.Env

Locomotion tasks have two simulators with bit-identical episodes: ``fast``
(the default, :mod:`bdlab.tasks.bullet`) and ``reference``
(``pybullet_envs_gymnasium``, :mod:`bdlab.tasks.locomotion`).
"""

from __future__ import annotations

from bdlab.tasks.base import SIMULATORS, Task, TaskError
from bdlab.tasks.locomotion import TASKS as _LOCOMOTION
from bdlab.tasks.point import TASK as _POINT

TASKS: dict[str, Task] = {**_LOCOMOTION, _POINT.name: _POINT}
"""Every task bdlab knows, by name."""


def get_task(name: str, descriptor_bounds=None, simulator: str = "fast") -> Task:
    """The task called ``name``, optionally with other raw descriptor bounds
    or the ``reference`` simulator."""
    if name not in TASKS:
        raise TaskError(f"unknown task {name!r}; choose one of {sorted(TASKS)}")
    task = TASKS[name]
    if descriptor_bounds is not None:
        task = task.with_descriptor_bounds(descriptor_bounds)
    if simulator != task.simulator:
        task = task.with_simulator(simulator)
    return task


def make_env(task: Task | str, render_mode: str | None = None, **size):
    """A fresh gymnasium env of a task.

    Args:
        task: a Task or a task name.
        render_mode: None, or ``"rgb_array"``: ``env.render()`` then returns
            the current frame ``(height, width, 3)`` uint8, drawn offscreen.
            Rendering never changes an episode.
        **size: ``width`` and ``height`` of a frame in pixels (default 240 x
            180; 240 x 240 on point-omni).

    Returns:
        The env (a ``gymnasium.Env``).
    """
    if isinstance(task, str):
        task = get_task(task)
    if task.name == _POINT.name:
        from bdlab.tasks.point import PointOmniEnv

        return PointOmniEnv(task, render_mode, **size)
    if task.simulator == "reference":
        from bdlab.tasks.locomotion import QDLocomotionEnv

        return QDLocomotionEnv(task, render_mode, **size)
    from bdlab.tasks.bullet import BulletLocomotionEnv

    return BulletLocomotionEnv(task, render_mode, **size)


def _make_registered(name: str, render_mode: str | None = None, **size):
    return make_env(get_task(name), render_mode, **size)


def register_gym_ids() -> None:
    """Register every task under its ``bdlab/...`` gymnasium id (idempotent)."""
    import gymnasium

    for task in TASKS.values():
        if task.gym_id not in gymnasium.registry:
            gymnasium.register(
                id=task.gym_id,
                entry_point="bdlab.tasks:_make_registered",
                kwargs={"name": task.name},
                max_episode_steps=task.episode_length,
                disable_env_checker=True,
            )


__all__ = [
    "SIMULATORS",
    "TASKS",
    "Task",
    "TaskError",
    "get_task",
    "make_env",
    "register_gym_ids",
]
