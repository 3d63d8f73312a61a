"""A :class:`sim.Env` in its own process, used like one: so two simulations step on two cores.

pybullet holds the GIL while it steps and renders, so two ``Env`` objects in one process run
one after the other whatever the threading. :class:`EnvProcess` builds the ``Env`` in a
child interpreter (started fresh: the parent's threads and torch are not forked, and the
caller's main module is not imported again) and forwards every call to it over a socket::

    env = EnvProcess("pour", n_points=256)
    obs = env.reset(3)
    env.step_async(action)      # the child steps physics and renders ...
    other.step(other_action)    # ... while this process does something else
    obs, info = env.step_wait()

What the studio and the closed loop read after every step (the objects and their poses, the
collision counters, the task with its variation, the step's timing) comes back with each
call that can change it, so those reads cost no round trip. Everything else (a method of
``sim.Env``, an attribute) is one round trip. Attributes that are pybullet handles
(``robot``, ``cid``) have no meaning in this process and raise AttributeError saying what to
read instead. An error raised in the child is raised here with the child's traceback in its
message; a child that dies raises RuntimeError at the next call.
"""

from __future__ import annotations

import atexit
import os
import socket
import subprocess
import sys
import threading
import traceback
import weakref
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

# The attributes each reply that may change the scene carries back (the mirror).
MIRRORED = ("objects", "poses", "task", "collision_steps", "collision_parts", "collision_phases", "last_step_seconds", "seed", "step_count",
            "instruction", "camera", "lost_contents", "perturbation", "obstacle_requests")
# Set at construction and never changed by the env itself.
STATIC = ("n_points", "n_scene_points", "render_enabled", "scene_cloud_enabled", "substeps", "image_size",
          "control_hz", "dt", "max_steps")
# Methods that leave the scene as it was: their replies carry no mirror.
READ_ONLY = frozenset({"keypoint", "object_position", "unique_name", "describe", "objects_json", "footprint_radius",
                       "min_clearance", "get_state", "scene_description", "names_by_role", "object_pose"})
# pybullet handles: meaningless outside the child.
HANDLES = {"robot": "read the robot from the observation (obs.robot) or env.get_state()",
           "cid": "pybullet calls need an in-process sim.Env", "table": "pybullet calls need an in-process sim.Env"}

_LIVE: "weakref.WeakSet[EnvProcess]" = weakref.WeakSet()


def _mirror(env: Any, *, task: bool = True) -> dict[str, Any] | None:
    """What the parent keeps of ``env`` (None when the env cannot say: a world half built).
    ``task=False`` leaves the task out (a step changes only its measurements, which the parent
    reads from the step's own StepInfo; brush's contact log grows every substep)."""
    try:
        out = {k: getattr(env, k, None) for k in MIRRORED if k not in ("poses", "task") or (k == "task" and task)}
        out["poses"] = {name: env.object_pose(name) for name in env.objects} if env.robot is not None else {}
    except Exception:
        return None
    return out


