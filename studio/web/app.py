"""The studio process: simulators, a viser server (its own thread), and the FastAPI app (uvicorn).

:class:`Studio` composes the parts: :class:`studio.web.state.StudioState` (two simulations and
the policy), :class:`studio.web.state.Runner` (the thread stepping them), :class:`studio.web.scene.Scene`
(what the 3-D view shows), :class:`studio.web.panels.Panels` (per-client GUI; controls only
for clients that entered the token) and :func:`studio.web.api.create_api`. When the teleop
modules exist (``studio.teleop.controller``, ``studio.teleop.ws``, ``studio.teleop.panel``) they are
included: one :class:`TeleopController` for the current task, its WebSocket route, its
panel for token holders, and its simulation shown when the mode is "Collect".
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import socket
import sys
import threading
from pathlib import Path
from typing import Any, Callable

from studio.web.api import create_api, install_log_redaction, make_check_token, make_token, weak_token_reason

LOCALHOSTS = ("127.0.0.1", "localhost", "::1")
# The largest WebSocket frame viser accepts from a browser. viser 1.1 hard-codes 50 MB (for
# client.get_render, which the studio never calls), so a viewer typing 40 MB into the token
# box cost the server about 80 MB; the studio's own client messages are GUI edits and camera
# updates of a few kilobytes.
MAX_CLIENT_FRAME = 1 << 20


@contextlib.contextmanager
def _bounded_viser_frames(limit: int = MAX_CLIENT_FRAME):
    """While viser starts its server, give ``websockets.serve`` a ``max_size`` of ``limit``:
    a larger frame closes that client's connection (1009) instead of growing the server."""
    import websockets.asyncio.server as ws_server

    original = ws_server.serve

    class _Serve(original):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            kwargs["max_size"] = min(kwargs.get("max_size") or limit, limit)
            super().__init__(*args, **kwargs)

    ws_server.serve = _Serve
    try:
        yield
    finally:
        ws_server.serve = original


def default_env_factory(*, n_points: int = 256, image_size: tuple[int, int] | None = None) -> Callable[[str], Any]:
    """``task -> sim.Env`` with the studio's observation settings."""
    import sim

    return lambda task: sim.Env(task, n_points=n_points, image_size=image_size)


GIL_SWITCH_INTERVAL_S = 0.0005  # the studio process's (benchmarks of its routes use it too)


def _leave_a_core_for_the_view() -> None:
    """Inference gets all cores but one: torch's worker threads otherwise starve viser's sender
    thread and the scene thread (measured on 2 cores: the page got ~5 updates/s)."""
    import os

    import torch

    torch.set_num_threads(max(1, (os.cpu_count() or 2) - 1))
    # Many threads share the GIL (inference, physics, scene, viser's sender, uvicorn): a short
    # switch interval keeps torch's per-op GIL hand-offs from queueing behind 5 ms slices.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)


