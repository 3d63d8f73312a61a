"""Evaluation: success rates and obstacle avoidance of a checkpoint in the workcell.

Both run the one closed loop (:class:`studio.closed_loop.ClosedLoop`). ``avoidance`` runs every
mode as one side of the same batched inference, so the modes meet the same scene and
share the initial noise and every z: what differs is the guidance alone. Each mode uses
its own rho (the comparison is fair only at each mode's best rho, calibrated on seeds
disjoint from the evaluation seeds). Episodes can be spread over worker processes; seeds
are fixed and recorded.

Seed ranges by convention: demonstrations are collected from seed 1000, calibration uses
seeds 500-999, evaluation starts at 0.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

EVAL_SEED = 0
CALIBRATION_SEED = 500


@dataclass(frozen=True)
class EvalSpec:
    """Everything one worker needs to run a chunk of episodes (picklable)."""

    task: str
    checkpoint: str
    camera: str = "front"
    perturb: str | None = None
    obstacle: str | None = None
    at: tuple[float, float] | None = None
    obstacle_scale: float = 1.0
    modes: tuple[str, ...] = ("none",)
    guidance: tuple[dict[str, Any], ...] = ({},)  # per mode, GuidanceParams overrides
    max_steps: int | None = None
    # Per seed, the obstacle request found by the blocked-path rule (sim/blocked_path.py);
    # seeds not listed place the obstacle by ``at`` or the slide rule.
    scenes: tuple[tuple[int, dict[str, Any]], ...] = ()
    backend: str = "auto"  # the closed loop's denoiser (studio.closed_loop.resolve_backend)


def member_guidance(base: Any, calibrated: dict[str, float], modes: Sequence[str],
                    overrides: Sequence[dict[str, Any]]) -> list[Any]:
    """Per member, the checkpoint's guidance ``base`` with the member's mode, that mode's
    calibrated rho (when the checkpoint records one), then the member's ``overrides``."""
    out = []
    for mode, g in zip(modes, overrides):
        defaults = {"rho": calibrated[mode]} if mode in calibrated and mode != "none" else {}
        out.append(base.replace(mode=mode, **{**defaults, **g}))
    return out


class SceneRunner:
    """One worker's model, envs and closed loop, built once and handed scenes one at a time.

    What it builds depends only on :meth:`loop_key` of a spec (task, checkpoint, camera, the
    batch's modes and guidance, backend); a spec that differs only in its obstacle, placement,
    perturbation or step cap reuses them, so a calibration's obstacles share one build.
    """

    def __init__(self, spec: EvalSpec) -> None:
        import torch

        from policy import load_model
        from sim import Env
        from studio.closed_loop import ClosedLoop, env_options

        torch.set_num_threads(1)
        self.key = self.loop_key(spec)
        model = load_model(spec.checkpoint)
        params = member_guidance(model.config.guidance, model.calibrated_rho, spec.modes, spec.guidance)
        self.envs: list[Any] = []
        try:
            for _ in spec.modes:
                self.envs.append(Env(spec.task, camera=spec.camera, **env_options(model.config)))
            self.loop = ClosedLoop(model, self.envs, guidance=params, record_history=False, backend=spec.backend)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def loop_key(spec: EvalSpec) -> tuple:
        return (spec.task, spec.checkpoint, spec.camera, spec.modes, repr(spec.guidance), spec.backend)

    def run(self, spec: EvalSpec, seed: int) -> list[dict[str, Any]]:
        """One scene: ``seed`` with ``spec``'s obstacle, every mode of the batch; one record per mode."""
        from sim import ObstacleRequest

        if self.loop_key(spec) != self.key:
            raise ValueError("SceneRunner.run: this spec needs another model or batch; build a new runner")
        placed = dict(spec.scenes)
        if seed in placed:
            obstacles = [ObstacleRequest(**placed[seed])]
        elif spec.obstacle:
            obstacles = [ObstacleRequest.parse(spec.obstacle, spec.at, scale=spec.obstacle_scale)]
        else:
            obstacles = []
        self.loop.reset(seed, obstacles=obstacles, perturb=spec.perturb, noise_seed=seed)
        figures = self.loop.run(spec.max_steps or self.envs[0].max_steps)
        spilled = [side.env.task.spilled(side.env) for side in self.loop.sides]
        return [
            {"seed": int(seed), "mode": m, "success": bool(f.success), "steps": f.step,
             "collision_steps": f.collisions, "collision_parts": f.collision_parts,
             "collision_phases": f.collision_phases, "collision_free": f.collisions == 0,
             "min_clearance": None if not math.isfinite(f.min_clearance) else round(f.min_clearance, 4),
             "reason": f.reason, "max_step": round(f.max_step, 4), "spilled": n_spilled}
            for m, f, n_spilled in zip(spec.modes, figures, spilled)
        ]

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs = []


