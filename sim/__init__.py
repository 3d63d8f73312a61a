"""The simulated workcell: pybullet physics and rendering, a Franka Panda, the object
library, calibrated cameras, object-centric perception and the tasks.

Imports no other package of this project (the dependency direction in README.md, checked by tests/test_layering.py).
"""

from sim.camera import VIEWS, Camera, Intrinsics, make_camera
from sim.env import Env, ObstacleRequest, Perturbation
from sim.follower import WaypointFollower
from sim.episode import EpisodeResult, expert_policy, idle_policy, random_policy, run_episode
from sim.tasks import make_task, task_class, task_names
from sim.types import ACTION_DIM, COLLISION_PARTS, STATE_DIM, Observation, RobotState, StepInfo

__all__ = [
    "ACTION_DIM", "COLLISION_PARTS", "STATE_DIM", "VIEWS", "Camera", "Env", "EpisodeResult", "Intrinsics",
    "Observation", "ObstacleRequest", "Perturbation", "RobotState", "StepInfo",
    "WaypointFollower", "expert_policy", "idle_policy", "make_camera", "random_policy", "make_task", "run_episode", "task_class", "task_names",
]
