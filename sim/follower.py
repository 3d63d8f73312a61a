"""The scripted experts' waypoint follower: a task's waypoints -> 10 Hz absolute actions.

A task's ``expert`` hook yields :class:`sim.tasks.base.Waypoint` poses with speed limits;
:class:`WaypointFollower` moves the commanded pose toward each in turn at those limits (open
loop, so the actions are smooth, as a teleoperator's are), holds where asked, and returns
None when the waypoints run out. ``Env.make_expert`` builds one.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from sim.tasks.base import Waypoint
from sim.types import Observation
from sim.workcell import Workcell


class WaypointFollower:
    """Turns a task's waypoint generator into 10 Hz absolute actions.

    The commanded pose moves from the previous command toward the next waypoint at the
    waypoint's linear and angular speed limits (open loop, so the actions are smooth), then
    holds for ``hold`` steps. ``act`` returns None when the generator is exhausted.
    """

    def __init__(self, env: Workcell, waypoints: Iterator[Waypoint]) -> None:
        self.env = env
        self.waypoints = waypoints
        pos, quat = env.robot.tcp_pose()
        self.pos, self.quat = pos.copy(), quat.copy()
        self.gripper = 1.0 if env.robot.gripper_closed else 0.0
        self.current: Waypoint | None = None
        self.hold_left = 0

    def act(self, obs: Observation | None = None) -> np.ndarray | None:
        from scipy.spatial.transform import Rotation, Slerp

        from sim.rotations import quat_to_rot6d

        dt = self.env.dt
        while True:
            if self.current is None:
                self.current = next(self.waypoints, None)
                if self.current is None:
                    return None
                self.hold_left = self.current.hold
            wp = self.current
            delta = wp.position - self.pos
            dist = float(np.linalg.norm(delta))
            r0, r1 = Rotation.from_quat(self.quat), Rotation.from_quat(wp.quaternion)
            angle = float((r0.inv() * r1).magnitude())
            n_steps = max(dist / (wp.speed * dt), angle / (wp.angular_speed * dt), 0.0)
            if n_steps > 1.0:
                frac = 1.0 / n_steps
                self.pos = self.pos + delta * frac
                self.quat = Slerp([0, 1], Rotation.concatenate([r0, r1]))([frac]).as_quat()[0]
                self.gripper = self.gripper  # keep until the waypoint is reached
                break
            self.pos, self.quat = wp.position.copy(), np.asarray(wp.quaternion, float).copy()
            if self.gripper != wp.gripper:
                self.gripper = wp.gripper
            if self.hold_left > 0:
                self.hold_left -= 1
                break
            self.current = None
            if n_steps > 0.0:
                break
        return np.concatenate([self.pos, quat_to_rot6d(self.quat), [self.gripper]]).astype(np.float32)
