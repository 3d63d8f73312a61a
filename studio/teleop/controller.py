"""Teleoperated demonstration capture: one controller that turns operator input into
absolute end-effector targets at the control rate, and records episodes into the store.

Inputs (any thread): twists from the WebSocket device page, the viser jog buttons or a
server-side SpaceMouse (:mod:`studio.teleop.devices`), and pose goals from the viser gizmo.
The control loop (:meth:`TeleopController.start`, ``env.control_hz`` = 10 Hz) integrates
them with speed limits (0.25 m/s, 0.6 rad/s, diffusion_policy's values), a deadzone, a
leash that keeps the target near the measured grasp point, and a watchdog that stops the
arm when twists stop for 70 ms. Each tick sends one action to ``sim.Env.step``: the
commanded target (position 3, rotation 6-D 6, gripper 1), the representation the scripted
expert records, so teleop and scripted demos train the same policy.

Recording follows ``demos.collect``: row ``t`` holds the observation and raw simulator
state before action ``t``; the episode starts at its first recorded step; a save appends it
atomically through :class:`demos.store.DemoStore` with source ``teleop``.

Timeline of one tick (``dt = 1 / control_hz``)::

    inputs ── read twist (stale > 70 ms -> zero) ── target += v * dt ── record (obs_t, a_t)
          ── env.step(a_t) -> obs_{t+1}, success ── snapshot state ── listeners (viser)

Threads: the 10 Hz loop, viser callbacks and the FastAPI WebSocket call in concurrently.
``_inputs`` (a short lock) guards operator input; ``_lock`` guards the simulator and the
recording; the published state is an immutable snapshot, read without a lock.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
from scipy.spatial.transform import Rotation

from demos.recording import EpisodeRecorder, episode_record
from demos.store import SIM_STATE, DemoStore, StoreError
from sim.robot import WORKSPACE_HIGH, WORKSPACE_LOW
from sim.rotations import quat_to_rot6d
from studio.teleop.messages import (
    ErrorMessage,
    GripperMessage,
    MessageError,
    RecordMessage,
    RecordReply,
    ResetMessage,
    StateMessage,
    TwistMessage,
    parse_client_message,
)

DEFAULT_TARGET_EPISODES = 40  # demonstrations per task in the paper
IDLE_AFTER_S = 3.0  # seconds without input after which the loop stops stepping (unless wanted or recording)
STORE_NAME = "demos/{task}.zarr"  # under the data folder (studio/data_dir.py), never the current folder

StateListener = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class TeleopLimits:
    """How operator input becomes motion."""

    # Speed at a full-scale (|component| = 1) twist.
    max_linear: float = 0.25  # m/s
    max_angular: float = 0.6  # rad/s
    # Input shaping.
    deadzone: float = 0.05  # components below this are zero; the rest rescale to [0, 1]
    # No twist for this long -> the arm stops. The stop shows at the next 10 Hz control tick, so
    # it comes at most watchdog_s + one control period + the message's transit (15-30 ms behind
    # a physics step under a flood) after the last message left: 70 ms keeps that within 200 ms.
    watchdog_s: float = 0.07
    # Over the watchdog's last ramp_s the twist's speed falls linearly to zero, so a stream that
    # stops coasts (watchdog_s - ramp_s / 2) at the speed limit: 1.4 cm at 0.25 m/s, leaving room
    # under the 3 cm safety figure for the transit. The device page and the SpaceMouse (50 Hz)
    # and the panel's hold (30 Hz) stay above the ramp's start.
    ramp_s: float = 0.03
    leash: float = 0.10  # metres the commanded target may lead the measured grasp point
    # One driver at a time: another source may take over after the driver idles this long.
    lease_s: float = 1.0

    def __post_init__(self) -> None:
        if not (self.max_linear > 0 and self.max_angular > 0):
            raise ValueError(f"speed limits must be positive, got {self.max_linear=} {self.max_angular=}")
        if not 0 <= self.deadzone < 1:
            raise ValueError(f"deadzone must lie in [0, 1), got {self.deadzone=}")
        if self.watchdog_s <= 0 or self.leash <= 0 or self.lease_s < 0:
            raise ValueError(f"got {self.watchdog_s=}, {self.leash=}, {self.lease_s=}; all must be positive")
        if not 0 <= self.ramp_s <= self.watchdog_s:
            raise ValueError(f"ramp_s must lie in [0, watchdog_s={self.watchdog_s}], got {self.ramp_s=}")

    def coast_s(self, watchdog_s: float | None = None) -> float:
        """Seconds of full-speed motion a twist drives after it arrives, if none follows
        (``watchdog_s``: a twist's own watchdog, default this one)."""
        return (watchdog_s or self.watchdog_s) - self.ramp_s / 2

    def driven(self, since: float, watchdog_s: float | None = None) -> float:
        """Full-speed seconds a twist drives in the first ``since`` seconds after its arrival
        (negative ``since`` counts as full speed: the tick began before the message came)."""
        w = watchdog_s or self.watchdog_s
        hold = w - self.ramp_s
        if since <= hold:
            return since
        if since >= w:
            return self.coast_s(w)
        left = (w - since) / self.ramp_s  # the speed fraction at ``since``
        return hold + self.ramp_s / 2 * (1.0 - left * left)


class TeleopError(Exception):
    """A request the controller refuses in its current state; the text says what would work."""


def _shape(v: np.ndarray, deadzone: float) -> np.ndarray:
    """Zero components inside the deadzone and rescale the rest so 1 stays 1."""
    mag = np.abs(v)
    out = np.where(mag < deadzone, 0.0, np.sign(v) * (mag - deadzone) / (1.0 - deadzone))
    return np.clip(out, -1.0, 1.0)


class TeleopController:
    """Drives one ``sim.Env`` from operator input and records teleop episodes.

    Args:
        task: task name of ``sim.tasks``.
        store_path: the demonstration store; ``{task}`` is replaced by the task name (default:
            ``<data folder>/demos/{task}.zarr``, see :mod:`studio.data_dir`).
        seed: first scene seed; a save moves on to the next seed, a discard restores the scene.
        target_episodes: episodes per task the operator aims for (shown with the counter).
        limits: speed limits, deadzone, watchdog, leash and control lease.
        camera, n_points, scene_cloud: observation settings, as in ``demos.collect`` (keep
            them equal to the scripted store's so both kinds of episode share one store).
        max_episode_steps: recording stops adding steps beyond this (memory bound).
        durable: fsync the store's files on save.
        clock: monotonic seconds (tests may pass their own).
    """

    def __init__(
        self,
        task: str = "pour",
        *,
        store_path: str | Path | None = None,
        seed: int = 0,
        target_episodes: int = DEFAULT_TARGET_EPISODES,
        limits: TeleopLimits = TeleopLimits(),
        camera: str = "front",
        n_points: int = 256,
        scene_cloud: bool = True,
        max_episode_steps: int = 3000,
        durable: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if target_episodes < 1:
            raise ValueError(f"target_episodes must be at least 1, got {target_episodes=}")
        self.limits = limits
        self.target_episodes = target_episodes
        self.max_episode_steps = max_episode_steps
        if store_path is None:
            from studio.data_dir import data_dir

            store_path = data_dir() / STORE_NAME
        self._store_template = str(store_path)
        self._env_options = dict(camera=camera, n_points=n_points, scene_cloud=scene_cloud)
        self._durable = durable
        self._clock = clock
        self._lock = threading.RLock()  # simulator + recording
        # Asked by the loop: does a viewer want the simulation stepped (the studio's Collect mode)?
        self.wanted: Callable[[], bool] | None = None
        self._inputs = threading.Lock()  # operator input (held briefly)
        # (owner, listener): a departing viewer's listeners go with it (remove_listeners)
        self._listeners: list[tuple[object, StateListener]] = []
        self._listeners_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.env: Any = None
        self._state: dict[str, Any] = {}
        with self._lock:
            self._load_task(task, seed)

    # Task and scene -------------------------------------------------------------------

    def store_path(self, task: str | None = None) -> Path:
        """The store this task's episodes are saved to."""
        return Path(self._store_template.format(task=task or self.task)).expanduser()

    @property
    def task(self) -> str:
        return self.env.task.name

    def _load_task(self, task: str, seed: int) -> None:
        import sim

        names = sim.task_names()
        if task not in names:
            raise TeleopError(f"no task named {task!r}; the tasks are {', '.join(names)}")
        if self.env is not None:
            self.env.close()
        self.env = sim.Env(task, **self._env_options)
        self._episodes = self._count_episodes(task)
        self._reset_scene(seed)

    def _count_episodes(self, task: str) -> int:
        try:
            with DemoStore.open(self.store_path(task), "r") as store:
                return sum(1 for r in store.records() if r.get("task") == task)
        except StoreError:
            return 0

    def _reset_scene(self, seed: int) -> None:
        """New scene; the target starts at the measured pose; input and recording cleared."""
        self._obs = self.env.reset(seed)
        pos, quat = self.env.robot.tcp_pose()
        self._pos, self._rot = np.array(pos, float), Rotation.from_quat(quat)
        self._recorder: EpisodeRecorder | None = None
        self._scene: dict[str, Any] | None = None
        self._success = bool(self.env.task.success(self.env))
        self._success_seen = False
        self._sources: set[str] = set()
        self._problem: str | None = None
        with self._inputs:
            self._twist = np.zeros(6)
            self._twist_time = -math.inf
            self._stream_start = -math.inf  # arrival of the first twist of the running stream
            self._twist_watchdog = self.limits.watchdog_s  # the latest twist's own watchdog
            self._input_time = self._clock()  # any input (and a reset) keeps the loop awake a while
            self._goal: tuple[np.ndarray, Rotation] | None = None
            self._gripper_closed = bool(self.env.robot.gripper_closed)
            self._owner: str | None = None
            self._owner_time = -math.inf
        self._last_tick = -math.inf  # clock time of the last control tick (the watchdog's interval)
        self._closed = self._gripper_closed
        self._publish(moving=False)

    # Operator input (any thread, never waits for a simulation step) -----------------------

    def _claim(self, source: str, now: float) -> bool:
        """Take or keep the drive for ``source``; False when another source holds it."""
        if self._owner in (None, source) or now - self._owner_time > self.limits.lease_s:
            self._owner, self._owner_time = source, now
            return True
        return False

    def _refused(self) -> TeleopError:
        return TeleopError(
            f"{self._owner} is driving the arm; it can be taken over after {self.limits.lease_s:g} s without motion"
        )

    def twist(self, linear: Any, angular: Any, *, source: str, watchdog_s: float | None = None) -> None:
        """Command a normalised twist (components in [-1, 1]) for the next 70 ms (the watchdog;
        ``watchdog_s`` longer for a source whose cadence is known to jitter, the panel's hold)."""
        v = _shape(np.concatenate([np.asarray(linear, float), np.asarray(angular, float)]), self.limits.deadzone)
        for part in (v[:3], v[3:]):  # the limits bound the speed, not each axis: a diagonal is no faster
            norm = float(np.linalg.norm(part))
            if norm > 1.0:
                part /= norm
        now = self._clock()
        with self._inputs:
            if not np.any(v):
                if self._owner in (None, source):  # a zero from the driver stops it;
                    self._twist, self._twist_time = v, now  # others' idle streams are ignored
                return
            if not self._claim(source, now):
                raise self._refused()
            if not np.any(self._twist) or now - self._twist_time >= self._twist_watchdog:
                self._stream_start = now  # a new stream: it drives from now, not from the last tick
            self._twist, self._twist_time, self._goal = v, now, None
            self._twist_watchdog = max(self.limits.ramp_s, watchdog_s or self.limits.watchdog_s)

    def set_goal(self, position: Any, quat_xyzw: Any, *, source: str) -> None:
        """Move the target toward this pose at the speed limits (the gizmo)."""
        pos = np.clip(np.asarray(position, float).reshape(3), WORKSPACE_LOW, WORKSPACE_HIGH)
        if not np.all(np.isfinite(pos)):
            raise TeleopError(f"goal position must be finite, got {position!r}")
        quat = np.asarray(quat_xyzw, float).reshape(4)
        if not (np.all(np.isfinite(quat)) and np.linalg.norm(quat) > 1e-6):
            raise TeleopError(f"goal orientation must be a non-zero finite quaternion (x, y, z, w), got {quat_xyzw!r}")
        rot = Rotation.from_quat(quat)
        with self._inputs:
            if not self._claim(source, self._clock()):
                raise self._refused()
            self._goal = (pos, rot)
            self._twist = np.zeros(6)
            self._input_time = self._clock()

    def gripper(self, command: str, *, source: str) -> None:
        """``open``, ``close`` or ``toggle`` the gripper command."""
        table = {"open": lambda c: False, "close": lambda c: True, "toggle": lambda c: not c}
        if command not in table:
            raise TeleopError(f"gripper command must be open, close or toggle, got {command!r}")
        with self._inputs:
            self._gripper_closed = table[command](self._gripper_closed)
            self._sources.add(source)
            self._input_time = self._clock()

    # Recording -------------------------------------------------------------------------

    def record(self, action: str) -> RecordReply:
        """``start`` an episode, ``save`` it to the store, or ``discard`` it."""
        with self._lock:
            if action == "start":
                if self._recorder is not None:
                    raise TeleopError("already recording; save or discard this episode first")
                self._recorder, self._scene, self._success_seen = EpisodeRecorder(), None, False
                self._sources = set()
                self._publish()
                return RecordReply(status="started")
            if self._recorder is None:
                raise TeleopError(f"not recording, so nothing to {action}; send record start first")
            if action == "discard":
                length = len(self._recorder)
                self._reset_scene(self.env.seed)
                return RecordReply(status="discarded", length=length)
            if action == "save":
                return self._save()
            raise TeleopError(f"record action must be start, save or discard, got {action!r}")

    def _save(self) -> RecordReply:
        rec = self._recorder
        if len(rec) == 0:
            raise TeleopError("the episode has no steps yet; drive the arm for a moment, then save")
        meta = episode_record(
            self.env,
            source="teleop",
            success=self._success,
            scene=self._scene,
            sim_state_dim=rec.sim_state_dim,
            success_during=bool(self._success_seen or self._success),
            devices=sorted(self._sources),
        )
        path = self.store_path()
        try:
            with DemoStore.open(path, "a", durable=self._durable) as store:
                width = store.keys[SIM_STATE][1] if len(store) and SIM_STATE in store.keys else None
                index = store.append(rec.arrays(sim_state_width=width), meta)
        except (StoreError, ValueError) as exc:
            raise TeleopError(f"could not save to {path}: {exc}; the episode is still recording, try again") from None
        self._episodes += 1
        length, success = len(rec), self._success
        self._reset_scene(self.env.seed + 1)
        return RecordReply(status="saved", episode=index, length=length, success=success)

    def reset(self, seed: int | None = None, task: str | None = None) -> None:
        """A new scene (the next seed by default), optionally of another task."""
        with self._lock:
            if self._recorder is not None:
                raise TeleopError("recording; save or discard the episode before a reset")
            if task is not None and task != self.task:
                self._load_task(task, 0 if seed is None else seed)
            else:
                self._reset_scene(self.env.seed + 1 if seed is None else seed)

    # The control loop ------------------------------------------------------------------

    def _next_target(self, now: float, dt: float) -> tuple[bool, str | None]:
        """Advance the commanded pose by one tick of input; returns (moving, driver)."""
        lim = self.limits
        # The watchdog: a twist drives the target for watchdog_s after the message that carried
        # it (its speed ramping to zero over the last ramp_s), to the millisecond, however the
        # ticks fall: this tick integrates only the part of its interval before that deadline.
        start = self._last_tick if math.isfinite(self._last_tick) else now - dt
        self._last_tick = now
        with self._inputs:
            arrived = self._twist_time
            # the latest twist stands for its stream since the last tick (latest wins), but not
            # for the time before its stream began: a first message just before a tick moves
            # the target from its arrival on
            begin = max(start, self._stream_start)
            w = self._twist_watchdog
            active = lim.driven(now - arrived, w) - lim.driven(begin - arrived, w) if math.isfinite(arrived) else 0.0
            active = float(np.clip(active, 0.0, dt))
            if start - arrived >= w:
                self._twist = np.zeros(6)  # the stream stopped
            twist, goal, owner = self._twist.copy(), self._goal, self._owner
            closed = self._gripper_closed
        self._closed = closed
        if goal is not None:
            delta = goal[0] - self._pos
            dist = float(np.linalg.norm(delta))
            self._pos = self._pos + delta * min(1.0, lim.max_linear * dt / max(dist, 1e-12))
            rel = goal[1] * self._rot.inv()
            angle = float(rel.magnitude())
            frac = min(1.0, lim.max_angular * dt / max(angle, 1e-12))
            self._rot = Rotation.from_rotvec(rel.as_rotvec() * frac) * self._rot
            if dist < 1e-4 and angle < 1e-3:
                with self._inputs:
                    if self._goal is goal:
                        self._goal = None
            moving = True
        else:
            self._pos = self._pos + twist[:3] * lim.max_linear * active
            self._rot = Rotation.from_rotvec(twist[3:] * lim.max_angular * active) * self._rot
            moving = bool(np.any(twist))
        self._pos = np.clip(self._pos, WORKSPACE_LOW, WORKSPACE_HIGH)
        measured = np.asarray(self._obs.robot.ee_position, float)
        lead = self._pos - measured
        if np.linalg.norm(lead) > lim.leash:  # blocked or lagging: do not wind up
            self._pos = measured + lead * (lim.leash / np.linalg.norm(lead))
        return moving, owner if moving else None

    def tick(self) -> dict[str, Any]:
        """One control step: integrate input, record, step the simulator; returns the state."""
        with self._lock:
            moving, driver = self._next_target(self._clock(), self.env.dt)
            action = np.concatenate([self._pos, quat_to_rot6d(self._rot.as_quat()), [float(self._closed)]])
            rec = self._recorder
            if rec is not None and len(rec) < self.max_episode_steps:
                if self._scene is None:
                    self._scene = self.env.scene_description()  # the episode starts here
                rec.add(self._obs, action.astype(np.float32), self.env.get_state())
                if driver is not None:
                    self._sources.add(driver)
            self._obs, info = self.env.step(action)
            self._success = bool(info.success)
            self._success_seen = self._success_seen or self._success
            self._problem = info.reason
            if rec is not None and len(rec) >= self.max_episode_steps:
                self._problem = f"episode reached {self.max_episode_steps} steps; save or discard it"
            state = self._publish(moving=moving)
        for _, fn in self._listeners:  # replaced, never mutated: a snapshot to iterate
            try:
                fn(state)
            except Exception:  # a broken view must not stop the arm
                pass
        return state

    def start(self) -> "TeleopController":
        """Run :meth:`tick` at the control rate on a background thread."""
        if self._thread is not None and self._thread.is_alive():
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="teleop-loop", daemon=True)
        self._thread.start()
        return self

    def idle(self) -> bool:
        """Whether nobody needs the simulation now: not recording, no input for a few seconds, and
        no viewer asking for it (:attr:`wanted`). An idle loop stops stepping and rendering (a
        studio nobody collects with cost 58% of a core)."""
        with self._inputs:
            recent = self._clock() - max(self._twist_time, self._input_time) < IDLE_AFTER_S or self._goal is not None
        return not (recent or self._recorder is not None or (self.wanted is not None and self.wanted()))

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            if self.idle():
                self._stop.wait(0.05)  # input, a recording or a viewer wakes it within 50 ms
                next_t = time.monotonic()
                continue
            self.tick()
            period = 1.0 / self.env.control_hz
            next_t += period
            wait = next_t - time.monotonic()
            if wait < -period:  # fell behind (a save, a task change): do not catch up in a burst
                next_t, wait = time.monotonic(), 0.0
            self._stop.wait(max(0.0, wait))

    def stop(self) -> None:
        """Stop the control loop (the scene stays)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def close(self) -> None:
        """Stop the loop and release the simulator. An unsaved recording is dropped."""
        self.stop()
        with self._lock:
            if self.env is not None:
                self.env.close()

    def __enter__(self) -> "TeleopController":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # State -----------------------------------------------------------------------------

    def add_listener(self, fn: StateListener, *, owner: object = None) -> None:
        """Call ``fn(state)`` after every tick (on the loop's thread; keep it short).

        ``owner`` tags it for :meth:`remove_listeners` (e.g. the viewer whose panel it updates)."""
        with self._listeners_lock:
            self._listeners = [*self._listeners, (owner, fn)]

    def remove_listeners(self, owner: object) -> int:
        """Stop calling the listeners added with ``owner``; returns how many there were."""
        with self._listeners_lock:
            kept = [(o, fn) for o, fn in self._listeners if o is None or o != owner]
            removed = len(self._listeners) - len(kept)
            self._listeners = kept
        return removed

    def _publish(self, *, moving: bool | None = None) -> dict[str, Any]:
        robot = self._obs.robot
        state = StateMessage(
            ee_position=tuple(float(x) for x in robot.ee_position),
            ee_target=tuple(float(x) for x in self._pos),
            ee_quaternion=tuple(float(x) for x in self._rot.as_quat()),
            gripper=float(robot.gripper_opening),
            gripper_closed=bool(getattr(self, "_closed", self.env.robot.gripper_closed)),
            recording=self._recorder is not None,
            steps=len(self._recorder) if self._recorder is not None else 0,
            episodes=self._episodes,
            target_episodes=self.target_episodes,
            task=self.task,
            instruction=self.env.instruction,
            seed=int(self.env.seed),
            success=self._success,
            moving=bool(self._state.get("moving", False) if moving is None else moving),
            problem=self._problem,
        ).model_dump(mode="json")
        self._state = state
        return state

    def state_message(self) -> dict[str, Any]:
        """The latest state message (a snapshot; cheap, never waits for the simulator)."""
        return dict(self._state)

    # The wire --------------------------------------------------------------------------

    def handle_message(self, message: str | bytes | dict[str, Any], *, source: str = "ws") -> dict[str, Any] | None:
        """Apply one client message; returns the reply to send back, or None.

        Twists and gripper commands have no reply (the state stream shows their effect);
        record messages answer with a record reply, resets with the new state; a malformed
        or refused message answers with an error message and changes nothing.
        """
        try:
            return self.apply(parse_client_message(message), source=source)
        except MessageError as exc:
            return ErrorMessage(error=str(exc)).model_dump(mode="json")

    def apply(self, msg: Any, *, source: str = "ws") -> dict[str, Any] | None:
        """Apply one parsed client message (see :meth:`handle_message`). Twists and gripper
        commands only set the input under a short lock, so the socket applies them inline and
        a flood cannot queue behind the simulator; records and resets wait for the sim step."""
        try:
            if isinstance(msg, TwistMessage):
                self.twist(msg.linear, msg.angular, source=source)
                return None
            if isinstance(msg, GripperMessage):
                self.gripper(msg.command, source=source)
                return None
            if isinstance(msg, RecordMessage):
                return self.record(msg.action).model_dump(mode="json")
            if isinstance(msg, ResetMessage):
                self.reset(msg.seed, msg.task)
                return self.state_message()
        except (MessageError, TeleopError) as exc:
            return ErrorMessage(error=str(exc)).model_dump(mode="json")
        raise AssertionError(f"unhandled message {msg!r}")  # the schema and this table disagree
