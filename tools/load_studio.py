"""Load the studio as a talk would, and worse (`make load`).

    python tools/load_studio.py [--seconds 180] [--viewers 10] [--flooders 4] [--json OUT.json]

Starts ``lan-o3dp studio`` on free loopback ports, then for ``--seconds``:

- ``--viewers`` viser clients on its WebSocket, each reading every message it is sent;
- one controller over the REST API with the token: starts the rollouts, changes rho every 3 s,
  resets (and starts again) every 30 s;
- ``--flooders`` clients without the token, each sending GET /api/rollouts/state back to back;
- a probe of GET /api/health twice a second, in a process of its own (so the load's clients do
  not delay its clock).

Reports the probe's p50/p95/max and the studio process's resident memory growth, against the
targets p95 <= 100 ms and growth <= 50 MB; exits 1 when a target is missed. Loopback only; every
loop stops at the deadline and after a bounded number of iterations.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import platform
import signal
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _studio import HOST, StudioProcess  # noqa: E402

TARGET_P95_MS = 100.0
TARGET_GROWTH_MB = 50.0
MAX_REQUESTS_PER_FLOODER = 2_000_000  # a bound far above what a few minutes allow
# What a browser sends first: viser counts a client once it has a camera.
CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [2.0, 0.0, 1.0], "fov": 1.0,
          "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640, "look_at": [0.0, 0.0, 0.0],
          "up_direction": [0.0, 0.0, 1.0]}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=180.0, help="length of the load (default 180)")
    ap.add_argument("--viewers", type=int, default=10, help="viser clients reading every message (default 10)")
    ap.add_argument("--flooders", type=int, default=4, help="unauthenticated state readers (default 4)")
    ap.add_argument("--task", default="pour", help="the task the studio opens on (default pour)")
    ap.add_argument("--settle", type=float, default=10.0,
                    help="seconds of load before the memory baseline is taken (default 10)")
    ap.add_argument("--side-processes", choices=("auto", "on", "off"), default="auto",
                    help="the studio's --side-processes (default auto, as `lan-o3dp studio` starts)")
    ap.add_argument("--json", default=None, help="write the result document here")
    args = ap.parse_args(argv)
    for name in ("seconds", "settle"):
        if not getattr(args, name) >= 0 or (name == "seconds" and getattr(args, name) <= 0):
            ap.error(f"--{name} must be positive, got {getattr(args, name)}")
    if args.settle >= args.seconds:
        ap.error(f"--settle ({args.settle:g}) must be shorter than --seconds ({args.seconds:g})")
    for name in ("viewers", "flooders"):
        if not 0 <= getattr(args, name) <= 100:
            ap.error(f"--{name} must be in 0..100, got {getattr(args, name)}")
    return args


def percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))]


# ----- the probe (its own process) -----
def probe(url: str, seconds: float, out: Any) -> None:
    """GET ``url`` every 0.5 s for ``seconds``; sends back ``[(t, ms or None, status)]``."""
    import httpx

    samples: list[tuple[float, float | None, int]] = []
    t_end = time.monotonic() + seconds
    with httpx.Client(timeout=5.0) as client:
        for _ in range(int(seconds * 2) + 2):
            t0 = time.monotonic()
            if t0 >= t_end:
                break
            try:
                r = client.get(url)
                samples.append((t0, 1000 * (time.monotonic() - t0), r.status_code))
            except httpx.HTTPError:
                samples.append((t0, None, 0))
            time.sleep(max(0.0, 0.5 - (time.monotonic() - t0)))
    out.send(samples)
    out.close()


# ----- viewers -----
async def _viewer(port: int, deadline: float, counts: dict[str, int]) -> None:
    import msgspec
    import viser
    import websockets

    async with websockets.connect(f"ws://{HOST}:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                  max_size=None, open_timeout=30) as ws:
        await ws.send(msgspec.msgpack.encode(CAMERA))
        while time.monotonic() < deadline:
            try:
                message = await asyncio.wait_for(ws.recv(), timeout=max(0.05, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                break
            counts["messages"] += 1
            counts["bytes"] += len(message)


async def _viewers(port: int, n: int, deadline: float) -> list[dict[str, Any]]:
    counts = [{"messages": 0, "bytes": 0} for _ in range(n)]
    results = await asyncio.gather(*(_viewer(port, deadline, c) for c in counts), return_exceptions=True)
    return [{**c, "error": None if not isinstance(r, BaseException) else f"{type(r).__name__}: {r}"}
            for c, r in zip(counts, results)]


# ----- REST clients (threads) -----
def flooder(api: str, deadline: float, out: dict[str, Any]) -> None:
    import httpx

    codes: dict[str, int] = {}
    with httpx.Client(timeout=10.0) as client:
        for _ in range(MAX_REQUESTS_PER_FLOODER):
            if time.monotonic() >= deadline:
                break
            try:
                code = str(client.get(f"{api}/api/rollouts/state").status_code)
            except httpx.HTTPError as exc:
                code = type(exc).__name__
            codes[code] = codes.get(code, 0) + 1
    out.update(codes)


def controller(api: str, token: str, deadline: float, out: dict[str, Any]) -> None:
    """Start the rollouts, a new rho every 3 s, a reset (and start) every 30 s."""
    import httpx

    auth = {"Authorization": f"Bearer {token}"}
    rhos = (0.01, 0.03, 0.05, 0.02)
    calls: list[tuple[str, int, float]] = []

    def call(client: Any, method: str, path: str, body: dict) -> None:
        t0 = time.monotonic()
        try:
            code = client.request(method, f"{api}{path}", json=body, headers=auth).status_code
        except httpx.HTTPError:
            code = 0
        calls.append((f"{method} {path} {body.get('action', '')}".strip(), code, 1000 * (time.monotonic() - t0)))

    with httpx.Client(timeout=30.0) as client:
        call(client, "POST", "/api/rollouts", {"action": "start"})
        t_start, i = time.monotonic(), 0
        next_rho, next_reset = t_start + 3.0, t_start + 30.0
        for _ in range(100_000):
            now = time.monotonic()
            if now >= deadline:
                break
            if now >= next_reset:
                call(client, "POST", "/api/rollouts", {"action": "reset"})
                call(client, "POST", "/api/rollouts", {"action": "start"})
                next_reset += 30.0
            if now >= next_rho:
                i += 1
                call(client, "PUT", "/api/guidance", {"rho": rhos[i % len(rhos)]})
                next_rho += 3.0
            time.sleep(max(0.0, min(next_rho, next_reset, deadline) - time.monotonic()))
    by_kind: dict[str, dict[str, Any]] = {}
    for kind, code, ms in calls:
        row = by_kind.setdefault(kind, {"calls": 0, "statuses": {}, "max_ms": 0.0})
        row["calls"] += 1
        row["statuses"][str(code)] = row["statuses"].get(str(code), 0) + 1
        row["max_ms"] = round(max(row["max_ms"], ms), 1)
    out.update(by_kind)


def _own_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def rss_mb(pid: int) -> float:
    """Resident MB of the studio process and its children (a side's simulation process)."""
    children: list[int] = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/children") as f:
                children += [int(c) for c in f.read().split()]
        except OSError:  # a thread that ended meanwhile
            pass
    total = _own_rss_mb(pid)
    for child in children:
        try:
            total += _own_rss_mb(child)
        except (OSError, RuntimeError):  # exited meanwhile
            pass
    return total


def run(args: argparse.Namespace) -> dict[str, Any]:
    with StudioProcess(args.task, extra_args=("--side-processes", args.side_processes)) as studio:
        pid = studio.proc.pid
        rss_start = rss_mb(pid)
        t0 = time.monotonic()
        deadline = t0 + args.seconds
        receiver, sender = mp.get_context("spawn").Pipe(duplex=False)
        prober = mp.get_context("spawn").Process(target=probe, args=(f"{studio.api}/api/health", args.seconds, sender))
        prober.start()
        control: dict[str, Any] = {}
        floods = [dict() for _ in range(args.flooders)]
        threads = [threading.Thread(target=controller, args=(studio.api, studio.token, deadline, control), daemon=True)]
        threads += [threading.Thread(target=flooder, args=(studio.api, deadline, f), daemon=True) for f in floods]
        rss: list[tuple[float, float]] = []

        def sample_rss() -> None:
            for _ in range(int(args.seconds) + 2):
                if time.monotonic() >= deadline:
                    break
                rss.append((round(time.monotonic() - t0, 1), round(rss_mb(pid), 1)))
                time.sleep(1.0)

        threads.append(threading.Thread(target=sample_rss, daemon=True))
        for t in threads:
            t.start()
        viewers = asyncio.run(_viewers(studio.viser_port, args.viewers, deadline))
        for t in threads:
            t.join(timeout=max(5.0, deadline - time.monotonic() + 30))
        samples = receiver.recv() if receiver.poll(30) else []
        prober.join(10)
        rss_end = rss_mb(pid)
        alive = studio.proc.poll() is None
        try:
            from _studio import get_json

            final = get_json(f"{studio.api}/api/rollouts/state")
        except Exception as exc:  # reported, not raised: the figures above still count
            final = {"error": f"{type(exc).__name__}: {exc}"}
    ms = [m for _, m, code in samples if m is not None and code == 200]
    failed = [s for s in samples if s[1] is None or s[2] != 200]
    base = next((mb for t, mb in rss if t >= args.settle), rss[0][1] if rss else rss_start)
    p95 = percentile(ms, 95)
    growth = round(rss_end - base, 1)
    return {
        "command": " ".join(["tools/load_studio.py", *sys.argv[1:]]),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs", "task": args.task,
        "side_processes": args.side_processes,
        "seconds": args.seconds, "viewers": args.viewers, "flooders": args.flooders,
        "health": {"probes": len(samples), "failed": len(failed), "p50_ms": _r(percentile(ms, 50)),
                   "p95_ms": _r(p95), "max_ms": _r(max(ms) if ms else None), "target_p95_ms": TARGET_P95_MS},
        "rss_mb": {"at_start": round(rss_start, 1), "baseline_after_settle": base, "end": round(rss_end, 1),
                   "max": max((mb for _, mb in rss), default=None), "growth": growth,
                   "target_growth": TARGET_GROWTH_MB, "settle_s": args.settle, "samples": rss},
        "viewers_read": viewers, "flood_statuses": floods, "controller": control,
        "studio_alive": alive, "final_state": {k: final.get(k) for k in ("seed", "control_step", "inferences", "error")
                                               if k in final},
        "malloc_arena_max": os.environ.get("MALLOC_ARENA_MAX"),
        "meets_targets": bool(alive and not failed and p95 is not None and p95 <= TARGET_P95_MS
                              and growth <= TARGET_GROWTH_MB),
    }


def _r(x: float | None) -> float | None:
    return None if x is None else round(x, 1)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # so the studio child is stopped too
    result = run(args)
    h, m = result["health"], result["rss_mb"]
    flood = sum(sum(v for k, v in f.items()) for f in result["flood_statuses"])
    print(f"/api/health p50 {h['p50_ms']} ms, p95 {h['p95_ms']} ms (target <= {TARGET_P95_MS:g}), max {h['max_ms']} ms, "
          f"{h['failed']} of {h['probes']} probes failed; RSS {m['baseline_after_settle']} -> {m['end']} MB, growth "
          f"{m['growth']} MB (target <= {TARGET_GROWTH_MB:g}); {flood} flood reads; viewers read "
          f"{sum(v['messages'] for v in result['viewers_read'])} messages; "
          f"{'MEETS' if result['meets_targets'] else 'MISSES'} the targets", flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0 if result["meets_targets"] else 1


if __name__ == "__main__":
    sys.exit(main())
