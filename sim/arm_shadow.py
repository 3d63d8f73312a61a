"""The arm as spheres along a planned path: a kinematic Panda in a pybullet client of its own.

Guidance that keeps only the grasp point clear lets the forearm or the hand sweep through an
obstacle (the paper's limit: "our method can not be used for whole-body obstacle
avoidance"). :class:`ArmShadow` answers, for a plan of grasp-point poses, where the arm's
links would be: it solves each waypoint with the robot's own inverse kinematics
(:meth:`sim.robot.Panda.solve_ik`, warm-started from the previous waypoint, starting at the
arm's joints now) and places spheres on the links (:data:`BONES`, :data:`HAND_LINK_SPHERES`). Nothing is simulated and
the real scene is never touched: the shadow lives in its own DIRECT client.

The offsets are returned relative to each waypoint's grasp point, which is the form
:class:`policy.projection.Bodies` takes.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from sim.robot import ARM_JOINTS, FINGER_JOINTS, HAND_LINK, Panda
from sim.rotations import rot6d_to_quat

# The link frames are the URDF's joint frames, and the arm's links surround the segments between
# them (the "bones": shoulder 1 -> 3, upper arm 3 -> 4, forearm 4 -> 5 -> 7, wrist 7 -> 8).
# A bone sphere: (frame a, frame b, fraction from a to b, radius in metres).
BONES: tuple[tuple[int, int, float, float], ...] = (
    (1, 3, 0.5, 0.07), (1, 3, 1.0, 0.07),
    (3, 4, 0.5, 0.07), (3, 4, 1.0, 0.07),
    (4, 5, 0.25, 0.06), (4, 5, 0.5, 0.06), (4, 5, 0.75, 0.06), (4, 5, 1.0, 0.06),
    (5, 7, 1.0, 0.06),
    (7, 8, 0.5, 0.05),
)
# The hand: (offset in the hand's frame (its y axis is the fingers' closing axis, its z axis points
# to the fingertips), radius): its middle and both ends across the fingers.
HAND_LINK_SPHERES: tuple[tuple[tuple[float, float, float], float], ...] = (
    ((0.0, 0.0, 0.06), 0.035), ((0.0, 0.07, 0.06), 0.035), ((0.0, -0.07, 0.06), 0.035),
)
SPHERES = len(BONES) + len(HAND_LINK_SPHERES)
RADII = np.array([r for *_, r in BONES] + [r for _, r in HAND_LINK_SPHERES], np.float32)


class ArmShadow:
    """Link spheres of the Panda along planned grasp-point poses (a kinematic copy).

    Args:
        every: solve every ``every``-th waypoint (and the last) and interpolate between them.
    """

    def __init__(self, *, every: int = 2) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every=}")
        self.every = every
        self.cid = p.connect(p.DIRECT)
        self.robot = Panda(self.cid)
        self._links = sorted({link for a, b, _, _ in BONES for link in (a, b)} | {HAND_LINK})

    def close(self) -> None:
        if self.cid >= 0:
            p.disconnect(self.cid)
            self.cid = -1

    def __enter__(self) -> "ArmShadow":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass

    def _set(self, joints: np.ndarray) -> None:
        for j, q in zip(ARM_JOINTS, joints):
            p.resetJointState(self.robot.body, j, float(q), physicsClientId=self.cid)

    def _spheres_now(self) -> np.ndarray:
        """``(S, 3)`` world centres of the spheres at the shadow's current joints."""
        frames = {}
        for link in self._links:
            s = p.getLinkState(self.robot.body, link, computeForwardKinematics=True, physicsClientId=self.cid)
            frames[link] = (np.asarray(s[4]), np.asarray(p.getMatrixFromQuaternion(s[5])).reshape(3, 3))
        bones = [(1 - t) * frames[a][0] + t * frames[b][0] for a, b, t, _ in BONES]
        pos, rot = frames[HAND_LINK]
        hand = [pos + rot @ np.asarray(off) for off, _ in HAND_LINK_SPHERES]
        return np.array(bones + hand)

    def spheres(self, joints: np.ndarray, plan: np.ndarray) -> np.ndarray:
        """Sphere centres along ``plan`` relative to each waypoint's grasp point.

        Args:
            joints: ``(7,)`` or ``(9,)`` the arm's joints now (fingers ignored): the first solve's start.
            plan: ``(Ta, Da)`` world-frame actions (position 3, rotation 6-D 6, gripper 1).

        Returns:
            ``(Ta, S, 3)`` float32 offsets of the spheres' centres (radii :data:`RADII`) from each
            waypoint's position.
        """
        plan = np.asarray(plan, np.float64)
        ta = len(plan)
        self._set(np.asarray(joints, np.float64)[:7])
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot.body, j, 0.02, physicsClientId=self.cid)
        solved = sorted(set(range(0, ta, self.every)) | {ta - 1})
        found = {}
        for i in solved:
            q, _ = self.robot.solve_ik(plan[i, :3], rot6d_to_quat(plan[i, 3:9]), iterations=2)
            self._set(q)  # warm start for the next waypoint
            found[i] = self._spheres_now() - plan[i, :3]
        out = np.empty((ta, SPHERES, 3), np.float32)
        for a, b in zip(solved, solved[1:]):
            for i in range(a, b + 1):
                w = (i - a) / (b - a)
                out[i] = (1 - w) * found[a] + w * found[b]
        if ta == 1:
            out[0] = found[0]
        return out
