"""The studio's shared state: the policy it runs, the side-by-side loop, and the thread that steps it.

One :class:`StudioState` per process. The HTTP API and every client's GUI change it only
through its methods, which hold :attr:`StudioState.lock` (pybullet clients are not
thread-safe, so scene edits and control steps never overlap). :class:`Runner` steps the
loop in a background thread: start / pause / single-step / slow motion, simulated time
(it waits for inference), and the achieved real-time factor.

Policy source (:func:`task_model`): the shipped checkpoint ``studio/checkpoints/<task>/``
from the skill registry when it holds weights; otherwise a clearly labelled UNTRAINED
policy of the default configuration with random weights (seeded) and normalisers set
from the workcell's reachable region, so that the studio starts with no training and no
network. The checkpoint is picked up at the next reset once it appears.
"""

from __future__ import annotations

import functools
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from policy import DiffusionPolicyModel, GuidanceParams, InferenceCancelled, LinearNormalizer, PolicyConfig, load_model
from studio.closed_loop import ClosedLoop

SIDE_LABELS = ("guided", "unguided")
# The guided side's mode when a task's scene opens: the one measured best on the blocked-path
# scenes (docs/results.md; beyond the paper, and named so on screen). The panel switches it.
GUIDED_MODE = "project"
# The obstacle each task's default scene shows (evaluation's obstacle for the task).
SCENE_OBSTACLE = {"pour": "bottle", "brush": "kettle", "tape_to_drawer": "kettle"}
SCENE_FROM_SEED = 40  # the evaluation's first blocked-path seed
# What the panel and an instruction may add as an obstacle: the paper's five, then other clutter.
OBSTACLE_CATEGORIES = ("bottle", "box", "kettle", "phone", "laptop", "mug", "can", "cup", "block")


def _addable_obstacles(objects: list[dict]) -> list[dict]:
    """The obstacle categories a scene could be given, as OBJECTS.json entries the parser may ground
    an instruction's "keep away from the kettle" in (named by category; none already present)."""
    have = {o["name"] for o in objects} | {o["category"] for o in objects}
    return [{"name": c, "category": c, "color": "", "position": [0.5, 0.0, 0.0]}
            for c in OBSTACLE_CATEGORIES if c not in have]


_SCENE_OBJECTS: dict[str, list[dict]] = {}
_SCENE_OBJECTS_LOCK = threading.Lock()


def _task_scene_objects(task: str) -> list[dict]:
    """OBJECTS.json of ``task``'s default scene (a throwaway env without rendering), built once
    per process: an instruction that names another task's skill is parsed against it, and
    building every skill's scene at each instruction took most of a second."""
    import copy

    import sim

    with _SCENE_OBJECTS_LOCK:
        if task not in _SCENE_OBJECTS:
            seed, obstacles = default_scene(task)
            with sim.Env(task, render=False) as env:
                env.reset(seed, obstacles=obstacles)
                _SCENE_OBJECTS[task] = env.objects_json()
        return copy.deepcopy(_SCENE_OBJECTS[task])


def warm_instructions(current: list[dict], text: str) -> None:
    """Everything the first instruction would otherwise build: the parser's embedding model and
    the default scene of every skill's task (the studio runs this in a thread at start)."""
    from studio.language import ParseError, parse
    from studio.skills import SKILLS

    try:
        parse(text or "pour the bowl into the pan", current)
    except ParseError:
        pass
    for task in dict.fromkeys(s.task for s in SKILLS.values()):
        _task_scene_objects(task)


def default_scene(task: str) -> tuple[int, list[Any]]:
    """The scene a task opens on, by a rule: the first listed blocked-path scene from evaluation
    seed 40 with the task's obstacle (sim/data/blocked), where the unguided policy touches the
    obstacle and a detour exists; else seed 0 with a box placed by the slide rule."""
    from sim.blocked_path import listed

    obstacle = SCENE_OBSTACLE.get(task)
    if obstacle is not None:
        scenes = listed(task, obstacle)
        for seed in sorted(s for s in scenes if s >= SCENE_FROM_SEED):
            if scenes[seed].accepted:
                return seed, [scenes[seed].request()]
    return 0, ["box"]
