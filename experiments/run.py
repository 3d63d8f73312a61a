"""Run the evidence experiments (issue 8) as `lan-o3dp` commands, one JSON file each.

    python experiments/run.py pour            # every command of one group, skipping finished ones
    python experiments/run.py --list          # the groups and their commands

A group may train a run first (`train ...`, its summary to docs/results/train_<run>.json). Each
command writes its JSON document to docs/results/<name>.json (stderr to
runs/experiments/<name>.err); a finished file is never re-run, so an interrupted group
resumes where it stopped. Commands that use a calibration's rho join the group once that
calibration has run, within the same invocation. The commands are the record: docs/results.md quotes them.
"""

from __future__ import annotations

import argparse
import json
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
# Each task's obstacle set: pour meets all five, brush and tape_to_drawer the bottle and the kettle.
TASK_OBSTACLES = {"pour": OBSTACLES, "brush": ("bottle", "kettle"), "tape_to_drawer": ("bottle", "kettle")}
EVAL_EPISODES = 20  # success: seeds 0..19 (evaluation); calibration uses 500+, demonstrations 1000+
GEN_EPISODES = 10  # per generalisation condition (seeds 0..9)
AVOID_EPISODES = 10  # per obstacle setting, seeds 0..9 (the paper ran 5 trials a setting)
RHO_GRID = "0.01,0.03,0.1,0.3"
TRAIN = "--lr 3e-4 --seed 0 --threads 2 --fp16 --no-progress --json"  # every run's shared flags
# The shipped runs: sample prediction (80% on pour against epsilon's 20% at the same budget,
# docs/results.md experiment 2), the default U-Net and encoder. Epochs give each run about
# 2,500-2,800 optimiser steps (tape_to_drawer's demonstrations are twice as long).
EPOCHS = {"pour": 80, "brush": 80, "tape_to_drawer": 36, "bottle_upright": 80}
RUNS = {t: f"runs/train/{t}_sample" for t in EPOCHS}
# The first round (epsilon prediction; its documents are in docs/results/epsilon/):
# runs/train/pour_cont (80 + 60 epochs), runs/train/brush, runs/train/tape_to_drawer.


def ckpt(task: str) -> str:
    return f"{RUNS[task]}/checkpoint"


def train_cmd(task: str, out: str, epochs: int, extra: str = "") -> str:
    return " ".join(f"train --task {task} --demos runs/demos/{task}.zarr --out {out} --epochs {epochs} {extra} {TRAIN}".split())


def shipped_train(task: str) -> tuple[str, str]:
    return (f"train_{task}_sample", train_cmd(task, RUNS[task], EPOCHS[task], "--prediction sample"))


def task_group(task: str, obstacles: tuple[str, ...], calib_episodes: int = 4) -> list[tuple[str, str]]:
    c = ckpt(task)
    cmds = [
        shipped_train(task),
        (f"{task}_success", f"eval success --task {task} --checkpoint {c} --episodes {EVAL_EPISODES} --json"),
    ]
    if not obstacles:
        return cmds
    cmds.append((f"{task}_calibrate", f"eval calibrate --placement slide --task {task} --checkpoint {c} --obstacles {','.join(obstacles)} "
                                      f"--episodes {calib_episodes} --rhos {RHO_GRID} --write --json"))
    for o in obstacles:
        cmds.append((f"{task}_avoid_{o}", f"eval avoidance --placement slide --task {task} --checkpoint {c} --obstacle {o} "
                                          f"--episodes {AVOID_EPISODES} --modes none,noisy,clean --json"))
    return cmds


def pour_generalisation(run: str = "pour") -> list[tuple[str, str]]:
    """Experiment 3 for one of pour's policies: ``pour`` (shipped), ``pour_scene`` (the DP3
    baseline) or ``pour_rgb`` (the DP baseline)."""
    c = ckpt("pour") if run == "pour" else f"runs/train/{run}/checkpoint"
    cmds = [(f"{run}_success_camera_{cam}", f"eval success --task pour --checkpoint {c} --camera {cam} --episodes {GEN_EPISODES} --json")
            for cam in ("front_left", "front_right")]
    cmds += [(f"{run}_success_{pert}", f"eval success --task pour --checkpoint {c} --perturb {pert} --episodes {GEN_EPISODES} --json")
             for pert in ("clutter", "similar", "instance")]
    return cmds


