"""How high the carried bowl travels on pour, unguided against the project mode, and why.

    python experiments/hold_height.py --obstacle bottle --seed 40 --episodes 30 \\
        --out docs/results/hold_height_pour_bottle.json

Section 9 of docs/results.md traced one scene (seed 45 with the bottle, a variant of the project
mode that was not kept) where the project side held the bowl 6.5-7.5 cm over the table beside
the pan, the unguided side about 10 cm, and the bowl pushed the pan. This probe measures the
bowl's height over the listed blocked-path scenes, splits it into its parts, and names what
pushes the pan:

- the bowl's height (its frame's origin, at the bottom's centre) = the hand's height - how far
  the bowl hangs below the hand (a bowl that slips in the fingers hangs lower with the hand
  where it was), and the bowl's distance from the pan in the table plane;
- the hand goes where the plans send it: per inference, the executed waypoints' height as
  sampled by the policy and, on the project side, after the correction, so a lower plan is
  either the policy's own (sampled) or the correction's (corrected - sampled); and how far the
  correction moved them in the table plane, and in what share of the inferences it moved them.

The modes are two sides of one closed loop (studio.closed_loop.ClosedLoop), as in `eval
avoidance`: the same scenes and noise, each side with its own queue. The scripted expert on the
same scenes without the obstacle (the demonstrations' strategy) is the reference row. Phases,
per control step while the bowl is lifted (2 cm over its rest height) and upright (tilted under
30 degrees): ``transfer`` while the bowl's centre is over 15 cm from the pan's (in the table
plane), ``arrival`` within 15 cm; ``pouring`` from its first tilt past 30 degrees on, while the
hand holds it.

Where the pan is pushed: per episode, the control steps in which each kind of body touched the
pan (the bowl, the hand, the arm, the robot's base, the bowl's contents, the obstacle), and
where things stood when the
pan had first moved 1 cm (the phase, the heights, what touched it in the last three steps).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any

import numpy as np

LIFTED = 0.02  # metres over the rest height: the bowl is carried
UPRIGHT_DEG = 30.0  # tilted less than this: not pouring yet
NEAR_PAN = 0.15  # metres, bowl centre to pan centre in the table plane: arriving
PHASES = ("transfer", "arrival", "pouring")
PAN_MOVED = 0.01  # metres in the table plane: the pan has been pushed
PUSH_WINDOW = 3  # control steps, up to and including the push, whose contacts with the pan it names


def _tilt_deg(quat: np.ndarray) -> float:
    """Angle between the body's z axis and the world's, degrees."""
    x, y, z, w = quat
    zz = 1.0 - 2.0 * (x * x + y * y)  # the z component of the body's z axis
    return float(np.degrees(np.arccos(np.clip(zz, -1.0, 1.0))))


class _Episode:
    """What one side did in one scene: per control step the bowl and the hand, per inference
    the planned heights."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.rest = float(env.object_position("bowl")[2])
        self.pan0 = env.object_position("pan")[:2].copy()
        self.poured = False  # the bowl has tilted past UPRIGHT_DEG once
        self.steps: dict[str, list[tuple[float, ...]]] = {p: [] for p in PHASES}  # bowl, hand, grip, to the pan
        # per inference: sampled height - hand, the correction's height change and its size in the
        # table plane, and whether it moved the executed waypoints at all
        self.plans: dict[str, list[tuple[float, ...]]] = {p: [] for p in PHASES}
        self.intruding: dict[str, dict[str, int]] = {p: {} for p in PHASES}  # executed waypoints in the margin, by part
        self.n_steps = 0
        self.pan_touch: dict[str, int] = {}  # control steps in which each kind of body touched the pan
        self.first_push: dict[str, Any] | None = None  # where things stood when the pan first moved PAN_MOVED
        self.recent: deque[set[str]] = deque(maxlen=PUSH_WINDOW)  # what touched the pan in the last steps

    def _touching_pan(self) -> set[str]:
        """What touches the pan at the end of this control step: the bowl, the hand (gripper), the
        arm, the robot's base, the bowl's contents, the obstacle."""
        import pybullet as p

        from sim.robot import HAND_LINK

        env = self.env
        pan = env.objects["pan"].body
        kinds = {env.objects[n].body: "contents" for n in env.names_by_role("content")}
        kinds[env.objects["bowl"].body] = "bowl"
        kinds.update({env.objects[n].body: "obstacle" for n in env.names_by_role("obstacle")})
        found = set()
        for c in p.getContactPoints(bodyA=pan, physicsClientId=env.cid):
            if c[2] == env.robot.body:
                found.add("base" if c[4] < 0 else "gripper" if c[4] >= HAND_LINK else "arm")
            elif c[2] in kinds:
                found.add(kinds[c[2]])
        return found

    def phase(self) -> str | None:
        pos, quat = self.env.object_pose("bowl")
        tilt = _tilt_deg(np.asarray(quat))
        if tilt >= UPRIGHT_DEG:
            self.poured = True
        if self.poured:
            return "pouring" if self.env.robot.grasped_body == self.env.objects["bowl"].body else None
        if pos[2] - self.rest < LIFTED:
            return None
        near = np.hypot(*(pos[:2] - self.env.object_position("pan")[:2])) < NEAR_PAN
        return "arrival" if near else "transfer"

    def observe_step(self, hand_z: float) -> None:
        ph = self.phase()
        bowl = self.env.object_position("bowl")
        bowl_z = float(bowl[2]) - self.rest
        if ph is not None:
            to_pan = float(np.hypot(*(bowl[:2] - self.env.object_position("pan")[:2])))
            self.steps[ph].append((bowl_z, hand_z - self.rest, hand_z - self.rest - bowl_z, to_pan))
        self.n_steps += 1
        touching = self._touching_pan()
        for kind in touching:
            self.pan_touch[kind] = self.pan_touch.get(kind, 0) + 1
        self.recent.append(touching)
        moved = float(np.linalg.norm(self.env.object_position("pan")[:2] - self.pan0))
        if self.first_push is None and moved > PAN_MOVED:
            held = self.env.robot.grasped_body == self.env.objects["bowl"].body
            self.first_push = {"step": self.n_steps, "phase": ph or ("let go" if self.poured else "not lifted"),
                               "bowl": round(bowl_z, 4), "hand": round(hand_z - self.rest, 4), "held": bool(held),
                               "touching": sorted(set().union(*self.recent))}

    def observe_plan(self, hand_z: float, sampled: np.ndarray, corrected: np.ndarray, parts: list[str],
                     corrected_any: bool) -> None:
        """One inference's executed waypoints (``(n, 3)`` positions), as sampled and as corrected;
        the part nearest the obstacle at each executed waypoint the sampled plan had inside the
        margin; whether the correction ran at all (a plan it leaves alone can still be slowed to
        the policy's speed from where the robot was sent, which is not a correction)."""
        ph = self.phase()
        if ph is not None:
            for part in parts:
                self.intruding[ph][part] = self.intruding[ph].get(part, 0) + 1
        if ph is not None and len(sampled):
            shift = corrected - sampled
            self.plans[ph].append((float(np.mean(sampled[:, 2]) - hand_z), float(np.mean(shift[:, 2])),
                                   float(np.mean(np.linalg.norm(shift[:, :2], axis=-1))),
                                   float(corrected_any)))

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"pan_moved": round(float(np.linalg.norm(self.env.object_position("pan")[:2] - self.pan0)), 4),
                               "pan_touch_steps": dict(sorted(self.pan_touch.items())), "first_push": self.first_push}
        for ph in PHASES:
            s, pl = np.array(self.steps[ph]).reshape(-1, 4), np.array(self.plans[ph]).reshape(-1, 4)
            med = lambda a: None if len(a) == 0 else round(float(np.median(a)), 4)  # noqa: E731
            out[ph] = {"steps": len(s), "bowl": med(s[:, 0]), "hand": med(s[:, 1]), "grip": med(s[:, 2]), "to_pan": med(s[:, 3]),
                       "inferences": len(pl), "plan_vs_hand": med(pl[:, 0]), "correction": med(pl[:, 1]),
                       "correction_xy": med(pl[:, 2]),
                       "corrected_share": None if len(pl) == 0 else round(float(pl[:, 3].mean()), 3),
                       "in_margin_by_part": dict(sorted(self.intruding[ph].items()))}
        return out


