"""Benchmarks of the policy (`make bench`): run the real CLI, print the tables, check the targets.

Targets (issue 3, this CPU, default preset): unguided DDIM-16 <= 40 ms; clean+cheap <= 1.25x
unguided on the same backend; clean+exact <= 2.5x unguided torch. Guidance (controlled
problem): clean clears >= 90% and none <= 20%; without the last step clean >= 60% with
noisy >= 40 points below it. The targets are reported, not asserted: a miss is a measured
fact for the report, not a broken build.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str) -> dict:
    out = subprocess.run([sys.executable, "-m", "studio", "bench", *args, "--json"], cwd=ROOT,
                         capture_output=True, text=True, timeout=1800)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


def test_bench_policy_latency() -> None:
    doc = _run("policy", "--threads", "2")
    print(json.dumps(doc, indent=1))
    rows = doc["results"]
    assert {r["backend"] for r in rows} >= {"torch", "onnx"}
    pick = {(r["backend"], r["scheduler"], r["mode"], r.get("grad"), r["batch"]): r["ms_p50"] for r in rows
            if r.get("cost", "ee") == "ee" and r.get("c_ob", "once") == "once"}  # the paper's cost and C_ob
    for backend in sorted({r["backend"] for r in rows}):
        none = pick[(backend, "ddim", "none", None, 1)]
        cheap = pick[(backend, "ddim", "clean", "cheap", 1)]
        print(f"{backend}: DDIM-16 unguided {none:.1f} ms (target <= 40: {none <= 40}); "
              f"clean/cheap {cheap / none:.2f}x (target <= 1.25: {cheap / none <= 1.25})")
    exact = pick[("torch", "ddim", "clean", "exact", 1)] / pick[("torch", "ddim", "none", None, 1)]
    print(f"torch clean/exact {exact:.2f}x unguided (target <= 2.5: {exact <= 2.5})")


def test_bench_guidance_table() -> None:
    doc = _run("guidance")
    print(json.dumps(doc, indent=1))
    rows = doc["results"]
    assert len(rows) == 14 and all(0 <= r["clear_rate"] <= 1 for r in rows)
