"""RLBench ``close_drawer``: push the open drawer shut.

Variation: the cabinet's position and yaw (facing the robot within +-15 degrees) and how
far the drawer is open. Success: the drawer within 1.5 cm of closed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sim.objects import ObjectSpec
from sim.tasks._util import down_quat, rotate_xy, yaw_quat
from sim.tasks.base import Task, Waypoint
from sim.types import GRIPPER_CLOSED

CLOSED_TOLERANCE = 0.015
COLORS = ("white", "brown", "gray", "silver")


DRAWER_FRICTION = 8.0  # N of sliding resistance: a bump does not shut a real drawer


def set_drawer_friction(env, name: str = "drawer", force: float = DRAWER_FRICTION) -> None:
    spawned = env.objects[name].spawned
    p.setJointMotorControl2(spawned.body_id, spawned.drawer_joint, p.VELOCITY_CONTROL, targetVelocity=0.0,
                            force=force, physicsClientId=env.cid)


def drawer_open(env, name: str = "drawer") -> float:
    return env.objects[name].spawned.joint_position(env.cid, "drawer")


def push_closed(env, name: str = "drawer"):
    """Waypoints that push a drawer shut from in front of its handle (gripper closed)."""
    yaw = env.task.variation["yaw"]
    pull = np.array([*rotate_xy(np.array([-1.0, 0.0]), yaw), 0.0])  # the drawer's opening direction
    handle = env.keypoint(name, "handle")
    opening = drawer_open(env, name)
    q = down_quat(yaw + np.pi / 2)  # fingers closing across the handle bar
    start = handle + pull * 0.05
    yield Waypoint(start + [0, 0, 0.10], q, gripper=GRIPPER_CLOSED, speed=0.3)
    yield Waypoint(start, q, gripper=GRIPPER_CLOSED, speed=0.2)
    yield Waypoint(handle - pull * (opening + 0.01), q, gripper=GRIPPER_CLOSED, speed=0.12, hold=2)
    yield Waypoint(handle - pull * (opening - 0.06) + [0, 0, 0.02], q, gripper=GRIPPER_CLOSED, speed=0.2)


@dataclass
class CloseDrawer(Task):
    name = "close_drawer"
    description = "Push the open drawer of the cabinet closed."
    target_categories = ("drawer",)
    max_steps = 100

    def sample_variation(self, rng: np.random.Generator) -> dict:
        return {
            "position": [float(rng.uniform(0.70, 0.76)), float(rng.uniform(-0.15, 0.15))],
            "yaw": float(np.deg2rad(rng.uniform(-15, 15))),
            "open": float(rng.uniform(0.10, 0.17)),
            "color": COLORS[int(rng.integers(len(COLORS)))],
        }

    def build(self, env) -> None:
        v = self.variation
        size = {"width": 0.32, "height": 0.14} if v.get("instance") else {}
        spec = ObjectSpec(name="drawer", category="drawer", color=v["color"], size=size)
        env.add_object(spec, (*v["position"], 0.0), yaw_quat(v["yaw"]), role="target")
        env.objects["drawer"].spawned.set_joint_position(env.cid, v["open"], "drawer")
        set_drawer_friction(env)

    def instruction(self, env) -> str:
        return f"close {env.describe('drawer')}"

    def expert(self, env):
        yield from push_closed(env)

    def success(self, env) -> bool:
        return drawer_open(env) < CLOSED_TOLERANCE


TASK = CloseDrawer
