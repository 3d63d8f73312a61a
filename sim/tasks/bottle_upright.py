"""The paper's ``bottle_upright``: grasp a lying bottle and stand it up.

Variation: the bottle's position (the paper keeps its orientation fixed: lying along x,
its bottom toward the robot) and colour. The expert grasps the body from above, lifts,
turns the hand from pointing down to pointing forward (the bottle's bottom then points
down), sets it on the table, lets go and backs away.
Success: the bottle's axis within 15 degrees of vertical, resting on the table, released.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from sim.objects import ObjectSpec
from sim.tasks._util import down_quat
from sim.tasks.base import APPROACH, TRANSFER, Task, Waypoint
from sim.types import GRIPPER_CLOSED, GRIPPER_OPEN

COLORS = ("green", "blue", "red", "white", "brown")
UPRIGHT_DEG = 15.0
LYING = Rotation.from_euler("y", 90, degrees=True)  # local z (the axis) along world +x


def tilt_deg(env, name: str = "bottle") -> float:
    _, quat = env.object_pose(name)
    axis = Rotation.from_quat(quat).apply([0.0, 0.0, 1.0])
    return math.degrees(math.acos(np.clip(axis[2], -1.0, 1.0)))


@dataclass
class BottleUpright(Task):
    name = "bottle_upright"
    description = "Grasp the bottle lying on the table and stand it upright."
    target_categories = ("bottle",)
    max_steps = 140

    def sample_variation(self, rng: np.random.Generator) -> dict:
        return {
            "position": [float(rng.uniform(0.40, 0.55)), float(rng.uniform(-0.20, 0.20))],
            "color": COLORS[int(rng.integers(len(COLORS)))],
        }

    def build(self, env) -> None:
        v = self.variation
        size = {"radius": 0.027, "height": 0.18} if v.get("instance") else {}
        spec = ObjectSpec(name="bottle", category="bottle", color=v["color"], size=size)
        radius = spec.dims["radius"]
        env.add_object(spec, (v["position"][0], v["position"][1], radius + 0.001), LYING.as_quat(), role="target")
        # A real bottle lying on a table stays put; pybullet's cylinder contact lets it drift
        # and roll away without rolling resistance.
        p.changeDynamics(env.objects["bottle"].body, -1, rollingFriction=0.002, spinningFriction=0.002, physicsClientId=env.cid)

    def instruction(self, env) -> str:
        return f"stand {env.describe('bottle')} upright"

    def expert(self, env):
        # The Panda's wrist cannot pitch the hand 90 degrees from pointing down at these
        # heights, so the hand grasps tilted 45 degrees back and places tilted 45 forward.
        body = env.keypoint("bottle", "body")
        bottom = env.keypoint("bottle", "bottom")
        grip_to_bottom = float(np.linalg.norm(body - bottom))
        down = Rotation.from_quat(down_quat(math.pi / 2))  # fingers across the axis (along y)
        q_grasp = (Rotation.from_euler("y", 45, degrees=True) * down).as_quat()
        q_place = (Rotation.from_euler("y", -45, degrees=True) * down).as_quat()
        approach = Rotation.from_quat(q_grasp).apply([0.0, 0.0, 1.0])
        grasp = body.copy()
        yield Waypoint(grasp - approach * 0.10, q_grasp, speed=0.3, phase=APPROACH)
        yield Waypoint(grasp, q_grasp, speed=0.15)
        yield Waypoint(grasp, q_grasp, gripper=GRIPPER_CLOSED, hold=3)
        lifted = grasp + [0, 0, 0.06 + grip_to_bottom]
        yield Waypoint(lifted, q_grasp, gripper=GRIPPER_CLOSED, speed=0.2)
        place = np.array([float(np.clip(grasp[0] + 0.08, 0.58, 0.66)), grasp[1], grip_to_bottom + 0.008])
        yield Waypoint(place + [0, 0, 0.06], q_place, gripper=GRIPPER_CLOSED, speed=0.2, angular_speed=1.0,
                       phase=TRANSFER)
        yield Waypoint(place, q_place, gripper=GRIPPER_CLOSED, speed=0.1, hold=2)
        yield Waypoint(place, q_place, gripper=GRIPPER_OPEN, hold=4)
        back = Rotation.from_quat(q_place).apply([0.0, 0.0, -1.0])
        yield Waypoint(place + back * 0.10, q_place, speed=0.15, hold=4)

    def success(self, env) -> bool:
        body = env.objects["bottle"].body
        if env.robot.grasped_body == body:
            return False
        lin, ang = p.getBaseVelocity(body, physicsClientId=env.cid)
        resting = np.linalg.norm(lin) < 0.03 and np.linalg.norm(ang) < 0.3
        on_table = env.object_position("bottle")[2] < 0.02
        return bool(resting and on_table and tilt_deg(env) < UPRIGHT_DEG)


TASK = BottleUpright