def pour_q020() -> list[tuple[str, str]]:
    """Q* = 0.20 m (the carried bowl's reach: held by its rim, its far edge is 16 cm from the grasp
    point) on pour: its own rho calibration (not written into the checkpoint), then the five
    obstacles, and the bottle and the kettle without the final step's guidance."""
    c = ckpt("pour")
    cmds = [("pour_calibrate_q020", f"eval calibrate --placement slide --task pour --checkpoint {c} --obstacles {','.join(OBSTACLES)} "
                                    f"--episodes 4 --rhos {RHO_GRID} --q-star 0.2 --json")]
    calib = OUT / "pour_calibrate_q020.json"
    if calib.exists():  # the avoidance commands use the rho it found (so --list shows them only after it ran)
        rho = json.loads(calib.read_text())["rho"]
        q = f"--q-star 0.2 --rho noisy={rho['noisy']:g},clean={rho['clean']:g}"
        for o in OBSTACLES:
            for suffix, flag in (("", ""), ("_no_last_step", " --no-last-step")):
                if suffix and o not in ("bottle", "kettle"):  # the ablation: the two obstacles in the way
                    continue
                cmds.append((f"pour_q020_avoid_{o}{suffix}", f"eval avoidance --placement slide --task pour --checkpoint {c} --obstacle {o} "
                                                            f"--episodes {AVOID_EPISODES} --modes none,noisy,clean {q}{flag} --json"))
    return cmds


CARRIED = "--q-star 0.1 --cost carried"  # the held object's points in the cost, 10 cm clearance
VARIANT_GRID = "0.01,0.03,0.1,0.3,0.5"  # the cost variants: the end-effector grid and 0.5 past its top


def cost_variant(task: str, name: str, flags: str, grid: str) -> list[tuple[str, str]]:
    """A guidance variant (``flags``) on one task: its own rho calibration over ``grid`` on the
    calibration seeds (not written into the checkpoint), then the task's obstacles at the rho
    it found. Documents ``<task>_<name>_calibrate`` and ``<task>_<name>_avoid_<obstacle>``."""
    c, obstacles = ckpt(task), TASK_OBSTACLES[task]
    cmds = [(f"{task}_{name}_calibrate", f"eval calibrate --placement slide --task {task} --checkpoint {c} --obstacles {','.join(obstacles)} "
                                         f"--episodes 4 --rhos {grid} {flags} --json")]
    calib = OUT / f"{task}_{name}_calibrate.json"
    if calib.exists():  # the avoidance commands use the rho it found (so --list shows them only after it ran)
        rho = json.loads(calib.read_text())["rho"]
        both = f"{flags} --rho noisy={rho['noisy']:g},clean={rho['clean']:g}"
        cmds += [(f"{task}_{name}_avoid_{o}", f"eval avoidance --placement slide --task {task} --checkpoint {c} --obstacle {o} "
                                              f"--episodes {AVOID_EPISODES} --modes none,noisy,clean {both} --json")
                 for o in obstacles]
    return cmds


def carried(task: str) -> list[tuple[str, str]]:
    """The carried-object cost on one task, at its own calibrated rho."""
    return cost_variant(task, "carried", CARRIED, VARIANT_GRID)


# Each waypoint's own nearest obstacle point instead of one C_ob per inference (the paper's
# end-effector cost otherwise), over the carried cost's grid.
PER_WAYPOINT = "--q-star 0.1 --c-ob per_waypoint"


def per_waypoint(task: str) -> list[tuple[str, str]]:
    return cost_variant(task, "per_waypoint", PER_WAYPOINT, VARIANT_GRID)


def brush_more() -> list[tuple[str, str]]:
    """Brush, where the two costs differ most, on 20 more evaluation scenes (seeds 10-29): the
    end-effector cost at the checkpoint's calibrated rho, the carried cost at its own."""
    c = ckpt("brush")
    cmds = [(f"brush_avoid_{o}_s10", f"eval avoidance --placement slide --task brush --checkpoint {c} --obstacle {o} --seed 10 "
                                     f"--episodes 20 --modes none,clean --json") for o in TASK_OBSTACLES["brush"]]
    calib = OUT / "brush_carried_calibrate.json"
    if calib.exists():
        rho = json.loads(calib.read_text())["rho"]["clean"]
        cmds += [(f"brush_carried_avoid_{o}_s10", f"eval avoidance --placement slide --task brush --checkpoint {c} --obstacle {o} --seed 10 "
                                                  f"--episodes 20 --modes none,clean {CARRIED} --rho {rho:g} --json")
                 for o in TASK_OBSTACLES["brush"]]
    return cmds


def rho_wide() -> list[tuple[str, str]]:
    """The rho grid past 0.3 m for brush and tape_to_drawer, whose clean mode peaked at the first
    grid's edge: the same calibration seeds and obstacles, 0.3 repeated as the anchor (not written
    into the checkpoint)."""
    return [(f"{t}_calibrate_wide", f"eval calibrate --placement slide --task {t} --checkpoint {ckpt(t)} --obstacles {','.join(TASK_OBSTACLES[t])} "
                                    f"--episodes 4 --rhos 0.3,0.5,1 --json") for t in ("brush", "tape_to_drawer")]


Q_SWEEP = (0.05, 0.15, 0.2, 0.3)  # with each task's own calibration at 0.10 m, the Q* sweep's points


