"""The task registry: the paper's four real-world tasks and RLBench-style tasks.

One module per task; each defines one :class:`sim.tasks.base.Task` subclass.
"""

from __future__ import annotations

import importlib

from sim.tasks.base import Task, Waypoint

# Task name -> module under sim.tasks (the class is the module's ``TASK``).
TASK_MODULES: dict[str, str] = {
    "pour": "pour",
    "bottle_upright": "bottle_upright",
    "tape_to_drawer": "tape_to_drawer",
    "brush": "brush",
    "reach_target": "reach_target",
    "pick_and_lift": "pick_and_lift",
    "push_button": "push_button",
    "close_drawer": "close_drawer",
}


def task_names() -> list[str]:
    return list(TASK_MODULES)


def task_class(name: str) -> type[Task]:
    if name not in TASK_MODULES:
        raise ValueError(f"unknown task {name!r}; tasks: {', '.join(TASK_MODULES)}")
    return importlib.import_module(f"sim.tasks.{TASK_MODULES[name]}").TASK


def make_task(name: str) -> Task:
    return task_class(name)()


__all__ = ["Task", "Waypoint", "TASK_MODULES", "task_names", "task_class", "make_task"]
