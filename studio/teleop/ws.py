"""The teleoperation WebSocket, `/ws/teleop?token=...`, mounted on the studio's FastAPI app.

The device page (``web_assets/device.html``) streams twists and buttons in the schema of
:mod:`studio.teleop.messages`; the server answers record and reset messages, sends an error
message for anything malformed (and changes nothing), and pushes a state message at
``state_hz`` (20 Hz by default, at least the 10 Hz the schema promises). A handshake
without a valid token is refused with HTTP 403 before the socket opens. When a socket
closes its driver's twist is zeroed at once (the watchdog would stop the arm 70 ms later
anyway).
"""

from __future__ import annotations

import asyncio
import itertools
from typing import TYPE_CHECKING, Any, Callable

from fastapi import FastAPI, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from studio.teleop.messages import ErrorMessage, GripperMessage, MessageError, TwistMessage, parse_client_message

if TYPE_CHECKING:
    from studio.teleop.controller import TeleopController

TELEOP_PATH = "/ws/teleop"
MAX_MESSAGE_BYTES = 16_384  # a twist is under 100 bytes; anything this large is not ours
_ids = itertools.count(1)


def _token_of(websocket: WebSocket) -> str:
    token = websocket.query_params.get("token")
    if token:
        return token
    auth = websocket.headers.get("authorization", "")
    return auth[7:].strip() if auth.lower().startswith("bearer ") else ""


async def _handle(controller: Any, text: str, source: str) -> dict | None:
    """Parse and apply one message: motion inline (latest wins, nothing queues behind the
    simulator during a flood), records and resets on a worker thread (they wait for a step)."""
    try:
        msg = parse_client_message(text)
    except MessageError as exc:
        return ErrorMessage(error=str(exc)).model_dump(mode="json")
    if isinstance(msg, (TwistMessage, GripperMessage)):
        return controller.apply(msg, source=source)
    return await run_in_threadpool(controller.apply, msg, source=source)


async def _refuse(websocket: WebSocket, why: str) -> None:
    try:
        await websocket.send_denial_response(JSONResponse({"error": why}, status_code=403))
    except RuntimeError:  # the server lacks the denial extension: a policy-violation close
        await websocket.close(code=1008, reason=why)


def add_teleop_routes(
    app: FastAPI,
    controller: "TeleopController",
    check_token: Callable[[str], bool],
    *,
    state_hz: float = 20.0,
) -> None:
    """Add the WebSocket ``/ws/teleop`` to ``app``.

    Args:
        app: the studio's FastAPI application.
        controller: the one teleop controller the socket drives.
        check_token: ``token -> bool``; the control token arrives as ``?token=`` (or as
            ``Authorization: Bearer``); a handshake without a valid one gets 403.
        state_hz: state messages per second sent to each client (at least 10).
    """
    if state_hz < 10:
        raise ValueError(f"state_hz must be at least 10 (the schema promises 10 Hz), got {state_hz=}")
    period = 1.0 / state_hz

    @app.websocket(TELEOP_PATH)
    async def teleop_socket(websocket: WebSocket) -> None:
        token = _token_of(websocket)
        if not token or not check_token(token):
            await _refuse(websocket, "teleoperation needs the control token: connect to /ws/teleop?token=TOKEN")
            return
        await websocket.accept()
        source = f"ws:{next(_ids)}"
        send_lock = asyncio.Lock()

        async def send(document: dict) -> None:
            async with send_lock:
                await websocket.send_json(document)

        async def stream_state() -> None:
            loop = asyncio.get_running_loop()
            next_t = loop.time()
            try:
                while True:
                    await send(controller.state_message())
                    next_t += period  # a fixed schedule: the send's own time does not slow the rate
                    now = loop.time()
                    if next_t < now - period:
                        next_t = now
                    await asyncio.sleep(max(0.0, next_t - now))
            except (WebSocketDisconnect, RuntimeError, OSError):
                pass  # the client went away; the receive loop ends too

        streamer = asyncio.create_task(stream_state())
        try:
            while True:
                event = await websocket.receive()
                if event["type"] == "websocket.disconnect":
                    break
                text = event.get("text")
                if text is None:
                    reply = ErrorMessage(error="messages are JSON text frames, got a binary frame").model_dump()
                elif len(text) > MAX_MESSAGE_BYTES:
                    reply = ErrorMessage(error=f"message of {len(text)} bytes; the limit is {MAX_MESSAGE_BYTES}").model_dump()
                else:
                    reply = await _handle(controller, text, source)
                if reply is not None:
                    await send(reply)
        except (WebSocketDisconnect, RuntimeError):
            pass  # the client went away mid-send
        finally:
            streamer.cancel()
            controller.twist((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), source=source)
