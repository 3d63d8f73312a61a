"""RLBench ``reach_target``: bring the gripper to the target sphere among distractors.

Variation (as RLBench's): the target's colour and the three spheres' positions, floating
above the table. The spheres do not collide (RLBench's targets are not respondable).
Success: the grasp point within 3 cm of the target's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sim.objects import ObjectSpec
from sim.tasks._util import down_quat, spread_positions
from sim.tasks.base import Task, Waypoint

COLORS = ("red", "green", "blue", "yellow", "orange", "purple", "cyan", "pink")
SUCCESS_RADIUS = 0.03


@dataclass
class ReachTarget(Task):
    name = "reach_target"
    description = "Move the gripper to the target sphere; two distractor spheres of other colours float nearby."
    target_categories = ("sphere",)
    max_steps = 80

    def sample_variation(self, rng: np.random.Generator) -> dict:
        colors = rng.choice(len(COLORS), size=3, replace=False)
        xy = spread_positions(rng, 3, (0.35, -0.30), (0.68, 0.30), 0.14)
        z = rng.uniform(0.06, 0.32, size=3)
        return {
            "colors": [COLORS[i] for i in colors],
            "positions": [[float(a), float(b), float(c)] for (a, b), c in zip(xy, z)],
        }

    def build(self, env) -> None:
        v = self.variation
        for i, (color, pos) in enumerate(zip(v["colors"], v["positions"])):
            name = "sphere" if i == 0 else f"sphere_{i + 1}"
            spec = ObjectSpec(name=name, category="sphere", color=color, size={"radius": 0.025}, static=True)
            env.add_object(spec, pos, role="target" if i == 0 else "distractor")
            p.setCollisionFilterGroupMask(env.objects[name].body, -1, 0, 0, physicsClientId=env.cid)

    def instruction(self, env) -> str:
        return f"reach the {self.variation['colors'][0]} sphere"

    def expert(self, env):
        target = env.object_position("sphere")
        yield Waypoint(target + np.array([0.0, 0.0, 0.0]), down_quat(), speed=0.3)
        yield Waypoint(target, down_quat(), hold=2)

    def success(self, env) -> bool:
        return bool(np.linalg.norm(env.robot.tcp_pose()[0] - env.object_position("sphere")) < SUCCESS_RADIUS)


TASK = ReachTarget
