"""Blocked-path avoidance scenes: an obstacle on the expert's transfer path, with room to go around.

The paper's avoidance scenes put the obstacle where the unguided policy would hit it and
leave room for a detour. The older rule (``Env.auto_obstacle_xy``, by name ``slide``) slides
the obstacle until it is 3 cm clear of the targets, so it often ends where the task ends and
no detour is asked for. This rule (``blocked``) places and then checks, in the real physics:

1. Place: the obstacle's footprint centre on the transfer path (``Task.path_endpoints``,
   grasp -> place) at an arc-length fraction drawn from ``BAND``, seeded by the scene seed.
   A flat obstacle (the paper's box and phone pass under the carried bowl) is stood on its
   smallest face, its broad side across the path, and scaled up uniformly to
   ``BLOCK_HEIGHT`` if still lower; any other obstacle keeps its size, its longer side
   across the path.
2. Accept only if all hold: (c) the obstacle's footprint stands at least the held object's
   extent (half its length along the transfer) plus ``CLEARANCE`` from every target's
   position at rest (the place target's is where the held object ends the task), and
   ``CLEARANCE`` from every target's body; (a) the scripted expert's own motion (the arm,
   the hand or the held object) touches it; (b) a detour expert (``sim.experts.detour``: to
   the left, the right, or over) completes the task without touching it.

A rejected seed is skipped, never slid. :func:`accepted_scenes` lists the first N accepted
scenes from a seed on; each names its seed, where the obstacle stands and which detour worked.

The verdicts are a fixed, listed set: ``sim/data/blocked/<task>_<obstacle>.json`` holds every
seed's verdict found so far (``lan-o3dp sim blocked --write``), under the rule's parameters
(:data:`RULE`). Where a list covers a seed and its rule matches, the verdict is read from it,
so every machine evaluates the same scenes (the acceptance runs chaotic physics, which float
differences between CPUs can change) and brush's 1-in-30 acceptance costs a file read, not
an hour of experts. Seeds beyond the list are checked in the physics as before.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from sim.env import Env, ObstacleRequest
from sim.experts import DETOUR_SIDES

# Tasks with a grasp -> place transfer between two targets (bottle_upright and the RLBench tasks have none).
PLACEMENT_TASKS = ("pour", "brush", "tape_to_drawer")
BAND = (0.35, 0.65)  # arc-length fractions of the transfer path
BLOCK_HEIGHT = 0.20  # metres a stood-up flat obstacle reaches: above the carried objects' lowest points
CLEARANCE = 0.03  # metres beyond the held object's extent
DETOUR_MARGIN = 0.05  # metres the detour expert's held object keeps from the obstacle's bounding circle
# The rule's parameters: a listed verdict counts only under the same ones.
RULE = {"band": list(BAND), "block_height": BLOCK_HEIGHT, "clearance": CLEARANCE, "detour_margin": DETOUR_MARGIN}
LISTS = Path(__file__).resolve().parent / "data" / "blocked"


@dataclass
class BlockedScene:
    """One seed's verdict under the blocked-path rule."""

    task: str
    seed: int
    obstacle: str  # category or mesh path, as requested
    accepted: bool
    reason: str | None  # why rejected (None when accepted)
    at: tuple[float, float]
    orientation: tuple[float, float, float, float]
    scale: float
    fraction: float  # of the transfer path
    detour: str | None = None  # the first detour side that completed without contact
    expert_contact_steps: int = 0

    def request(self) -> ObstacleRequest:
        """The obstacle as an explicit request (reproduces this placement in ``Env.reset``)."""
        spec = ObstacleRequest.parse(self.obstacle, self.at, scale=self.scale)
        spec.orientation = self.orientation
        return spec

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["at"] = [round(v, 4) for v in self.at]
        d["orientation"] = [round(v, 6) for v in self.orientation]
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "BlockedScene":
        d = dict(data)
        d["at"], d["orientation"] = tuple(d["at"]), tuple(d["orientation"])
        return cls(**d)


def list_path(task: str, obstacle: str) -> Path:
    """Where the listed verdicts of ``task`` with ``obstacle`` (a category) live."""
    return LISTS / f"{task}_{obstacle}.json"


