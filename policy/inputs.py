"""What guidance needs from one observation, built in one place for every caller.

The sampler (:meth:`policy.DiffusionPolicyModel.sample`) takes its guidance inputs as
batched arrays; the rollout wrapper (:class:`policy.Policy`) and the studio's closed loop
(``studio.closed_loop.ClosedLoop``) both build them here, from plain arrays:

- :func:`member_inputs`: one member's guidance (mode ``none`` when it sees no obstacle), its
  ``C_ob`` (paper Algorithm 1, line 1: the obstacle point nearest the end effector, or the
  held object), the held object's points in the end-effector frame, and the obstacle cloud
  subsampled for the per-waypoint cost and the projection;
- :func:`batch_inputs`: the members stacked, padded where they differ in size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .config import GuidanceParams
from .guidance import CLOUD_POINTS, carried_offsets, closest_obstacle_point, subsample_cloud


@dataclass
class MemberInputs:
    """One member's guidance and what it measures against.

    Attributes:
        guidance: the parameters to sample with (mode ``none`` without an obstacle).
        c_ob: ``(3,)`` the obstacle point nearest the end effector (or the held object), or None
            when there is no obstacle (an unguided member with an obstacle keeps its ``C_ob``: the
            denoising history measures its cost too).
        held: ``(J, 3)`` the held object's points in the end-effector frame (``J = 0``: none).
        cloud: ``(K, 3)`` obstacle points, at most :data:`policy.guidance.CLOUD_POINTS`, or None.
    """

    guidance: GuidanceParams
    c_ob: np.ndarray | None
    held: np.ndarray
    cloud: np.ndarray | None


def uses_held(guidance: GuidanceParams) -> bool:
    """Whether ``guidance`` measures the held object (the carried cost, and the projection)."""
    return guidance.active and (guidance.cost == "carried" or guidance.projects)


def member_inputs(
    guidance: GuidanceParams,
    obstacle_points: np.ndarray | None,
    ee_position: np.ndarray,
    ee_rot6d: np.ndarray,
    held_points: np.ndarray | None = None,
) -> MemberInputs:
    """The inputs of one member.

    Args:
        guidance: the member's guidance.
        obstacle_points: ``(M, 3)`` the union of the obstacle clouds, world frame; None or
            empty: nothing to avoid (the member samples unguided).
        ee_position: ``(3,)`` the end effector now.
        ee_rot6d: ``(6,)`` its rotation now.
        held_points: ``(J, 3)`` world points of the held object (None or empty: nothing held);
            used when :func:`uses_held`.
    """
    empty = np.zeros((0, 3), np.float32)
    if obstacle_points is None or len(obstacle_points) == 0:
        return MemberInputs(guidance.replace(mode="none"), None, empty, None)
    held = empty
    if uses_held(guidance) and held_points is not None and len(held_points) > 0:
        held = np.asarray(held_points, np.float32)  # closest_obstacle_point checks its shape
    c_ob = closest_obstacle_point(obstacle_points, ee_position, held)
    offsets = carried_offsets(held, ee_position, ee_rot6d)
    return MemberInputs(guidance, c_ob, offsets, subsample_cloud(obstacle_points, CLOUD_POINTS))


def batch_inputs(members: Sequence[MemberInputs], ee_positions: np.ndarray,
                 ) -> tuple[list[GuidanceParams], np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """The members stacked for :meth:`policy.DiffusionPolicyModel.sample`: per-member guidance,
    ``c_ob (B, 3)``, ``carried (B, J, 3)`` (zero-padded) and ``obstacle_cloud (B, K, 3)`` (padded by
    repeating a point); the arrays are None when no member sees an obstacle. A member without one
    gets its own end effector as a stand-in that nothing reads (it samples unguided)."""
    params = [m.guidance for m in members]
    if all(m.c_ob is None for m in members):
        return params, None, None, None
    ee = np.asarray(ee_positions, np.float32).reshape(len(members), 3)
    c_ob = np.stack([m.c_ob if m.c_ob is not None else e for m, e in zip(members, ee)]).astype(np.float32)
    j = max(len(m.held) for m in members)
    carried = np.zeros((len(members), j, 3), np.float32)
    for i, m in enumerate(members):
        carried[i, : len(m.held)] = m.held
    clouds = [m.cloud if m.cloud is not None else e[None] for m, e in zip(members, ee)]
    k = max(len(c) for c in clouds)
    cloud = np.stack([np.concatenate([c, np.repeat(c[:1], k - len(c), axis=0)]) for c in clouds])
    return params, c_ob, carried, cloud.astype(np.float32)
