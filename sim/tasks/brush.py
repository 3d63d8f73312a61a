"""The paper's ``brush``: grasp the brush and sweep it across the pan's surface.

Variation: the brush's and the pan's positions, the brush's yaw. The expert grasps the
handle from above, lifts, tilts the brush 40 degrees (handle end up, so it clears the
pan's wall), lowers the head's front edge onto the pan's floor and strokes it 9 cm
along the handle's direction.
Success, from measured contact: brush-pan contact points on the pan's floor, recorded at
every physics step, spread at least 6 cm along the stroke.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from sim.objects import ObjectSpec
from sim.tasks._util import down_quat, yaw_quat
from sim.tasks.base import APPROACH, TRANSFER, Task, Waypoint
from sim.types import GRIPPER_CLOSED

STROKE_MIN = 0.06
TILT = math.radians(40)
BRUSH_COLORS = ("red", "blue", "green", "yellow")
PAN_COLORS = ("black", "gray", "silver")


@dataclass
class Brush(Task):
    name = "brush"
    description = "Grasp the brush and sweep it across the pan's surface."
    target_categories = ("brush", "pan")
    max_steps = 180
    contacts: list = field(default_factory=list)

    def sample_variation(self, rng: np.random.Generator) -> dict:
        return {
            "brush": [float(rng.uniform(0.42, 0.52)), float(rng.uniform(-0.30, -0.18))],
            "brush_yaw": float(rng.uniform(-0.3, 0.3)),
            "pan": [float(rng.uniform(0.50, 0.60)), float(rng.uniform(0.05, 0.18))],
            "pan_yaw": float(rng.uniform(np.pi / 4, 3 * np.pi / 4)),
            "brush_color": BRUSH_COLORS[int(rng.integers(len(BRUSH_COLORS)))],
            "pan_color": PAN_COLORS[int(rng.integers(len(PAN_COLORS)))],
        }

    def build(self, env) -> None:
        v = self.variation
        size = {"head_length": 0.045, "head_width": 0.07, "handle_length": 0.14} if v.get("instance") else {}
        env.add_object(ObjectSpec(name="brush", category="brush", color=v["brush_color"], size=size),
                       (*v["brush"], 0.0), yaw_quat(v["brush_yaw"]), role="target")
        env.add_object(ObjectSpec(name="pan", category="pan", color=v["pan_color"]),
                       (*v["pan"], 0.0), yaw_quat(v["pan_yaw"]), role="target")

    def instruction(self, env) -> str:
        return f"brush {env.describe('pan')} with {env.describe('brush')}"

    def reset_measurements(self) -> None:
        self.contacts = []

    def on_substep(self, env) -> None:
        contacts = p.getContactPoints(env.objects["brush"].body, env.objects["pan"].body, physicsClientId=env.cid)
        if not contacts:
            return
        floor = env.keypoint("pan", "inner_bottom")[2]
        for c in contacts:
            if c[6][2] < floor + 0.01:  # on the pan's floor, not its wall or rim
                self.contacts.append(c[6][:2])

    def stroke_length(self) -> float:
        """Extent of the measured floor contacts along their main direction (metres)."""
        if len(self.contacts) < 2:
            return 0.0
        pts = np.asarray(self.contacts)
        centred = pts - pts.mean(0)
        direction = np.linalg.svd(centred, full_matrices=False)[2][0]
        proj = centred @ direction
        return float(proj.max() - proj.min())

    def expert(self, env):
        v = self.variation
        yaw = v["brush_yaw"]
        u = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # handle end -> head (local +x)
        handle = env.keypoint("brush", "handle")
        q0 = down_quat(yaw + math.pi / 2)  # fingers across the handle
        # Everything from privileged poses before the first yield: the brush moves later.
        # Tilt about w = z x u: the handle end (-u) rises.
        tilt = Rotation.from_rotvec(np.cross([0, 0, 1.0], u) * TILT)
        q1 = (tilt * Rotation.from_quat(q0)).as_quat()
        dims = env.objects["brush"].spec.dims
        edge0 = env.keypoint("brush", "bristles") + u * (dims["head_length"] / 2 - 0.004)
        offset = tilt.apply(handle - edge0)  # TCP relative to the head's front bottom edge
        pan_floor = env.keypoint("pan", "inner_bottom")
        start = pan_floor - u * 0.045 - [0, 0, 0.004]
        end = pan_floor + u * 0.045 - [0, 0, 0.004]
        q0 = down_quat(yaw + math.pi / 2)  # fingers across the handle
        yield Waypoint(handle + [0, 0, 0.10], q0, speed=0.3, phase=APPROACH)
        yield Waypoint(handle, q0, speed=0.15)
        yield Waypoint(handle, q0, gripper=GRIPPER_CLOSED, hold=3)
        lift = handle + [0, 0, 0.15]
        yield Waypoint(lift, q0, gripper=GRIPPER_CLOSED, speed=0.2)
        yield Waypoint(start + offset + [0, 0, 0.08], q1, gripper=GRIPPER_CLOSED, speed=0.25, angular_speed=1.0,
                       phase=TRANSFER)
        yield Waypoint(start + offset, q1, gripper=GRIPPER_CLOSED, speed=0.1)
        yield Waypoint(end + offset, q1, gripper=GRIPPER_CLOSED, speed=0.06)
        yield Waypoint(end + offset + [0, 0, 0.08], q1, gripper=GRIPPER_CLOSED, speed=0.15, hold=2)

    def success(self, env) -> bool:
        return self.stroke_length() >= STROKE_MIN


TASK = Brush
