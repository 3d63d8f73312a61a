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
