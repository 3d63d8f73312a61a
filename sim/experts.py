"""Expert styles and detours: what changes a task's scripted waypoint stream.

A task's expert (``sim/tasks``) scripts one strategy from privileged poses. Forty episodes of
one strategy teach a near-deterministic conditional: the policy's samples then agree to a
tenth of a millimetre, and any accurate denoiser erases a guidance push before the last
step. A teleoperator's forty episodes do not agree like that. Two wrappers change the stream
without touching the tasks; both act on the waypoints a task marks with a phase
(``APPROACH``: above the grasp, ``TRANSFER``: the end of the carrying move):

- :class:`ExpertStyle` gives the seeded variation a teleoperator has: a via-point offset
  sideways and upward on the transfer, a speed scale per episode and per waypoint, pauses,
  an approach from an offset above the grasp, and noise injection with the expert
  correcting (DART, Laskey et al. 2017: the executed action is perturbed, the recorded
  label is the expert's own, which steers back from the perturbed state). ``"human"`` is
  the collection default; ``"scripted"`` is the task's own stream.
- :func:`detour` carries the held object around an obstacle, to its left, to its right or
  over it, through two via-points (the blocked-path scenes' acceptance check,
  ``sim/blocked_path.py``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Iterator

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation, Slerp

from sim.tasks.base import APPROACH, TRANSFER, Waypoint
from sim.workcell import Workcell


DETOUR_SIDES = ("left", "right", "over")


@dataclass(frozen=True)
class ExpertStyle:
    """Seeded variation of a scripted expert (all zero: the task's own waypoints)."""

    name: str
    # Transfer via-point: with this probability, one via-point at a fraction drawn from
    # ``via_band`` of the transfer, offset up to ``lateral`` sideways and ``lift`` upward.
    via_probability: float = 0.0
    via_band: tuple[float, float] = (0.3, 0.7)
    lateral: float = 0.0  # metres
    lift: float = 0.0  # metres
    # Timing: one speed scale per episode from ``speed``, times 1 +- ``speed_jitter`` per waypoint;
    # a pause of 1..``pause_steps`` control steps at the via-point with ``pause_probability``.
    speed: tuple[float, float] = (1.0, 1.0)
    speed_jitter: float = 0.0
    pause_probability: float = 0.0
    pause_steps: int = 0
    # Approach: the pre-grasp waypoint moved up to ``approach`` metres sideways and up to
    # ``approach_lift`` up, so the hand comes down on the grasp along another line.
    approach: float = 0.0
    approach_lift: float = 0.0
    # DART: Gaussian noise of ``noise`` metres (clipped at ``noise_clip``) on the executed position.
    noise: float = 0.0
    noise_clip: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.via_probability <= 1.0 or not 0.0 <= self.pause_probability <= 1.0:
            raise ValueError(f"probabilities must lie in [0, 1], got {self.via_probability=}, {self.pause_probability=}")
        lo, hi = self.speed
        if not 0.0 < lo <= hi:
            raise ValueError(f"speed scales must satisfy 0 < low <= high, got {self.speed=}")
        if min(self.lateral, self.lift, self.approach, self.approach_lift, self.noise, self.noise_clip, self.speed_jitter) < 0:
            raise ValueError(f"offsets, noise and jitter must be non-negative: {self}")
        if self.speed_jitter >= 1:
            raise ValueError(f"speed_jitter must be below 1 (a waypoint's speed stays positive), got {self.speed_jitter=}")
        if self.pause_probability > 0 and self.pause_steps < 1:
            raise ValueError(f"pauses need pause_steps >= 1, got {self.pause_steps=} with {self.pause_probability=}")
        if self.noise > 0 and self.noise_clip <= 0:
            raise ValueError(f"noise needs a positive noise_clip (0 would clip it all away), got {self.noise_clip=}")

    def waypoints(self, stream: Iterator[Waypoint], rng: np.random.Generator) -> Iterator[Waypoint]:
        """The task's ``stream`` with this style's via-point, timing and approach applied."""
        scale = float(rng.uniform(*self.speed))
        previous: Waypoint | None = None
        for wp in stream:
            jitter = 1.0 + float(rng.uniform(-self.speed_jitter, self.speed_jitter))
            wp = dataclasses.replace(wp, speed=wp.speed * scale * jitter, angular_speed=wp.angular_speed * scale * jitter)
            if wp.phase == APPROACH and (self.approach or self.approach_lift):
                shift = [*rng.uniform(-self.approach, self.approach, 2), rng.uniform(0.0, self.approach_lift)]
                wp = dataclasses.replace(wp, position=wp.position + np.asarray(shift))
            if wp.phase == TRANSFER and previous is not None and rng.random() < self.via_probability:
                fraction = float(rng.uniform(*self.via_band))
                side = float(rng.uniform(-self.lateral, self.lateral))
                up = float(rng.uniform(0.0, self.lift))
                pause = int(rng.integers(1, self.pause_steps + 1)) if rng.random() < self.pause_probability else 0
                via = _via(previous, wp, fraction, side, up)
                if via is not None:
                    yield dataclasses.replace(via, hold=pause, phase=None)
            yield wp
            previous = wp

    def perturb(self, action: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The action to execute: ``action`` with DART noise on its position (a copy)."""
        out = np.array(action, dtype=np.float32, copy=True)
        if self.noise > 0:
            out[:3] += np.clip(rng.normal(0.0, self.noise, 3), -self.noise_clip, self.noise_clip)
        return out


STYLES: dict[str, ExpertStyle] = {
    "scripted": ExpertStyle("scripted"),
    # Offsets sized to the paper's tabletop: a 10 cm sideways bow and 5 cm lift on a 25-50 cm
    # transfer, +-25% speed, 3 mm executed noise clipped at 8 mm (6 mm tipped 6 of 60 bottles over
    # at the place).
    "human": ExpertStyle(
        "human", via_probability=0.85, lateral=0.10, lift=0.05, speed=(0.75, 1.25), speed_jitter=0.1,
        pause_probability=0.25, pause_steps=4, approach=0.03, approach_lift=0.04, noise=0.003, noise_clip=0.008,
    ),
}


def expert_style(name: str | ExpertStyle) -> ExpertStyle:
    """A style by name (``scripted``, ``human``) or the style itself."""
    if isinstance(name, ExpertStyle):
        return name
    if name not in STYLES:
        raise ValueError(f"unknown expert style {name!r}; styles: {', '.join(STYLES)}")
    return STYLES[name]


def style_rng(seed: int) -> np.random.Generator:
    """The style's random stream of one episode: fixed by the scene seed, apart from the scene's own."""
    return np.random.default_rng([int(seed), 0x5EED])


def noise_rng(seed: int) -> np.random.Generator:
    """The stream of one episode's executed-action noise (:meth:`ExpertStyle.perturb`)."""
    return np.random.default_rng([int(seed), 0xDA27])


def _horizontal_normal(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    d = (b - a)[:2]
    length = float(np.linalg.norm(d))
    if length < 0.02:
        return None
    return np.array([-d[1], d[0], 0.0]) / length  # left of the direction of motion


def _via(start: Waypoint, end: Waypoint, fraction: float, side: float, up: float) -> Waypoint | None:
    """A waypoint at ``fraction`` of start -> end, ``side`` metres to the left and ``up`` metres up."""
    normal = _horizontal_normal(start.position, end.position)
    if normal is None:
        return None
    position = start.position + fraction * (end.position - start.position) + side * normal + [0.0, 0.0, up]
    return dataclasses.replace(end, position=position, quaternion=_slerp(start.quaternion, end.quaternion, fraction))


def _slerp(q0: np.ndarray, q1: np.ndarray, fraction: float) -> np.ndarray:
    rots = Rotation.from_quat(np.stack([q0, q1]))
    return Slerp([0.0, 1.0], rots)([fraction]).as_quat()[0]


# Detours ------------------------------------------------------------------------------------

def _xy_box(env: "Workcell", body: int) -> tuple[np.ndarray, float, float, float]:
    """Centre xy, horizontal half-diagonal, bottom and top z of a body's bounding box."""
    lo, hi = (np.asarray(v) for v in p.getAABB(body, physicsClientId=env.cid))
    return 0.5 * (lo[:2] + hi[:2]), 0.5 * float(np.hypot(*(hi[:2] - lo[:2]))), float(lo[2]), float(hi[2])


def detour_vias(env: "Workcell", start: Waypoint, end: Waypoint, obstacle: str, side: str,
                margin: float = 0.03) -> list[Waypoint]:
    """Two via-points that take the held object (or the hand) around ``obstacle`` on ``side``.

    Read from the scene when the transfer begins: the held body's offset from the grasp point,
    its half-diagonal and how far it hangs below the grasp point. Left and right: the held
    object's centre passes the obstacle's centre at the sum of both half-diagonals plus
    ``margin``, entering and leaving that far before and after it along the path. Over: the
    same two points above the obstacle, high enough for the held object's bottom to clear its
    top by ``margin``.
    """
    if side not in DETOUR_SIDES:
        raise ValueError(f"unknown detour side {side!r}; sides: {', '.join(DETOUR_SIDES)}")
    tcp = env.robot.tcp_pose()[0]
    held = env.robot.grasped_body
    offset, held_r, hang = np.zeros(2), 0.0, 0.0
    if held is not None:
        centre, held_r, bottom, _ = _xy_box(env, held)
        offset, hang = centre - tcp[:2], max(float(tcp[2]) - bottom, 0.0)
    ob_centre, ob_r, _, ob_top = _xy_box(env, env.objects[obstacle].body)
    a, b = start.position[:2] + offset, end.position[:2] + offset  # the held centre's path
    length = float(np.linalg.norm(b - a))
    if length < 0.02:
        return []
    d = (b - a) / length
    n = np.array([-d[1], d[0]])
    reach = ob_r + held_r + margin
    along = float(np.clip(np.dot(ob_centre - a, d), 0.0, length))
    vias = []
    for k, s in enumerate((-reach, reach)):
        t = float(np.clip(along + s, 0.0, length)) / length
        z = float(start.position[2] + t * (end.position[2] - start.position[2]))
        if side == "over":
            xy = a + d * (along + s)
            z = max(z, ob_top + hang + margin)
        else:
            lateral = ob_centre + n * (reach if side == "left" else -reach)
            xy = lateral + d * s
        position = np.array([*(xy - offset), z])
        vias.append(dataclasses.replace(end, position=position, quaternion=_slerp(start.quaternion, end.quaternion, t),
                                        hold=0, phase=None))
    return vias


def detour(env: "Workcell", stream: Iterator[Waypoint], obstacle: str, side: str, margin: float = 0.03) -> Iterator[Waypoint]:
    """The task's ``stream`` with :func:`detour_vias` before its transfer waypoint."""
    previous: Waypoint | None = None
    for wp in stream:
        if wp.phase == TRANSFER and previous is not None:
            yield from detour_vias(env, previous, wp, obstacle, side, margin)
        yield wp
        previous = wp