def _child(fd: int) -> None:
    """The child process's entry: serve the env over the socket ``fd``."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the parent, which closes this; EOF ends it too
    conn = Connection(fd)
    try:
        task, kwargs = conn.recv()
    except (EOFError, OSError):
        return
    _serve(conn, task, kwargs)


def _serve(conn: Any, task: Any, kwargs: dict[str, Any]) -> None:
    """Build the env, then answer ``(op, name, args, kwargs)`` until ``close`` or EOF."""
    from sim.env import Env

    try:
        env = Env(task, **kwargs)
    except BaseException as e:  # the constructor's own message (bad arguments) goes to the caller
        conn.send(("error", e, None, traceback.format_exc()))
        return
    conn.send(("ok", {k: getattr(env, k) for k in STATIC}, _mirror(env), None))
    while True:
        try:
            op, name, args, kw = conn.recv()
        except (EOFError, OSError):  # the parent went away
            break
        if op == "close":
            env.close()
            conn.send(("ok", None, None, None))
            break
        try:
            if op == "call":
                value = getattr(env, name)(*args, **kw)
            elif op == "get":
                value = getattr(env, name)
            elif op == "set":
                value = setattr(env, name, args[0])
            else:
                raise ValueError(f"unknown operation {op!r}")
            mirror = None if (op == "get" or name in READ_ONLY) else _mirror(env, task=name != "step")
            conn.send(("ok", value, mirror, None))
        except BaseException as e:  # the scene as the failed call left it comes back too
            mirror = None if (op == "get" or name in READ_ONLY) else _mirror(env)
            try:
                conn.send(("error", e, mirror, traceback.format_exc()))
            except Exception:  # an unpicklable exception: its text
                conn.send(("error", RuntimeError(f"{type(e).__name__}: {e}"), None, traceback.format_exc()))
    env.close()


class EnvProcess:
    """A ``sim.Env(task, **kwargs)`` that lives in a child process (see the module docstring).

    Args:
        task: the task name (or a ``sim.Task``, pickled to the child).
        **kwargs: ``sim.Env``'s keyword arguments (``gui`` is refused: a child has no display).
    """

    def __init__(self, task: Any, **kwargs: Any) -> None:
        if kwargs.get("gui"):
            raise ValueError("EnvProcess runs the simulation without a display; use sim.Env(..., gui=True) in this process")
        # A fresh interpreter that imports only this package (not the caller's main module, as
        # multiprocessing's spawn would), talking over a socket pair; its stdout goes to our
        # stderr, so pybullet's banner never mixes into a command's JSON.
        ours, theirs = socket.socketpair()
        root = str(Path(__file__).resolve().parents[1])
        environ = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p))
        try:
            stdout = sys.stderr.fileno()
        except (AttributeError, OSError, ValueError):  # a captured stderr (pytest): the real one
            stdout = 2
        proc = subprocess.Popen([sys.executable, "-c", f"from sim.remote import _child; _child({theirs.fileno()})"],
                                pass_fds=(theirs.fileno(),), env=environ, stdin=subprocess.DEVNULL, stdout=stdout,
                                start_new_session=True)  # a terminal's Ctrl-C reaches the parent alone
        theirs.close()
        conn = Connection(ours.detach())
        object.__setattr__(self, "_conn", conn)
        object.__setattr__(self, "_proc", proc)
        object.__setattr__(self, "_name", f"sim-{getattr(task, 'name', task)} (pid {proc.pid})")
        object.__setattr__(self, "_pending", None)  # the name of the call sent and not yet answered
        object.__setattr__(self, "_lock", threading.RLock())
        object.__setattr__(self, "_mirror", {})
        object.__setattr__(self, "_static", {})
        conn.send((task, kwargs))
        object.__setattr__(self, "_static", self._receive("sim.Env()"))
        _LIVE.add(self)

    @classmethod
    def like(cls, env: Any) -> "EnvProcess":
        """An EnvProcess that observes as ``env`` (a ``sim.Env``) does: same task, cloud sizes,
        image size, rendering and camera (its pose, intrinsics and depth noise)."""
        kwargs = {"n_points": env.n_points, "n_scene_points": env.n_scene_points, "image_size": tuple(env.image_size),
                  "render": env.render_enabled, "scene_cloud": env.scene_cloud_enabled, "substeps": env.substeps}
        camera = env.camera
        made = cls(env.task.name, **kwargs)
        made.camera = camera
        return made

    # ----- the pipe -----
    def _receive(self, what: str) -> Any:
        try:
            status, value, mirror, detail = self._conn.recv()
        except (EOFError, OSError):
            raise self._exited(what) from None
        except BaseException:  # cut short (Ctrl-C) or unreadable: the stream's place is lost
            self._break()
            raise
        if mirror is not None:
            self._mirror.update(mirror)
        if status == "error":  # detail: the child's traceback
            try:
                raised = type(value)(f"{value} [in the simulation process; its traceback:\n{detail}]")
            except Exception:
                raised = RuntimeError(f"{type(value).__name__}: {value} [in the simulation process]\n{detail}")
            raise raised from None
        return value

    def _break(self) -> None:
        """Give up on the child: its answers can no longer be matched to their calls."""
        try:
            self._conn.close()
        except OSError:
            pass
        self._proc.kill()

    def _send(self, op: str, name: str, args: tuple = (), kw: dict | None = None) -> None:
        if self._conn.closed:
            raise RuntimeError(f"the simulation process {self._name} is closed")
        if self._pending is not None:
            raise RuntimeError(f"{self._pending} is still running in the simulation process: call its *_wait first")
        try:
            self._conn.send((op, name, args, kw or {}))
        except OSError:  # BrokenPipeError and kin: the child is gone
            raise self._exited(name) from None
        object.__setattr__(self, "_pending", name)

    def _exited(self, what: str) -> RuntimeError:
        try:
            code = self._proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            code = None
        return RuntimeError(f"the simulation process {self._name} exited with code {code} during {what}; "
                            "its own output on stderr says why")

    def _request(self, op: str, name: str, args: tuple = (), kw: dict | None = None) -> Any:
        with self._lock:  # a request and its answer, never interleaved with another thread's
            self._send(op, name, args, kw)
            return self._wait(name)

    def _wait(self, name: str) -> Any:
        try:
            value = self._receive(name)
        except Exception:  # an answer came (an error) or the child is gone: nothing is pending
            object.__setattr__(self, "_pending", None)
            raise
        # (an interrupted receive leaves _pending set and the connection closed: later calls raise)
        object.__setattr__(self, "_pending", None)
        return value

    # ----- the Env interface -----
    def call_async(self, name: str, *args: Any, **kwargs: Any) -> None:
        """Start ``env.<name>(*args, **kwargs)`` in the child; :meth:`wait` returns its value.
        Until then every other call raises RuntimeError (one call at a time)."""
        with self._lock:
            self._send("call", name, args, kwargs)

    def wait(self) -> Any:
        """The value of the call :meth:`call_async` started (its error raised here)."""
        with self._lock:
            if self._pending is None:
                raise RuntimeError("no call is running in the simulation process")
            return self._wait(self._pending)

    def step_async(self, action: np.ndarray) -> None:
        self.call_async("step", np.asarray(action))

    def step_wait(self) -> Any:
        return self.wait()

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose of an object's local origin, as of the last call that could move it."""
        poses = self._mirror["poses"]
        if name not in poses:
            raise KeyError(f"no object named {name!r}; the scene has {', '.join(poses) or 'nothing'}")
        return poses[name]

    def object_position(self, name: str) -> np.ndarray:
        return self.object_pose(name)[0]

    def names_by_role(self, role: str) -> list[str]:
        return [n for n, o in self._mirror["objects"].items() if o.role == role]

    def __getattr__(self, name: str) -> Any:  # only for names not found on this object
        if name.startswith("_"):
            raise AttributeError(name)
        if name in HANDLES:
            raise AttributeError(f"EnvProcess has no {name!r}: the simulation runs in another process; {HANDLES[name]}")
        if name in self._static:
            return self._static[name]
        if name in self._mirror:
            return self._mirror[name]
        from sim.env import Env

        if callable(getattr(Env, name, None)):
            return lambda *args, **kwargs: self._request("call", name, args, kwargs)
        return self._request("get", name)

    def __setattr__(self, name: str, value: Any) -> None:
        if name.startswith("_"):
            raise AttributeError(f"cannot set {name!r} on an EnvProcess")
        self._request("set", name, (value,))

    def close(self, *, timeout: float = 5.0) -> None:
        """Stop the child (an unanswered call is dropped); safe to call twice. A thread still
        waiting on the child for ``timeout`` seconds gets the child killed instead."""
        conn, proc = self._conn, self._proc
        if self._lock.acquire(timeout=timeout):
            try:
                if not conn.closed:
                    try:
                        if self._pending is not None and conn.poll(timeout):
                            conn.recv()
                        conn.send(("close", "", (), {}))
                        if conn.poll(timeout):
                            conn.recv()
                    except (EOFError, OSError):
                        pass
                    conn.close()
                object.__setattr__(self, "_pending", None)
            finally:
                self._lock.release()
        try:
            proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=2.0)

    def __enter__(self) -> "EnvProcess":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


@atexit.register
def _close_all() -> None:
    for env in list(_LIVE):
        env.close(timeout=1.0)
