"""Obstacle cost for guided sampling (paper Sec. "Cost guided generation").

- :func:`closest_obstacle_point`: ``C_ob = argmin_{p in P_ob} ||p - P_ee||``, once per
  inference (KD-tree from scipy for large clouds, brute force otherwise).
- :func:`hinge_cost` and :func:`hinge_cost_grad`: ``D = sum_i relu(Q* - ||pos_i - C_ob||)``
  over waypoint positions in world metres, and its gradient with respect to the
  positions (non-zero only where a waypoint is within ``Q*``; unit length there).
- :func:`clip_per_waypoint`: per-waypoint gradient-norm clipping.
- :func:`rot6d_to_matrix`, :func:`carried_offsets`, :func:`body_offsets`: the carried cost's frames.
- The ``carried`` cost (``GuidanceParams.cost``): the held object's points travel with every
  waypoint (:func:`carried_offsets` puts them in the end-effector frame once per inference,
  :func:`body_offsets` turns them by each waypoint's rotation), and each waypoint's distance
  is that of its nearest point, the end effector included. ``C_ob`` is then the obstacle point
  nearest to the end effector or the held object.

- ``c_ob = "per_waypoint"`` (``GuidanceParams.c_ob``): :func:`nearest_obstacle_points` gives
  every waypoint its own nearest obstacle point (of at most :data:`CLOUD_POINTS` obstacle points,
  :func:`subsample_cloud`), measured from the waypoint or its held points, at each denoising step.

How the sampler turns this world-frame gradient into a step (so that ρ is in metres) is in
:mod:`policy.diffusion` and docs/policy.md.
"""

from __future__ import annotations

import numpy as np
import torch

_KDTREE_FROM = 2048  # points; below this brute force is faster than building a tree
CLOUD_POINTS = 256  # obstacle points the per-waypoint cost searches (one object's cloud in the env)


def subsample_cloud(points: np.ndarray, k: int = CLOUD_POINTS) -> np.ndarray:
    """At most ``k`` of ``points (M, 3)``, evenly strided (clouds arrive farthest-point sampled
    or in pixel order, so a stride keeps them spread), float32."""
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.isfinite(pts).all():
        raise ValueError(f"obstacle points must be a non-empty finite (M, 3) array, got shape {pts.shape}")
    if len(pts) <= k:
        return pts
    return pts[np.linspace(0, len(pts) - 1, k).round().astype(int)]


def closest_obstacle_point(
    obstacle_points: np.ndarray, ee_position: np.ndarray, carried_points: np.ndarray | None = None
) -> np.ndarray:
    """The obstacle point nearest to the end-effector (or to the object it carries).

    Args:
        obstacle_points: (M, 3) union of the obstacle clouds, world metres.
        ee_position: (3,) current end-effector position.
        carried_points: optional (J, 3) world points of the held object; the point returned is
            then the obstacle point nearest to any of them or to the end effector.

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
    query = ee[None]  # (K, 3): the end effector, and the held object's points when given
    if carried_points is not None and len(carried_points) > 0:
        held = np.asarray(carried_points, dtype=np.float64)
        if held.ndim != 2 or held.shape[1] != 3 or not np.isfinite(held).all():
            raise ValueError(f"carried_points must be finite (J, 3) world points, got shape {held.shape}")
        query = np.concatenate([query, held])
    if pts.shape[0] >= _KDTREE_FROM:
        from scipy.spatial import cKDTree

        dist, index = cKDTree(pts).query(query)
        return pts[index[int(np.argmin(dist))]].astype(np.float32)
    d2 = ((pts[:, None, :] - query[None]) ** 2).sum(axis=-1)  # (M, K)
    return pts[int(np.argmin(d2.min(axis=1)))].astype(np.float32)


def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """``(..., 6)`` 6-D rotations (the first two matrix columns) -> ``(..., 3, 3)`` by Gram-Schmidt."""
    a, b = rot6d[..., 0:3], rot6d[..., 3:6]
    x = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    b = b - (x * b).sum(dim=-1, keepdim=True) * x
    y = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    return torch.stack([x, y, torch.cross(x, y, dim=-1)], dim=-1)


def carried_offsets(points: np.ndarray, ee_position: np.ndarray, ee_rot6d: np.ndarray) -> np.ndarray:
    """The held object's world points ``(J, 3)`` in the end-effector frame (what stays fixed
    while the gripper holds it): ``R_ee^T (q - p_ee)``."""
    rot = rot6d_to_matrix(torch.as_tensor(np.asarray(ee_rot6d, np.float32))).numpy()
    return ((np.asarray(points, np.float32) - np.asarray(ee_position, np.float32)) @ rot).astype(np.float32)


def body_offsets(rot6d: torch.Tensor, carried: torch.Tensor) -> torch.Tensor:
    """World offsets ``(B, Ta, J, 3)`` of the held points ``carried (B, J, 3)`` (end-effector
    frame) at each waypoint's rotation ``rot6d (B, Ta, 6)``: ``R_i o_j``."""
    rot = rot6d_to_matrix(rot6d)  # (B, Ta, 3, 3)
    return torch.einsum("btij,bnj->btni", rot, carried)