def q_sweep_names(task: str) -> list[tuple[float, str]]:
    """The Q* sweep's (Q*, document name) for ``task`` (pour's 0.20 m is pour_calibrate_q020's)."""
    return [(q, f"{task}_calibrate_q{round(q * 100):03d}") for q in Q_SWEEP if not (task == "pour" and q == 0.2)]


def q_sweep() -> list[tuple[str, str]]:
    """Collision-free rate against Q* (the paper's Figure 8 for Q*): each task's calibration
    command again, on the same seeds and obstacles, at one rho (the clean mode's calibrated
    rho of the task, read from its calibration at Q* = 0.10 m) and another Q*. Not written into
    the checkpoint. Pour's Q* = 0.20 m is pour_calibrate_q020, whose grid holds that rho."""
    cmds = []
    for t in ("pour", "brush", "tape_to_drawer"):
        calib = OUT / f"{t}_calibrate.json"
        if not calib.exists():
            continue  # the task group's calibration comes first (so --list shows these only after it ran)
        rho = json.loads(calib.read_text())["rho"]["clean"]
        for q, name in q_sweep_names(t):
            cmds.append((name, f"eval calibrate --placement slide --task {t} --checkpoint {ckpt(t)} --obstacles {','.join(TASK_OBSTACLES[t])} "
                         f"--episodes 4 --rhos {rho:g} --q-star {q:g} --json"))
    return cmds


def last_step() -> list[tuple[str, str]]:
    """The last-step ablation where guidance measurably acts at the calibrated rho (brush and
    tape_to_drawer, Q* = 0.10 m): the same commands as the task groups', with --no-last-step."""
    return [(f"{t}_avoid_{o}_no_last_step", f"eval avoidance --placement slide --task {t} --checkpoint {ckpt(t)} --obstacle {o} "
                                            f"--episodes {AVOID_EPISODES} --modes none,noisy,clean --no-last-step --json")
            for t in ("brush", "tape_to_drawer") for o in TASK_OBSTACLES[t]]


# Matched-budget variants of a task's shipped run (its epochs, MLP+residual, sample), one setting
# changed each: experiment 2's encoder rows (pour and brush) and experiment 1's scene-cloud row
# (every task: DP3's own encoder on DP3's scene cloud, 512 points drawn by farthest-point sampling
# from the stored 1,024, as DP3 does for its MetaWorld tasks).
ENCODER_VARIANTS = {"dp3_mlp": "--encoder dp3_mlp --prediction sample", "pointnet": "--encoder pointnet --prediction sample"}
SCENE = "--obs scene --encoder dp3_mlp --points 512 --prediction sample"
# The RGB (DP) baseline at diffusion_policy's simulation recipe: 84x84 images, random 76x76
# crops (the centre crop at inference), ResNet-18 with group norm. At the stored 120x120 a
# step costs 2.0 s here; at 84 an epoch of pour takes about 47 s, so a run is about an hour.
RGB = "--obs rgb --image-size 84 --prediction sample"
# Epsilon prediction at the same budget is the first round's run of the task (runs/train/<task>,
# 80 epochs; pour's before its continuation), evaluated again under the current rules.
EPSILON_RUNS = {"pour": ("pour80_success", "runs/train/pour"), "brush": ("brush_epsilon_success", "runs/train/brush")}


def variant(task: str, name: str, flags: str) -> list[tuple[str, str]]:
    run = f"runs/train/{task}_{name}"
    return [(f"train_{task}_{name}", train_cmd(task, run, EPOCHS[task], flags)),
            (f"{task}_{name}_success", f"eval success --task {task} --checkpoint {run}/checkpoint --episodes {EVAL_EPISODES} --json")]


def matched(task: str) -> list[tuple[str, str]]:
    name, run = EPSILON_RUNS[task]
    cmds = [(name, f"eval success --task {task} --checkpoint {run}/checkpoint --episodes {EVAL_EPISODES} --json")]
    for v, flags in ENCODER_VARIANTS.items():
        cmds += variant(task, v, flags)
    return cmds


def scene_baseline() -> list[tuple[str, str]]:
    return [c for t in ("pour", "brush", "bottle_upright", "tape_to_drawer") for c in variant(t, "scene", SCENE)]


def rgb_baseline() -> list[tuple[str, str]]:
    return [c for t in ("pour", "brush", "bottle_upright", "tape_to_drawer") for c in variant(t, "rgb", RGB)]


