"""Franka Panda from ``pybullet_data``: end-effector pose control and the gripper.

The controlled frame is the grasp point between the fingertips (the URDF's
``panda_grasptarget`` link, 0.105 m below the hand flange along its z axis). Poses are
reached through pybullet's damped-least-squares IK with null-space posture toward a
home configuration, refined by a few Jacobian iterations on a scratch copy so that the
commanded joints land the grasp point within millimetres. Joint limits are respected
by clipping IK solutions to the URDF's limits.

The grasp follows RLBench/PyRep's convention: when the gripper closes on an object that
touches both fingers, the object is attached to the hand with a fixed constraint, and
released when the gripper opens. pybullet's friction alone lets objects slip out of a
fast-moving two-finger grasp; the attachment keeps the scripted experts repeatable.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from sim.rotations import quat_to_rot6d
from sim.types import RobotState

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
HAND_LINK = 8
TCP_LINK = 11
# Home: gripper pointing down, fingers closing along the world y axis.
HOME = np.array([0.0, -0.5, 0.0, -2.2, 0.0, 1.7, 0.785])
ARM_FORCES = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
ARM_MAX_VELOCITY = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # rad/s, Franka's datasheet
FINGER_OPEN = 0.04  # each finger; opening = sum of both
FINGER_FORCE = 40.0
# Reach of the grasp point (metres): a box the IK can serve with the hand pointing down.
WORKSPACE_LOW = np.array([0.20, -0.55, 0.0])
WORKSPACE_HIGH = np.array([0.85, 0.55, 0.75])


VISUAL_TRIANGLES = 2500  # per link mesh of the rendering copy


def decimate_mesh(vertices: np.ndarray, faces: np.ndarray, triangles: int, *, colours: np.ndarray | None = None,
                  merge: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(vertices, faces, colours)`` of a mesh cut to at most ``triangles`` by open3d's quadric
    decimation (a mesh already that small is kept). ``colours``: ``(n, 3)`` per vertex in 0..1,
    carried through (None stays None); ``merge``: duplicate vertices merged first (meshes
    split at texture seams)."""
    import open3d as o3d

    o3 = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces))
    if colours is not None:
        o3.vertex_colors = o3d.utility.Vector3dVector(colours)
    if merge:
        o3 = o3.remove_duplicated_vertices()
    if len(o3.triangles) > triangles:
        o3 = o3.simplify_quadric_decimation(target_number_of_triangles=triangles)
    out_colours = np.asarray(o3.vertex_colors) if colours is not None else None
    return np.asarray(o3.vertices), np.asarray(o3.triangles), out_colours


def panda_urdf(*, simplified: bool = True) -> str:
    """Path of the Panda URDF pybullet loads.

    ``simplified``: a cached copy whose visual meshes are decimated (open3d quadric
    decimation) from 102k to about 20k triangles in all. TinyRenderer's cost grows with
    triangles, not pixels: a 120x120 frame drops from about 15 ms to a few ms, and at
    that resolution the decimated links look the same. Collision meshes are the
    originals. The studio's viewer decimates its own copy, keeping the colours
    (studio.web.scene.panda_urdf).
    """
    original = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    if not simplified:
        return str(original)
    from sim._mesh_cache import cache_dir

    out = cache_dir().parent / f"panda_render_{VISUAL_TRIANGLES}"
    urdf = out / "panda.urdf"
    if urdf.exists():
        return str(urdf)
    import trimesh

    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    (tmp / "visual").mkdir(parents=True, exist_ok=True)
    text = original.read_text()
    src = original.parent / "meshes"

    def visual(match: re.Match) -> str:
        name = match.group(1)
        mesh = trimesh.load(src / "visual" / name, force="mesh")
        vertices, faces, _ = decimate_mesh(mesh.vertices, mesh.faces, VISUAL_TRIANGLES)
        trimesh.Trimesh(vertices, faces).export(tmp / "visual" / name)
        return f'filename="{out / "visual" / name}"'

    text = re.sub(r'filename="package://meshes/visual/([^"]+)"', visual, text)
    text = re.sub(r'filename="package://meshes/collision/([^"]+)"', lambda m: f'filename="{src / "collision" / m.group(1)}"', text)
    (tmp / "panda.urdf").write_text(text)
    try:
        os.rename(tmp, out)  # atomic publish; another process may have won the race
    except OSError:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return str(urdf)