def _has(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


class Studio:
    """One studio process.

    Args:
        task: the task both sides run at start.
        host: bind address of the viser and HTTP servers (default loopback only).
        port: viser's port (viser moves to the next free one when busy: see :attr:`viser_port`).
        api_port: the HTTP API's port.
        token: the control token (default ``LAN_O3DP_TOKEN`` or a generated one).
        env_factory: ``task -> sim.Env`` (tests pass small images).
        policy_config: config of the untrained fallback policy (tests pass a tiny one).
        shipped: run the task's shipped checkpoint when there is one (tests pass False).
        teleop: include the teleop modules when present.
        scene_hz: scene update rate (viser sends in 60 Hz windows; keep 20..60).
        quiet: no HTTP access log (the benchmark's stdout holds one JSON document).
        backend: the closed loop's denoiser (:func:`studio.closed_loop.resolve_backend`).
        side_processes: the unguided side's simulation in its own process, so the two sides
            step on two cores (``lan-o3dp studio`` turns it on where there are two).
    """

    def __init__(
        self,
        task: str = "pour",
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        api_port: int = 8000,
        token: str | None = None,
        env_factory: Callable[[str], Any] | None = None,
        policy_config: Any = None,
        shipped: bool = True,
        teleop: bool = True,
        scene_hz: float = 30.0,
        data: str | Path | None = None,
        quiet: bool = False,
        backend: str = "auto",
        side_processes: bool = False,
        environment_map: str | None = None,
    ) -> None:
        import viser

        from studio.web.panels import Panels
        from studio.web.scene import Scene
        from studio.web.state import Runner, StudioState

        self.host, self.api_port, self.quiet = host, api_port, quiet
        _leave_a_core_for_the_view()
        self.token = token or make_token()
        weak = weak_token_reason(self.token, host, LOCALHOSTS)
        if weak:
            raise ValueError(weak)
        self.check_token = make_check_token(self.token)
        from studio.data_dir import data_dir

        self.data = data_dir(data)  # demos, recordings and training runs go here, never into the cwd
        self.demos_root = self.data / "demos"
        self.state = StudioState(task, env_factory=env_factory or default_env_factory(), policy_config=policy_config,
                                 shipped=shipped, backend=backend, side_processes=side_processes)
        self.runner = Runner(self.state)
        # viser prints a banner of its own address: ours has every URL, so viser's goes nowhere
        with open(os.devnull, "w") as quiet, contextlib.redirect_stdout(quiet), _bounded_viser_frames():
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
            self.viser_port = int(self.server.get_port())  # returns once viser's server is listening
        self.teleop = self._make_teleop(task) if teleop else None
        if self.teleop is not None:  # its loop steps only while someone collects
            self.teleop.wanted = lambda: self.state.mode == "Collect"
        self.scene = Scene(self.server, self.state, self.runner, hz=scene_hz, teleop=self.teleop,
                           environment_map=environment_map)
        self.panels = Panels(self.server, self)
        self.api = create_api(self)
        if self.teleop is not None:
            from studio.teleop.ws import add_teleop_routes

            add_teleop_routes(self.api, self.teleop, self.check_token)
        self._http: Any = None
        self._http_thread: threading.Thread | None = None
        self.ready = threading.Event()  # set once the warm-up below is done (GET /api/health says so)
        # not a daemon, as the state's backend build (a runtime compiling at exit aborts the process)
        threading.Thread(target=self._warm_up, name="studio-warm-up", daemon=False).start()

    def _warm_up(self) -> None:
        """Build now what the first instruction would (the parser's model, every skill's scene),
        so that it answers within the API's second instead of 1.6-1.8 s, and the backend's
        one-call loop, so that the first inference does not compile it."""
        from studio.web.state import warm_instructions

        try:
            self.state.loop.warm_up()  # waits for the build the state started, if it is still going
        except Exception as exc:  # the first inference builds it again and reports what fails
            print(f"backend warm-up failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        try:
            with self.state.lock:
                objects = self.state.loop.envs[0].objects_json()
                text = self.state.loop.envs[0].instruction
            warm_instructions(objects, text)
        except Exception as exc:  # the parser reports its own errors at the first real instruction
            print(f"instruction warm-up failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        finally:
            self.ready.set()

    def _make_teleop(self, task: str) -> Any:
        if not (_has("studio.teleop.controller") and _has("studio.teleop.ws")):
            return None
        try:
            from studio.teleop.controller import TeleopController

            return TeleopController(task, store_path=self.demos_root / "{task}.zarr").start()
        except Exception as exc:  # teleop is optional: the studio runs without it
            print(f"teleop unavailable: {type(exc).__name__}: {exc}", file=sys.stderr)
            return None

    # ----- URLs -----
    @property
    def viewer_url(self) -> str:
        """The page with the 3-D view and the panels (served by FastAPI, pointed at viser)."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.api_port}/viser/?websocket=ws://{host}:{self.viser_port}"

    @property
    def api_url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.api_port}"

    def banner(self) -> str:
        """What ``lan-o3dp studio`` prints at start."""
        lines = [
            "Lan-o3dp Studio",
            f"  3-D view + panels : {self.viewer_url}",
            f"  viser (direct)    : http://{self.host}:{self.viser_port}",
            f"  HTTP API          : {self.api_url}/docs",
            f"  control token     : {self.token}",
            f"  policy            : {self.state.source.label}",
        ]
        if self.teleop is not None:
            lines.append(f"  teleop device page: {self.api_url}/device/   (with the 3-D view: {self.api_url}/collect)")
        if self.host not in LOCALHOSTS:
            lines.append(
                f"WARNING: bound to {self.host}: the control token crosses the network in clear text (plain HTTP), "
                "and WebHID (SpaceMouse) needs a secure context: use http://localhost or HTTPS.")
        return "\n".join(lines)

    # ----- serving -----
    def _uvicorn(self) -> Any:
        import uvicorn

        config = uvicorn.Config(self.api, host=self.host, port=self.api_port,
                                log_level="warning" if self.quiet else "info", access_log=not self.quiet)
        # uvicorn's start-up lines name its own URL beside ours: the banner has every address, and
        # the access log (its own logger) stays
        logging.getLogger("uvicorn.error").setLevel(logging.WARNING)
        server = uvicorn.Server(config)
        return server

    def serve_forever(self) -> None:
        """Run the HTTP API in this thread until interrupted (viser runs in its own thread)."""
        server = self._uvicorn()
        config = server.config
        if not config.loaded:
            config.load()
        install_log_redaction(self.token)
        self._http = server
        try:
            server.run()
        finally:
            self.close()

    def start_background(self) -> "Studio":
        """Run the HTTP API in a daemon thread (tests, benchmark); returns once it accepts connections."""
        import time

        server = self._uvicorn()
        server.config.load()
        install_log_redaction(self.token)
        self._http = server
        self._http_thread = threading.Thread(target=server.run, name="studio-http", daemon=True)
        self._http_thread.start()
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.api_port)) == 0:
                    return self
            time.sleep(0.05)
        raise RuntimeError(f"the HTTP API did not start on port {self.api_port}")

    def close(self) -> None:
        """Stop the runner, the scene thread, teleop, the HTTP server and viser."""
        self.runner.close()
        self.scene.close()
        self.state.close()
        if self.teleop is not None:
            try:
                self.teleop.close()
            except Exception:
                pass
        if self._http is not None:
            self._http.should_exit = True
            if self._http_thread is not None:
                self._http_thread.join(timeout=5)
        with contextlib.redirect_stdout(sys.stderr):
            self.server.stop()


def free_port() -> int:
    """A TCP port free on loopback right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
