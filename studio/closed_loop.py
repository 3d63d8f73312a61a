"""The one closed loop: env -> clouds -> policy -> guided sample -> env, for any number of sides.

The studio, evaluation and teleop all run policies through :class:`ClosedLoop`. It drives
``B`` simulations (the studio's two sides: guided and unguided) in lockstep from the same
seed, and every inference is **one** batched :meth:`policy.DiffusionPolicyModel.sample`
call. Each side keeps its own action queue and its own noise stream, all seeded alike: a
side takes a new plan when its queue runs out, with the k-th seed of its stream for its k-th
plan. Sides that plan at the same moments (the paper's modes always do) share the initial
noise ``A_T`` and every ``z``, so what differs between them is the guidance alone (at ``rho =
0`` they are identical); a side whose projected plan runs fewer steps (mode ``project``)
plans again sooner without changing what the others do.

Timeline per side (To = 2, Ta = 16, Tx = 8; as in :mod:`policy.wrapper`)::

    observations   |o0|o1|
    predicted      |a0|a1|a2|a3|a4|a5|a6|a7|a8|a9|...|a15|
    executed          |a1|a2|a3|a4|a5|a6|a7|a8|
                       ^ the first executed action belongs to the newest observation

Time is simulated: :meth:`ClosedLoop.step` runs an inference when the action queue is
empty and only then steps physics, so a slow guidance setting slows the rollout instead
of breaking it. ``C_ob`` (the obstacle point nearest to each side's end-effector) is
refreshed at every inference (paper Sec. "Cost guided generation").
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np
import torch

from policy import STATE, DiffusionPolicyModel, GuidanceParams, InferenceCancelled, SampleResult, make_denoiser
from policy.diffusion import OBS_KEY
from policy.guidance import carried_offsets
from policy.inputs import batch_inputs, member_inputs, uses_held
from policy.projection import Projection, executed_steps

# The held object, as perception sees it: the movable target whose segmented cloud has a point
# within HOLD_RADIUS of the grasp point while the fingers are closed past HOLD_OPENING (fully
# open is 8 cm). The carried cost follows HELD_POINTS of its points (farthest-point sampled).
HOLD_RADIUS = 0.03
HOLD_OPENING = 0.07
HELD_POINTS = 64
# Once held, an object may settle a few centimetres lower in the hand than where the fingers
# closed: the projection keeps following it while its cloud comes this near the grasp point.
HOLD_TRACK_RADIUS = 0.06
# The held object's first view in the hand is filled behind, along the camera's rays, at most this
# deep, down to the table top and within its outline seen from above (its underside is never
# seen); later views add what they see.
HELD_FILL_DEPTH = 0.1


def resolve_backend(backend: str) -> str:
    """``auto`` -> ``onnx`` when ONNX Runtime imports, else ``torch``; others as given (checked)."""
    from policy import BACKENDS

    if backend == "auto":
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            return "torch"
        return "onnx"
    if backend not in BACKENDS:
        raise ValueError(f"backend must be auto or one of {BACKENDS}, got {backend!r}")
    return backend


def _remote(env: Any) -> bool:
    """True for a simulation in its own process (:class:`sim.remote.EnvProcess`)."""
    return getattr(type(env), "call_async", None) is not None


def env_options(config: Any) -> dict[str, Any]:
    """``sim.Env`` keyword arguments that give a model (its ``PolicyConfig``) the observation it
    was trained on: the object cloud's size, the DP3 scene cloud, or the image size."""
    # every observation comes from the rendered camera (a non-rendering env observes empty clouds)
    if config.obs_type == "scene":
        return {"render": True, "scene_cloud": True, "n_scene_points": config.n_points}
    if config.obs_type == "rgb":  # the size the training images were rendered at; the policy filters them down
        h, w = config.render_size or config.image_size
        return {"render": True, "image_size": (w, h)}  # sim.Env takes (width, height)
    return {"render": True, "n_points": config.n_points}