def listed(task: str, obstacle: str) -> dict[int, BlockedScene]:
    """The listed verdicts by seed (empty for a mesh obstacle, a missing list, or another rule)."""
    if obstacle.lower().endswith((".obj", ".stl")) or os.environ.get("LAN_O3DP_BLOCKED_LISTS") == "off":
        return {}
    path = list_path(task, obstacle)
    if not path.exists():
        return {}
    doc = json.loads(path.read_text())
    if doc.get("rule") != RULE:
        return {}
    return {int(v["seed"]): BlockedScene.from_dict(v) for v in doc["scenes"]}


def write_list(task: str, obstacle: str, verdicts: list[BlockedScene]) -> Path:
    """Add ``verdicts`` to the list of ``task`` with ``obstacle`` (a category), seeds in order."""
    known = listed(task, obstacle)
    known.update({v.seed: v for v in verdicts})
    path = list_path(task, obstacle)
    path.parent.mkdir(parents=True, exist_ok=True)
    scenes = [known[s].to_dict() for s in sorted(known)]
    doc = {"task": task, "obstacle": obstacle, "rule": RULE,
           "accepted": [s["seed"] for s in scenes if s["accepted"]], "scenes": scenes}
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def _held_extent(env: Env, along: np.ndarray) -> float:
    """Half the length, along the transfer direction ``along``, of the object the transfer
    carries (the first target): how far it reaches toward an obstacle ahead or behind it."""
    first = env.task.target_names(env)[0]
    lo, hi = (np.asarray(v) for v in p.getAABB(env.objects[first].body, physicsClientId=env.cid))
    d = np.abs(along[:2]) / max(float(np.linalg.norm(along[:2])), 1e-9)
    return 0.5 * float(d @ (hi[:2] - lo[:2]))


def _gap(env: Env, obstacle: str, point: np.ndarray) -> float:
    """Horizontal metres from ``point`` to the obstacle's footprint (its bounding box in xy)."""
    lo, hi = (np.asarray(v)[:2] for v in p.getAABB(env.objects[obstacle].body, physicsClientId=env.cid))
    return float(np.linalg.norm(np.maximum(0.0, np.maximum(lo - point[:2], point[:2] - hi))))


def _blocking_pose(env: Env, category: str, mesh: str | None, along: np.ndarray) -> tuple[np.ndarray, float]:
    """The orientation (xyzw) and uniform scale that make the obstacle block the path.

    A flat obstacle (its height its smallest side: the box, the phone) passes under a carried
    object: it is stood on its smallest face, its longest side vertical and its middle side
    across the path, and scaled up uniformly to ``BLOCK_HEIGHT`` if still lower. Any other
    obstacle keeps its size and stands upright with its longer horizontal side across the
    path (the kettle's spout and handle, the laptop's width), so it blocks the path without
    reaching along it to the targets."""
    probe = env.add_obstacle(ObstacleRequest(category=category, mesh_path=mesh, at=(0.0, -3.0)))
    lo, hi = (np.asarray(v) for v in p.getAABB(env.objects[probe].body, physicsClientId=env.cid))
    env.remove_object(probe)
    extent = np.round(hi - lo, 4)  # rounded so equal sides (the box's 6 x 6 cm) sort the same way on every CPU
    yaw = math.atan2(along[1], along[0])
    across = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    if extent[2] > min(extent[0], extent[1]):
        turn = yaw + (math.pi / 2 if extent[0] > extent[1] else 0.0)  # the longer side (local x or y) across
        return np.array(p.getQuaternionFromEuler((0.0, 0.0, turn))), 1.0
    order = np.argsort(-extent, kind="stable")  # longest, middle, smallest local axis
    basis = np.zeros((3, 3))  # column j: where local axis j points in the world
    basis[:, order[0]] = (0.0, 0.0, 1.0)
    basis[:, order[1]] = across
    i = order[2]
    basis[:, i] = np.cross(basis[:, (i + 1) % 3], basis[:, (i + 2) % 3])  # right-handed
    quat = Rotation.from_matrix(basis).as_quat()
    return quat, max(1.0, BLOCK_HEIGHT / float(extent[order[0]]))


def _centre_on(env: Env, name: str, xy: np.ndarray) -> np.ndarray:
    """The ``at`` (local origin) that puts the obstacle's footprint centre on ``xy``: a stood-up
    object's origin (its bottom centre) lies off its footprint's centre."""
    lo, hi = (np.asarray(v)[:2] for v in p.getAABB(env.objects[name].body, physicsClientId=env.cid))
    return env.object_position(name)[:2] + (xy - 0.5 * (lo + hi))