def _expert_episode(env: Any, seed: int) -> dict[str, Any]:
    """The scripted expert on ``seed`` without the obstacle."""
    obs = env.reset(seed)
    ep = _Episode(env)
    expert = env.make_expert()
    success = False
    for _ in range(env.max_steps):
        action = expert.act(obs)
        if action is None:
            break
        obs, info = env.step(action)
        ep.observe_step(float(obs.robot.ee_position[2]))
        success = success or info.success
        if info.done:
            break
    return {"seed": seed, "mode": "expert", "success": bool(success), **ep.summary()}


def run(obstacle: str, seed: int, episodes: int, modes: tuple[str, ...], *, margin: float | None,
        arm: bool | None = None) -> dict[str, Any]:
    from sim import ObstacleRequest
    from studio.evaluation import EvalSpec, SceneRunner, blocked_spec, default_checkpoint

    project = {k: v for k, v in (("margin", margin), ("arm", arm)) if v is not None}
    guidance = tuple(project if m == "project" else {} for m in modes)
    spec = EvalSpec(task="pour", checkpoint=str(default_checkpoint("pour")), obstacle=obstacle, modes=modes,
                    guidance=guidance)
    spec, seeds, placement = blocked_spec(spec, obstacle, seed, episodes)
    placed = dict(spec.scenes)
    runner = SceneRunner(spec)
    loop = runner.loop
    records: list[dict[str, Any]] = []
    try:
        for s in seeds:
            loop.reset(s, obstacles=[ObstacleRequest(**placed[s])], noise_seed=s)
            eps = [_Episode(side.env) for side in loop.sides]
            for _ in range(runner.envs[0].max_steps):
                if loop.done:
                    break
                if loop.needs_inference:
                    inf = loop.infer()
                    sampled = inf.result.actions if inf.result.sampled is None else inf.result.sampled
                    for i, (side, ep) in enumerate(zip(loop.sides, eps)):
                        if inf.taken[i] and not side.figures.done:
                            rows = slice(inf.start, inf.start + inf.executed[i])
                            proj = inf.projection[i] if inf.projection else None
                            parts = [] if proj is None else [
                                proj.part_before[w] for w in range(rows.start, rows.stop)
                                if proj.before[w] < inf.guidance[i].margin]
                            ep.observe_plan(float(side.obs.robot.ee_position[2]), sampled[i, rows, :3],
                                            inf.result.actions[i, rows, :3], parts,
                                            proj is not None and proj.iterations > 0)
                was_done = [side.figures.done for side in loop.sides]
                loop.step()
                for side, ep, done in zip(loop.sides, eps, was_done):
                    if not done:
                        ep.observe_step(float(side.obs.robot.ee_position[2]))
            for m, side, ep in zip(modes, loop.sides, eps):
                f = side.figures
                records.append({"seed": int(s), "mode": m, "success": bool(f.success), "collision_free": f.collisions == 0,
                                "steps": f.step, **ep.summary()})
            print(f"seed {s}: " + "  ".join(f"{r['mode']} {'ok' if r['success'] else '--'} "
                                            f"arrival bowl {r['arrival']['bowl']}" for r in records[-len(modes):]),
                  flush=True)
        for s in seeds:
            records.append(_expert_episode(runner.envs[0], s))
    finally:
        runner.close()
    used = {m: side.guidance.to_dict() for m, side in zip(modes, loop.sides)}  # after the checkpoint's defaults
    return {"task": "pour", "obstacle": obstacle, "modes": list(modes), "margin": margin, "arm": arm, "guidance": used,
            "seeds": seeds,
            "placement": {"rule": placement["rule"], "tried": placement["tried"]},
            "constants": {"lifted_m": LIFTED, "upright_deg": UPRIGHT_DEG, "near_pan_m": NEAR_PAN},
            "summary": summarize(records), "per_episode": records}