def check_env(config: Any, env: Any) -> None:
    """Raise ValueError, saying how to build it, when ``env`` does not observe what the model needs."""
    want = env_options(config)
    have = {"n_points": env.n_points, "scene_cloud": env.scene_cloud_enabled, "n_scene_points": env.n_scene_points,
            "render": env.render_enabled, "image_size": tuple(env.image_size)}
    differ = {k: v for k, v in want.items() if have[k] != v}
    if differ:
        raise ValueError(f"this {config.obs_type!r} policy needs an env built with "
                         + ", ".join(f"{k}={v!r}" for k, v in differ.items())
                         + " (got " + ", ".join(f"{k}={have[k]!r}" for k in differ) + "); "
                         + ("sim.Env's image_size is (width, height); " if "image_size" in differ else "")
                         + "studio.closed_loop.env_options(config) gives the keyword arguments")


def held_object(obs: Any, targets: Iterable[str], *, radius: float = HOLD_RADIUS) -> tuple[str | None, np.ndarray]:
    """The object among ``targets`` that the gripper holds in ``obs`` (a ``sim.Observation``) and
    up to HELD_POINTS of its cloud's points spread over it (farthest-point sampled), world frame:
    ``(None, (0, 3))`` when the fingers are open or no target's cloud touches the grasp point.
    ``targets`` should name only movable objects (a pan or a drawer is never held)."""
    from sim.perception import farthest_point_sample

    none = (None, np.zeros((0, 3), np.float32))
    robot = obs.robot
    if robot.gripper_opening > HOLD_OPENING:
        return none
    best, best_d = None, radius
    for name in targets:
        count = obs.object_counts.get(name, 0)
        if count == 0:
            continue
        d = float(np.linalg.norm(obs.object_points[name][:count] - robot.ee_position, axis=1).min())
        if d < best_d:
            best, best_d = name, d
    if best is None:
        return none
    pts = np.asarray(obs.object_points[best][: obs.object_counts[best]], np.float32)  # the real points
    if len(pts) > HELD_POINTS:  # (below the env's n they come in pixel order: a prefix is one patch)
        pts = farthest_point_sample(pts, HELD_POINTS)[0]
    return best, pts


def _align(seen: np.ndarray, kept: np.ndarray, *, iterations: int = 8) -> np.ndarray:
    """The translation ``(3,)`` that moves ``kept`` points onto ``seen`` ones (both one object's
    surface in the hand's frame): nearest pairs, the median offset, a few rounds."""
    from scipy.spatial import cKDTree

    tree = cKDTree(seen)
    shift = np.zeros(3)
    for _ in range(iterations):
        _, idx = tree.query(kept + shift)
        step = np.median(seen[idx] - (kept + shift), axis=0)
        shift += step
        if np.linalg.norm(step) < 1e-4:
            break
    return shift.astype(np.float32)


def _movable_targets(env: Any) -> list[str]:
    return [t for t in env.task.target_names(env) if not env.objects[t].spec.static]


def collisions_text(collisions: int, parts: dict[str, int]) -> str:
    """``"12 (arm 3, grasped 9)"``: steps in contact and, when any, which parts touched an obstacle."""
    touched = ", ".join(f"{k} {v}" for k, v in parts.items() if v)
    return f"{collisions} ({touched})" if touched else str(collisions)


