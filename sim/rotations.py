"""Rotation helpers: the 6-D rotation of Zhou et al. (CVPR 2019) and pybullet quaternions.

The 6-D representation is the first two columns of the rotation matrix, stacked column by
column: ``[R00, R10, R20, R01, R11, R21]``. It is continuous, which is why diffusion
policies predict it instead of quaternions or Euler angles. Quaternions follow pybullet's
``(x, y, z, w)`` order.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def matrix_to_rot6d(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 6)."""
    m = np.asarray(matrix, dtype=np.float64)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def rot6d_to_matrix(rot6d: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt; tolerates unnormalised, non-orthogonal input."""
    r = np.asarray(rot6d, dtype=np.float64)
    a, b = r[..., 0:3], r[..., 3:6]
    x = a / np.clip(np.linalg.norm(a, axis=-1, keepdims=True), 1e-9, None)
    b = b - np.sum(x * b, axis=-1, keepdims=True) * x
    y = b / np.clip(np.linalg.norm(b, axis=-1, keepdims=True), 1e-9, None)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def quat_to_rot6d(quat_xyzw: np.ndarray) -> np.ndarray:
    return matrix_to_rot6d(Rotation.from_quat(quat_xyzw).as_matrix())


def rot6d_to_quat(rot6d: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(rot6d_to_matrix(rot6d)).as_quat()


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(quat_xyzw).as_matrix()

