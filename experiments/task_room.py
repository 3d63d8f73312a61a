"""How much room the demonstrated motion leaves around each obstacle (experiment 4's geometry).

For every evaluation scene (task, obstacle, seed) the obstacle goes where the avoidance
evaluation puts it (the documented placement rule), but as a ghost: static and without
collisions, so the scripted expert runs its demonstration unchanged through it. At each control
step the script records the clearance between the robot or the held object and the obstacle
(pybullet's closest points, the same query as the evaluation's ``min_clearance``).

Two figures per scene: the minimum over the whole demonstration (0 when the expert's path goes
through the obstacle, which the placement rule intends), and the minimum over the ``--final``
control steps up to the one at which the task succeeds (an episode ends there): pour's tilt over
the pan, brush's last stroke, the tape's drop into the drawer. A guided policy that keeps Q* of clearance everywhere cannot finish a
scene whose final-phase clearance is below Q*: the safety margin and the task then conflict.

    python experiments/task_room.py --out docs/results/task_room.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pybullet as p

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim  # noqa: E402
from sim import ObstacleRequest  # noqa: E402

sys.path.insert(0, str(ROOT / "experiments"))
from run import TASK_OBSTACLES  # noqa: E402  (each task's obstacle set, as the avoidance runs use)



def ghost(env: "sim.Env", name: str) -> None:
    """Make obstacle ``name`` static and collision-free (closest points still measure it)."""
    body = env.objects[name].body
    for link in range(-1, p.getNumJoints(body, physicsClientId=env.cid)):
        p.changeDynamics(body, link, mass=0.0, physicsClientId=env.cid)
        p.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=env.cid)


def scene_room(task: str, obstacle: str, seed: int, final: int) -> dict:
    env = sim.Env(task, render=False)
    env.reset(seed, obstacles=[ObstacleRequest.parse(obstacle)])
    name = env.names_by_role("obstacle")[0]
    xy = env.object_position(name)[:2]
    env.reset(seed)  # the same scene without it, then the ghost at the same place
    ghost(env, env.add_obstacle(obstacle, at=(float(xy[0]), float(xy[1]))))
    obs, expert = env.observe(), env.make_expert()
    clearance, success = [], False
    for _ in range(env.task.max_steps):
        action = expert.act(obs)
        if action is None:
            break
        obs, info = env.step(action)
        clearance.append(env.min_clearance())
        success = success or info.success
        if info.done:
            break
    tail = clearance[-final:] if clearance else [math.inf]
    return {"seed": seed, "at": [round(float(v), 4) for v in xy], "steps": len(clearance), "expert_success": success,
            "min_clearance": round(float(min(clearance)), 4), "final_clearance": round(float(min(tail)), 4)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0:10", help="evaluation seeds, start:stop (default 0:10, the avoidance runs')")
    ap.add_argument("--final", type=int, default=5, help="control steps up to the success step that make the final phase")
    ap.add_argument("--q-stars", default="0.05,0.1,0.2", help="report the share of scenes with final clearance below each")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    start, stop = (int(v) for v in args.seeds.split(":"))
    q_stars = [float(q) for q in args.q_stars.split(",")]
    rows = []
    for task, obstacles in TASK_OBSTACLES.items():
        for obstacle in obstacles:
            scenes = [scene_room(task, obstacle, s, args.final) for s in range(start, stop)]
            finals = np.array([sc["final_clearance"] for sc in scenes])
            row = {"task": task, "obstacle": obstacle, "scenes": scenes,
                   "median_final_clearance": round(float(np.median(finals)), 4),
                   "path_blocked": sum(sc["min_clearance"] == 0.0 for sc in scenes),
                   "final_below": {f"{q:g}": int((finals < q).sum()) for q in q_stars}}
            rows.append(row)
            print(f"{task:15s} {obstacle:7s} final clearance median {row['median_final_clearance']:.3f} m; "
                  f"path through it in {row['path_blocked']}/{len(scenes)}; final below "
                  + ", ".join(f"{q}: {n}/{len(scenes)}" for q, n in row["final_below"].items()), flush=True)
    doc = {"seeds": [start, stop], "final_steps": args.final, "q_stars": q_stars, "rows": rows,
           "command": "python experiments/task_room.py " + " ".join(sys.argv[1:])}
    if args.out:
        args.out.write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