@dataclass
class JointLimits:
    lower: np.ndarray
    upper: np.ndarray

    @property
    def ranges(self) -> np.ndarray:
        return self.upper - self.lower


class Panda:
    """A Panda on the world origin in pybullet client ``cid``."""

    def __init__(self, cid: int, *, base_position=(0.0, 0.0, 0.0)) -> None:
        self.cid = cid
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        self.body = p.loadURDF(
            panda_urdf(),
            basePosition=base_position,
            useFixedBase=True,
            flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
            physicsClientId=cid,
        )
        infos = [p.getJointInfo(self.body, j, physicsClientId=cid) for j in ARM_JOINTS]
        self.limits = JointLimits(
            lower=np.array([i[8] for i in infos]), upper=np.array([i[9] for i in infos])
        )
        # IK works over all movable joints (7 arm + 2 fingers).
        self._ik_lower = list(self.limits.lower) + [0.0, 0.0]
        self._ik_upper = list(self.limits.upper) + [FINGER_OPEN, FINGER_OPEN]
        self._ik_ranges = [u - l for l, u in zip(self._ik_lower, self._ik_upper)]
        self._ik_rest = list(HOME) + [FINGER_OPEN, FINGER_OPEN]
        for link in range(-1, p.getNumJoints(self.body, physicsClientId=cid)):
            p.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        for j in FINGER_JOINTS:
            p.changeDynamics(self.body, j, lateralFriction=1.5, spinningFriction=0.01, physicsClientId=cid)
        self.gripper_closed = False
        self.grasp_constraint: int | None = None
        self.grasped_body: int | None = None
        self.reset(HOME)

    # Joint-level access -------------------------------------------------------------

    def reset(self, arm_joints: np.ndarray = HOME, opening: float = 2 * FINGER_OPEN) -> None:
        """Teleport to a configuration (no dynamics) and hold it."""
        self.release()
        for j, q in zip(ARM_JOINTS, arm_joints):
            p.resetJointState(self.body, j, float(q), 0.0, physicsClientId=self.cid)
        for j in FINGER_JOINTS:
            p.resetJointState(self.body, j, opening / 2, 0.0, physicsClientId=self.cid)
        self.gripper_closed = opening < FINGER_OPEN
        self.command_joints(np.asarray(arm_joints))
        self.command_gripper(self.gripper_closed)

    def joint_positions(self) -> np.ndarray:
        """(9,) arm and finger joint positions."""
        states = p.getJointStates(self.body, ARM_JOINTS + FINGER_JOINTS, physicsClientId=self.cid)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> np.ndarray:
        states = p.getJointStates(self.body, ARM_JOINTS + FINGER_JOINTS, physicsClientId=self.cid)
        return np.array([s[1] for s in states])

    def command_joints(self, arm_joints: np.ndarray) -> None:
        """Position targets for the arm, within the Panda's torque and velocity limits."""
        for j, q, force, vmax in zip(ARM_JOINTS, arm_joints, ARM_FORCES, ARM_MAX_VELOCITY):
            p.setJointMotorControl2(
                self.body, j, p.POSITION_CONTROL, targetPosition=float(q), force=float(force),
                maxVelocity=float(vmax), positionGain=0.3, velocityGain=1.0, physicsClientId=self.cid,
            )

    # End effector ---------------------------------------------------------------------

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and quaternion xyzw (4,) of the grasp point."""
        s = p.getLinkState(self.body, TCP_LINK, computeForwardKinematics=True, physicsClientId=self.cid)
        return np.array(s[4]), np.array(s[5])

    def solve_ik(self, position: np.ndarray, quaternion: np.ndarray, *, iterations: int = 3) -> tuple[np.ndarray, float]:
        """Arm joints (7,) that put the grasp point at ``position`` with ``quaternion``,
        and the residual (metres) the solution leaves.

        pybullet's IK starts from the current joint state; a few outer iterations (reset a
        scratch state, re-solve) remove most of its residual. The real state is restored.
        """
        saved = self.joint_positions()
        saved_vel = self.joint_velocities()
        q = saved.copy()
        movable = ARM_JOINTS + FINGER_JOINTS
        for _ in range(iterations):
            sol = p.calculateInverseKinematics(
                self.body,
                TCP_LINK,
                list(position),
                list(quaternion),
                lowerLimits=self._ik_lower,
                upperLimits=self._ik_upper,
                jointRanges=self._ik_ranges,
                restPoses=self._ik_rest,
                maxNumIterations=60,
                residualThreshold=1e-5,
                physicsClientId=self.cid,
            )
            q[:7] = np.clip(np.array(sol[:7]), self.limits.lower, self.limits.upper)
            for j, v in zip(ARM_JOINTS, q[:7]):
                p.resetJointState(self.body, j, float(v), physicsClientId=self.cid)
            reached, _ = self.tcp_pose()
            residual = float(np.linalg.norm(reached - position))
            if residual < 5e-4:
                break
        for j, v, dv in zip(movable, saved, saved_vel):
            p.resetJointState(self.body, j, float(v), float(dv), physicsClientId=self.cid)
        return q[:7], residual

    # Gripper --------------------------------------------------------------------------

    def command_gripper(self, closed: bool) -> None:
        self.gripper_closed = bool(closed)
        target = 0.0 if closed else FINGER_OPEN
        p.setJointMotorControlArray(
            self.body,
            FINGER_JOINTS,
            p.POSITION_CONTROL,
            targetPositions=[target, target],
            forces=[FINGER_FORCE, FINGER_FORCE],
            positionGains=[0.05, 0.05],
            physicsClientId=self.cid,
        )
        if not closed:
            self.release()

    def gripper_opening(self) -> float:
        """Measured distance between the fingers, metres (0 closed .. 0.08 open)."""
        states = p.getJointStates(self.body, FINGER_JOINTS, physicsClientId=self.cid)
        return float(states[0][0] + states[1][0])

    def try_attach(self, candidates: list[int]) -> int | None:
        """Attach the first candidate body touched by both fingers (gripper closed)."""
        if not self.gripper_closed or self.grasp_constraint is not None:
            return self.grasped_body
        for body in candidates:
            left = p.getContactPoints(self.body, body, FINGER_JOINTS[0], physicsClientId=self.cid)
            right = p.getContactPoints(self.body, body, FINGER_JOINTS[1], physicsClientId=self.cid)
            if not (left and right):
                continue
            link = left[0][4]  # the touched link of the body (drawer handle, ...)
            hand_pos, hand_orn = p.getLinkState(self.body, HAND_LINK, physicsClientId=self.cid)[4:6]
            if link == -1:
                obj_pos, obj_orn = p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
            else:
                obj_pos, obj_orn = p.getLinkState(body, link, physicsClientId=self.cid)[4:6]
            inv_pos, inv_orn = p.invertTransform(hand_pos, hand_orn)
            rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, obj_pos, obj_orn)
            self.grasp_constraint = p.createConstraint(
                self.body, HAND_LINK, body, link, p.JOINT_FIXED, (0, 0, 0),
                parentFramePosition=rel_pos, childFramePosition=(0, 0, 0),
                parentFrameOrientation=rel_orn, physicsClientId=self.cid,
            )
            p.changeConstraint(self.grasp_constraint, maxForce=300.0, physicsClientId=self.cid)
            self.grasped_body = body
            return body
        return None

    def release(self) -> None:
        if self.grasp_constraint is not None:
            p.removeConstraint(self.grasp_constraint, physicsClientId=self.cid)
        self.grasp_constraint = None
        self.grasped_body = None

    # State ------------------------------------------------------------------------------

    def state(self) -> RobotState:
        pos, quat = self.tcp_pose()
        return RobotState(
            ee_position=pos,
            ee_quaternion=quat,
            ee_rot6d=quat_to_rot6d(quat),
            gripper_opening=self.gripper_opening(),
            joint_positions=self.joint_positions(),
            joint_velocities=self.joint_velocities(),
        )