# Issue 18: blocked-path scenes (sim/blocked_path.py, the default placement) and demonstrations
# with a human's spread (sim/experts.py, the default style). Evaluation scenes are the first ten
# accepted from seed 40, calibration scenes the first accepted from seed 500 (BLOCKED_CALIBRATION).
BLOCKED_EVAL_SEED = 40
BLOCKED_SETTINGS = {"pour": ("bottle",), "brush": ("kettle",)}  # the two settings measured so far
# Two runs trained side by side, one thread each; 60 epochs (about 2,200 optimiser steps on
# pour's 40 episodes) where the shipped runs had 80, to fit the two in an hour here.
HUMAN_EPOCHS = {"pour": 60, "brush": 60, "tape_to_drawer": 60}
# Calibration obstacles and accepted scenes per obstacle from seed 500: the kettle fits no pour
# scene of seeds 500-511 under the rule (0 of 12), so pour calibrates on the bottle alone.
BLOCKED_CALIBRATION = {"pour": ("bottle", 4), "brush": ("bottle,kettle", 2)}
TRAIN_1 = TRAIN.replace("--threads 2", "--threads 1")


def blocked_scripted() -> list[tuple[str, str]]:
    """The shipped (scripted-demonstration) policies on the blocked-path scenes, at the rho
    calibrated on the slide scenes: the scenes' effect alone."""
    return [(f"{t}_blocked_scripted_avoid_{o}",
             f"eval avoidance --task {t} --checkpoint studio/checkpoints/{t} --obstacle {o} "
             f"--seed {BLOCKED_EVAL_SEED} --episodes {AVOID_EPISODES} --modes none,noisy,clean --json")
            for t, obstacles in BLOCKED_SETTINGS.items() for o in obstacles]


def human_training(task: str, tag: str = "") -> tuple[str, list[tuple[str, str]]]:
    """The human-style policy's checkpoint, and the commands that collect its 40 demonstrations,
    train it (section 8's recipe) and measure its success without an obstacle. ``tag`` marks a
    second run of the same recipe in the documents' names (``_retrain``)."""
    run, store = f"runs/train/{task}_human", f"runs/demos/{task}_human.zarr"
    c = f"{run}/checkpoint"
    return c, [
        (f"collect_{task}_human{tag}", f"demos collect --task {task} --episodes 40 --seed 1000 --out {store} "
                                       "--style human --no-progress --json"),
        (f"train_{task}_human{tag}", " ".join(f"train --task {task} --demos {store} --out {run} "
                                              f"--epochs {HUMAN_EPOCHS[task]} --prediction sample {TRAIN_1}".split())),
        (f"{task}_human{tag}_success", f"eval success --task {task} --checkpoint {c} --episodes {EVAL_EPISODES} --json"),
    ]


def blocked_human(task: str) -> list[tuple[str, str]]:
    """Collect with the human style, train, then success, probe, calibration and avoidance on the
    blocked-path scenes (the probe of the scripted policy beside it)."""
    c, cmds = human_training(task)
    cmds += [
        (f"{task}_probe", f"eval probe --task {task} --checkpoint studio/checkpoints/{task} --json"),
        (f"{task}_human_probe", f"eval probe --task {task} --checkpoint {c} --json"),
        (f"{task}_human_calibrate", f"eval calibrate --task {task} --checkpoint {c} --obstacles {BLOCKED_CALIBRATION[task][0]} "
                                    f"--episodes {BLOCKED_CALIBRATION[task][1]} --rhos {RHO_GRID} --write --json"),
    ]
    if (OUT / f"{task}_human_calibrate.json").exists():  # avoidance uses the calibrated rho
        cmds += [(f"{task}_human_blocked_avoid_{o}", f"eval avoidance --task {task} --checkpoint {c} --obstacle {o} "
                                                     f"--seed {BLOCKED_EVAL_SEED} --episodes {AVOID_EPISODES} "
                                                     "--modes none,noisy,clean --json")
                 for o in BLOCKED_SETTINGS[task]]
    # At the shipped brush policy's calibrated clean rho (0.3 m) as well: the same push on
    # both policies, where the blocked calibration's four scenes tied every rho.
    if task == "brush":
        cmds += [(f"brush_human_blocked_avoid_{o}_rho03", f"eval avoidance --task brush --checkpoint {c} --obstacle {o} "
                                                          f"--seed {BLOCKED_EVAL_SEED} --episodes {AVOID_EPISODES} "
                                                          "--modes none,clean --rho clean=0.3 --json")
                 for o in BLOCKED_SETTINGS[task]]
    return cmds


def ship_bottle_upright() -> list[tuple[str, str]]:
    """bottle_upright, which shipped no policy: human-style demonstrations, 50 epochs on two
    threads (about 2,000 optimiser steps, near the human-style pour and brush runs' 2,160-2,460;
    the shipped runs' 80 epochs on one thread did not fit a session here), success without an
    obstacle, and a calibration on the slide scenes (the blocked-path rule has no transfer to
    block on this task) for the studio's guided side."""
    run, store = "runs/train/bottle_upright_human", "runs/demos/bottle_upright_human.zarr"
    c = f"{run}/checkpoint"
    return [
        ("collect_bottle_upright_human_ship", f"demos collect --task bottle_upright --episodes 40 --seed 1000 --out {store} "
                                              "--style human --no-progress --json"),
        ("train_bottle_upright_human", " ".join(f"train --task bottle_upright --demos {store} --out {run} "
                                                f"--epochs 50 --prediction sample {TRAIN}".split())),
        ("bottle_upright_human_success", f"eval success --task bottle_upright --checkpoint {c} --episodes {EVAL_EPISODES} --json"),
        ("bottle_upright_human_calibrate", f"eval calibrate --placement slide --task bottle_upright --checkpoint {c} "
                                           f"--obstacles kettle,box --episodes 4 --rhos {RHO_GRID} --write --json"),
    ]