def _run_expert(env: Env, seed: int, req: ObstacleRequest, detour: tuple[str, str] | None) -> tuple[bool, int]:
    """Reset with the obstacle and run the (detour) expert: (success, control steps in contact)."""
    obs = env.reset(seed, obstacles=[req])
    name = env.names_by_role("obstacle")[0]
    follower = env.make_expert(detour=(name, detour[1], DETOUR_MARGIN) if detour else None)
    info = None
    for _ in range(env.max_steps):
        action = follower.act(obs)
        if action is None:
            break
        obs, info = env.step(action)
        if info.done:
            break
    success = bool(info.success) if info is not None else False
    return success, env.collision_steps


def check_scene(task: str, seed: int, obstacle: str, *, env: Env | None = None) -> BlockedScene:
    """Place ``obstacle`` in scene ``seed`` by the blocked-path rule and check its acceptance."""
    own = env is None
    env = env or Env(task, render=False)
    try:
        env.reset(seed)
        start, end = env.task.path_endpoints(env)
        along = end - start
        fraction = float(np.random.default_rng([int(seed), 0xB10C]).uniform(*BAND))
        xy = start + fraction * along
        mesh = obstacle if obstacle.lower().endswith((".obj", ".stl")) else None
        category = "mesh" if mesh else ObstacleRequest.parse(obstacle).category
        quat, scale = _blocking_pose(env, category, mesh, along)
        verdict = BlockedScene(task=env.task.name, seed=int(seed), obstacle=obstacle, accepted=False, reason=None,
                               at=(float(xy[0]), float(xy[1])), orientation=tuple(float(v) for v in quat),
                               scale=float(scale), fraction=round(fraction, 4))
        env.reset(seed, obstacles=[verdict.request()])
        name = env.names_by_role("obstacle")[0]
        verdict.at = tuple(float(v) for v in _centre_on(env, name, xy))
        req = verdict.request()
        env.reset(seed, obstacles=[req])
        room = _held_extent(env, along) + CLEARANCE
        for target in env.task.target_names(env):
            gap = _gap(env, name, env.object_position(target))
            if gap < room:
                verdict.reason = f"{gap:.3f} m from the {target} at rest (less than the held object's extent plus {CLEARANCE} m)"
                return verdict
            body = env.objects[target].body
            if p.getClosestPoints(env.objects[name].body, body, CLEARANCE, physicsClientId=env.cid):
                verdict.reason = f"within {CLEARANCE} m of the {target}'s body at rest"
                return verdict
        _, touched = _run_expert(env, seed, req, None)
        verdict.expert_contact_steps = touched
        if touched == 0:
            verdict.reason = "the expert's own motion does not touch it"
            return verdict
        for side in DETOUR_SIDES:
            success, touched = _run_expert(env, seed, req, (name, side))
            if success and touched == 0:
                verdict.accepted, verdict.detour = True, side
                return verdict
        verdict.reason = "no detour (left, right, over) completes the task without contact"
        return verdict
    finally:
        if own:
            env.close()


def iter_scenes(task: str, obstacle: str, start: int = 0, *, use_list: bool = True) -> Iterator[BlockedScene]:
    """Every seed's verdict from ``start`` on (endless): listed ones from the list, the others
    checked in the physics (``use_list=False``: every one checked)."""
    known = listed(task, obstacle) if use_list else {}
    env: Env | None = None
    try:
        seed = start
        while True:
            if seed in known:
                yield known[seed]
            else:
                env = env or Env(task, render=False)
                yield check_scene(task, seed, obstacle, env=env)
            seed += 1
    finally:
        if env is not None:
            env.close()


def accepted_scenes(task: str, obstacle: str, start: int, n: int, *,
                    max_tries: int | None = None) -> tuple[list[BlockedScene], list[BlockedScene]]:
    """The first ``n`` accepted scenes from seed ``start`` on, and the rejected seeds skipped on the way."""
    tries = max_tries if max_tries is not None else 40 * n + 40  # rejections at rest cost a reset, not a run
    accepted: list[BlockedScene] = []
    rejected: list[BlockedScene] = []
    for verdict in iter_scenes(task, obstacle, start):
        (accepted if verdict.accepted else rejected).append(verdict)
        if len(accepted) == n:
            return accepted, rejected
        if len(accepted) + len(rejected) >= tries:
            break
    raise ValueError(f"only {len(accepted)} of {tries} {task} scenes from seed {start} accept a blocking {obstacle} "
                     f"(the blocked-path rule); asked for {n}: use fewer episodes or --placement slide")