def _episode_chunk(spec: EvalSpec, seeds: Sequence[int]) -> list[list[dict[str, Any]]]:
    """Run ``seeds``; per seed, one record per mode."""
    runner = SceneRunner(spec)
    try:
        return [runner.run(spec, seed) for seed in seeds]
    finally:
        runner.close()


def run_episodes(spec: EvalSpec, seeds: Sequence[int], *, workers: int = 1,
                 engine: Any = None) -> list[list[dict[str, Any]]]:
    """Per seed (in order), the per-mode records; ``workers`` > 1 spreads seeds over processes.

    ``engine``: an opened engine with ``run(spec, seeds)`` (``studio.scale.RayEngine``) that
    runs each seed as one task instead; this module never imports one.
    """
    seeds = list(seeds)
    if engine is not None:
        return engine.run(spec, seeds)
    if workers <= 1 or len(seeds) <= 1:
        return _episode_chunk(spec, seeds)
    chunks = [seeds[i::workers] for i in range(workers)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        parts = list(pool.map(_episode_chunk, [spec] * workers, chunks))
    by_seed = {recs[0]["seed"]: recs for part in parts for recs in part}
    return [by_seed[s] for s in seeds]


def success_report(spec: EvalSpec, seeds: Sequence[int], *, workers: int = 1, engine: Any = None) -> dict[str, Any]:
    records = [r[0] for r in run_episodes(spec, seeds, workers=workers, engine=engine)]
    from studio.closed_loop import resolve_backend

    return {
        "task": spec.task,
        "checkpoint": spec.checkpoint,
        "backend": resolve_backend(spec.backend),
        "camera": spec.camera,
        "perturb": spec.perturb,
        "episodes": len(records),
        "success_rate": sum(r["success"] for r in records) / max(len(records), 1),
        "per_episode": records,
    }


def blocked_spec(spec: EvalSpec, obstacle: str, start: int, n: int) -> tuple[EvalSpec, list[int], dict[str, Any]]:
    """``spec`` with ``obstacle`` placed by the blocked-path rule on the first ``n`` accepted
    scenes from seed ``start``: the spec, those seeds, and the placement record for the report."""
    from sim.blocked_path import accepted_scenes

    accepted, rejected = accepted_scenes(spec.task, obstacle, start, n)
    scenes = tuple((v.seed, v.request().to_dict()) for v in accepted)
    record = {
        "rule": "blocked",
        "tried": len(accepted) + len(rejected),
        "accepted": [v.to_dict() for v in accepted],
        "rejected": [{"seed": v.seed, "reason": v.reason} for v in rejected],
    }
    return replace(spec, obstacle=obstacle, at=None, scenes=scenes), [v.seed for v in accepted], record


def slide_clear_spec(spec: EvalSpec, obstacle: str, start: int, n: int) -> tuple[EvalSpec, list[int], dict[str, Any]]:
    """``spec`` with ``obstacle`` placed by the slide rule kept clear of the robot at rest
    (``slide_clear``) on the first ``n`` seeds from ``start`` where the rule finds a place; a
    seed where none is within reach is skipped, never moved elsewhere. Returns the spec, those
    seeds and the placement record for the report, as :func:`blocked_spec` does."""
    from sim import Env, ObstacleRequest

    request = ObstacleRequest.parse(obstacle, scale=spec.obstacle_scale, clear_robot=True)
    env = Env(spec.task, render=False)
    accepted: list[tuple[int, dict[str, Any]]] = []
    rejected: list[dict[str, Any]] = []
    try:
        seed = start
        while len(accepted) < n and seed < start + 10 * n + 20:
            try:
                env.reset(seed, obstacles=[request])
            except ValueError as exc:
                rejected.append({"seed": seed, "reason": str(exc)})
            else:
                xy = env.object_position(env.names_by_role("obstacle")[0])[:2]
                accepted.append((seed, replace(request, at=(round(float(xy[0]), 4), round(float(xy[1]), 4))).to_dict()))
            seed += 1
    finally:
        env.close()
    if len(accepted) < n:
        raise ValueError(f"the slide_clear rule placed {obstacle!r} clear of the robot in only {len(accepted)} of "
                         f"{len(accepted) + len(rejected)} {spec.task} scenes from seed {start}; asked for {n}: "
                         "use fewer episodes or --placement slide")
    record = {"rule": "slide_clear", "tried": len(accepted) + len(rejected),
              "accepted": [{"seed": s, "at": r["at"]} for s, r in accepted], "rejected": rejected}
    return replace(spec, obstacle=obstacle, at=None, scenes=tuple(accepted)), [s for s, _ in accepted], record


def avoidance_report(spec: EvalSpec, seeds: Sequence[int], *, workers: int = 1, engine: Any = None,
                     placement: dict[str, Any] | None = None) -> dict[str, Any]:
    """Per mode, success and collisions over ``seeds``; ``placement`` (from :func:`blocked_spec`)
    is recorded in the report as the scenes' placement rule (default: the slide rule, or ``at``)."""
    from policy import GuidanceParams, calibrated_rho, read_checkpoint_config

    meta = read_checkpoint_config(spec.checkpoint)
    used = member_guidance(GuidanceParams.from_dict(meta["config"]["guidance"]), calibrated_rho(meta),
                           spec.modes, spec.guidance)
    per_seed = run_episodes(spec, seeds, workers=workers, engine=engine)
    results = []
    for i, mode in enumerate(spec.modes):
        recs = [r[i] for r in per_seed]
        n = max(len(recs), 1)
        results.append({
            "mode": mode,
            "guidance": used[i].to_dict(),
            "episodes": len(recs),
            "success": sum(r["success"] for r in recs) / n,
            "collision_free": sum(r["collision_free"] for r in recs) / n,
            "success_and_collision_free": sum(r["success"] and r["collision_free"] for r in recs) / n,
        })
    rule = placement or {"rule": "at" if spec.at is not None else "slide"}
    from studio.closed_loop import resolve_backend

    return {"task": spec.task, "checkpoint": spec.checkpoint, "backend": resolve_backend(spec.backend),
            "obstacle": spec.obstacle, "at": spec.at,
            "obstacle_scale": spec.obstacle_scale, "placement": rule, "seeds": [int(s) for s in seeds],
            "results": results, "per_episode": per_seed}


def calibrate_report(spec: EvalSpec, obstacles: Sequence[str], rhos: Sequence[float], seeds: Sequence[int],
                     *, workers: int = 1, engine: Any = None, placement: str = "slide") -> dict[str, Any]:
    """Each guided mode's best rho: success_and_collision_free over ``obstacles`` x ``seeds``.

    Every (mode, rho) pair is one member of the same batched closed loop, so the grid meets
    the same scenes and noise. A tie on that rate goes to the higher collision-free rate, then
    the higher success rate, then the smaller rho (the gentler push): on scenes where no rho
    both clears and succeeds, the rate alone would always pick the gentlest. ``spec.modes``
    are the guided modes to calibrate; ``spec.guidance`` holds one override dict for all.
    ``placement`` ``blocked`` (or ``slide_clear``): per obstacle, the first ``len(seeds)``
    accepted scenes of that rule from ``seeds[0]`` on (the evaluation's rule on the calibration
    seeds).
    """
    members = [(m, float(r)) for m in spec.modes for r in rhos]
    common = spec.guidance[0] if spec.guidance else {}
    records: dict[str, list[dict[str, Any]]] = {f"{m}@{r:g}": [] for m, r in members}
    used_seeds: dict[str, list[int]] = {}
    for obstacle in obstacles:
        sub = replace(spec, obstacle=obstacle, modes=tuple(m for m, _ in members),
                      guidance=tuple({**common, "rho": r} for _, r in members))
        these = list(seeds)
        if placement == "blocked":
            sub, these, _ = blocked_spec(sub, obstacle, these[0], len(these))
        elif placement == "slide_clear":
            sub, these, _ = slide_clear_spec(sub, obstacle, these[0], len(these))
        used_seeds[obstacle] = these
        for recs in run_episodes(sub, these, workers=workers, engine=engine):
            for (m, r), rec in zip(members, recs):
                records[f"{m}@{r:g}"].append(rec)

    def rate(key: str, pick) -> float:
        return sum(bool(pick(rec)) for rec in records[key]) / max(len(records[key]), 1)

    table = {key: rate(key, lambda rec: rec["success"] and rec["collision_free"]) for key in records}
    parts = {key: {"success": rate(key, lambda rec: rec["success"]),
                   "collision_free": rate(key, lambda rec: rec["collision_free"])} for key in records}
    best = {}
    for mode in spec.modes:
        ranked = sorted(rhos, key=lambda r: (-table[f"{mode}@{float(r):g}"],
                                             -parts[f"{mode}@{float(r):g}"]["collision_free"],
                                             -parts[f"{mode}@{float(r):g}"]["success"], r))
        best[mode] = float(ranked[0])
    from studio.closed_loop import resolve_backend

    return {"task": spec.task, "checkpoint": spec.checkpoint, "backend": resolve_backend(spec.backend),
            "obstacles": list(obstacles),
            "obstacle_scale": spec.obstacle_scale, "placement": placement, "seeds": [int(s) for s in seeds],
            "seeds_per_obstacle": used_seeds, "grid": [float(r) for r in rhos],
            "guidance": common, "score": table, "rates": parts, "rho": best}


def default_checkpoint(task: str) -> Path | None:
    """The shipped checkpoint of ``task`` from the skill registry (None when none ships)."""
    from studio.skills import SKILLS

    for skill in SKILLS.values():
        if skill.task == task and skill.checkpoint is not None:
            return skill.checkpoint
    return None
