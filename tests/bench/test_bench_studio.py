"""Benchmark of the studio (`make bench`): scene updates received per second by a headless Chromium page.

Runs the real CLI (``lan-o3dp bench studio --json``): a studio with the default policy, two
side-by-side rollouts and the denoising animation running, counted in the page (viser's
websocket worker's message batches that carry scene messages), with the policy's inferences
in the same window. Target (issue 6): >= 20 updates/s on this machine. Reported, not
asserted: a miss is a measured fact for the report, not a broken build.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_bench_studio_page_updates() -> None:
    out = subprocess.run([sys.executable, "-m", "studio", "bench", "studio", "--json", "--seconds", "20"], cwd=ROOT,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout)
    print(json.dumps(doc, indent=1))
    assert doc["seconds"] > 0 and doc["sides"] == 2
    assert doc["inferences"] >= 1, "no inference ran during the measurement: the rollouts were not running"
    print(f"scene updates in the page: {doc['page_updates_per_s']}/s, robot pose updates "
          f"{doc['page_robot_pose_updates_per_s']}/s (target >= 20: {doc['meets_target']})")


def test_bench_studio_side_processes() -> None:
    """The unguided side's simulation in its own process against both in the studio's process,
    with the page open and without, in one run (issue 22 item 3), each pair in the order off,
    on, on, off so that a drift in the machine's load falls on both alike; written to
    docs/results/bench_studio_side_processes.json when ``LAN_O3DP_BENCH_WRITE=1``."""
    import os
    import platform
    import statistics

    rows = []
    for page in (True, False):
        for processes in ("off", "on", "on", "off"):
            cmd = [sys.executable, "-m", "studio", "bench", "studio", "--json", "--seconds", "20",
                   "--side-processes", processes] + ([] if page else ["--no-page"])
            out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
            assert out.returncode == 0, out.stderr[-2000:]
            doc = json.loads(out.stdout)
            assert doc["side_processes"] is (processes == "on") and doc["page"] is page
            assert doc["inferences"] >= 1, "no inference ran during the measurement"
            rows.append({k: doc[k] for k in ("page", "side_processes", "control_steps_per_s_per_side", "real_time_factor",
                                             "page_updates_per_s", "inference_ms", "physics_ms_per_step",
                                             "render_ms_per_step", "policy", "backend")})
    summary = []
    for page in (True, False):
        rtf = {sp: statistics.median(r["real_time_factor"] for r in rows if r["page"] is page and r["side_processes"] is sp)
               for sp in (False, True)}
        summary.append({"page": page, "real_time_factor_off": rtf[False], "real_time_factor_on": rtf[True],
                        "ratio": round(rtf[True] / rtf[False], 3)})
        print(f"page {'open' if page else 'closed'}: real-time factor {rtf[False]} -> {rtf[True]} with the side in "
              f"its own process ({summary[-1]['ratio']:.2f}x, medians of two)")
    if os.environ.get("LAN_O3DP_BENCH_WRITE") == "1":
        doc = {"command": "lan-o3dp bench studio --json --seconds 20 --side-processes off|on [--no-page]",
               "order": "per page setting: off, on, on, off", "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
               "summary": summary, "rows": rows}
        (ROOT / "docs" / "results" / "bench_studio_side_processes.json").write_text(json.dumps(doc, indent=1) + "\n")


# (page, speed, backend): the loop at real time and as fast as possible, the backends at speed 0
CAPACITY_SETTINGS = ((False, "1", "auto"), (False, "0", "auto"), (False, "0", "onnx"), (False, "0", "openvino-loop"),
                     (False, "0", "openvino-loop-bf16"), (True, "1", "auto"), (True, "0", "auto"))


def test_bench_studio_capacity() -> None:
    """What the loop sustains (issue 22's real-time factor): the runner at real time (speed 1,
    the studio's default, where a step without an inference waits out its 100 ms) and as fast
    as possible (speed 0), with the page open and without, and each backend at speed 0 without
    the page, one run a setting; written to docs/results/bench_studio_capacity.json when
    ``LAN_O3DP_BENCH_WRITE=1``."""
    import os
    import platform

    rows = []
    for page, speed, backend in CAPACITY_SETTINGS:
        cmd = [sys.executable, "-m", "studio", "bench", "studio", "--json", "--seconds", "20", "--speed", speed,
               "--backend", backend] + ([] if page else ["--no-page"])
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
        assert out.returncode == 0, out.stderr[-2000:]
        doc = json.loads(out.stdout)
        assert doc["speed"] == float(speed) and doc["page"] is page
        assert doc["inferences"] >= 1, "no inference ran during the measurement"
        rows.append({"backend_asked": backend, **{k: doc[k] for k in (
            "page", "speed", "backend", "real_time_factor", "control_steps_per_s_per_side", "inference_ms",
            "physics_ms_per_step", "render_ms_per_step", "page_updates_per_s", "page_frames_drawn_per_s", "policy",
            "side_processes")}})
        print(f"page {'open' if page else 'none'}, speed {speed}, backend {backend} ({doc['backend']}): real-time "
              f"factor {doc['real_time_factor']}, inference {doc['inference_ms']} ms (target >= 1.5)")
    if os.environ.get("LAN_O3DP_BENCH_WRITE") == "1":
        doc = {"command": "lan-o3dp bench studio --json --seconds 20 --speed S --backend B [--no-page]",
               "order": "as in the rows, one run each", "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
               "rows": rows}
        (ROOT / "docs" / "results" / "bench_studio_capacity.json").write_text(json.dumps(doc, indent=1) + "\n")


def test_bench_studio_idle_cpu() -> None:
    """An idle studio (started, warm, no viewer connected, nothing running) uses under 5% of a
    core (issue 22), counting its side process; written to docs/results/bench_studio_idle.json
    when ``LAN_O3DP_BENCH_WRITE=1``. This process's own CPU time, so run it alone."""
    import os
    import platform
    import resource
    import time

    from studio.web.app import Studio, free_port

    def cpu_seconds(studio: Studio) -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        total = r.ru_utime + r.ru_stime
        for env in studio.state.loop.envs:
            proc = getattr(env, "_proc", None)  # a side in its own process (sim.remote.EnvProcess)
            if proc is not None:
                with open(f"/proc/{proc.pid}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        return total

    rows = []
    for processes in (False, True):
        studio = Studio("pour", port=free_port(), api_port=free_port(), quiet=True, side_processes=processes)
        try:
            studio.start_background()
            assert studio.ready.wait(120)
            time.sleep(5)
            c0, t0 = cpu_seconds(studio), time.perf_counter()
            time.sleep(20)
            c1, t1 = cpu_seconds(studio), time.perf_counter()
        finally:
            studio.close()
        rows.append({"side_processes": processes, "seconds": round(t1 - t0, 1),
                     "cpu_percent_of_a_core": round(100 * (c1 - c0) / (t1 - t0), 2)})
        print(f"idle studio, side processes {processes}: {rows[-1]['cpu_percent_of_a_core']}% of a core (target < 5%)")
    if os.environ.get("LAN_O3DP_BENCH_WRITE") == "1":
        doc = {"what": "an idle studio (teleop included, no viewer, not running), 20 s after warm-up",
               "machine": f"{platform.machine()}, {os.cpu_count()} CPUs", "target_percent": 5, "rows": rows}
        (ROOT / "docs" / "results" / "bench_studio_idle.json").write_text(json.dumps(doc, indent=1) + "\n")
