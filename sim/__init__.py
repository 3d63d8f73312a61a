"""The simulated workcell: pybullet physics and rendering, a Franka Panda, the object
library, calibrated cameras, object-centric perception and the tasks.

Imports no other package of this project (the dependency direction in README.md, checked by tests/test_layering.py).
"""

import importlib
from typing import TYPE_CHECKING

# Names load on first use: the command line builds its parser from sim.camera's views and the
# task names, and importing the workcell (open3d, trimesh) for that made `lan-o3dp --help` take
# 4.3 s instead of 0.5 s.
_WHERE = {
    "sim.camera": ("VIEWS", "Camera", "Intrinsics", "make_camera"),
    "sim.env": ("Env", "ObstacleRequest", "Perturbation"),
    "sim.follower": ("WaypointFollower",),
    "sim.episode": ("EpisodeResult", "expert_policy", "idle_policy", "random_policy", "run_episode"),
    "sim.tasks": ("make_task", "task_class", "task_names"),
    "sim.types": ("ACTION_DIM", "COLLISION_PARTS", "COLLISION_PHASES", "STATE_DIM", "Observation", "RobotState", "StepInfo"),
}
_MODULE_OF = {name: module for module, names in _WHERE.items() for name in names}

if TYPE_CHECKING:
    from sim.camera import VIEWS, Camera, Intrinsics, make_camera
    from sim.env import Env, ObstacleRequest, Perturbation
    from sim.episode import EpisodeResult, expert_policy, idle_policy, random_policy, run_episode
    from sim.follower import WaypointFollower
    from sim.tasks import make_task, task_class, task_names
    from sim.types import ACTION_DIM, COLLISION_PARTS, COLLISION_PHASES, STATE_DIM, Observation, RobotState, StepInfo


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))


__all__ = sorted(_MODULE_OF)
