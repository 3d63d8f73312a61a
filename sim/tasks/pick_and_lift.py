"""RLBench ``pick_and_lift``: grasp the named cube among distractor cubes and lift it.

Variation: the target's colour, positions and yaws of three cubes. Success: the target
cube held by the gripper with its bottom at least 0.15 m above the table (RLBench checks
the cube inside a lift-target region above the table).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.objects import ObjectSpec
from sim.tasks._util import aabb, body_yaw, down_quat, spread_positions, yaw_quat
from sim.tasks.base import Task, Waypoint
from sim.types import GRIPPER_CLOSED

COLORS = ("red", "green", "blue", "yellow", "orange", "purple")
LIFT_HEIGHT = 0.15


@dataclass
class PickAndLift(Task):
    name = "pick_and_lift"
    description = "Pick up the named cube (others of different colours nearby) and lift it 15 cm."
    target_categories = ("cube",)
    max_steps = 120

    def sample_variation(self, rng: np.random.Generator) -> dict:
        colors = rng.choice(len(COLORS), size=3, replace=False)
        xy = spread_positions(rng, 3, (0.38, -0.28), (0.66, 0.28), 0.12)
        return {
            "colors": [COLORS[i] for i in colors],
            "positions": [[float(a), float(b)] for a, b in xy],
            "yaws": [float(y) for y in rng.uniform(-np.pi / 4, np.pi / 4, size=3)],
        }

    def build(self, env) -> None:
        v = self.variation
        edge = 0.05 if not v.get("instance") else 0.04
        for i, (color, xy, yaw) in enumerate(zip(v["colors"], v["positions"], v["yaws"])):
            name = "cube" if i == 0 else f"cube_{i + 1}"
            spec = ObjectSpec(name=name, category="cube", color=color, size={"size": edge}, mass=0.08)
            env.add_object(spec, (xy[0], xy[1], 0.0005), yaw_quat(yaw), role="target" if i == 0 else "distractor")

    def instruction(self, env) -> str:
        return f"pick up the {self.variation['colors'][0]} cube and lift it"

    def expert(self, env):
        pos, quat = env.object_pose("cube")
        lo, hi = aabb(env, "cube")
        q = down_quat(body_yaw(quat))
        grasp = np.array([pos[0], pos[1], 0.5 * (hi[2] + lo[2])])
        yield Waypoint(grasp + [0, 0, 0.12], q, speed=0.3)
        yield Waypoint(grasp + [0, 0, 0.002], q, speed=0.15)
        yield Waypoint(grasp + [0, 0, 0.002], q, gripper=GRIPPER_CLOSED, hold=4)
        yield Waypoint(grasp + [0, 0, LIFT_HEIGHT + 0.06], q, gripper=GRIPPER_CLOSED, speed=0.2, hold=2)

    def success(self, env) -> bool:
        cube = env.objects["cube"].body
        return env.robot.grasped_body == cube and env.object_position("cube")[2] > LIFT_HEIGHT


TASK = PickAndLift
