"""Benchmark (``make bench``): the workcell's control rate and expert success table.

Runs ``lan-o3dp bench sim --json`` in a subprocess and prints the table; it asserts the
document's shape only, the figures are reported, not gated (noisy machines).
"""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_sim() -> None:
    out = subprocess.run([sys.executable, "-m", "studio", "bench", "sim", "--json"], capture_output=True, text=True, check=True)
    doc = json.loads(out.stdout)
    print("\ncontrol steps per second (env.step only):")
    for row in doc["control_steps_per_s"]:
        print(f"  {row['task']:<16} no render {row['no_render']:7.1f}   120x120 render {row['with_render']:6.1f}")
    print(f"  median: {doc['median_steps_per_s']}")
    print("scripted expert over 50 seeds:")
    for row in doc["expert"]:
        print(f"  {row['task']:<16} expert {row['expert_success']:5.0%}   random walk {row['random_success']:4.0%}   failed seeds {row['failed_seeds']}")
    assert {r["task"] for r in doc["expert"]} == {r["task"] for r in doc["control_steps_per_s"]}
