"""Project a sampled plan out of a clearance margin (mode ``project``; beyond the paper).

The paper's guidance pushes waypoints while denoising; with a near-deterministic policy the
denoiser erases every push but the last (docs/results.md, section 8). This mode leaves the
denoiser alone: it samples the plan unguided and then, for a few iterations, moves the
plan's waypoint *positions* until everything that moves with the robot keeps ``margin``
from the obstacle's points. Rotations and the gripper stay the policy's.

What moves with the robot, per waypoint ``i`` with grasp point ``p_i`` and rotation ``R_i``:
the grasp point itself (a sphere of :data:`GRASP_RADIUS`), the held object's points ``p_i +
R_i o_j`` (``o_j`` in the end-effector frame, radius 0) and the arm's link spheres ``p_i +
a_is`` (offsets from the grasp point found by the caller's inverse kinematics of that
waypoint, radius ``arm_radius``). A translation of the grasp point moves them all with it
(the translation block of the Jacobian; exact for the held points, an approximation for the
links near the base, which the physics then checks).

One iteration (Ratliff et al., "CHOMP", 2009, for the metric):

1. clearance ``d_i``: the smallest surface distance between waypoint ``i``'s bodies and the
   obstacle points; the missing clearance ``m_i = relu(margin - d_i)``;
2. direction ``n_i``: from the nearest obstacle point to the nearest body point, with its
   component along the path removed where the plan moves at least 1 cm a waypoint (a detour
   goes around, it does not stop or rush), never downward, and turned to the side chosen for
   this detour (see below);
3. push ``g_i = m_i n_i`` (the gradient of ``1/2 sum_i m_i^2``: proportional to the
   intrusion, zero outside the margin), spread over the horizon by the smoothness metric
   ``M = I + beta L^T L`` (``L`` the second difference over waypoints, the waypoints before
   ``start`` held where they are): ``delta = M^-1 g``;
4. step: ``delta`` scaled so that no waypoint moves farther than the largest missing
   clearance, added to the positions. Stop when every ``m_i`` is under a millimetre.

The detour side: the first intrusion picks the side of the obstacle the plan already
passes on (the nearest body point relative to the obstacle's centre, across the plan's
direction). The caller keeps it between inferences (``side``), so a push toward the other
side is mirrored onto the chosen one and the nearest point cannot flip the detour from left
to right between two inferences (hysteresis). Only a plan that goes somewhere has a side: one
whose horizontal chord, from where the robot was sent to its last waypoint, is under 5 cm
(pour hovering over the pan, its held bowl tilting toward an obstacle beside it) is moved
straight out, and the path direction of step 2 is a chord over seven
waypoints, zero where the plan moves under 1 cm a waypoint, so a plan's jitter cannot cancel
the way out. Before that rule, such a plan was pushed along the side kept from the transfer
and walked 30 cm back over the obstacle in 21 iterations (a blocked pour scene with the phone).

Before the plan runs, :func:`project` limits its speed (no step longer than 1.2 times the
sampled plan's longest, starting from where the robot was last sent) and verifies its
executed waypoints: each must keep 90 % of the margin, or at least the clearance the robot
has now. The caller executes only the leading verified waypoints and infers again sooner.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

GRASP_RADIUS = 0.02  # metres around the grasp point (the fingertips' half-width)
ITERATIONS = 40  # at most, per inference
TOLERANCE = 1e-3  # metres of missing clearance that count as clear
VERIFY_SHARE = 0.9  # of the margin, for an executed waypoint to pass
STEP_ALLOWANCE = 1.2  # a corrected step may be this much longer than the sampled plan's longest
MIN_STEP_LIMIT = 0.03  # metres per control step that always pass
TANGENT_WINDOW = 3  # waypoints either side for a path direction
DIRECTED = 0.05  # metres the plan must cover over its horizon to have a side to go around on
STILL_SPEED = 0.01  # metres a waypoint: a plan slower than this along its chord has no direction
PARTS = ("gripper", "grasped", "arm")  # what a body point belongs to, in the order they are stacked


@dataclass(frozen=True)
class Bodies:
    """What moves with the robot, for one member.

    Attributes:
        held: ``(J, 3)`` the held object's points in the end-effector frame (``J = 0``: none).
        arm: ``(Ta, S, 3)`` world offsets of the arm's link-sphere centres from each waypoint's
            grasp point, or None (the arm is not checked).
        arm_radius: metres, the link spheres' radius.
    """

    held: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    arm: np.ndarray | None = None
    arm_radius: float = 0.06


@dataclass
class Projection:
    """What :func:`project` did to one member's plan.

    Attributes:
        actions: ``(Ta, Da)`` the corrected plan (world units).
        before: ``(Ta,)`` clearance per waypoint of the sampled plan, metres (inf: no obstacle).
        after: ``(Ta,)`` the same for the corrected plan.
        part: per waypoint, which part is nearest the obstacle in the corrected plan.
        part_before: the same for the sampled plan.
        verified: executed waypoints (from ``start``) that passed, in a row.
        side: ``(3,)`` the detour side chosen (a horizontal unit vector from the obstacle), or None.
        iterations: how many iterations ran.
        moved: metres, the largest displacement of any waypoint.
    """

    actions: np.ndarray
    before: np.ndarray
    after: np.ndarray
    part: list[str]
    verified: int
    side: np.ndarray | None
    iterations: int
    moved: float
    part_before: list[str] = field(default_factory=list)

    @property
    def active(self) -> bool:
        """Whether the plan had to move."""
        return self.moved > 0.0

    def to_dict(self) -> dict[str, Any]:
        finite = lambda a: [None if not np.isfinite(v) else round(float(v), 4) for v in a]  # noqa: E731
        return {"before": finite(self.before), "after": finite(self.after), "part": self.part,
                "verified": self.verified, "iterations": self.iterations, "moved": round(self.moved, 4),
                "side": None if self.side is None else [round(float(v), 4) for v in self.side]}


@lru_cache(maxsize=32)
def _metric_inverse(ta: int, beta: float, pinned: int) -> np.ndarray:
    """``M^-1`` on the free waypoints (``pinned`` leading ones held), padded to ``(Ta, Ta)``."""
    lap = np.zeros((max(ta - 2, 0), ta))
    for r in range(ta - 2):
        lap[r, r:r + 3] = (1.0, -2.0, 1.0)
    metric = np.eye(ta) + beta * lap.T @ lap
    free = np.arange(pinned, ta)
    inv = np.zeros((ta, ta))
    if len(free):
        inv[np.ix_(free, free)] = np.linalg.inv(metric[np.ix_(free, free)])
    inv.setflags(write=False)
    return inv


def rotations_from_6d(rot6d: np.ndarray) -> np.ndarray:
    """``(..., 6)`` -> ``(..., 3, 3)`` by Gram-Schmidt (the first two columns given)."""
    a, b = rot6d[..., 0:3], rot6d[..., 3:6]
    x = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-9)
    b = b - (x * b).sum(-1, keepdims=True) * x
    y = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-9)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def _body_points(positions: np.ndarray, rot: np.ndarray, bodies: Bodies) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per waypoint, every body point ``(Ta, Q, 3)``, its radius ``(Q,)`` and part index ``(Q,)``."""
    ta = len(positions)
    offsets = [np.zeros((ta, 1, 3))]
    radius = [np.array([GRASP_RADIUS])]
    part = [np.zeros(1, int)]
    if len(bodies.held):
        offsets.append(np.einsum("tij,nj->tni", rot, bodies.held))
        radius.append(np.zeros(len(bodies.held)))
        part.append(np.ones(len(bodies.held), int))
    if bodies.arm is not None and bodies.arm.shape[1]:
        offsets.append(bodies.arm)
        radius.append(np.full(bodies.arm.shape[1], bodies.arm_radius))
        part.append(np.full(bodies.arm.shape[1], 2))
    off = np.concatenate(offsets, axis=1)
    return positions[:, None, :] + off, np.concatenate(radius), np.concatenate(part)


