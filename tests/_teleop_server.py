"""Test helper: a bare FastAPI app with the teleop WebSocket and web_assets, on loopback uvicorn."""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from pathlib import Path
from typing import Iterator

TOKEN = "test-token-5f2a"
WEB_ASSETS = Path(__file__).resolve().parents[1] / "web_assets"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serve(controller, *, static: bool = False) -> Iterator[str]:
    """Serve the routes (and web_assets under /) on 127.0.0.1; yields ``host:port``."""
    import uvicorn
    from fastapi import FastAPI
    from fastapi.staticfiles import StaticFiles

    from studio.teleop.ws import add_teleop_routes

    app = FastAPI()
    add_teleop_routes(app, controller, lambda token: token == TOKEN)
    if static:
        app.mount("/", StaticFiles(directory=WEB_ASSETS), name="assets")
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", access_log=False))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=5)


def wait_for(predicate, timeout: float = 10.0, what: str = "condition") -> None:
    """Poll ``predicate`` until true; fail naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)