def summarize(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per mode and phase, the median over episodes of each episode's medians (metres), and the
    executed waypoints inside the margin summed over the episodes, by part."""
    out = []
    for mode in dict.fromkeys(r["mode"] for r in records):
        rs = [r for r in records if r["mode"] == mode]
        row: dict[str, Any] = {"mode": mode, "episodes": len(rs), "success": sum(r["success"] for r in rs),
                               "pan_moved_over_3cm": sum(r["pan_moved"] > 0.03 for r in rs)}
        pushes = [r["first_push"] for r in rs if r.get("first_push")]
        row["first_push"] = {"episodes": len(pushes),
                             "phase": dict(Counter(f["phase"] for f in pushes).most_common()),
                             "touching": dict(Counter(k for f in pushes for k in (f["touching"] or ["nothing"])).most_common()),
                             "failed": sum(1 for r in rs if r.get("first_push") and not r["success"])}
        for ph in PHASES:
            row[ph] = {}
            for key in ("bowl", "hand", "grip", "to_pan", "plan_vs_hand", "correction", "correction_xy",
                        "corrected_share"):
                vals = [r[ph][key] for r in rs if r[ph][key] is not None]
                row[ph][key] = None if not vals else round(float(np.median(vals)), 4)
            row[ph]["episodes"] = sum(r[ph]["steps"] > 0 for r in rs)
            parts: Counter = Counter()
            for r in rs:
                parts.update(r[ph].get("in_margin_by_part", {}))
            row[ph]["in_margin_by_part"] = dict(parts.most_common())
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--obstacle", default="bottle")
    ap.add_argument("--seed", type=int, default=40)
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--modes", default="none,project")
    ap.add_argument("--margin", type=float, default=None, help="the project side's margin (default: the checkpoint's)")
    ap.add_argument("--arm", action=argparse.BooleanOptionalAction, default=None,
                    help="the project side checks the arm's link spheres (default: the checkpoint's)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        doc = run(args.obstacle, args.seed, args.episodes, tuple(args.modes.split(",")), margin=args.margin, arm=args.arm)
    except ValueError as exc:  # an unknown obstacle or mode, a bad margin: the schema's own message
        raise SystemExit(f"hold_height: {exc}") from None
    doc["seconds"] = round(time.perf_counter() - t0, 1)
    doc["command"] = " ".join(["python", "experiments/hold_height.py", *sys.argv[1:]])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc) + "\n")
    for row in doc["summary"]:
        print(row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