def _nearest(tree: cKDTree, cloud: np.ndarray, points: np.ndarray, radius: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per waypoint: surface clearance ``(Ta,)``, the nearest body point's index ``(Ta,)`` and the
    direction away from the obstacle ``(Ta, 3)`` (unit, nearest obstacle point -> body point)."""
    ta, q = points.shape[:2]
    dist, idx = tree.query(points.reshape(-1, 3))
    surface = dist.reshape(ta, q) - radius[None]
    j = surface.argmin(axis=1)
    rows = np.arange(ta)
    body = points[rows, j]
    away = body - cloud[idx.reshape(ta, q)[rows, j]]
    norm = np.linalg.norm(away, axis=1, keepdims=True)
    return surface[rows, j], j, np.where(norm > 1e-9, away / np.maximum(norm, 1e-9), 0.0)


def _tangents(positions: np.ndarray, *, window: int = TANGENT_WINDOW, still: float = STILL_SPEED) -> np.ndarray:
    """Unit path tangents ``(Ta, 3)``: the chord over ``window`` waypoints either side, zero
    where that chord covers less than ``still`` metres a waypoint (a plan that hovers and
    jitters, as pour's does over the pan, has no direction to keep)."""
    ta = len(positions)
    idx = np.arange(ta)
    lo, hi = np.maximum(idx - window, 0), np.minimum(idx + window, ta - 1)
    d = positions[hi] - positions[lo]
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    moving = norm > still * np.maximum(hi - lo, 1)[:, None]
    return np.where(moving, d / np.maximum(norm, 1e-9), 0.0)


def _across(positions: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """The horizontal unit vector across the plan's overall direction (``fallback`` for a plan that
    stands still)."""
    d = positions[-1, :2] - positions[0, :2]
    if np.linalg.norm(d) < 1e-2:
        d = np.array([-fallback[1], fallback[0]])
    u = np.array([-d[1], d[0], 0.0])
    n = np.linalg.norm(u)
    return u / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])


def project(
    actions: np.ndarray,
    obstacle: np.ndarray,
    bodies: Bodies,
    *,
    margin: float,
    smooth: float,
    start: int,
    n_execute: int,
    side: np.ndarray | None = None,
    hysteresis: bool = True,
    iterations: int = ITERATIONS,
    anchor: np.ndarray | None = None,
) -> Projection:
    """Move one plan's waypoint positions out of ``margin`` around ``obstacle``.

    Args:
        actions: ``(Ta, Da)`` the sampled plan, world units (position, rotation 6-D, gripper).
        obstacle: ``(K, 3)`` obstacle points, world metres.
        bodies: what moves with the robot (:class:`Bodies`).
        margin: metres every body must keep from the obstacle points.
        smooth: ``beta`` of the smoothness metric (0: each waypoint alone).
        start: index of the first executed waypoint; the ones before it are held.
        n_execute: how many waypoints from ``start`` would run.
        side: the detour side kept from the last inference (``Projection.side``), or None.
        hysteresis: keep ``side`` (False: choose the side afresh every inference).
        iterations: at most this many iterations.
        anchor: ``(3,)`` where the robot was last sent (the last executed action's position): the
            held waypoints before ``start`` are put there, so the correction and the speed limit
            start from the robot, not from the policy's estimate of the present; with an anchor
            the speed limit applies to a plan that needs no correction too.

    Returns:
        :class:`Projection` with the corrected plan and what was measured on it.
    """
    actions = np.array(actions, dtype=np.float64)
    cloud = np.asarray(obstacle, dtype=np.float64)
    ta = len(actions)
    rot = rotations_from_6d(actions[:, 3:9])
    policy_pos = actions[:, :3].copy()
    pos = actions[:, :3].copy()
    if anchor is not None:
        pos[:start] = np.asarray(anchor, np.float64)
    tree = cKDTree(cloud)
    centre = cloud.mean(axis=0)
    inv = _metric_inverse(ta, float(smooth), int(start))
    points, radius, parts = _body_points(pos, rot, bodies)
    before, nearest_before, _ = _nearest(tree, cloud, points, radius)
    kept = None if (side is None or not hysteresis) else np.asarray(side, np.float64)
    chosen = kept
    # A plan whose horizontal chord is under DIRECTED (pour holding the bowl over the pan; a lift
    # straight up or an out-and-back counts too) is going nowhere it could go around on: it
    # neither picks nor follows a side, each point moves straight out (the side kept from the
    # transfer stays for the next plan that moves).
    chord = pos[-1, :2] - pos[start - 1 if start else 0, :2]
    directed = float(np.linalg.norm(chord)) >= DIRECTED
    done = 0
    for done in range(1, iterations + 1):
        points, _, _ = _body_points(pos, rot, bodies)
        clear, _, away = _nearest(tree, cloud, points, radius)
        missing = np.maximum(margin - clear, 0.0)
        missing[:start] = 0.0
        if missing.max() < TOLERANCE:
            done -= 1
            break
        t = _tangents(pos)
        n = away - (away * t).sum(1, keepdims=True) * t  # around the obstacle, not along the path
        n[:, 2] = np.maximum(n[:, 2], 0.0)  # never down into the table
        deepest = int(missing.argmax())
        if directed:
            u = _across(pos, pos[deepest, :2] - centre[:2])
            if chosen is None:  # the side the plan already passes on
                lateral = float(u @ (points[deepest, 0] - centre))
                chosen = (1.0 if lateral >= 0 else -1.0) * u
            want = 1.0 if float(u @ chosen) >= 0 else -1.0
            lat = n @ u
            wrong = lat * want < 0
            n[wrong] -= 2.0 * lat[wrong, None] * u  # mirrored onto the chosen side
            fallback = np.broadcast_to(want * u, n.shape)  # head-on: to the chosen side
        else:
            fallback = np.concatenate([away[:, :2], np.maximum(away[:, 2:], 0.0)], axis=1)  # straight out
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.where(norm > 0.2, n / np.maximum(norm, 1e-9), fallback)
        g = missing[:, None] * n
        delta = inv @ g
        biggest = float(np.linalg.norm(delta, axis=1).max())
        if biggest < 1e-9:
            break
        pos = pos + delta * (missing.max() / biggest)
    if done == 0 and anchor is None:  # clear as sampled: the plan runs as the policy made it
        pos = policy_pos
    else:  # never faster than the policy moves, from where the robot was sent (a plan that snaps
        # back to the policy's own path after a detour included)
        pos = _rate_limited(pos, step_limit(policy_pos[start - 1 if start else 0:]), start)
    points, _, _ = _body_points(pos, rot, bodies)
    after, nearest_body, _ = _nearest(tree, cloud, points, radius)
    out = actions.copy()
    out[:, :3] = pos
    verified = _verify(after, margin, start, n_execute)
    moved = float(np.linalg.norm(pos[start:] - policy_pos[start:], axis=1).max(initial=0.0))
    return Projection(actions=out.astype(np.float32), before=before, after=after,
                      part=[PARTS[parts[j]] for j in nearest_body], verified=verified,
                      side=None if chosen is None else chosen.astype(np.float32), iterations=done, moved=moved,
                      part_before=[PARTS[parts[j]] for j in nearest_before])


def step_limit(sampled: np.ndarray) -> float:
    """Metres a corrected plan may move in one control step: ``STEP_ALLOWANCE`` times the sampled
    plan's longest step, and never less than ``MIN_STEP_LIMIT`` (a plan that stands still)."""
    longest = float(np.linalg.norm(np.diff(sampled, axis=0), axis=1).max(initial=0.0))
    return max(STEP_ALLOWANCE * longest, MIN_STEP_LIMIT)


def _rate_limited(pos: np.ndarray, limit: float, start: int) -> np.ndarray:
    """``pos (Ta, 3)`` with every step from ``start`` on shortened to ``limit`` metres (each
    waypoint then moves from its shortened predecessor toward where the correction put it)."""
    out = pos.copy()
    for i in range(max(start, 1), len(out)):
        d = out[i] - out[i - 1]
        n = float(np.linalg.norm(d))
        if n > limit:
            out[i] = out[i - 1] + d * (limit / n)
    return out


def _verify(clear: np.ndarray, margin: float, start: int, n_execute: int) -> int:
    """Executed waypoints from ``start`` that keep ``VERIFY_SHARE`` of the margin, or no less than
    the clearance the robot has now, counted in a row."""
    now = float(clear[max(start - 1, 0)])
    need = min(VERIFY_SHARE * margin, now)
    count = 0
    for i in range(start, min(start + n_execute, len(clear))):
        if clear[i] < need - 1e-6:
            break
        count += 1
    return count


def executed_steps(n_action_steps: int, params: list[Any], projections: list[Projection | None]) -> int:
    """Action steps to execute from one batched inference (the members run in lockstep): the
    policy's ``n_action_steps``; while a ``project`` member's correction is active, at most its
    ``execute`` and no more than its verified waypoints (at least one, so the loop moves on)."""
    n = n_action_steps
    for p, proj in zip(params, projections):
        if proj is None or not proj.active:
            continue
        n = min(n, p.execute or n_action_steps, max(proj.verified, 1))
    return n