def expert_styles() -> list[tuple[str, str]]:
    """The human-style expert's success on the demonstration seeds 1000-1059, per paper task."""
    return [(f"expert_human_{t}", f"sim expert --task {t} --style human --seeds 1000:1060 --json") for t in TASKS_4]


TASKS_4 = ("pour", "brush", "tape_to_drawer", "bottle_upright")


def blocked_acceptance() -> list[tuple[str, str]]:
    """Which scenes accept each task's obstacles, seeds 0-59 (the evaluation's seeds 40+ among them)."""
    return [(f"{t}_blocked_scenes", f"sim blocked --task {t} --obstacles {','.join(TASK_OBSTACLES[t])} --seeds 0:60 --json")
            for t in ("pour", "brush", "tape_to_drawer")]


# Issue 19: the project mode (beyond the paper) on the blocked-path scenes, 30 scenes a setting,
# the paper's clean mode and the unguided policy as sides of the same batch. tape_to_drawer's
# kettle fits no blocked scene (0 of 440 seeds), so it runs on the slide scenes.
PROJECT_EPISODES = 30
PROJECT_SETTINGS = (("pour", "bottle", "blocked"), ("tape_to_drawer", "kettle", "slide"), ("brush", "kettle", "blocked"))
# The blocked-path verdicts listed in sim/data/blocked/ (sim blocked --write): (task, obstacle, seeds).
BLOCKED_LISTS = (("pour", "bottle", "40:120"), ("brush", "kettle", "40:1200"), ("pour", "box", "40:100"),
                 ("pour", "phone", "40:100"), ("pour", "laptop", "40:100"), ("pour", "kettle", "40:100"),
                 ("tape_to_drawer", "bottle", "40:140"),
                 # extended for issue 18's 30 scenes a setting (paper_way)
                 ("pour", "kettle", "100:700"), ("pour", "box", "100:420"), ("brush", "bottle", "40:440"),
                 ("pour", "laptop", "100:300"), ("tape_to_drawer", "bottle", "140:400"))


# The project rows below ran with the arm's link spheres checked; pour's checkpoint has since turned
# them off (its guidance's "arm": false, docs/results.md section 9), so its commands say --arm.
def _arm(task: str) -> str:
    return " --arm" if task == "pour" else ""


# The pour rows ran at the 4 cm default margin; pour's checkpoint has since taken 5 cm (docs/results.md
# section 10's fresh scenes), so its project commands say --margin 0.04.
def _margin4(task: str) -> str:
    return " --margin 0.04" if task == "pour" else ""


def blocked_lists() -> list[tuple[str, str]]:
    names = [f"blocked_list_{t}_{o}" for t, o, _ in BLOCKED_LISTS]
    names = [n if names.index(n) == i else f"{n}_{seeds.replace(':', '_')}"  # a list extended later
             for i, (n, (_, _, seeds)) in enumerate(zip(names, BLOCKED_LISTS))]
    return [(name, f"sim blocked --task {t} --obstacles {o} --seeds {seeds} --write --json")
            for name, (t, o, seeds) in zip(names, BLOCKED_LISTS)]


# The other obstacles with accepted blocked scenes, as many as the lists hold from seed 40
# (pour/box 6 of 60 seeds, pour/kettle 2 of 60, tape_to_drawer/bottle 12 of 100, pour/laptop none).
PROJECT_MORE = (("pour", "phone", 30), ("tape_to_drawer", "bottle", 12), ("pour", "box", 6), ("pour", "kettle", 2))


def blocked_project_more() -> list[tuple[str, str]]:
    return [(f"{t}_project_avoid_{o}", f"eval avoidance --task {t} --checkpoint studio/checkpoints/{t} --obstacle {o} "
                                       f"--seed {BLOCKED_EVAL_SEED} --episodes {n} --modes none,clean,project{_arm(t)}{_margin4(t)} --json")
            for t, o, n in PROJECT_MORE]


# Obstacle meshes no test or earlier document used (experiments/meshes/, made with trimesh): a cone,
# an L-shaped bracket and a standing capsule, 20-22 cm tall; the blocked-path rule accepts them live.
UNSEEN_MESHES = ("cone", "l_bracket", "capsule")


