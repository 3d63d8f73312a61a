"""RLBench ``push_button``: press the button down.

Variation: the button's position and colour. The cap sits on a spring-returned prismatic
joint; success when it is pressed by at least 60% of its travel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.objects import ObjectSpec
from sim.tasks._util import down_quat
from sim.tasks.base import Task, Waypoint
from sim.types import GRIPPER_CLOSED

COLORS = ("red", "green", "blue", "yellow", "orange")


@dataclass
class PushButton(Task):
    name = "push_button"
    description = "Press the button on the table with the closed gripper."
    target_categories = ("button",)
    max_steps = 80

    def sample_variation(self, rng: np.random.Generator) -> dict:
        return {
            "color": COLORS[int(rng.integers(len(COLORS)))],
            "position": [float(rng.uniform(0.40, 0.66)), float(rng.uniform(-0.25, 0.25))],
        }

    def build(self, env) -> None:
        v = self.variation
        size = {"base_radius": 0.035, "cap_radius": 0.018} if v.get("instance") else {}
        spec = ObjectSpec(name="button", category="button", color=v["color"], size=size)
        env.add_object(spec, (*v["position"], 0.0), role="target")

    def instruction(self, env) -> str:
        return f"push the {self.variation['color']} button"

    def expert(self, env):
        top = env.keypoint("button", "top")
        travel = np.diff(env.objects["button"].spawned.joint_limits("button"))[0]
        q = down_quat()
        yield Waypoint(top + [0, 0, 0.10], q, gripper=GRIPPER_CLOSED, speed=0.3)
        yield Waypoint(top + [0, 0, 0.02], q, gripper=GRIPPER_CLOSED, speed=0.2)
        yield Waypoint(top - [0, 0, travel + 0.004], q, gripper=GRIPPER_CLOSED, speed=0.05, hold=3)

    def success(self, env) -> bool:
        return env.objects["button"].spawned.is_pressed(env.cid, 0.6)


TASK = PushButton
