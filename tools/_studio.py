"""Start ``lan-o3dp studio`` as a separate process on free loopback ports (for tools/fuzz_api.py
and tools/load_studio.py): the real command, with its own token and a throwaway data folder."""

from __future__ import annotations

import json
import os
import secrets
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HOST = "127.0.0.1"  # the tools only ever talk to loopback


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def get_json(url: str, timeout: float = 5.0) -> dict:
    with urllib.request.urlopen(url, timeout=timeout) as r:  # noqa: S310 (loopback only)
        return json.loads(r.read())


class StudioProcess:
    """``lan-o3dp studio --task TASK`` in a child process; a context manager that stops it.

    Args:
        task: the task the studio opens on.
        log: file the studio's stdout and stderr go to.
        ready_timeout: seconds to wait for ``/api/health`` to say ``ready``.
        extra_args: more ``lan-o3dp studio`` flags (``("--side-processes", "off")``).
    """

    def __init__(self, task: str = "pour", *, log: Path | None = None, ready_timeout: float = 240.0,
                 extra_args: tuple[str, ...] = ()) -> None:
        self.task, self.ready_timeout, self.extra_args = task, ready_timeout, tuple(extra_args)
        self.token = secrets.token_urlsafe(24)
        self.api_port, self.port = free_port(), free_port()
        self._data = tempfile.TemporaryDirectory(prefix="lan-o3dp-tool-")
        self.log_path = log or Path(self._data.name) / "studio.log"
        self.proc: subprocess.Popen | None = None
        self.viser_port: int | None = None

    @property
    def api(self) -> str:
        return f"http://{HOST}:{self.api_port}"

    def __enter__(self) -> "StudioProcess":
        env = {**os.environ, "LAN_O3DP_TOKEN": self.token, "PYTHONPATH": os.pathsep.join(
            [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "studio", "studio", "--task", self.task, "--host", HOST,
             "--port", str(self.port), "--api-port", str(self.api_port), "--data", self._data.name, *self.extra_args],
            cwd=self._data.name, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        try:
            self._wait_ready()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.ready_timeout
        health: dict = {}
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the studio exited with {self.proc.returncode}; log:\n{self.log_tail()}")
            try:
                health = get_json(f"{self.api}/api/health", timeout=2.0)
            except (urllib.error.URLError, OSError, ValueError):
                time.sleep(0.3)
                continue
            self.viser_port = int(health["viser_port"])
            if health.get("ready", True):
                return
            time.sleep(0.3)
        raise RuntimeError(f"the studio was not ready within {self.ready_timeout:g} s (last health: {health}); "
                           f"log:\n{self.log_tail()}")

    def log_tail(self, n: int = 4000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._log.close()
        self._data.cleanup()