def unseen_meshes() -> list[tuple[str, str]]:
    return [(f"pour_project_avoid_mesh_{m}", f"eval avoidance --task pour --checkpoint studio/checkpoints/pour "
                                             f"--obstacle experiments/meshes/{m}.stl --seed {BLOCKED_EVAL_SEED} "
                                             f"--episodes 10 --modes none,clean,project --arm --margin 0.04 --json")
            for m in UNSEEN_MESHES]


# tape_to_drawer's kettle on the slide rule kept clear of the robot at rest (slide_clear): the
# slide scenes above stand it against the pedestal in 7 of 30, touched in every step whatever
# the plan. The first 30 scenes the rule places from seed 0, the same three modes.
def project_slide_clear() -> list[tuple[str, str]]:
    return [("tape_to_drawer_project_avoid_kettle_slide_clear",
             "eval avoidance --task tape_to_drawer --checkpoint studio/checkpoints/tape_to_drawer --obstacle kettle "
             f"--placement slide_clear --seed 0 --episodes {PROJECT_EPISODES} --modes none,clean,project --json")]


# brush's grasped brush grazed the kettle at the 4 cm margin; 5 cm cleared the ablation's first 10
# scenes (10/10 against 8/10) and the 6 listed scenes after the 30 (6/6 against 5/6, fresh seeds:
# docs/results/brush_project_margin_fresh.json), while on pour's 10 fresh scenes it cost success
# (7/10 against 9/10): brush's 30 scenes once more with 5 cm, project only (each side runs as it
# would alone, so the other modes' rows stand).
def project_margin5() -> list[tuple[str, str]]:
    return [("brush_project_avoid_kettle_margin5",
             "eval avoidance --task brush --checkpoint studio/checkpoints/brush --obstacle kettle "
             f"--seed {BLOCKED_EVAL_SEED} --episodes {PROJECT_EPISODES} --modes project --margin 0.05 --json")]


# Issue 19's own check, as it is worded: the kettle on tape_to_drawer and pour over seeds 40-49,
# unguided against project. The blocked-path rule places pour's kettle in 2 of seeds 40-99 only,
# so both run on the slide rule the issue was written against.
def project_shown() -> list[tuple[str, str]]:
    return [(f"{t}_project_shown_kettle", f"eval avoidance --task {t} --checkpoint studio/checkpoints/{t} --obstacle kettle "
                                          f"--placement slide --seed 40 --episodes 10 --modes none,project{_arm(t)}{_margin4(t)} --json")
            for t in ("tape_to_drawer", "pour")]


# The same check on pour with its checkpoint's guidance as it is now (no arm spheres).
def project_shown_no_arm() -> list[tuple[str, str]]:
    return [("pour_project_shown_kettle_no_arm", "eval avoidance --task pour --checkpoint studio/checkpoints/pour "
             "--obstacle kettle --placement slide --seed 40 --episodes 10 --modes none,project --margin 0.04 --json")]


def blocked_project() -> list[tuple[str, str]]:
    cmds = []
    for t, o, placement in PROJECT_SETTINGS:
        seed = BLOCKED_EVAL_SEED if placement == "blocked" else 0
        # --margin 0.04: the margin these rows ran at; brush's checkpoint has since taken 5 cm
        cmds.append((f"{t}_project_avoid_{o}", f"eval avoidance --task {t} --checkpoint studio/checkpoints/{t} --obstacle {o} "
                                               f"--placement {placement} --seed {seed} --episodes {PROJECT_EPISODES} "
                                               f"--modes none,clean,project --margin 0.04{_arm(t)} --json"))
    return cmds


# Issue 18 item 5: the paper's experiment (its five obstacles on pour, bottle and kettle on brush and
# tape_to_drawer) on the blocked-path scenes, with the shipped checkpoints as they run now. rho per
# guided mode from an `eval calibrate` on the same rule's accepted scenes from seed 2000 (6 per
# obstacle), not written into the checkpoints: the evaluation's 30 scenes reach seed 998 on brush's
# kettle and 624 on pour's (the rule accepts 3-5% of seeds there), so calibration seeds from 500 would
# be evaluation scenes, and 1000-1059 are the demonstrations'. The four modes are
# sides of one closed loop on the first 30 listed scenes from seed 40 (fewer where the lists hold
# fewer; none where they hold none); tape_to_drawer's kettle fits no blocked scene and runs on the
# slide_clear scenes from seed 0, as in section 9. The last-step ablation: pour's bottle, box and
# kettle, noisy and clean without guidance on the final denoising step, at the same rho.
PAPER_SETTINGS = tuple(("pour", o) for o in OBSTACLES) + (("brush", "bottle"), ("brush", "kettle"),
                                                          ("tape_to_drawer", "bottle"), ("tape_to_drawer", "kettle"))
PAPER_CALIBRATION = {"pour": "bottle,box,kettle,phone", "brush": "bottle,kettle", "tape_to_drawer": "bottle"}
PAPER_LAST_STEP = ("bottle", "box", "kettle")
PAPER_EPISODES = 30


