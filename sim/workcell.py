"""What a task's hooks and the scripted experts see of the environment.

:class:`sim.env.Env` passes itself to every task hook (``build``, ``expert``, ``success``, ...)
and to the experts. They need only this much of it, written down as a protocol so that the
tasks and experts import nothing of the environment (the env imports them, never the other way).
"""

from __future__ import annotations

from typing import Any, Mapping, Protocol

import numpy as np


class Workcell(Protocol):
    """The environment as the tasks and experts use it (:class:`sim.env.Env` is one)."""

    cid: int  # the pybullet client, for a task's own contact and joint queries
    robot: Any  # sim.robot.Panda
    objects: Mapping[str, Any]  # name -> sim.env.SceneObject (body, spec, role, spawned)
    task: Any  # sim.tasks.base.Task
    home_tcp: np.ndarray  # (3,) the grasp point at the home pose

    @property
    def dt(self) -> float: ...

    def add_object(self, spec: Any, position: Any, orientation: Any = (0, 0, 0, 1), *, role: str = "distractor") -> str: ...

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]: ...

    def object_position(self, name: str) -> np.ndarray: ...

    def keypoint(self, name: str, key: str) -> np.ndarray: ...

    def describe(self, name: str) -> str: ...

    def names_by_role(self, role: str) -> list[str]: ...