SPEEDS = {"real time": 1.0, "slow motion (1/4)": 0.25, "as fast as possible": 0.0}


@functools.lru_cache(maxsize=1)
def _malloc_trim() -> Any:
    """glibc's ``malloc_trim``, or None off glibc (looked up once: ``find_library`` runs ldconfig)."""
    import ctypes
    import ctypes.util

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


def release_freed_memory_later(delay_s: float = 2.0) -> None:
    """Hand the memory a reset freed back to the OS once the views have been sent the new scene
    (``delay_s`` later). glibc keeps freed blocks in its per-thread arenas: under ten viewers the
    studio's resident size grew in 14-31 MB steps at resets and stayed there. A no-op where
    ``malloc_trim`` does not exist (not glibc)."""
    trim = _malloc_trim()
    if trim is None:
        return
    timer = threading.Timer(delay_s, trim, args=(0,))
    timer.daemon = True
    timer.start()


@dataclass(frozen=True)
class PolicySource:
    """Where the running model came from: a checkpoint folder, or untrained random weights."""

    label: str
    checkpoint: Path | None
    untrained: bool


def untrained_model(config: PolicyConfig, home_state: np.ndarray, *, seed: int = 0) -> DiffusionPolicyModel:
    """A model of ``config`` with random weights (seeded), normalisers around the workcell.

    Positions normalise over a box in front of the robot, the rotation stays near the home
    orientation (so the untrained arm wanders without twisting its wrist), the gripper over
    [0, 1]. Useful until a checkpoint for the task exists; the studio labels it UNTRAINED.
    """
    home = np.asarray(home_state, np.float32)
    centre = np.concatenate([[0.5, 0.0, 0.22], home[3:9], [0.5]]).astype(np.float32)
    half = np.concatenate([[0.15, 0.22, 0.12], np.full(6, 0.01), [0.5]]).astype(np.float32)
    state_half = half.copy()
    state_half[9] = 0.04
    state_centre = centre.copy()
    state_centre[9] = 0.04
    torch.manual_seed(seed)
    model = DiffusionPolicyModel(
        config,
        action_normalizer=LinearNormalizer(torch.tensor(centre), torch.tensor(half), margin=config.normalizer_margin),
        state_normalizer=LinearNormalizer(torch.tensor(state_centre), torch.tensor(state_half)),
        points_normalizer=LinearNormalizer(torch.tensor([0.5, 0.0, 0.1]), torch.tensor([0.35, 0.5, 0.3])),
    )
    return model.eval()


def task_model(task: str, home_state: np.ndarray, *, config: PolicyConfig | None = None,
               shipped: bool = True) -> tuple[DiffusionPolicyModel, PolicySource]:
    """The model for ``task``: its shipped checkpoint when there is one (and ``shipped``), else an untrained one."""
    from studio.skills import SKILLS

    for skill in SKILLS.values():
        if shipped and skill.task == task and skill.checkpoint is not None:
            return load_model(skill.checkpoint), PolicySource(f"checkpoint {skill.checkpoint.name}/", skill.checkpoint, False)
    cfg = config or PolicyConfig(task=task)
    return untrained_model(cfg, home_state), PolicySource(
        f"UNTRAINED POLICY (random weights, U-Net {cfg.unet_preset}): no checkpoint in studio/checkpoints/{task}/",
        None, True)


@dataclass
class SideFrame:
    """What the scene draws of one side, captured in the stepping thread (no pybullet calls later)."""

    joints: np.ndarray  # (9,) 7 arm joints + 2 fingers
    objects: dict[str, tuple[Any, str, np.ndarray, np.ndarray]]  # name -> (spec, role, position, wxyz)
    clouds: dict[str, np.ndarray]  # object name -> (n, 3) real points (targets and obstacles)
    ee: np.ndarray  # (3,)
    trail: np.ndarray  # (T, 3) executed end-effector positions


@dataclass
class Frame:
    """One snapshot of both sides; ``version`` changes when objects come or go."""

    seq: int
    wall: float
    version: int
    sides: list[SideFrame]
    inference: Any  # studio.closed_loop.Inference | None
    inference_seq: int
    camera: Any  # sim.Camera of the observations


