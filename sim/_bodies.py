"""pybullet bodies of object specs: :func:`spawn`, :func:`remove`, :class:`SpawnedObject`.

Public through :mod:`sim.objects`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import pybullet as p
import trimesh
from scipy.spatial.transform import Rotation

from sim._mesh_cache import compound_obj, inset, obj_file
from sim._shapes import Primitive
from sim._spec import ObjectSpec, geometry

def _quat_xyzw(matrix: np.ndarray) -> list[float]:
    return Rotation.from_matrix(matrix[:3, :3]).as_quat().tolist()


def _matrix(quat_xyzw) -> np.ndarray:
    """The rotation matrix of a unit quaternion pybullet returned. Keypoints are read at every
    physics substep (brush's contact check); scipy's Rotation costs ~0.1 ms a call there, and
    took a quarter of a brush episode's time."""
    return np.asarray(p.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)


# pybullet's createCollisionShapeArray holds at most 16 children (MAX_COMPOUND_COLLISION_SHAPES);
# larger compounds go through one OBJ file with a convex object per part, which pybullet
# loads as a compound of convex hulls without that limit.
_MAX_ARRAY_SHAPES = 16



def _collision_shape(client: int, prims: Sequence[Primitive], offset: np.ndarray) -> int:
    """One pybullet collision shape (compound when several) for ``prims``, shifted by ``offset``."""
    if any(prim.concave for prim in prims):
        if len(prims) != 1:
            raise ValueError("a concave mesh cannot be part of a compound collision shape")
        return p.createCollisionShape(p.GEOM_MESH, fileName=obj_file(prims[0].mesh),
                                      flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
                                      collisionFramePosition=offset.tolist(),
                                      physicsClientId=client)
    if len(prims) > _MAX_ARRAY_SHAPES or any(prim.decompose for prim in prims):
        return p.createCollisionShape(p.GEOM_MESH, fileName=compound_obj(prims, offset),
                                      physicsClientId=client)
    entries: list[dict[str, Any]] = []
    for prim in prims:
        base = {"position": (prim.transform[:3, 3] + offset).tolist(),
                "orientation": _quat_xyzw(prim.transform)}
        if prim.kind == "box":
            entries.append({**base, "shapeType": p.GEOM_BOX, "halfExtents": list(prim.half_extents)})
        elif prim.kind == "sphere":
            entries.append({**base, "shapeType": p.GEOM_SPHERE, "radius": prim.radius})
        elif prim.kind in ("cylinder", "capsule"):
            kind = p.GEOM_CYLINDER if prim.kind == "cylinder" else p.GEOM_CAPSULE
            entries.append({**base, "shapeType": kind, "radius": prim.radius, "length": prim.length})
        else:
            entries.append({**base, "shapeType": p.GEOM_MESH,
                            "fileName": obj_file(inset(prim.mesh.convex_hull))})
    if len(entries) == 1:
        e = entries[0]
        kwargs = {k: e[k] for k in ("halfExtents", "radius", "fileName") if k in e}
        if "length" in e:
            kwargs["height"] = e["length"]
        return p.createCollisionShape(e["shapeType"], collisionFramePosition=e["position"],
                                      collisionFrameOrientation=e["orientation"],
                                      physicsClientId=client, **kwargs)
    return p.createCollisionShapeArray(
        shapeTypes=[e["shapeType"] for e in entries],
        radii=[e.get("radius", 0.0) for e in entries],
        halfExtents=[e.get("halfExtents", [0.0, 0.0, 0.0]) for e in entries],
        lengths=[e.get("length", 0.0) for e in entries],
        fileNames=[e.get("fileName", "") for e in entries],
        meshScales=[[1.0, 1.0, 1.0]] * len(entries),
        collisionFramePositions=[e["position"] for e in entries],
        collisionFrameOrientations=[e["orientation"] for e in entries],
        physicsClientId=client)


def _visual_shape(client: int, mesh: trimesh.Trimesh, rgba, offset: np.ndarray) -> int:
    return p.createVisualShape(p.GEOM_MESH, fileName=obj_file(mesh, smooth=True),
                               rgbaColor=list(rgba), visualFramePosition=offset.tolist(),
                               physicsClientId=client)


# Contact friction per category (pybullet multiplies the two bodies' coefficients).
_FRICTION = {"sphere": dict(lateralFriction=0.6, rollingFriction=1e-4, spinningFriction=1e-4)}
_DEFAULT_FRICTION = dict(lateralFriction=1.0)


@dataclass
class SpawnedObject:
    """A spawned object: its pybullet body and how to read it in the object's local frame.

    ``com`` is the base's centre of mass in the local frame; pybullet's base pose is the
    pose of that point, so use :meth:`pose` for the local origin. ``joints`` maps a jointed
    link's name (``"drawer"``, ``"button"``) to its pybullet joint index.
    """

    body_id: int
    spec: ObjectSpec
    com: np.ndarray
    joints: dict[str, int] = field(default_factory=dict)
    link_com: dict[str, np.ndarray] = field(default_factory=dict)
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def drawer_joint(self) -> int | None:
        return self.joints.get("drawer")

    @property
    def button_joint(self) -> int | None:
        return self.joints.get("button")

    def _joint(self, name: str | None) -> int:
        if not self.joints:
            raise ValueError(f"{self.spec.name} ({self.spec.category}) has no joints")
        if name is None:
            if len(self.joints) != 1:
                raise ValueError(f"{self.spec.name} has joints {sorted(self.joints)}; name one")
            return next(iter(self.joints.values()))
        if name not in self.joints:
            raise ValueError(f"{self.spec.name} has no joint {name!r}; joints: {sorted(self.joints)}")
        return self.joints[name]

    def pose(self, client_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), quaternion xyzw (4,)) of the local frame's origin in the world."""
        pos, quat = p.getBasePositionAndOrientation(self.body_id, physicsClientId=client_id)
        if not self.com.any():  # the origin is the centre of mass (pour's spheres): no rotation to apply
            return np.asarray(pos, dtype=float), np.asarray(quat)
        return np.asarray(pos) - _matrix(quat) @ self.com, np.asarray(quat)

    def set_pose(self, client_id: int, position, orientation_xyzw=(0, 0, 0, 1)) -> None:
        """Teleport the local frame's origin to ``position`` (velocities are zeroed)."""
        rot = Rotation.from_quat(orientation_xyzw)
        com = np.asarray(position, dtype=float) + rot.apply(self.com)
        p.resetBasePositionAndOrientation(self.body_id, com.tolist(), list(orientation_xyzw),
                                          physicsClientId=client_id)
        p.resetBaseVelocity(self.body_id, [0, 0, 0], [0, 0, 0], physicsClientId=client_id)

    def joint_position(self, client_id: int, name: str | None = None) -> float:
        """Position of the (named) joint: metres open for a drawer, pressed depth for a button."""
        return float(p.getJointState(self.body_id, self._joint(name), physicsClientId=client_id)[0])

    def set_joint_position(self, client_id: int, value: float, name: str | None = None) -> None:
        """Teleport a joint to ``value`` (clipped to its limits), at rest."""
        lo, hi = self.joint_limits(name)
        p.resetJointState(self.body_id, self._joint(name), float(np.clip(value, lo, hi)), 0.0,
                          physicsClientId=client_id)

    def joint_limits(self, name: str | None = None) -> tuple[float, float]:
        """(lower, upper) of the (named) joint. pybullet's getJointInfo does not show
        limits set through changeDynamics, which is how these are set."""
        j = self._joint(name)
        return next(lim for n, lim in self.limits.items() if self.joints[n] == j)

    def is_pressed(self, client_id: int, fraction: float = 0.6) -> bool:
        """Whether the button's cap is down by at least ``fraction`` of its travel."""
        lo, hi = self.joint_limits("button")
        return self.joint_position(client_id, "button") >= lo + fraction * (hi - lo)

    def keypoints_world(self, client_id: int) -> dict[str, np.ndarray]:
        """:func:`keypoints` in the world frame, jointed parts where they are now."""
        geo = geometry(self.spec)
        origin, quat = self.pose(client_id)
        rot = _matrix(quat)
        out = {}
        for name, (link, pos) in geo.keypoints.items():
            if link is None:
                out[name] = origin + rot @ np.asarray(pos, dtype=float)
            else:
                state = p.getLinkState(self.body_id, self.joints[link], physicsClientId=client_id)
                frame = np.asarray(state[4])  # link frame = the link's centre of mass here
                out[name] = frame + _matrix(state[5]) @ (np.asarray(pos, dtype=float) - self.link_com[link])
        return out


