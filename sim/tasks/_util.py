"""Small helpers the tasks share: grasp orientations and placing objects on the table."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from sim.workcell import Workcell


# The hand pointing down with the fingers closing along world y (the home orientation).
DOWN = Rotation.from_quat([1.0, 0.0, 0.0, 0.0])


def wrap_half_pi(yaw: float) -> float:
    """The gripper is symmetric under a half turn: bring a yaw into [-pi/2, pi/2)."""
    return (yaw + math.pi / 2) % math.pi - math.pi / 2


def down_quat(closing_yaw: float = math.pi / 2) -> np.ndarray:
    """Hand pointing down, fingers closing along the horizontal direction ``closing_yaw``.

    ``closing_yaw`` is the world angle of the line the fingers close along (pi/2 = y).
    """
    yaw = wrap_half_pi(closing_yaw - math.pi / 2)
    return (Rotation.from_euler("z", yaw) * DOWN).as_quat()


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array(p.getQuaternionFromEuler((0.0, 0.0, yaw)))


def body_yaw(quat: np.ndarray) -> float:
    return float(Rotation.from_quat(quat).as_euler("xyz")[2])


def aabb(env: "Workcell", name: str) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = p.getAABB(env.objects[name].body, physicsClientId=env.cid)
    return np.array(lo), np.array(hi)


def rotate_xy(v: np.ndarray, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def spread_positions(rng: np.random.Generator, n: int, low, high, min_dist: float, tries: int = 500) -> list[np.ndarray]:
    """``n`` xy positions in the box, pairwise at least ``min_dist`` apart."""
    out: list[np.ndarray] = []
    for _ in range(tries):
        xy = rng.uniform(low, high)
        if all(np.linalg.norm(xy - q) >= min_dist for q in out):
            out.append(xy)
            if len(out) == n:
                return out
    raise RuntimeError(f"could not place {n} objects {min_dist} m apart in {low}..{high}")
