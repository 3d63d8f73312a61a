"""Obstacle cost for guided sampling (paper Sec. "Cost guided generation").

- :func:`closest_obstacle_point`: ``C_ob = argmin_{p in P_ob} ||p - P_ee||``, once per
  inference (KD-tree from scipy for large clouds, brute force otherwise).
- :func:`hinge_cost` and :func:`hinge_cost_grad`: ``D = sum_i relu(Q* - ||pos_i - C_ob||)``
  over waypoint positions in world metres, and its gradient with respect to the
  positions (non-zero only where a waypoint is within ``Q*``; unit length there).
- :func:`clip_per_waypoint`: per-waypoint gradient-norm clipping.

How the sampler turns this world-frame gradient into a step (so that ρ is in metres) is in
:mod:`policy.diffusion` and docs/policy.md.
"""

from __future__ import annotations

import numpy as np
import torch

_KDTREE_FROM = 2048  # points; below this brute force is faster than building a tree


def closest_obstacle_point(obstacle_points: np.ndarray, ee_position: np.ndarray) -> np.ndarray:
    """The obstacle point nearest to the end-effector.

    Args:
        obstacle_points: (M, 3) union of the obstacle clouds, world metres.
        ee_position: (3,) current end-effector position.

    Returns:
        (3,) float32 point ``C_ob``.
    """
    pts = np.asarray(obstacle_points, dtype=np.float64)
    ee = np.asarray(ee_position, dtype=np.float64).reshape(-1)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise ValueError(f"obstacle_points must be a non-empty (M, 3) array, got shape {pts.shape}")
    if ee.shape != (3,):
        raise ValueError(f"ee_position must have 3 values (x, y, z), got shape {np.shape(ee_position)}")
    if not np.isfinite(pts).all():
        raise ValueError("obstacle_points contain NaN or inf")
    if pts.shape[0] >= _KDTREE_FROM:
        from scipy.spatial import cKDTree

        _, index = cKDTree(pts).query(ee)
    else:
        index = int(np.argmin(((pts - ee) ** 2).sum(axis=1)))
    return pts[index].astype(np.float32)


def _offsets(positions: torch.Tensor, c_ob: torch.Tensor, xy_only: torch.Tensor) -> torch.Tensor:
    """``positions (B, Ta, 3)`` minus ``c_ob (B, 3)``, z zeroed where ``xy_only (B,)``."""
    delta = positions - c_ob[:, None, :]
    keep_z = (~xy_only).to(delta.dtype)[:, None]  # (B, 1)
    return torch.cat([delta[..., :2], delta[..., 2:3] * keep_z[..., None]], dim=-1)


def hinge_cost(positions: torch.Tensor, c_ob: torch.Tensor, q_star: torch.Tensor, xy_only: torch.Tensor) -> torch.Tensor:
    """``D`` per member: ``positions (B, Ta, 3)``, ``c_ob (B, 3)``, ``q_star (B,)``, ``xy_only (B,)`` -> ``(B,)``."""
    dist = _offsets(positions, c_ob, xy_only).norm(dim=-1)  # (B, Ta)
    return torch.relu(q_star[:, None] - dist).sum(dim=-1)


def hinge_cost_grad(
    positions: torch.Tensor, c_ob: torch.Tensor, q_star: torch.Tensor, xy_only: torch.Tensor
) -> torch.Tensor:
    """``dD / d positions``, ``(B, Ta, 3)``: ``-(p - C) / ||p - C||`` where ``||p - C|| < Q*``, else 0."""
    delta = _offsets(positions, c_ob, xy_only)
    dist = delta.norm(dim=-1, keepdim=True)  # (B, Ta, 1)
    inside = (dist < q_star[:, None, None]).to(delta.dtype)
    return -inside * delta / dist.clamp_min(1e-9)


def clip_per_waypoint(grad: torch.Tensor, max_norm: torch.Tensor) -> torch.Tensor:
    """Scale each waypoint's gradient ``grad (B, Ta, D)`` to norm <= ``max_norm (B,)`` (inf = no clip)."""
    norm = grad.norm(dim=-1, keepdim=True)  # (B, Ta, 1)
    factor = (max_norm[:, None, None] / norm.clamp_min(1e-12)).clamp(max=1.0)
    return grad * factor