def spawn(client_id: int, spec: ObjectSpec, position, orientation_xyzw=(0, 0, 0, 1)) -> SpawnedObject:
    """Create the pybullet body of ``spec`` with its local origin at ``position``.

    Args:
        client_id: pybullet physics client.
        spec: What to build.
        position: (3,) world position of the local origin (bottom centre); z = 0 puts it
            on a table top at z = 0.
        orientation_xyzw: world orientation of the local frame.

    Returns:
        The body and its joint indices (drawer, button).
    """
    position = np.asarray(position, dtype=float)
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise ValueError(f"position must be 3 finite numbers, got {position.tolist()}")
    quat = np.asarray(orientation_xyzw, dtype=float)
    if quat.shape != (4,) or not np.all(np.isfinite(quat)) or np.linalg.norm(quat) < 1e-6:
        raise ValueError(f"orientation_xyzw must be a quaternion (x, y, z, w), got {quat.tolist()}")
    quat = quat / np.linalg.norm(quat)
    geo = geometry(spec)
    base = geo.base
    static = spec.is_static
    rgba = spec.rgba
    col = _collision_shape(client_id, base.collision, -base.com)
    vis = _visual_shape(client_id, base.visual, rgba, -base.com)
    links: dict[str, list] = {k: [] for k in (
        "linkMasses", "linkCollisionShapeIndices", "linkVisualShapeIndices", "linkPositions",
        "linkOrientations", "linkInertialFramePositions", "linkInertialFrameOrientations",
        "linkParentIndices", "linkJointTypes", "linkJointAxis")}
    for link in geo.links:
        g = link.geometry
        links["linkMasses"].append(g.mass)
        links["linkCollisionShapeIndices"].append(_collision_shape(client_id, g.collision, -g.com))
        links["linkVisualShapeIndices"].append(_visual_shape(client_id, g.visual, rgba, -g.com))
        links["linkPositions"].append((link.origin + g.com - base.com).tolist())
        links["linkOrientations"].append([0, 0, 0, 1])
        links["linkInertialFramePositions"].append([0, 0, 0])
        links["linkInertialFrameOrientations"].append([0, 0, 0, 1])
        links["linkParentIndices"].append(0)
        links["linkJointTypes"].append(p.JOINT_PRISMATIC)
        links["linkJointAxis"].append(link.axis.tolist())
    body = p.createMultiBody(
        baseMass=0.0 if static else base.mass, baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=(position + Rotation.from_quat(quat).apply(base.com)).tolist(),
        baseOrientation=quat.tolist(), physicsClientId=client_id,
        **(links if geo.links else {}))
    friction = _FRICTION.get(spec.category, _DEFAULT_FRICTION)
    if static:
        p.changeDynamics(body, -1, physicsClientId=client_id, **friction)
    else:
        p.changeDynamics(body, -1, localInertiaDiagonal=base.inertia.tolist(),
                         physicsClientId=client_id, **friction)
    joints, link_com, limits = {}, {}, {}
    for j, link in enumerate(geo.links):
        joints[link.name] = j
        limits[link.name] = (link.lower, link.upper)
        link_com[link.name] = link.geometry.com
        p.changeDynamics(body, j, localInertiaDiagonal=link.geometry.inertia.tolist(),
                         jointLowerLimit=link.lower, jointUpperLimit=link.upper,
                         physicsClientId=client_id, **friction)
        if link.motor == "spring":
            p.setJointMotorControl2(body, j, p.POSITION_CONTROL, targetPosition=link.lower,
                                    force=link.motor_force, physicsClientId=client_id)
        else:
            p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                    force=link.motor_force, physicsClientId=client_id)
    return SpawnedObject(body, spec, base.com.copy(), joints, link_com, limits)


def remove(client_id: int, spawned: SpawnedObject) -> None:
    """Remove a spawned object's body from the simulation."""
    p.removeBody(spawned.body_id, physicsClientId=client_id)
