"""The paper's ``pour``: grasp the bowl holding small spheres and pour them into the pan.

Variation (the paper's red lines): the bowl on the robot's right and the pan on its left,
positions drawn in boxes, the pan's handle yaw. Nine 8 mm spheres rest in the bowl.
The expert grasps the bowl's wall on the side away from the pan, carries it over the
pan and tips it about the horizontal axis across the carrying direction.
Success: at least half of the spheres inside the pan (within its inner radius and below
its rim).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from sim.objects import ObjectSpec
from sim.tasks._util import down_quat, yaw_quat
from sim.tasks.base import APPROACH, TRANSFER, Task, Waypoint
from sim.types import GRIPPER_CLOSED

N_SPHERES = 9
BOWL_COLORS = ("white", "blue", "red", "green", "yellow")
PAN_COLORS = ("black", "gray", "silver")
TILT = math.radians(125)


def spheres_in(env, vessel: str) -> int:
    """Spheres whose centre lies inside ``vessel`` (radius and rim from its size)."""
    pos, _ = env.object_pose(vessel)
    dims = env.objects[vessel].spec.dims
    inner = dims["radius"] - dims["wall"]
    count = 0
    for name in env.names_by_role("content"):
        c = env.object_position(name)
        if np.hypot(*(c[:2] - pos[:2])) < inner and pos[2] - 0.01 < c[2] < pos[2] + dims["height"]:
            count += 1
    return count


@dataclass
class Pour(Task):
    name = "pour"
    description = "Grasp the bowl holding small spheres and pour them into the pan."
    target_categories = ("bowl", "pan")
    max_steps = 160

    def sample_variation(self, rng: np.random.Generator) -> dict:
        return {
            "bowl": [float(rng.uniform(0.45, 0.60)), float(rng.uniform(-0.28, -0.14))],
            "pan": [float(rng.uniform(0.48, 0.62)), float(rng.uniform(0.10, 0.24))],
            "pan_yaw": float(rng.uniform(np.pi / 4, 3 * np.pi / 4)),
            "bowl_color": BOWL_COLORS[int(rng.integers(len(BOWL_COLORS)))],
            "pan_color": PAN_COLORS[int(rng.integers(len(PAN_COLORS)))],
        }

    def build(self, env) -> None:
        v = self.variation
        bowl_size = {"radius": 0.07, "height": 0.055, "bottom_radius": 0.04} if v.get("instance") else {}
        bowl = ObjectSpec(name="bowl", category="bowl", color=v["bowl_color"], size=bowl_size)
        pan = ObjectSpec(name="pan", category="pan", color=v["pan_color"])
        env.add_object(bowl, (*v["bowl"], 0.0), role="target")
        env.add_object(pan, (*v["pan"], 0.0), yaw_quat(v["pan_yaw"]), role="target")
        floor = env.keypoint("bowl", "inner_bottom")
        r = 0.008
        offsets = [(-0.018, -0.018), (-0.018, 0), (-0.018, 0.018), (0, -0.018), (0, 0), (0, 0.018),
                   (0.018, -0.018), (0.018, 0), (0.018, 0.018)]
        for i, (dx, dy) in enumerate(offsets[:N_SPHERES]):
            spec = ObjectSpec(name=f"sphere_{i + 1}", category="sphere", color="orange", size={"radius": r})
            env.add_object(spec, (floor[0] + dx, floor[1] + dy, floor[2] + 0.002 + (i % 3) * 0.001), role="content")

    def instruction(self, env) -> str:
        return f"pour the contents of {env.describe('bowl')} into {env.describe('pan')}"

    def expert(self, env):
        bowl, pan = env.object_position("bowl"), env.object_position("pan")
        dims = env.objects["bowl"].spec.dims
        away = (bowl - pan)[:2] / np.linalg.norm((bowl - pan)[:2])  # pan -> bowl
        rim_r = dims["radius"] - dims["wall"] / 2
        grasp = np.array([*(bowl[:2] + away * rim_r), bowl[2] + dims["height"] - 0.015])
        closing = math.atan2(away[1], away[0])
        q = down_quat(closing)
        yield Waypoint(grasp + [0, 0, 0.10], q, speed=0.3, phase=APPROACH)
        yield Waypoint(grasp, q, speed=0.15)
        yield Waypoint(grasp, q, gripper=GRIPPER_CLOSED, hold=3)
        lift = grasp + [0, 0, 0.14]
        yield Waypoint(lift, q, gripper=GRIPPER_CLOSED, speed=0.15)
        over = np.array([*(pan[:2] + away * (rim_r + 0.01)), lift[2]])
        yield Waypoint(over, q, gripper=GRIPPER_CLOSED, speed=0.2, phase=TRANSFER)
        # Tip about the horizontal axis across the carrying direction (opening toward the pan).
        axis = np.cross([*away, 0.0], [0.0, 0.0, 1.0])
        tipped = (Rotation.from_rotvec(axis * TILT) * Rotation.from_quat(q)).as_quat()
        yield Waypoint(over, tipped, gripper=GRIPPER_CLOSED, angular_speed=1.5, hold=8)
        yield Waypoint(over, q, gripper=GRIPPER_CLOSED, angular_speed=1.5, hold=2)

    def success(self, env) -> bool:
        return spheres_in(env, "pan") >= math.ceil(N_SPHERES / 2)

    def spilled(self, env) -> int:
        return len(env.names_by_role("content")) - spheres_in(env, "pan") - spheres_in(env, "bowl")


TASK = Pour
