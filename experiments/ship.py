"""Copy a finished, calibrated run into the package as the task's shipped checkpoint.

    python experiments/ship.py pour runs/train/pour_cont

Writes studio/checkpoints/<task>/{model.safetensors,config.json} and keeps the run's
record (log.jsonl, loss.png, demos.json) under docs/results/train_<task>/.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(task: str, run: str) -> None:
    run_dir = ROOT / run
    meta = json.loads((run_dir / "checkpoint" / "config.json").read_text())
    if meta["task"] != task:
        sys.exit(f"{run} was trained on {meta['task']!r}, not {task!r}")
    if "guidance_calibration" not in meta:
        sys.exit(f"{run} is not calibrated: run `lan-o3dp eval calibrate --task {task} --checkpoint {run}/checkpoint --write`")
    dest = ROOT / "studio" / "checkpoints" / task
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("model.safetensors", "config.json"):
        shutil.copy2(run_dir / "checkpoint" / name, dest / name)
    record = ROOT / "docs" / "results" / f"train_{task}"
    record.mkdir(parents=True, exist_ok=True)
    for name in ("log.jsonl", "loss.png", "demos.json"):
        shutil.copy2(run_dir / name, record / name)
    size = sum(f.stat().st_size for f in dest.iterdir()) / 2**20
    print(f"{task}: {dest} ({size:.1f} MiB), record in {record}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
