"""Variants of the guidance as sides of one batch, on the blocked-path scenes (issue 19's ablations).

    python experiments/project_ablation.py --task pour --obstacle bottle --seed 40 --episodes 10 \\
        --variant none='{"mode": "none"}' --variant project='{"mode": "project"}' \\
        --variant margin3='{"mode": "project", "margin": 0.03}' --out docs/results/x.json

Every variant is one side of the same closed loop (studio.closed_loop.ClosedLoop), so all meet
the same scenes; each side keeps its own action queue and noise stream, so a variant runs as
it would alone. The document has the same shape as ``lan-o3dp eval avoidance --json`` with one
``results`` row per variant (``mode`` is the variant's name) and the placement record.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from studio.evaluation import EvalSpec, avoidance_report, blocked_spec, default_checkpoint, slide_clear_spec


def parse_variant(text: str) -> tuple[str, dict]:
    name, _, body = text.partition("=")
    if not name or not body:
        raise SystemExit(f"--variant takes NAME='{{json}}', got {text!r}")
    try:
        overrides = json.loads(body)
    except json.JSONDecodeError as exc:
        raise SystemExit(f"--variant {name}: not JSON ({exc})") from None
    if not isinstance(overrides, dict) or "mode" not in overrides:
        raise SystemExit(f"--variant {name}: give a JSON object with at least a mode, got {body!r}")
    return name, overrides


def run(task: str, obstacle: str, seed: int, episodes: int, variants: list[tuple[str, dict]], *,
        workers: int = 1, placement: str = "blocked") -> dict:
    """The avoidance document of ``variants`` (name, GuidanceParams overrides with a mode)."""
    modes = tuple(v.get("mode") for _, v in variants)
    guidance = tuple({k: x for k, x in v.items() if k != "mode"} for _, v in variants)
    spec = EvalSpec(task=task, checkpoint=str(default_checkpoint(task)), obstacle=obstacle,
                    modes=modes, guidance=guidance)
    t0 = time.perf_counter()
    if placement == "blocked":
        spec, seeds, record = blocked_spec(spec, obstacle, seed, episodes)
    elif placement == "slide_clear":
        spec, seeds, record = slide_clear_spec(spec, obstacle, seed, episodes)
    else:
        seeds, record = list(range(seed, seed + episodes)), None
    doc = avoidance_report(spec, seeds, workers=workers, placement=record)
    for (name, overrides), row in zip(variants, doc["results"]):
        row["variant"], row["mode"], row["overrides"] = name, name, overrides
    for recs in doc["per_episode"]:
        for (name, _), rec in zip(variants, recs):
            rec["mode"] = name
    doc["seconds"] = round(time.perf_counter() - t0, 1)
    doc["command"] = " ".join(["python", "experiments/project_ablation.py", *sys.argv[1:]])
    return doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--obstacle", required=True)
    ap.add_argument("--seed", type=int, default=40)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--placement", choices=["blocked", "slide", "slide_clear"], default="blocked")
    ap.add_argument("--variant", action="append", required=True, help="NAME='{\"mode\": ..., field: value}'")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    variants = [parse_variant(v) for v in args.variant]
    doc = run(args.task, args.obstacle, args.seed, args.episodes, variants, workers=args.workers,
              placement=args.placement)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc) + "\n")
    for row in doc["results"]:
        print(f"{row['mode']:<12} success {row['success']:.0%}  collision-free {row['collision_free']:.0%}  "
              f"both {row['success_and_collision_free']:.0%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
