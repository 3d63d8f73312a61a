"""Run the evidence experiments (issue 8) as `lan-o3dp` commands, one JSON file each.

    python experiments/run.py pour            # every command of one group, skipping finished ones
    python experiments/run.py --list          # the groups and their commands

A group may train a run first (`train ...`, its summary to docs/results/train_<run>.json). Each
command writes its JSON document to docs/results/<name>.json (stderr to
runs/experiments/<name>.err); a finished file is never re-run, so an interrupted group
resumes where it stopped. The commands are the record: docs/results.md quotes them.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results"
LOGS = ROOT / "runs" / "experiments"
CLI = str(ROOT / ".venv" / "bin" / "lan-o3dp")

OBSTACLES = ("bottle", "box", "kettle", "phone", "laptop")  # the paper's five
EVAL_EPISODES = 20  # success: seeds 0..19 (evaluation); calibration uses 500+, demonstrations 1000+
GEN_EPISODES = 10  # per generalisation condition (seeds 0..9)
AVOID_EPISODES = 10  # per obstacle setting, seeds 0..9 (the paper ran 5 trials a setting)
RHO_GRID = "0.01,0.03,0.1,0.3"
# The run each task's evaluation uses (its checkpoint ships as studio/checkpoints/<task>/).
RUNS = {"pour": "runs/train/pour_cont", "brush": "runs/train/brush", "tape_to_drawer": "runs/train/tape_to_drawer",
        "bottle_upright": "runs/train/bottle_upright"}


def ckpt(task: str) -> str:
    return f"{RUNS[task]}/checkpoint"


def task_group(task: str, obstacles: tuple[str, ...], calib_episodes: int = 4) -> list[tuple[str, str]]:
    c = ckpt(task)
    cmds = [
        (f"{task}_success", f"eval success --task {task} --checkpoint {c} --episodes {EVAL_EPISODES} --json"),
        (f"{task}_calibrate", f"eval calibrate --task {task} --checkpoint {c} --obstacles {','.join(obstacles)} "
                              f"--episodes {calib_episodes} --rhos {RHO_GRID} --write --json"),
    ]
    if task == "pour":  # the safety distance: Q* = 0.20 m against the default 0.10 m, same seeds and grid
        cmds.append((f"{task}_calibrate_q020", f"eval calibrate --task {task} --checkpoint {c} --obstacles {','.join(obstacles)} "
                                               f"--episodes {calib_episodes} --rhos {RHO_GRID} --q-star 0.2 --json"))
    for o in obstacles:
        cmds.append((f"{task}_avoid_{o}", f"eval avoidance --task {task} --checkpoint {c} --obstacle {o} "
                                          f"--episodes {AVOID_EPISODES} --modes none,noisy,clean --json"))
    return cmds


def pour_extra() -> list[tuple[str, str]]:
    c = ckpt("pour")
    cmds = []
    # Guidance where it measurably acts (Q* = 0.20 m, rho from pour_calibrate_q020's collision-free
    # rates), with and without guidance on the final denoising step (the paper's ablation).
    q = "--q-star 0.2 --rho noisy=0.03,clean=0.03"
    for o in ("bottle", "kettle"):
        cmds.append((f"pour_q020_avoid_{o}", f"eval avoidance --task pour --checkpoint {c} --obstacle {o} "
                                            f"--episodes {AVOID_EPISODES} --modes none,noisy,clean {q} --json"))
        cmds.append((f"pour_q020_avoid_{o}_no_last_step", f"eval avoidance --task pour --checkpoint {c} --obstacle {o} "
                                                         f"--episodes {AVOID_EPISODES} --modes none,noisy,clean {q} --no-last-step --json"))
    for cam in ("front_left", "front_right"):
        cmds.append((f"pour_success_camera_{cam}", f"eval success --task pour --checkpoint {c} --camera {cam} --episodes {GEN_EPISODES} --json"))
    for pert in ("clutter", "similar", "instance"):
        cmds.append((f"pour_success_{pert}", f"eval success --task pour --checkpoint {c} --perturb {pert} --episodes {GEN_EPISODES} --json"))
    return cmds


TRAIN = "--lr 3e-4 --seed 0 --threads 2 --fp16 --no-progress --json"  # every run's shared flags
# Matched-budget variants of pour's object-centric run (runs/train/pour: 80 epochs, mlp_residual,
# epsilon): experiment 1's scene-cloud row, experiment 2's encoder and prediction rows.
POUR_VARIANTS = {"sample": "--prediction sample", "scene": "--obs scene", "dp3_mlp": "--encoder dp3_mlp",
                 "pointnet": "--encoder pointnet"}


def train_cmd(task: str, out: str, epochs: int, extra: str = "") -> str:
    return f"train --task {task} --demos runs/demos/{task}.zarr --out {out} --epochs {epochs} {extra} {TRAIN}".replace("  ", " ")


def matched_pour() -> list[tuple[str, str]]:
    cmds = [("pour80_success", f"eval success --task pour --checkpoint runs/train/pour/checkpoint --episodes {EVAL_EPISODES} --json")]
    for name, flags in POUR_VARIANTS.items():
        run = f"runs/train/pour_{name}"
        cmds.append((f"train_pour_{name}", train_cmd("pour", run, 80, flags)))
        cmds.append((f"pour_{name}_success", f"eval success --task pour --checkpoint {run}/checkpoint --episodes {EVAL_EPISODES} --json"))
    return cmds


GROUPS = {
    "pour": lambda: task_group("pour", OBSTACLES),
    "pour_extra": pour_extra,
    "brush": lambda: task_group("brush", ("bottle", "kettle")),
    "tape_to_drawer": lambda: task_group("tape_to_drawer", ("bottle", "kettle")),
    "matched_pour": matched_pour,
    "bottle_upright": lambda: [("train_bottle_upright", train_cmd("bottle_upright", RUNS["bottle_upright"], 80)),
                               ("bottle_upright_success", f"eval success --task bottle_upright --checkpoint {ckpt('bottle_upright')} "
                                                         f"--episodes {EVAL_EPISODES} --json")],
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("groups", nargs="*")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    if args.list:
        for g, make in GROUPS.items():
            print(f"[{g}]")
            for name, cmd in make():
                print(f"  {name}: lan-o3dp {cmd}")
        return 0
    OUT.mkdir(parents=True, exist_ok=True)
    LOGS.mkdir(parents=True, exist_ok=True)
    for g in args.groups:
        if g not in GROUPS:
            sys.exit(f"unknown group {g!r}; groups: {', '.join(GROUPS)}")
        for name, cmd in GROUPS[g]():
            target = OUT / f"{name}.json"
            if target.exists():
                continue
            full = [CLI, *shlex.split(cmd)] + (["--workers", str(args.workers)] if cmd.startswith("eval") else [])
            t0 = time.time()
            with (LOGS / f"{name}.err").open("w") as err:
                out = subprocess.run(full, cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
            if out.returncode != 0:
                print(f"{name}: exit {out.returncode} (see {LOGS / (name + '.err')})", flush=True)
                continue
            tmp = target.with_suffix(".tmp")
            tmp.write_text(out.stdout)
            tmp.replace(target)
            print(f"{name}: {time.time() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
