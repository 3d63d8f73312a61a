"""The paper's ``tape_to_drawer``: put the tape roll into the open drawer, then close it.

Variation: the cabinet's position and yaw (facing the robot), how far the drawer is open,
the tape's position. The expert grasps the tape's wall from above, drops it into the
exposed part of the drawer, then pushes the drawer shut.
Success: the tape inside the drawer's box and the drawer within 1.5 cm of closed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.objects import ObjectSpec
from sim.tasks._util import down_quat, rotate_xy, yaw_quat
from sim.tasks.base import APPROACH, TRANSFER, Task, Waypoint
from sim.tasks.close_drawer import CLOSED_TOLERANCE, drawer_open, push_closed, set_drawer_friction
from sim.types import GRIPPER_CLOSED, GRIPPER_OPEN

TAPE_COLORS = ("yellow", "blue", "white", "green")
CABINET_COLORS = ("white", "brown", "gray")


def drawer_box(env, name: str = "drawer") -> tuple[float, float, float]:
    """Inner half-depth, inner half-width and wall height of a drawer (from its size)."""
    d = env.objects[name].spec.dims
    gap = 0.003
    dd, dw, dh = d["depth"] - d["wall"] - gap, d["width"] - 2 * d["wall"] - 2 * gap, d["height"] - 2 * d["wall"] - 2 * gap
    return dd / 2 - d["drawer_wall"], dw / 2 - d["drawer_wall"], dh


def inside_drawer(env, obj: str, name: str = "drawer") -> bool:
    floor = env.keypoint(name, "interior")
    half_d, half_w, h = drawer_box(env, name)
    rel = env.object_position(obj) - floor
    local = rotate_xy(rel[:2], -env.task.variation["yaw"])
    return bool(abs(local[0]) < half_d and abs(local[1]) < half_w and -0.01 < rel[2] < h)


@dataclass
class TapeToDrawer(Task):
    name = "tape_to_drawer"
    description = "Put the tape roll into the open drawer and close the drawer."
    target_categories = ("tape", "drawer")
    max_steps = 220

    def sample_variation(self, rng: np.random.Generator) -> dict:
        return {
            "position": [float(rng.uniform(0.70, 0.75)), float(rng.uniform(0.06, 0.18))],
            "yaw": float(np.deg2rad(rng.uniform(-10, 10))),
            "open": float(rng.uniform(0.17, 0.19)),
            "tape": [float(rng.uniform(0.40, 0.52)), float(rng.uniform(-0.28, -0.14))],
            "tape_color": TAPE_COLORS[int(rng.integers(len(TAPE_COLORS)))],
            "color": CABINET_COLORS[int(rng.integers(len(CABINET_COLORS)))],
        }

    def build(self, env) -> None:
        v = self.variation
        tape_size = {"outer_radius": 0.045, "inner_radius": 0.034, "height": 0.04} if v.get("instance") else {}
        env.add_object(ObjectSpec(name="tape", category="tape", color=v["tape_color"], size=tape_size),
                       (*v["tape"], 0.0), role="target")
        env.add_object(ObjectSpec(name="drawer", category="drawer", color=v["color"]),
                       (*v["position"], 0.0), yaw_quat(v["yaw"]), role="target")
        env.objects["drawer"].spawned.set_joint_position(env.cid, v["open"], "drawer")
        set_drawer_friction(env)

    def instruction(self, env) -> str:
        return f"put {env.describe('tape')} in {env.describe('drawer')} and close it"

    def path_endpoints(self, env):
        return env.object_position("tape")[:2], env.keypoint("drawer", "interior")[:2]

    def expert(self, env):
        v = self.variation
        tape = env.object_position("tape")
        dims = env.objects["tape"].spec.dims
        rim_r = 0.5 * (dims["outer_radius"] + dims["inner_radius"])
        floor = env.keypoint("drawer", "interior")
        pull = np.array([*rotate_xy(np.array([-1.0, 0.0]), v["yaw"]), 0.0])
        half_d, _, _ = drawer_box(env)
        opening = drawer_open(env)
        drop_center = floor + pull * (half_d - opening / 2 + 0.01)
        # Grasp the wall on the side toward the robot (-x), fingers closing radially: the
        # hand's long axis then runs along x, away from the open drawer beside the tape.
        side = np.array([-1.0, 0.0])
        q = down_quat(math.atan2(side[1], side[0]))
        grasp = np.array([*(tape[:2] + side * rim_r), tape[2] + dims["height"] - 0.012])
        yield Waypoint(grasp + [0, 0, 0.10], q, speed=0.3, phase=APPROACH)
        yield Waypoint(grasp, q, speed=0.15)
        yield Waypoint(grasp, q, gripper=GRIPPER_CLOSED, hold=3)
        carry_z = env.keypoint("drawer", "top")[2] + dims["height"] + 0.05
        yield Waypoint(np.array([*grasp[:2], carry_z]), q, gripper=GRIPPER_CLOSED, speed=0.2)
        above = np.array([*(drop_center[:2] + side * rim_r), carry_z])
        yield Waypoint(above, q, gripper=GRIPPER_CLOSED, speed=0.25, phase=TRANSFER)
        release = np.array([above[0], above[1], floor[2] + dims["height"] - 0.012 + 0.012])
        yield Waypoint(release, q, gripper=GRIPPER_CLOSED, speed=0.12)
        yield Waypoint(release, q, gripper=GRIPPER_OPEN, hold=4)
        yield Waypoint(above, q, speed=0.2)
        yield from push_closed(env)

    def success(self, env) -> bool:
        return drawer_open(env) < CLOSED_TOLERANCE and inside_drawer(env, "tape")


TASK = TapeToDrawer