def listed_scenes(task: str, obstacle: str, start: int = BLOCKED_EVAL_SEED) -> int:
    """Accepted blocked-path scenes from ``start`` on in sim/data/blocked/<task>_<obstacle>.json."""
    path = ROOT / "sim" / "data" / "blocked" / f"{task}_{obstacle}.json"
    return sum(s >= start for s in json.loads(path.read_text())["accepted"]) if path.exists() else 0


def paper_scenes(task: str, obstacle: str) -> str | None:
    """The scene flags of one paper setting: the first listed blocked-path scenes (None when the
    list has none), or the slide_clear scenes for tape_to_drawer's kettle, which has no blocked one."""
    if task == "tape_to_drawer" and obstacle == "kettle":
        return f"--placement slide_clear --seed 0 --episodes {PAPER_EPISODES}"
    n = min(PAPER_EPISODES, listed_scenes(task, obstacle))
    return f"--placement blocked --seed {BLOCKED_EVAL_SEED} --episodes {n}" if n else None


def paper_way() -> list[tuple[str, str]]:
    cmds = [(f"{t}_paper_calibrate", f"eval calibrate --task {t} --checkpoint studio/checkpoints/{t} --obstacles {obstacles} "
                                     f"--placement blocked --seed 2000 --episodes 6 --modes noisy,clean --rhos {RHO_GRID} --json")
            for t, obstacles in PAPER_CALIBRATION.items()]
    for t, o in PAPER_SETTINGS:
        calib = OUT / f"{t}_paper_calibrate.json"
        if not calib.exists():  # the avoidance commands use the rho it found
            continue
        rho = json.loads(calib.read_text())["rho"]
        rhos = f"--rho noisy={rho['noisy']:g},clean={rho['clean']:g}"
        where = paper_scenes(t, o)
        if where is None:
            continue
        base = f"eval avoidance --task {t} --checkpoint studio/checkpoints/{t} --obstacle {o} {where} {rhos}"
        cmds.append((f"{t}_paper_avoid_{o}", f"{base} --modes none,noisy,clean,project{_margin4(t)} --json"))
        if t == "pour" and o in PAPER_LAST_STEP:
            cmds.append((f"{t}_paper_avoid_{o}_no_last_step", f"{base} --modes noisy,clean --no-last-step --json"))
    return cmds


# The same measurement of a human-style policy (section 8's recipe, trained again: runs/ was not
# kept), at its own calibrated rho and a 5 cm project margin: does the spread of human-style
# demonstrations let the paper's guidance act on these scenes? Brush first; tape_to_drawer's
# demonstrations were collected in section 8 and never trained on. Calibration obstacles and
# placements are paper_way's (tape_to_drawer's kettle has no blocked scene: slide_clear).
def paper_way_human(task: str = "brush") -> list[tuple[str, str]]:
    c, cmds = human_training(task, "_retrain")
    cmds += [
        (f"{task}_human_paper_calibrate", f"eval calibrate --task {task} --checkpoint {c} "
                                          f"--obstacles {PAPER_CALIBRATION[task]} --placement blocked --seed 2000 "
                                          f"--episodes 6 --modes noisy,clean --rhos {RHO_GRID} --json"),
    ]
    calib = OUT / f"{task}_human_paper_calibrate.json"
    if calib.exists():
        rho = json.loads(calib.read_text())["rho"]
        for t, o in PAPER_SETTINGS:
            if t != task:
                continue
            where = paper_scenes(t, o)
            if where is None:
                continue
            cmds.append((f"{task}_human_paper_avoid_{o}",
                         f"eval avoidance --task {task} --checkpoint {c} --obstacle {o} {where} "
                         f"--rho noisy={rho['noisy']:g},clean={rho['clean']:g} --margin 0.05 "
                         "--modes none,noisy,clean,project --json"))
    return cmds


# Issue 19's figures with pour's checkpoint as it runs now (no arm spheres, 5 cm margin): project
# alone on section 10's 30 scenes of each pour setting (a side runs as it would alone, so the other
# modes' rows stand), and issue 19's own kettle check on seeds 40-49 (slide rule).
def project_now() -> list[tuple[str, str]]:
    cmds = [(f"pour_project_now_{o}", f"eval avoidance --task pour --checkpoint studio/checkpoints/pour --obstacle {o} "
                                      f"--placement blocked --seed {BLOCKED_EVAL_SEED} --episodes {PAPER_EPISODES} "
                                      "--modes project --json")
            for o in ("bottle", "box", "kettle", "phone")]
    cmds.append(("pour_project_shown_kettle_now", "eval avoidance --task pour --checkpoint studio/checkpoints/pour "
                                                  "--obstacle kettle --placement slide --seed 40 --episodes 10 "
                                                  "--modes none,project --json"))
    return cmds