@dataclass
class SideFigures:
    """Live figures of one side: what the audience reads next to each simulation."""

    step: int = 0
    collisions: int = 0  # control steps during which an obstacle was touched
    collision_parts: dict[str, int] = field(default_factory=dict)  # the same, per part (sim.COLLISION_PARTS)
    collision_phases: dict[str, int] = field(default_factory=dict)  # the same, per phase (sim.COLLISION_PHASES)
    min_clearance: float = math.inf  # metres, over the rollout so far
    clearance: float = math.inf  # metres, at the last step
    success: bool = False
    done: bool = False
    reason: str | None = None
    max_step: float = 0.0  # metres, the largest move between two consecutive commanded positions

    def collisions_text(self) -> str:
        return collisions_text(self.collisions, self.collision_parts)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (infinite clearance as None)."""
        finite = lambda x: None if not math.isfinite(x) else round(float(x), 4)  # noqa: E731
        return {"step": self.step, "collisions": self.collisions, "collision_parts": dict(self.collision_parts),
                "collision_phases": dict(self.collision_phases), "min_clearance": finite(self.min_clearance),
                "clearance": finite(self.clearance), "success": self.success, "done": self.done,
                "reason": self.reason, "max_step": round(float(self.max_step), 4)}


@dataclass
class Inference:
    """One batched inference: what it sampled, from where, with which guidance.

    Attributes:
        result: the sample (``actions (B, Ta, Da)``, and the history when recorded).
        guidance: per side, the GuidanceParams actually used (mode ``none`` without obstacles).
        c_ob: (B, 3) closest obstacle point per side, or None when no side sees an obstacle.
        held: per side, the object the carried cost followed (None: nothing held, or that side's
            guidance is off, has cost ``ee`` or sees no obstacle).
        ee_position: (B, 3) end-effector positions when the inference ran.
        control_step: the control step at which it ran.
        wall_s: seconds the sample call took.
        start: index of the first executed action in the horizon (``To - 1``).
        n_executed: executed action steps of the sides that took this plan (``Tx``, fewer while
            a projected plan verifies only its first waypoints).
        projection: per side, what the ``project`` mode's correction did (None: not projected).
        taken: per side, whether it took this plan (a side with actions left keeps its own).
        executed: per side, the actions it queued from this plan (its queue's length otherwise).
    """

    result: SampleResult
    guidance: list[GuidanceParams]
    c_ob: np.ndarray | None
    ee_position: np.ndarray
    control_step: int
    wall_s: float
    start: int
    n_executed: int
    held: list[str | None] = field(default_factory=list)
    projection: list[Projection | None] = field(default_factory=list)
    taken: list[bool] = field(default_factory=list)
    executed: list[int] = field(default_factory=list)


@dataclass
class _Side:
    env: Any  # sim.Env
    guidance: GuidanceParams
    history: deque = field(default_factory=deque)
    obs: Any = None  # latest sim.Observation
    figures: SideFigures = field(default_factory=SideFigures)
    trail: list[np.ndarray] = field(default_factory=list)  # executed end-effector positions
    last_command: np.ndarray | None = None  # the last commanded position (for SideFigures.max_step)
    # The held object as last seen in the hand: its name and points in the end-effector frame,
    # kept while the fingers stay closed (the hand hides a lifted brush's handle from the camera).
    held_name: str | None = None
    held_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    held_surface: np.ndarray | None = None  # the held object's seen surface, hand frame (for alignment)
    detour_side: np.ndarray | None = None  # the project mode's chosen side, kept between inferences
    queue: deque = field(default_factory=deque)  # (Da,) actions of the plan it runs
    rng: Any = None  # np.random.Generator: this side's noise seeds, one per plan

    def forget(self) -> None:
        """Drop what is kept between inferences (at a reset)."""
        self.held_name, self.held_offsets, self.held_surface = None, np.zeros((0, 3), np.float32), None
        self.detour_side = None
        self.last_command = None


class ClosedLoop:
    """``B`` simulations stepped in lockstep by one batched, guided policy.

    Args:
        model: the diffusion model (see :func:`policy.load_model`).
        envs: one ``sim.Env`` per side, all of the same task.
        guidance: one GuidanceParams per side. All sides run with the first side's
            ``scheduler`` and ``steps`` (one sample batch shares them).
        record_history: keep the denoising history of every inference (the animation).
        seed: seeds the per-inference noise seeds (same seed -> same rollouts).
        backend: the denoiser for every step that needs no network gradient: ``onnx`` (ONNX
            Runtime, about 1.5x faster here), ``torch``, or ``auto`` (onnx when onnxruntime
            imports); a step with the exact gradient runs torch whatever this says.
    """

    def __init__(
        self,
        model: DiffusionPolicyModel,
        envs: Sequence[Any],
        *,
        guidance: Sequence[GuidanceParams],
        record_history: bool = True,
        seed: int = 0,
        backend: str = "auto",
    ) -> None:
        if len(envs) < 1 or len(envs) != len(guidance):
            raise ValueError(f"need one guidance per env, got {len(envs)} envs and {len(guidance)} guidance settings")
        tasks = {env.task.name for env in envs}
        if len(tasks) != 1:
            raise ValueError(f"all sides must run the same task, got {sorted(tasks)}")
        for env in envs:
            check_env(model.config, env)
        self.model = model.eval()
        self.config = model.config
        self.backend = resolve_backend(backend)
        # Spinning off: physics, rendering and the projection run between two inferences here.
        self._denoiser = make_denoiser(model, self.backend, threads=torch.get_num_threads(), spinning=False)
        self._visual_key = OBS_KEY[self.config.obs_type]
        self.record_history = record_history
        self.sides = [_Side(env, g, deque(maxlen=self.config.n_obs_steps)) for env, g in zip(envs, guidance)]
        self._seed = seed
        for side in self.sides:
            side.rng = np.random.default_rng(seed)
        self.last_inference: Inference | None = None
        self.n_inferences = 0
        self.control_step = 0
        self.sim_time = 0.0
        # Wall seconds spent, summed since construction: inference, and per side physics and observation.
        self.seconds = {"inference": 0.0, "physics": 0.0, "observe": 0.0, "side_steps": 0}
        self._shadow: Any = None  # sim.arm_shadow.ArmShadow, made at the first projection with the arm
        # Asked between denoising steps; True cancels the inference (policy.InferenceCancelled) and
        # the loop stays as it was (the studio's reset and pause set it).
        self.cancel: Any = None

    def warm_up(self) -> None:
        """Build the backend's one-call DDIM loop for the sides' schedule now (OpenVINO compiles
        it in about 10 s for the pour policy), so the first inference does not wait for it."""
        fused = getattr(self._denoiser, "fused_loop", None)
        if fused is not None:
            first = self.sides[0].guidance
            fused(first.scheduler, first.steps)

    # ----- set-up -----
    @property
    def task(self) -> str:
        """The task every side runs."""
        return self.sides[0].env.task.name

    @property
    def envs(self) -> list[Any]:
        """The sides' simulations, in side order."""
        return [s.env for s in self.sides]

    def set_guidance(self, side: int, params: GuidanceParams) -> None:
        """Guidance of ``side`` from the next inference on (the running rollout continues)."""
        if not isinstance(params, GuidanceParams):
            raise TypeError(f"guidance must be a GuidanceParams, got {type(params).__name__}")
        self.sides[side].guidance = params

    def _on_every_side(self, name: str, calls: list[tuple[tuple, dict] | None]) -> list[Any]:
        """``side.env.<name>(*args, **kwargs)`` on every side with a call (None: skip the side),
        the sides in their own processes (:class:`sim.remote.EnvProcess`) working while this
        process does its own. Every call started in another process is collected, whatever
        fails here or there; the first error is raised after that."""
        far = [c is not None and _remote(s.env) for s, c in zip(self.sides, calls)]
        results: list[Any] = [None] * len(self.sides)
        started: list[int] = []
        error: BaseException | None = None
        try:
            for i, (side, call, f) in enumerate(zip(self.sides, calls, far)):
                if f:
                    side.env.call_async(name, *call[0], **call[1])
                    started.append(i)
            for i, (side, call, f) in enumerate(zip(self.sides, calls, far)):
                if call is not None and not f:
                    results[i] = getattr(side.env, name)(*call[0], **call[1])
        except BaseException as exc:
            error = exc
        for i in started:
            try:
                results[i] = self.sides[i].env.wait()
            except BaseException as exc:
                error = error or exc
        if error is not None:
            raise error
        return results

    def reset(self, seed: int, *, obstacles: Iterable[Any] = (), perturb: Any = None, noise_seed: int | None = None) -> None:
        """Reset every side to the same scene ``seed`` (with the same obstacles)."""
        obstacles = list(obstacles)
        observed = self._on_every_side("reset", [((seed,), {"obstacles": obstacles, "perturb": perturb})] * len(self.sides))
        for side, obs in zip(self.sides, observed):
            side.obs = obs
            side.history.clear()
            side.history.append(self._policy_step(side.obs))
            side.figures = SideFigures()
            side.trail = [side.obs.robot.ee_position.copy()]
            side.forget()
            side.queue.clear()
            side.rng = np.random.default_rng(self._seed if noise_seed is None else noise_seed)
        self.last_inference = None
        self.control_step = 0
        self.sim_time = 0.0

    def refresh_observations(self) -> None:
        """Observe again after a scene edit (object added or moved) so the next inference sees it."""
        for side in self.sides:
            side.obs = side.env.observe()
            if side.history:
                side.history[-1] = self._policy_step(side.obs)

    def _policy_step(self, obs: Any) -> dict[str, np.ndarray]:
        """One observation step in the model's terms: its visual input (the object-centric
        cloud, the scene cloud of the DP3 baseline, or the image of the 2-D baseline) and the state."""
        kind = self.config.obs_type
        if kind == "points":
            visual = np.asarray(obs.points, np.float32)
        elif kind == "scene":
            visual = np.asarray(obs.scene_points, np.float32)
        else:
            visual = np.asarray(obs.rgb, np.uint8)
        return {self._visual_key: visual, STATE: np.asarray(obs.state, np.float32)}

    # ----- the loop -----
    @property
    def done(self) -> bool:
        """Every side has finished (success, failure, or its step limit)."""
        return all(s.figures.done for s in self.sides)

    @property
    def needs_inference(self) -> bool:
        """The next :meth:`step` starts with an inference (a side still running has no actions left)."""
        return any(not s.queue and not s.figures.done for s in self.sides)

    def infer(self) -> Inference:
        """Run one batched inference for all sides; the sides whose queue is empty (all of them when
        none is) take their plan and queue its executed actions."""
        cfg = self.config
        to = cfg.n_obs_steps
        key = self._visual_key
        batch: dict[str, list[np.ndarray]] = {key: [], STATE: []}
        for side in self.sides:
            hist = list(side.history)
            hist = [hist[0]] * (to - len(hist)) + hist  # pad at episode start
            batch[key].append(np.stack([h[key] for h in hist]))  # (To, N, 3) or (To, H, W, 3)
            batch[STATE].append(np.stack([h[STATE] for h in hist]))  # (To, Ds)
        obs = {k: np.stack(v) for k, v in batch.items()}  # (B, To, ...)
        ee = np.stack([s.obs.robot.ee_position for s in self.sides]).astype(np.float32)  # (B, 3)
        params, c_ob, carried, held, cloud = self._member_guidance(ee)
        taken = [not s.queue and not s.figures.done for s in self.sides]
        if not any(taken):
            taken = [True] * len(self.sides)
        saved = [s.rng.bit_generator.state for s in self.sides]  # restored if the inference is cancelled
        drawn = [int(s.rng.integers(0, 2**62)) if t else None for s, t in zip(self.sides, taken)]
        first = next(d for d in drawn if d is not None)
        seeds = [first if d is None else d for d in drawn]  # sides planning together share A_T and each z
        t0 = time.perf_counter()
        with torch.no_grad():
            cond = self.model.encode_obs(obs)
        try:
            result = self._sample(obs, params, c_ob, seeds, cond, carried, cloud)
        except InferenceCancelled:
            for side, state in zip(self.sides, saved):
                side.rng.bit_generator.state = state
            raise
        wall = time.perf_counter() - t0
        self.seconds["inference"] += wall
        start = to - 1
        projections = result.projection or [None] * len(self.sides)
        counts = []
        for i, (side, proj) in enumerate(zip(self.sides, projections)):
            if not taken[i]:
                counts.append(len(side.queue))
                continue
            if proj is not None:
                side.detour_side = proj.side
            n = executed_steps(cfg.n_action_steps, [params[i]], [proj])
            side.queue.extend(result.actions[i, start:start + n].astype(np.float32))  # (Da,) each
            counts.append(n)
        self.n_inferences += 1
        self.last_inference = Inference(result, params, c_ob, ee, self.control_step, wall, start,
                                        min(c for c, t in zip(counts, taken) if t), held, list(projections),
                                        taken, counts)
        return self.last_inference

    def _sample(self, obs: dict, params: list[GuidanceParams], c_ob: Any, seeds: list[int], cond: Any,
                carried: Any, cloud: Any) -> SampleResult:
        anchors = np.stack([s.obs.robot.ee_position if s.last_command is None else s.last_command for s in self.sides])
        return self.model.sample(obs, guidance=params, c_ob=c_ob, seed=seeds, return_history=self.record_history,
                                 denoiser=self._denoiser, cond=cond, carried=carried, obstacle_cloud=cloud, arm=self._arm_spheres,
                                 sides=[s.detour_side for s in self.sides], anchors=anchors, cancel=self.cancel)

    def _arm_spheres(self, member: int, plan: np.ndarray) -> np.ndarray:
        """The arm's link spheres along ``plan`` for side ``member`` (offsets from each waypoint's
        grasp point), from a kinematic copy of the arm started at that side's joints now."""
        if self._shadow is None:
            from sim.arm_shadow import ArmShadow

            self._shadow = ArmShadow()
        return self._shadow.spheres(self.sides[member].obs.robot.joint_positions, plan)

    def _member_guidance(
        self, ee: np.ndarray
    ) -> tuple[list[GuidanceParams], np.ndarray | None, np.ndarray | None, list[str | None], np.ndarray | None]:
        """Per side (:func:`policy.inputs.member_inputs`): its guidance, ``C_ob``, the held object's
        points (end-effector frame, zero-padded to ``(B, J, 3)``) and name when its guidance measures
        them, and the obstacle cloud (``(B, K, 3)``, padded by repeating a point)."""
        first = self.sides[0].guidance
        members, held = [], []
        for side in self.sides:
            g = side.guidance.replace(scheduler=first.scheduler, steps=first.steps)
            robot = side.obs.robot
            name, pts = None, None
            if uses_held(g) and len(side.obs.obstacle_points) > 0:
                name, pts = self._held(side)
            obstacle = self._obstacle_volume(side) if (g.projects and g.fill) else side.obs.obstacle_points
            members.append(member_inputs(g, obstacle, robot.ee_position, robot.ee_rot6d, pts))
            held.append(name)
        params, c_ob, carried, cloud = batch_inputs(members, ee)
        return params, c_ob, carried, held, cloud

    @staticmethod
    def _obstacle_volume(side: _Side) -> np.ndarray:
        """The obstacles as the projection measures them: each one's segmented cloud with the
        volume the camera cannot see behind it (:func:`sim.perception.fill_behind`)."""
        from sim.perception import fill_behind

        obs, eye = side.obs, side.obs.camera.world_T_camera[:3, 3]
        clouds = [fill_behind(obs.object_points[n][: max(obs.object_counts.get(n, 0), 1)], eye)
                  for n in side.env.names_by_role("obstacle") if n in obs.object_points]
        return np.concatenate(clouds) if clouds else obs.obstacle_points

    def _held(self, side: _Side) -> tuple[str | None, np.ndarray]:
        """The held object's name and world points for ``side``, from what :meth:`_see_held` kept
        (``(None, (0, 3))`` when nothing is held)."""
        from policy.projection import rotations_from_6d

        self._see_held(side)
        if side.held_name is None:
            return None, np.zeros((0, 3), np.float32)
        robot = side.obs.robot
        rot = rotations_from_6d(np.asarray(robot.ee_rot6d, np.float64))
        return side.held_name, (side.held_offsets @ rot.T + robot.ee_position).astype(np.float32)

    @staticmethod
    def _see_held(side: _Side) -> None:
        """Update what ``side`` keeps of the held object from its latest observation (every control
        step), in the hand's frame, so the object stays known once the hand hides it (a lifted
        brush's handle). The first view, taken as the fingers close while the object still rests
        on the table, is filled behind down to the table top (its underside is never seen); each
        later view is aligned to the kept surface (a translation: the object may settle in the
        hand after the grasp) and adds what it sees. Open fingers drop it all."""
        from sim.perception import farthest_point_sample, fill_behind

        robot = side.obs.robot
        if robot.gripper_opening > HOLD_OPENING:
            side.held_name, side.held_offsets, side.held_surface = None, np.zeros((0, 3), np.float32), None
            return
        name, pts = held_object(side.obs, _movable_targets(side.env), radius=HOLD_TRACK_RADIUS)
        if name is None:
            return
        seen = carried_offsets(pts, robot.ee_position, robot.ee_rot6d)
        if name != side.held_name or side.held_surface is None:
            filled = fill_behind(pts, side.obs.camera.world_T_camera[:3, 3], max_depth=HELD_FILL_DEPTH,
                                 floor=0.0, footprint=True)  # down to the table, within its outline
            side.held_name, side.held_surface = name, seen
            side.held_offsets = carried_offsets(filled, robot.ee_position, robot.ee_rot6d)
        else:
            shift = _align(seen, side.held_surface)
            surface = np.concatenate([side.held_surface + shift, seen])
            volume = np.concatenate([side.held_offsets + shift, seen])
            side.held_surface = farthest_point_sample(surface, 2 * HELD_POINTS)[0] if len(surface) > 2 * HELD_POINTS else surface
            side.held_offsets = volume
        if len(side.held_offsets) > HELD_POINTS:
            side.held_offsets = farthest_point_sample(side.held_offsets, HELD_POINTS)[0]

    def step(self) -> list[Any]:
        """One control step on every side that is not done (an inference first when needed).

        Returns:
            Per side, the ``sim.StepInfo`` of this step (None for a side that was already done).
        """
        if self.needs_inference:
            self.infer()
        infos: list[Any] = []
        actions = [None if s.figures.done else s.queue.popleft() for s in self.sides]  # (Da,) each
        stepped = self._on_every_side("step", [None if a is None else ((a,), {}) for a in actions])
        for side, action, result in zip(self.sides, actions, stepped):
            if action is None:
                infos.append(None)
                continue
            side.obs, info = result
            physics, observe = getattr(side.env, "last_step_seconds", (0.0, 0.0))
            self.seconds["physics"] += physics
            self.seconds["observe"] += observe
            self.seconds["side_steps"] += 1
            side.history.append(self._policy_step(side.obs))
            if uses_held(side.guidance) and len(side.obs.obstacle_points) > 0:
                self._see_held(side)
            side.trail.append(side.obs.robot.ee_position.copy())
            f = side.figures
            if side.last_command is not None:
                f.max_step = max(f.max_step, float(np.linalg.norm(action[:3] - side.last_command)))
            side.last_command = np.asarray(action[:3], np.float64).copy()
            f.step += 1
            f.collisions = side.env.collision_steps
            f.collision_parts = side.env.collision_parts
            f.collision_phases = side.env.collision_phases
            f.clearance = info.min_clearance
            f.min_clearance = min(f.min_clearance, info.min_clearance)
            f.success = f.success or info.success
            f.done, f.reason = info.done, info.reason
            infos.append(info)
        self.control_step += 1
        self.sim_time += self.sides[0].env.dt
        return infos

    def run(self, n_steps: int) -> list[SideFigures]:
        """Step up to ``n_steps`` control steps (fewer when every side is done); returns the figures."""
        for _ in range(n_steps):
            if self.done:
                break
            self.step()
        return [s.figures for s in self.sides]

    def figures(self) -> list[SideFigures]:
        """The current figures of every side."""
        return [s.figures for s in self.sides]
