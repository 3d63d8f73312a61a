"""The task interface: a small class filling named hooks (robosuite style).

A task builds its scene from a variation sampled from a seed, names the objects the
policy must see (targets) and the obstacles it usually meets, words an instruction for
the variation, scripts an expert from privileged poses and checks success. Everything
else (stepping, rendering, clouds, collisions, perturbations) lives in :class:`sim.env.Env`,
so N tasks and M methods cost N + M code.

Timeline of one control step (10 Hz, ``substeps`` physics steps at 240 Hz)::

    action_t --IK--> joint targets --substeps x stepSimulation--> observation_{t+1}
                                       |-- contacts, grasp attach, task.on_substep
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Iterator

import numpy as np

from sim.types import GRIPPER_CLOSED, GRIPPER_OPEN
from sim.workcell import Workcell


PAPER_OBSTACLES: tuple[str, ...] = ("bottle", "box", "kettle", "phone", "laptop")
# Waypoint phases that expert styles and detours act on (sim/experts.py).
APPROACH = "approach"  # the first target above the grasp
TRANSFER = "transfer"  # the end of the carrying move (grasped object from its place to its goal)


@dataclass
class Waypoint:
    """One target of a scripted expert; the follower moves there at ``speed``."""

    position: np.ndarray  # (3,) grasp point, world frame
    quaternion: np.ndarray  # (4,) xyzw
    gripper: float = GRIPPER_OPEN
    speed: float = 0.25  # m/s, linear
    hold: int = 0  # control steps to wait once reached (gripper closing, settling)
    angular_speed: float = 1.2  # rad/s
    phase: str | None = None  # APPROACH, TRANSFER or None


def closed(wp: Waypoint) -> Waypoint:
    wp.gripper = GRIPPER_CLOSED
    return wp


@dataclass
class Task:
    """Base of every task. Subclasses set the class variables and fill the hooks."""

    name: ClassVar[str]
    description: ClassVar[str]
    # Target categories in the order the skill registry and the instruction use them.
    target_categories: ClassVar[tuple[str, ...]]
    typical_obstacles: ClassVar[tuple[str, ...]] = PAPER_OBSTACLES
    max_steps: ClassVar[int] = 200
    image_size: ClassVar[tuple[int, int]] = (120, 120)  # camera (width, height)

    variation: dict[str, Any] = field(default_factory=dict)

    # Hooks -------------------------------------------------------------------------

    def sample_variation(self, rng: np.random.Generator) -> dict[str, Any]:
        """A JSON-able variation (positions, yaw, colours) drawn from ``rng``."""
        raise NotImplementedError

    def build(self, env: "Workcell") -> None:
        """Spawn the task's objects for ``self.variation`` with ``env.add_object``."""
        raise NotImplementedError

    def target_names(self, env: "Workcell") -> list[str]:
        """Names of the objects whose clouds condition the policy, in category order."""
        return [env.names_by_role("target")[i] for i in range(len(self.target_categories))]

    def instruction(self, env: "Workcell") -> str:
        """The task worded for the variation (naming the target when others look alike)."""
        raise NotImplementedError

    def expert(self, env: "Workcell") -> Iterator[Waypoint]:
        """Waypoints from privileged poses; may read the env between yields."""
        raise NotImplementedError

    def success(self, env: "Workcell") -> bool:
        """True once the task is done; must be False for a do-nothing policy."""
        raise NotImplementedError

    def on_substep(self, env: "Workcell") -> None:
        """Optional per-physics-step measurement (contacts along a stroke, ...)."""

    def spilled(self, env: "Workcell") -> int | None:
        """How many content pieces lie outside every vessel now (None: the task has no contents)."""
        return None

    def reset_measurements(self) -> None:
        """Clear what ``on_substep`` measured (called on reset)."""

    def path_endpoints(self, env: "Workcell") -> tuple[np.ndarray, np.ndarray]:
        """(start, end) xy of the expert's transfer path, for automatic obstacle placement.

        Default: from the first target to the second (grasp -> place), or from the
        robot's home grasp point to the only target.
        """
        names = self.target_names(env)
        if len(names) >= 2:
            return env.object_position(names[0])[:2], env.object_position(names[1])[:2]
        return env.home_tcp[:2].copy(), env.object_position(names[0])[:2]
