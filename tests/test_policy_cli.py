"""`lan-o3dp bench policy|guidance`: the real command line, tiny budget, in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def lan(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studio", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def test_bench_policy_json_has_every_row_for_torch() -> None:
    out = lan("bench", "policy", "--json", "--preset", "micro", "--repeats", "1", "--threads", "1",
              "--backends", "torch", "--schedulers", "ddim")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["threads"] == 1 and doc["model"]["params"] > 0 and doc["model"]["gflop_per_forward"] > 0
    rows = {(r["scheduler"], r["steps"], r["mode"], r.get("grad"), r["batch"], r.get("cost", "ee"), r.get("c_ob", "once"))
            for r in doc["results"]}
    for sched, steps in (("ddim", 16),):
        assert {(sched, steps, "none", None, 1, "ee", "once"), (sched, steps, "noisy", None, 1, "ee", "once"),
                (sched, steps, "clean", "exact", 1, "ee", "once"), (sched, steps, "clean", "cheap", 1, "ee", "once"),
                (sched, steps, "clean", "cheap", 2, "ee", "once"), (sched, steps, "clean", "cheap", 2, "ee", "per_waypoint"),
                (sched, steps, "clean", "exact", 1, "ee", "per_waypoint"), (sched, steps, "clean", "cheap", 2, "carried", "once"),
                (sched, steps, "clean", "exact", 1, "carried", "per_waypoint")} <= rows
    assert all(r["ms_p90"] >= r["ms_p50"] > 0 for r in doc["results"])


def test_bench_policy_times_onnx_with_and_without_spinning() -> None:
    out = lan("bench", "policy", "--json", "--preset", "micro", "--repeats", "1", "--threads", "1",
              "--backends", "onnx", "--schedulers", "ddim", "--onnx-spinning", "off,on")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)["results"]
    assert {r["backend"] for r in rows} == {"onnx"}
    off = [r for r in rows if r["spinning"] is False]
    on = [r for r in rows if r["spinning"] is True]
    assert len(off) == len(on) > 0 and len(off) + len(on) == len(rows)


def test_bench_errors_are_json_with_exit_2(tmp_path: Path, capsys, monkeypatch) -> None:
    from tests._cli import run_here

    out = run_here(capsys, monkeypatch, "bench", "policy", "--json", "--preset", "huge")
    assert out.returncode == 2 and "presets are" in json.loads(out.stdout)["error"]
    out = run_here(capsys, monkeypatch, "bench", "policy", "--json", "--onnx-spinning", "sometimes")
    assert out.returncode == 2 and "off, on, or both" in json.loads(out.stdout)["error"]
    out = lan("bench", "guidance", "--json", "--checkpoint", str(tmp_path / "missing"))  # the entry point itself
    assert out.returncode == 2 and "does not exist" in json.loads(out.stdout)["error"]


def test_the_cli_offers_every_backend_the_policy_has() -> None:
    from policy import BACKENDS
    from studio.cli import BACKEND_CHOICES

    assert BACKEND_CHOICES == ("auto", *BACKENDS)