def nearest_obstacle_points(
    positions: torch.Tensor, cloud: torch.Tensor, xy_only: torch.Tensor, body: torch.Tensor | None = None
) -> torch.Tensor:
    """Each waypoint's own ``C_ob``, ``(B, Ta, 3)``: the point of ``cloud (B, K, 3)`` nearest to
    the waypoint ``positions (B, Ta, 3)`` or, with ``body (B, Ta, J, 3)``, to any of its held
    points; distances in x, y only where ``xy_only (B,)``. Pad ``cloud`` by repeating a point."""
    query = positions[:, :, None, :]  # (B, Ta, Q, 3): the end effector, then the held points
    if body is not None:
        query = query + torch.cat([body.new_zeros((*body.shape[:2], 1, 3)), body], dim=2)
    b, ta, q = query.shape[:3]
    keep_z = torch.ones(b, 1, 3, dtype=query.dtype)
    keep_z[:, :, 2] = (~xy_only).to(query.dtype)[:, None]
    query, scaled = query.reshape(b, ta * q, 3) * keep_z, cloud * keep_z
    if q == 1:  # the end effector alone: small enough for plain broadcasting, which stays on one
        # thread (cdist's threads contend with ONNX Runtime's spinning pool: up to 2.3x the inference)
        dist = ((query[:, :, None, :] - scaled[:, None, :, :]) ** 2).sum(dim=-1)  # (B, Ta, K), squared
    else:
        dist = torch.cdist(query, scaled)  # (B, Ta * Q, K)
    index = dist.reshape(b, ta, q * cloud.shape[1]).argmin(dim=-1) % cloud.shape[1]  # the nearest pair's point
    return torch.gather(cloud, 1, index[..., None].expand(-1, -1, 3))


def _offsets(
    positions: torch.Tensor, c_ob: torch.Tensor, xy_only: torch.Tensor, body: torch.Tensor | None = None
) -> torch.Tensor:
    """``positions (B, Ta, 3)`` minus ``c_ob`` (``(B, 3)``, or ``(B, Ta, 3)``: one per waypoint),
    z zeroed where ``xy_only (B,)``.

    With ``body (B, Ta, J, 3)`` (held points' world offsets per waypoint), the offset of each
    waypoint's nearest point to ``C_ob``, the end effector itself included.
    """
    keep_z = (~xy_only).to(positions.dtype)
    c = c_ob[:, None, :] if c_ob.dim() == 2 else c_ob  # (B, 1 or Ta, 3)
    if body is None:
        delta = positions - c
        return torch.cat([delta[..., :2], delta[..., 2:3] * keep_z[:, None, None]], dim=-1)
    body = torch.cat([body.new_zeros((*body.shape[:2], 1, 3)), body], dim=2)  # (B, Ta, 1 + J, 3)
    delta = positions[:, :, None, :] + body - c[:, :, None, :]
    delta = torch.cat([delta[..., :2], delta[..., 2:3] * keep_z[:, None, None, None]], dim=-1)
    nearest = delta.norm(dim=-1).argmin(dim=-1)  # (B, Ta)
    return torch.gather(delta, 2, nearest[..., None, None].expand(-1, -1, 1, 3)).squeeze(2)


def hinge_cost(
    positions: torch.Tensor, c_ob: torch.Tensor, q_star: torch.Tensor, xy_only: torch.Tensor,
    body: torch.Tensor | None = None,
) -> torch.Tensor:
    """``D`` per member: ``positions (B, Ta, 3)``, ``c_ob (B, 3)`` or ``(B, Ta, 3)``, ``q_star (B,)``, ``xy_only (B,)``,
    optional held points ``body (B, Ta, J, 3)`` -> ``(B,)``."""
    dist = _offsets(positions, c_ob, xy_only, body).norm(dim=-1)  # (B, Ta)
    return torch.relu(q_star[:, None] - dist).sum(dim=-1)


def hinge_cost_grad(
    positions: torch.Tensor, c_ob: torch.Tensor, q_star: torch.Tensor, xy_only: torch.Tensor,
    body: torch.Tensor | None = None,
) -> torch.Tensor:
    """``dD / d positions``, ``(B, Ta, 3)``: ``-(p - C) / ||p - C||`` where ``||p - C|| < Q*``, else 0.

    With ``body``, ``p`` is the waypoint's nearest point (a rigid translation of the
    waypoint moves it by as much, so the gradient is the same)."""
    delta = _offsets(positions, c_ob, xy_only, body)
    dist = delta.norm(dim=-1, keepdim=True)  # (B, Ta, 1)
    inside = (dist < q_star[:, None, None]).to(delta.dtype)
    return -inside * delta / dist.clamp_min(1e-9)


def clip_per_waypoint(grad: torch.Tensor, max_norm: torch.Tensor) -> torch.Tensor:
    """Scale each waypoint's gradient ``grad (B, Ta, D)`` to norm <= ``max_norm (B,)`` (inf = no clip)."""
    norm = grad.norm(dim=-1, keepdim=True)  # (B, Ta, 1)
    factor = (max_norm[:, None, None] / norm.clamp_min(1e-12)).clamp(max=1.0)
    return grad * factor
