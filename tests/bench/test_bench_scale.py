"""Benchmark (``make bench``): one small calibration grid on the local pool and on Ray.

`eval calibrate` of the shipped pour policy, one obstacle (bottle, blocked-path scenes), modes
noisy and clean at two rhos (four members of one batched loop), four calibration scenes, each
episode capped at MAX_STEPS control steps, run with ``--workers 1``, ``--workers 2`` (local
pool) and ``--engine ray --workers 2``. The scores must be identical; the wall seconds of each
command and the speed-ups over ``--workers 1`` are reported. Then one unguided pour episode
(same cap) in this process, with the closed loop's own timers: seconds in the policy
(inference), in physics and in rendering/observation. Printed, and written to
docs/results/bench_scale.json when ``LAN_O3DP_BENCH_WRITE=1``; only the scores' equality and the
document's shape are asserted (the machine may be shared).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MAX_STEPS = 30
GRID = ["calibrate", "--task", "pour", "--obstacles", "bottle", "--modes", "noisy,clean", "--rhos", "0.01,0.1",
        "--episodes", "4", "--max-steps", str(MAX_STEPS), "--json"]
RUNS = {"local_workers_1": ["--workers", "1"], "local_workers_2": ["--workers", "2"],
        "ray_workers_2": ["--engine", "ray", "--workers", "2"]}


def _timed(extra: list[str]) -> tuple[float, dict]:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "studio", "eval", *GRID, *extra], capture_output=True, text=True,
                         timeout=900, cwd=ROOT)
    seconds = time.perf_counter() - t0
    assert out.returncode == 0, out.stderr[-2000:]
    return seconds, json.loads(out.stdout)


def _unguided_episode() -> dict:
    """One pour episode, mode none, on the first calibration scene: where its seconds go."""
    from studio.evaluation import EvalSpec, SceneRunner, blocked_spec, default_checkpoint

    ckpt = str(default_checkpoint("pour"))
    spec, seeds, _ = blocked_spec(EvalSpec(task="pour", checkpoint=ckpt, max_steps=MAX_STEPS), "bottle", 500, 1)
    runner = SceneRunner(spec)
    try:
        t0 = time.perf_counter()
        (record,) = runner.run(spec, seeds[0])
        wall = time.perf_counter() - t0
        s = runner.loop.seconds
    finally:
        runner.close()
    return {"seed": seeds[0], "steps": record["steps"], "inferences": runner.loop.n_inferences,
            "wall_s": round(wall, 2), "policy_s": round(s["inference"], 2), "physics_s": round(s["physics"], 2),
            "render_observe_s": round(s["observe"], 2),
            "other_s": round(wall - s["inference"] - s["physics"] - s["observe"], 2),
            "per_step_ms": {"policy": round(1000 * s["inference"] / max(record["steps"], 1), 1),
                            "physics": round(1000 * s["physics"] / max(record["steps"], 1), 1),
                            "render_observe": round(1000 * s["observe"] / max(record["steps"], 1), 1)}}


def test_bench_scale() -> None:
    pytest.importorskip("ray")
    episode = _unguided_episode()
    print(f"\nunguided episode: {episode}", flush=True)
    rows, docs = {}, {}
    for name, extra in RUNS.items():
        seconds, doc = _timed(extra)
        rows[name] = {"seconds": round(seconds, 1), "command": " ".join(["lan-o3dp", "eval", *GRID, *extra])}
        docs[name] = doc
        print(f"{name}: {seconds:.1f} s, score {doc['score']}", flush=True)
    base = rows["local_workers_1"]["seconds"]
    for row in rows.values():
        row["speedup"] = round(base / row["seconds"], 2)
    scenes = sum(len(v) for v in docs["local_workers_1"]["seeds_per_obstacle"].values())
    doc = {"cpus": os.cpu_count(), "load_average_1m_at_end": round(os.getloadavg()[0], 2),
           "scenes": scenes, "members_per_scene": 4, "max_steps": MAX_STEPS, "runs": rows,
           "scores": docs["local_workers_1"]["score"], "unguided_episode": episode}
    print(f"\ncalibration grid, {scenes} scenes x 4 members, episodes capped at {MAX_STEPS} steps:")
    for name, row in rows.items():
        print(f"  {name:>16}: {row['seconds']:6.1f} s  speed-up {row['speedup']:.2f}x")
    print(f"  one unguided episode ({episode['steps']} steps): policy {episode['policy_s']} s, physics "
          f"{episode['physics_s']} s, render+observe {episode['render_observe_s']} s, wall {episode['wall_s']} s")
    if os.environ.get("LAN_O3DP_BENCH_WRITE") == "1":
        (ROOT / "docs" / "results" / "bench_scale.json").write_text(json.dumps(doc, indent=1) + "\n")
    for name in RUNS:  # the same scenes and noise: the same scores, whatever the engine
        assert docs[name]["score"] == docs["local_workers_1"]["score"], name
        assert docs[name]["rates"] == docs["local_workers_1"]["rates"], name
    assert set(episode) >= {"policy_s", "physics_s", "render_observe_s"}
