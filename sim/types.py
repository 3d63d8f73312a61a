"""Typed data the workcell hands out: robot state, observations, step info.

Shapes use the project's letters (README.md, policy/diffusion.py): ``N`` points per cloud, ``Ds = 10`` state
(end-effector position 3, rotation 6-D 6, gripper opening 1), ``Da = 10`` action
(end-effector target position 3, rotation 6-D 6, gripper command 1). World frame: robot
base at the origin, x forward across the table, y to the robot's left, z up, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

STATE_DIM = 10
ACTION_DIM = 10

# Gripper command (last action component): below 0.5 opens, at or above closes.
GRIPPER_OPEN = 0.0
GRIPPER_CLOSED = 1.0


# What can touch an obstacle: the arm's links (base to the flange), the hand and fingers, or the
# grasped object. A collision is a contact of any of them.
# What touched an obstacle: the arm's moving links, the hand and fingers, the held object, or the
# robot's fixed base (which no motion can move away: an obstacle placed against it).
COLLISION_PARTS = ("arm", "gripper", "grasped", "base")
# When it touched: before the first grasp (reach), while something is held (carry), after the
# held object was let go (after).
COLLISION_PHASES = ("reach", "carry", "after")


@dataclass
class RobotState:
    ee_position: np.ndarray  # (3,) grasp point between the fingertips, world frame
    ee_quaternion: np.ndarray  # (4,) x, y, z, w
    ee_rot6d: np.ndarray  # (6,)
    gripper_opening: float  # metres between the fingers, measured
    joint_positions: np.ndarray  # (9,) 7 arm joints + 2 fingers
    joint_velocities: np.ndarray  # (9,)

    @property
    def vector(self) -> np.ndarray:
        """(Ds,) the policy's state: position, rotation 6-D, gripper opening."""
        return np.concatenate(
            [self.ee_position, self.ee_rot6d, [self.gripper_opening]]
        ).astype(np.float32)


@dataclass
class Observation:
    """What the workcell shows after a reset or a control step."""

    step: int
    time: float  # simulated seconds since reset
    robot: RobotState
    # Object-centric cloud of the task's target objects, (N, 3) world frame, always N rows;
    # ``points_count`` real points, the rest repeat them. 0 when every target is occluded:
    # then ``points`` holds the last visible cloud (or zeros if none was ever seen).
    points: np.ndarray
    points_count: int
    # Per-object clouds (each (N, 3), padded the same way) and their real counts.
    object_points: dict[str, np.ndarray] = field(default_factory=dict)
    object_counts: dict[str, int] = field(default_factory=dict)
    # Union of the obstacles' clouds (M, 3) for guidance (C_ob); (0, 3) when none.
    obstacle_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    scene_points: np.ndarray | None = None  # (M, 3) cropped scene cloud (DP3 baseline)
    rgb: np.ndarray | None = None  # (H, W, 3) uint8
    depth: np.ndarray | None = None  # (H, W) float32 metres
    segmentation: np.ndarray | None = None  # (H, W) int32 pybullet body ids (-1 background)
    camera: "object | None" = None  # sim.camera.Camera used for this observation

    @property
    def state(self) -> np.ndarray:
        """(Ds,) float32."""
        return self.robot.vector


@dataclass
class StepInfo:
    """What happened during one control step."""

    success: bool
    collision: bool  # any robot link or the grasped object touched an obstacle this step
    colliding_obstacles: list[str]
    min_clearance: float  # metres between robot/grasped object and the nearest obstacle (inf if none)
    clipped: bool  # the target lay outside the reachable workspace and was clipped
    target_error: float  # metres between the commanded and the reached grasp point
    done: bool
    reason: str | None = None  # why the episode ended early ("object left the table", ...)
    colliding_parts: list[str] = field(default_factory=list)  # which of COLLISION_PARTS touched one