def capture_side(side: Any) -> SideFrame:
    """A :class:`SideFrame` of one loop side (call with the state's lock held)."""
    env, obs = side.env, side.obs
    objects = {}
    for name, o in env.objects.items():
        pos, quat = env.object_pose(name)
        objects[name] = (o.spec, o.role, np.asarray(pos, np.float32),
                         np.array([quat[3], quat[0], quat[1], quat[2]], np.float32))
    clouds = {n: pts[: obs.object_counts.get(n, 0)] for n, pts in obs.object_points.items()}
    return SideFrame(np.asarray(obs.robot.joint_positions, np.float32), objects, clouds,
                     np.asarray(obs.robot.ee_position, np.float32), np.asarray(side.trail[-400:], np.float32))


@dataclass
class SideTrace:
    """Per side, over the rollout: clearance per control step (for the plot)."""

    steps: list[int] = field(default_factory=list)
    clearance: list[float] = field(default_factory=list)


class StudioState:
    """Everything the API, the panels and the scene share.

    Args:
        task: the simulator task of both sides.
        env_factory: ``task -> sim.Env`` (the studio passes small-image envs in tests).
        policy_config: config for the untrained fallback policy (tiny in tests).
        shipped: run the task's shipped checkpoint when there is one (False: always the
            untrained fallback, as the interface tests do).
        backend: the closed loop's denoiser (:func:`studio.closed_loop.resolve_backend`);
            ``auto`` here is the faster f32 backend on this machine, timed once with the first
            policy (:func:`policy.backends.fastest_backend`; the timings: :attr:`backend_timings`).
        side_processes: run every side but the first in its own process (:class:`sim.remote.EnvProcess`,
            built like ``env_factory``'s env), so the sides' physics and rendering use two cores.
    """

    def __init__(self, task: str, *, env_factory: Callable[[str], Any], policy_config: PolicyConfig | None = None,
                 seed: int | None = None, obstacles: tuple[Any, ...] | None = None, shipped: bool = True,
                 backend: str = "auto", side_processes: bool = False) -> None:
        self.lock = threading.RLock()
        self.side_processes = side_processes
        # Guidance edits take this lock, never the stepping one: they replace each side's
        # GuidanceParams, which the loop reads once at the start of an inference.
        self._guidance_lock = threading.Lock()
        # Set by reset and pause: the running inference stops between two denoising steps.
        self.cancel = threading.Event()
        self.env_factory = env_factory
        self.policy_config = policy_config
        self.shipped = shipped
        self.backend = backend
        self.backend_timings: dict[str, float] = {}  # ms a forward per candidate, when auto was timed
        scene_seed, scene_obstacles = default_scene(task) if shipped else (0, ["box"])
        self.seed = scene_seed if seed is None else seed
        self.obstacles: list[Any] = list(scene_obstacles if obstacles is None else obstacles)
        self.plan: dict[str, Any] | None = None
        self.instruction: str = ""
        self.mode = "Deploy"  # or "Collect" (teleop)
        self.version = 0  # bumped on every change the scene must rebuild for (reset, task, edit)
        self.guidance_version = 0
        self.listeners: list[Callable[[str], None]] = []
        self.frame: Frame | None = None
        self.control_steps_total = 0  # over all episodes since start
        self._frame_seq = 0
        self._inference_seq = 0
        self._build(task)

    def close(self) -> None:
        """Close the sides' simulations (a side in its own process exits)."""
        with self.lock:
            for env in self.loop.envs:
                env.close()

    # ----- construction -----
    def _build(self, task: str) -> None:
        first = self.env_factory(task)
        if self.side_processes:  # the other sides in their own processes, built alike
            from sim.remote import EnvProcess

            envs = [first] + [EnvProcess.like(first) for _ in SIDE_LABELS[1:]]
        else:
            envs = [first] + [self.env_factory(task) for _ in SIDE_LABELS[1:]]
        envs[0].reset(self.seed)
        model, source = task_model(task, envs[0].robot.state().vector, config=self.policy_config, shipped=self.shipped)
        default = (model.config.guidance if model.config.guidance.mode != "none" else GuidanceParams()).replace(
            mode=GUIDED_MODE)
        self.source = source
        if self.backend == "auto":
            self.backend, self.backend_timings = self._fastest(model, len(envs))
        old = getattr(self, "loop", None)
        self.loop = ClosedLoop(model, envs, guidance=[default, default.replace(mode="none")], seed=self.seed,
                               backend=self.backend)
        self._warm_in_background(self.loop)
        if old is not None:  # the last task's simulations (a side's process exits here)
            for env in old.envs:
                env.close()
        self.loop.cancel = self.cancel.is_set
        self.loop.reset(self.seed, obstacles=self.obstacles)
        self.traces = [SideTrace() for _ in SIDE_LABELS]
        self.version += 1
        self._capture()

    @staticmethod
    def _warm_in_background(loop: ClosedLoop) -> None:
        """Build ``loop``'s one-call DDIM loop in a thread, without the lock: an inference that
        comes first waits for that build (the backend's own lock) instead of starting another."""
        def warm() -> None:
            try:
                loop.warm_up()
            except Exception as exc:  # the first inference builds it again and reports what fails
                print(f"backend warm-up failed: {type(exc).__name__}: {exc}", file=sys.stderr)

        # Not a daemon: a runtime compiling while the interpreter exits aborts the process
        # ("terminate called without an active exception"); exit waits for the build instead.
        threading.Thread(target=warm, name="studio-backend-warm-up", daemon=False).start()

    @staticmethod
    def _fastest(model: Any, batch: int) -> tuple[str, dict[str, float]]:
        """The faster f32 backend for this machine, or auto's fixed choice when none builds."""
        import torch

        from policy.backends import fastest_backend
        from studio.closed_loop import resolve_backend

        name, timings = fastest_backend(model, batch=batch, threads=torch.get_num_threads())
        return (name if timings else resolve_backend("auto")), timings

    def _capture(self) -> None:
        """Publish a new :class:`Frame` and state document (call with the lock held)."""
        self._frame_seq += 1
        self.frame = Frame(self._frame_seq, time.perf_counter(), self.version,
                           [capture_side(s) for s in self.loop.sides], self.loop.last_inference,
                           self._inference_seq, self.loop.sides[0].env.camera)
        self._publish_state()

    def _publish_state(self) -> None:
        """The state document readers get (call with the lock held): built here, after each
        step, reset and guidance change, so a reader never waits for the sampler."""
        inf = self.loop.last_inference
        self._state_doc = {
            "task": self.task,
            "seed": self.seed,
            "policy": self.source.label,
            "untrained": self.source.untrained,
            "control_step": self.loop.control_step,
            "sim_time": round(self.loop.sim_time, 3),
            "inferences": self.loop.n_inferences,
            "last_inference_s": None if inf is None else round(inf.wall_s, 4),
            "last_guidance": None if inf is None else [g.to_dict() for g in inf.guidance],
            "done": self.loop.done,
            "sides": [
                {"label": label, "guidance": side.guidance.to_dict(), **side.figures.to_dict()}
                for label, side in zip(SIDE_LABELS, self.loop.sides)
            ],
        }

    @property
    def task(self) -> str:
        return self.loop.task

    def notify(self, what: str) -> None:
        """Tell listeners (scene, panels) that ``what`` changed: reset|guidance|plan|step."""
        for fn in list(self.listeners):
            try:
                fn(what)
            except Exception:  # a listener's failure must not stop the rollout
                import traceback

                traceback.print_exc()

    # ----- guidance -----
    @property
    def guidance(self) -> GuidanceParams:
        """Guidance of the guided side (side 0)."""
        return self.loop.sides[0].guidance

    def set_guidance(self, params: GuidanceParams) -> None:
        """New guidance for the guided side; the unguided side follows its scheduler and steps.
        Takes effect at the next inference and never waits for a running one."""
        with self._guidance_lock:
            self.loop.set_guidance(0, params)
            other = self.loop.sides[1].guidance
            self.loop.set_guidance(1, other.replace(scheduler=params.scheduler, steps=params.steps))
            self._guidance_changed()
        self.notify("guidance")

    def set_compare_guidance(self, params: GuidanceParams) -> None:
        """Guidance of the comparison side (side 1; mode none = the unguided baseline)."""
        with self._guidance_lock:
            self.loop.set_guidance(1, params.replace(scheduler=self.guidance.scheduler, steps=self.guidance.steps))
            self._guidance_changed()
        self.notify("guidance")

    def _guidance_changed(self) -> None:
        """The published document with the new guidance (call with the guidance lock held)."""
        self.guidance_version += 1
        doc = dict(self._state_doc)
        doc["sides"] = [{**row, "guidance": side.guidance.to_dict()} for row, side in zip(doc["sides"], self.loop.sides)]
        self._state_doc = doc

    # ----- scene -----
    def reset(self, seed: int | None = None) -> None:
        """Both sides back to the start of scene ``seed`` (default: the current seed). A running
        inference is cancelled between two denoising steps, so this waits one step at most."""
        self.cancel.set()
        try:
            self._reset(seed)
        finally:
            self.cancel.clear()
        self.notify("reset")
        release_freed_memory_later()

    def _reset(self, seed: int | None) -> None:
        with self.lock:
            if seed is not None:
                self.seed = int(seed)
            if self.source.untrained and self.shipped:  # a checkpoint may have appeared since
                from studio.skills import SKILLS

                if any(s.task == self.task and s.checkpoint is not None for s in SKILLS.values()):
                    self._build(self.task)
            self.loop.reset(self.seed, obstacles=self.obstacles)
            self._reapply_plan_roles()
            self.traces = [SideTrace() for _ in SIDE_LABELS]
            self.version += 1
            self._capture()

    def load_checkpoint(self, path: str | Path) -> None:
        """Run the checkpoint at ``path`` on both sides from now on (no restart), and reset."""
        model = load_model(path)
        with self.lock:
            guidance = [s.guidance for s in self.loop.sides]
            self.loop = ClosedLoop(model, self.loop.envs, guidance=guidance, seed=self.seed, backend=self.backend)
            self._warm_in_background(self.loop)
            self.loop.cancel = self.cancel.is_set
            self.source = PolicySource(f"checkpoint {Path(path)}", Path(path), False)
        self.reset()

    def set_task(self, task: str) -> None:
        """Switch both sides (and the policy) to ``task``, on that task's default scene
        (:func:`default_scene`; nothing of the last task's scene is kept)."""
        with self.lock:
            self.plan = None
            if self.shipped:
                self.seed, self.obstacles = default_scene(task)
            self._build(task)
        self.notify("reset")

    def add_obstacle(self, spec: str, at: tuple[float, float] | None = None) -> str:
        """Add an obstacle (category or mesh path) to both sides at the same place; returns its name."""
        from sim import ObstacleRequest

        with self.lock:
            req = ObstacleRequest.parse(spec, at)
            envs = self.loop.envs
            name = envs[0].add_obstacle(req)
            pos = envs[0].object_position(name)
            for env in envs[1:]:
                env.add_obstacle(ObstacleRequest.parse(spec, (float(pos[0]), float(pos[1]))))
            self.loop.refresh_observations()
            self.version += 1
            self._capture()
        self.notify("reset")
        return name

    def add_distractor(self) -> str:
        """Add one random distractor (clutter) to both sides at the same place; returns its name."""
        import pybullet

        from sim import objects as lib
        from sim.env import DISTRACTOR_CATEGORIES

        with self.lock:
            envs = self.loop.envs
            rng = envs[0].rng
            cat = DISTRACTOR_CATEGORIES[int(rng.integers(len(DISTRACTOR_CATEGORIES)))]
            name = envs[0].unique_name(cat)
            spec = lib.ObjectSpec(name=name, category=cat, color=("yellow", "purple", "pink", "white")[int(rng.integers(4))])
            envs[0].add_object(spec, (0.0, 0.0, -3.0), role="distractor")
            xy = envs[0].free_xy(envs[0].footprint_radius(name))
            if xy is None:
                envs[0].remove_object(name)
                raise ValueError("the table is full: no free place for another distractor")
            envs[0].move_object(name, (xy[0], xy[1], 0.0))
            lo = pybullet.getAABB(envs[0].objects[name].body, physicsClientId=envs[0].cid)[0]
            z = float(envs[0].object_position(name)[2] - lo[2] + 0.001)  # lowest point 1 mm above the table
            envs[0].move_object(name, (xy[0], xy[1], z))
            for env in envs[1:]:
                env.add_object(spec, (xy[0], xy[1], z), role="distractor")
            self.loop.refresh_observations()
            self.version += 1
            self._capture()
        self.notify("reset")
        return name

    def move_object(self, name: str, position: np.ndarray) -> None:
        """Move ``name`` on both sides (the gizmo)."""
        with self.lock:
            for env in self.loop.envs:
                env.move_object(name, np.asarray(position, float))
            self.loop.refresh_observations()
            self._capture()
        self.notify("moved")

    def set_camera(self, view: str) -> None:
        """Observe both sides through camera ``view`` (front, shifted, ...)."""
        from sim import make_camera

        with self.lock:
            for env in self.loop.envs:
                env.camera = make_camera(view, width=env.image_size[0], height=env.image_size[1])
            self.loop.refresh_observations()
            self.version += 1
            self._capture()
        self.notify("reset")

    # ----- instruction -----
    def apply_plan(self, text: str) -> dict[str, Any]:
        """Parse ``text``, let it drive the scene, mark its obstacles, and return the plan.

        The instruction may name another task's skill (its scene is loaded: "brush the pan"
        while pouring) and obstacles the scene does not hold yet (each named category is
        added where the placement rule puts it: "keep away from the kettle"). The plan's
        ``changes`` says what was changed, in words.

        Raises:
            studio.language.ParseError: the instruction cannot be carried out (message says why).
        """
        self.cancel.set()  # the running inference plans for the scene this instruction replaces
        try:
            plan = self._apply_plan(text)
        finally:
            self.cancel.clear()
        self.notify("plan")
        return plan

    def _apply_plan(self, text: str) -> dict[str, Any]:
        from studio.language import ParseError, parse
        from studio.skills import SKILLS, get_skill

        with self.lock:
            current = self.loop.envs[0].objects_json()
            candidates = [(self.task, current)] + [(task, None) for task in dict.fromkeys(
                s.task for s in SKILLS.values() if s.task != self.task)]
            plan, first_error, task = None, None, self.task
            for task, objects in candidates:
                if objects is None:
                    objects = _task_scene_objects(task)
                try:
                    plan = parse(text, objects + _addable_obstacles(objects))
                    break
                except ParseError as exc:
                    first_error = first_error or exc
            if plan is None:
                raise first_error
            changes = []
            if get_skill(plan.skill).task != self.task:
                self.set_task(get_skill(plan.skill).task)
                changes.append(f"switched to the {self.task} scene (seed {self.seed})")
            present = set(self.loop.envs[0].objects)
            for name in plan.obstacles:
                if name not in present:
                    added = self.add_obstacle(name.split("_")[0])
                    changes.append(f"added a {added} (placed by the slide rule)")
            self.plan, self.instruction = {**plan.to_dict(), "changes": changes}, text
            self._reapply_plan_roles()
            self.loop.refresh_observations()
            self.version += 1
            self._capture()
            return self.plan

    def _reapply_plan_roles(self) -> None:
        if not self.plan:
            return
        for env in self.loop.envs:
            for name in self.plan["obstacles"]:
                if name in env.objects and env.objects[name].role != "target":
                    env.set_role(name, "obstacle")

    # ----- stepping -----
    def step_once(self) -> list[Any]:
        """One control step of both sides (with an inference when an action queue is empty); no
        step (``[]``) when a reset or pause cancelled the inference."""
        with self.lock:
            inferred = self.loop.needs_inference
            try:
                infos = self.loop.step()
            except InferenceCancelled:
                return []
            self.control_steps_total += 1
            for trace, side in zip(self.traces, self.loop.sides):
                c = side.figures.clearance
                trace.steps.append(side.figures.step)
                trace.clearance.append(c if math.isfinite(c) else float("nan"))
            if inferred:
                self._inference_seq += 1
            self._capture()
        self.notify("inference" if inferred else "step")
        return infos

    def snapshot(self) -> dict[str, Any]:
        """``GET /api/rollouts/state``: per side the step, collisions, clearance and success.

        The document published after the last step (or reset, or guidance change): no lock,
        so it answers at once while an inference runs."""
        return dict(self._state_doc)


