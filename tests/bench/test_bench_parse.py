"""Benchmark (``make bench``): instruction parsing time with the offline embedding model.

Runs ``lan-o3dp bench parse --json`` over the parser's regression cases in a subprocess and
prints the timings; it asserts the document's shape only (noisy machines).
"""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_parse() -> None:
    out = subprocess.run([sys.executable, "-m", "studio", "bench", "parse", "--json"], capture_output=True, text=True,
                         check=True)
    doc = json.loads(out.stdout)
    print(f"\n{doc['parses']} parses: median {doc['median_ms']} ms, p90 {doc['p90_ms']} ms, max {doc['max_ms']} ms; "
          f"model load {doc['cold_load_s']} s")
    assert doc["parses"] > 0 and 0 < doc["median_ms"] <= doc["p90_ms"] <= doc["max_ms"]