# Issue 22: bf16 (openvino-loop-bf16) against f32 (the per-step onnx backend, eval's auto, and
# OpenVINO's own f32 loop: the same runtime and path as bf16) in the closed loop: pour's success
# without an obstacle, and its project mode on section 10's bottle scenes.
def bf16() -> list[tuple[str, str]]:
    cmds = []
    for backend, tag in (("onnx", "f32"), ("openvino-loop", "f32_openvino"), ("openvino-loop-bf16", "bf16")):
        cmds += [(f"pour_success_{tag}", f"eval success --task pour --checkpoint studio/checkpoints/pour "
                                         f"--episodes {EVAL_EPISODES} --backend {backend} --json"),
                 (f"pour_project_bottle_{tag}", f"eval avoidance --task pour --checkpoint studio/checkpoints/pour "
                                                f"--obstacle bottle --placement blocked --seed {BLOCKED_EVAL_SEED} "
                                                f"--episodes {PAPER_EPISODES} --modes project --backend {backend} --json")]
    return cmds


GROUPS = {
    "pour": lambda: task_group("pour", TASK_OBSTACLES["pour"]),
    "pour_generalisation": pour_generalisation,
    "pour_generalisation_scene": lambda: pour_generalisation("pour_scene"),
    "pour_q020": pour_q020,
    "brush": lambda: task_group("brush", TASK_OBSTACLES["brush"]),
    "tape_to_drawer": lambda: task_group("tape_to_drawer", TASK_OBSTACLES["tape_to_drawer"]),
    "bottle_upright": lambda: task_group("bottle_upright", ()),
    "train_shipped": lambda: [shipped_train(t) for t in ("brush", "tape_to_drawer", "bottle_upright")],
    "last_step": last_step,
    "rho_wide": rho_wide,
    "q_sweep": q_sweep,
    "matched_pour": lambda: matched("pour"),
    "matched_brush": lambda: matched("brush"),
    "scene_baseline": scene_baseline,
    "rgb_baseline": rgb_baseline,
    "pour_generalisation_rgb": lambda: pour_generalisation("pour_rgb"),
    # pour's RGB run with its generalisation conditions, before the other tasks' RGB runs
    "pour_rgb": lambda: variant("pour", "rgb", RGB) + pour_generalisation("pour_rgb"),
    "carried": lambda: [c for t in ("pour", "brush", "tape_to_drawer") for c in carried(t)],
    "per_waypoint": lambda: [c for t in ("pour", "brush", "tape_to_drawer") for c in per_waypoint(t)],
    "per_waypoint_pour": lambda: per_waypoint("pour"),
    "brush_more": brush_more,
    "blocked_scripted": blocked_scripted,
    "blocked_pour": lambda: blocked_human("pour"),
    "blocked_brush": lambda: blocked_human("brush"),
    "blocked_acceptance": blocked_acceptance,
    "expert_styles": expert_styles,
    "ship_bottle_upright": ship_bottle_upright,
    "blocked_lists": blocked_lists,
    "blocked_project": blocked_project,
    "blocked_project_more": blocked_project_more,
    "unseen_meshes": unseen_meshes,
    "project_slide_clear": project_slide_clear,
    "project_shown": project_shown,
    "project_shown_no_arm": project_shown_no_arm,
    "project_margin5": project_margin5,
    "paper_way": paper_way,
    "paper_way_human": paper_way_human,
    "paper_way_human_tape": lambda: paper_way_human("tape_to_drawer"),
    "project_now": project_now,
    "bf16": bf16,
}


def command_line(cmd: str, workers: int | None = None, engine: str = "local", ray_address: str | None = None) -> list[str]:
    """The full `lan-o3dp` argv of a recorded command: every eval command gets ``--workers``,
    and every one but ``eval probe`` (one process) the engine flags (docs/scale.md)."""
    full = [CLI, *shlex.split(cmd)]
    if not cmd.startswith("eval"):
        return full
    if workers is not None:
        full += ["--workers", str(workers)]
    if engine != "local" and not cmd.startswith("eval probe"):
        full += ["--engine", engine] + (["--ray-address", ray_address] if ray_address else [])
    return full


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("groups", nargs="*")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--workers", type=int, default=None,
                    help="eval worker processes (local engine, default 1) or Ray actors (default: every CPU)")
    ap.add_argument("--engine", choices=["local", "ray"], default="local", help="the eval commands' engine (docs/scale.md)")
    ap.add_argument("--ray-address", default=None, help="an existing Ray cluster for --engine ray")
    args = ap.parse_args()
    if args.ray_address and args.engine != "ray":
        ap.error("--ray-address needs --engine ray")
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
        tried: set[str] = set()
        while True:  # the list again after every command: a calibration adds the commands that use its rho
            pending = [(n, c) for n, c in GROUPS[g]() if n not in tried and not (OUT / f"{n}.json").exists()]
            if not pending:
                break
            name, cmd = pending[0]
            tried.add(name)
            target = OUT / f"{name}.json"
            full = command_line(cmd, args.workers, args.engine, args.ray_address)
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