# How far the paced loop may fall behind its clock before the clock starts again from now
# (rather than the loop running flat out until it has caught up).
MAX_LAG_S = 1.0


def pace(anchor: tuple[float, float] | None, now: float, dt: float, speed: float) -> tuple[float, tuple[float, float]]:
    """One step of the runner's clock: ``(seconds to wait, new anchor)``.

    ``anchor`` is ``(wall time, simulated seconds since then)`` when the clock started (None:
    start it at the step that just ended, ``now``). A step is due ``simulated / speed`` after
    the anchor, so steps faster than ``dt / speed`` make up for one that ran long (the one that
    waited for an inference), and the loop keeps real time whenever it can on average. Behind
    by more than :data:`MAX_LAG_S`, the clock starts again from ``now``."""
    if anchor is None:
        return 0.0, (now, 0.0)
    wall, simulated = anchor[0], anchor[1] + dt
    due = wall + simulated / speed
    if now - due > MAX_LAG_S:
        return 0.0, (now, 0.0)
    return max(0.0, due - now), (wall, simulated)


class Runner:
    """Steps a :class:`StudioState` in a background thread: start, pause, single step, speed.

    Simulated time waits for inference, and catches up after it: a step is due ``dt / speed``
    after the one before on a running clock (:func:`pace`), so the steps between two
    inferences make up for the one that waited. The achieved real-time factor (simulated /
    wall seconds) is :attr:`real_time_factor`.
    """

    def __init__(self, state: StudioState) -> None:
        self.state = state
        self.running = False
        self.auto_reset = False  # when both sides are done: next seed, keep running (demos, benchmark)
        self.speed = 1.0
        self.real_time_factor = 0.0
        self.error: str | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending_steps = 0
        self._clock: tuple[float, float] | None = None  # pace()'s anchor; None: not pacing
        self._clock_speed = 0.0
        self._thread = threading.Thread(target=self._run, name="studio-runner", daemon=True)
        self._thread.start()

    def start(self) -> None:
        self.state.cancel.clear()
        self.running = True
        self._wake.set()

    def pause(self) -> None:
        """Stop after the step in progress; a running inference is cancelled, not waited for."""
        self.running = False
        self.state.cancel.set()

    def single_step(self) -> None:
        """One control step while paused."""
        self.running = False
        self.state.cancel.clear()
        self._pending_steps += 1
        self._wake.set()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self.running and self._pending_steps == 0:
                self._clock = None  # paused: the clock starts again with the next run
                self._wake.wait(0.1)
                self._wake.clear()
                continue
            if self._pending_steps:
                self._pending_steps -= 1
            if self.state.loop.done:
                if self.auto_reset and self.running:
                    self.state.reset(self.state.seed + 1)
                else:
                    self.running = False
                continue
            t0 = time.perf_counter()
            try:
                self.state.step_once()
            except Exception as exc:  # shown in the GUI, the thread keeps serving
                import traceback

                traceback.print_exc()
                self.error = f"{type(exc).__name__}: {exc}"
                self.running = False
                continue
            dt = self.state.loop.sides[0].env.dt
            if self.speed > 0 and self.running:
                if self._clock is None or self._clock_speed != self.speed:
                    self._clock, self._clock_speed = (t0, 0.0), self.speed  # this step is the clock's first
                rest, self._clock = pace(self._clock, time.perf_counter(), dt, self.speed)
                if rest > 0:
                    self._stop.wait(rest)
            else:
                self._clock = None
            wall = time.perf_counter() - t0
            rtf = dt / max(wall, 1e-6)
            self.real_time_factor = rtf if self.real_time_factor == 0 else 0.8 * self.real_time_factor + 0.2 * rtf
