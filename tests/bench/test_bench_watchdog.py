"""Benchmark (``make bench``): how far and how long the arm keeps going after the last twist.

A real TeleopController loop (10 Hz, real clock) behind the real ``/ws/teleop`` route on
loopback uvicorn, with the studio process's GIL switch interval; a client in its own process
(as a browser is) streams the full-speed twist for 1.5 s, at 60 messages/s and then as a 1,000
messages/s flood, and stops. Every control tick's commanded target is recorded. Reported
per run: the time from the last message the client sent to the target's last move, and the
distance the target moved beyond where the stream had taken it when that message left (the coast). Targets: at most 200 ms and 3 cm at
the 0.25 m/s speed limit. Figures are printed and written to docs/results/bench_watchdog.json
when ``LAN_O3DP_BENCH_WRITE=1``; only the document's shape is asserted (noisy machines).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import statistics
import threading
import time
from pathlib import Path

import numpy as np

from studio.teleop.controller import TeleopController
from tests._teleop_server import TOKEN, serve

RUNS = 5
STREAM_S = 1.5


def _stream(address: str, rate_hz: float, reply) -> None:
    """The client (its own process): reset, stream for STREAM_S, stop; sends back when the
    last message left (``time.monotonic`` is one clock for every process on the machine)."""
    from websockets.sync.client import connect

    message = json.dumps({"type": "twist", "linear": [1.0, 0.0, 0.0], "angular": [0.0, 0.0, 0.0]})
    with connect(f"ws://{address}/ws/teleop?token={TOKEN}", max_queue=None) as ws:
        ws.send(json.dumps({"type": "reset", "seed": 0}))
        time.sleep(0.5)
        end = time.monotonic() + STREAM_S
        period = 1.0 / rate_hz
        next_t = time.monotonic()
        while time.monotonic() < end:
            ws.send(message)
            next_t += period
            wait = next_t - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        reply.send(time.monotonic())
        time.sleep(1.0)


def _run(address: str, controller: TeleopController, rate_hz: float) -> dict:
    ticks: list[tuple[float, np.ndarray]] = []
    lock = threading.Lock()

    def listener(state: dict) -> None:
        with lock:
            ticks.append((time.monotonic(), np.asarray(state["ee_target"], float)))

    controller.add_listener(listener, owner="bench-watchdog")
    ctx = multiprocessing.get_context("spawn")
    ours, theirs = ctx.Pipe()
    client = ctx.Process(target=_stream, args=(address, rate_hz, theirs))
    client.start()
    try:
        if not ours.poll(60):
            raise RuntimeError("the streaming client did not finish")
        last_sent = ours.recv()
    finally:
        client.join(timeout=10)
    controller.remove_listeners("bench-watchdog")
    with lock:
        after = [(t, p) for t, p in ticks if t >= last_sent]
        before = [(t, p) for t, p in ticks if t < last_sent]
    t_before, start = before[-1] if before else after[0]
    moved = [t for (t, p), (_, q) in zip(after[1:], after[:-1]) if np.linalg.norm(p - q) > 1e-6]
    if after and np.linalg.norm(after[0][1] - start) > 1e-6:
        moved.insert(0, after[0][0])
    last_move = max(moved) if moved else last_sent
    # the coast: what the target moved beyond where the stream had taken it when the last message
    # left (the tick before it, plus the speed limit times the time from that tick to the message)
    speed = controller.limits.max_linear
    coast = max(0.0, float(np.linalg.norm(after[-1][1] - start)) - speed * (last_sent - t_before)) if after else 0.0
    return {"rate_hz": rate_hz, "stop_after_last_message_ms": round(1000 * (last_move - last_sent), 1),
            "coast_m": round(coast, 4)}


def test_bench_watchdog(tmp_path: Path) -> None:
    from studio.web.app import GIL_SWITCH_INTERVAL_S

    previous = sys.getswitchinterval()
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    controller = TeleopController("reach_target", store_path=tmp_path / "{task}.zarr", durable=False).start()
    try:
        with serve(controller) as address:
            rows = [_run(address, controller, rate) for rate in (60.0, 1000.0) for _ in range(RUNS)]
    finally:
        controller.close()
        sys.setswitchinterval(previous)
    limits = controller.limits
    doc = {"speed_limit_m_s": limits.max_linear, "watchdog_s": limits.watchdog_s, "ramp_s": limits.ramp_s,
           "client": "own process", "switch_interval_s": GIL_SWITCH_INTERVAL_S, "runs": rows, "summary": {}}
    for rate in (60.0, 1000.0):
        these = [r for r in rows if r["rate_hz"] == rate]
        doc["summary"][f"{rate:g}_msg_s"] = {
            "stop_ms_median": statistics.median(r["stop_after_last_message_ms"] for r in these),
            "stop_ms_max": max(r["stop_after_last_message_ms"] for r in these),
            "coast_m_max": max(r["coast_m"] for r in these)}
    print("\nwatchdog after the last twist (targets: stop <= 200 ms, coast <= 3 cm at the speed limit):")
    for key, s in doc["summary"].items():
        print(f"  {key:>12}: stop median {s['stop_ms_median']:.0f} ms, max {s['stop_ms_max']:.0f} ms; coast max {100 * s['coast_m_max']:.1f} cm")
    if os.environ.get("LAN_O3DP_BENCH_WRITE") == "1":
        out = Path(__file__).resolve().parents[2] / "docs" / "results" / "bench_watchdog.json"
        out.write_text(json.dumps(doc, indent=1) + "\n")
    assert len(rows) == 2 * RUNS and all("coast_m" in r for r in rows)
