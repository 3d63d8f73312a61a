"""Benchmarks of the policy: inference latency per backend and mode, and the guidance problem.

- :func:`bench_policy`: one closed-loop inference (encoder + K denoising steps) at batch 1
  and 2 on the default preset, per backend, scheduler, guidance mode, cost and ``c_ob``. ``Q*`` is set
  far beyond the trajectory's size, so the hinge is active at every step and every
  waypoint (guidance never looks free by accident).
- :func:`bench_guidance`: the controlled problem of :mod:`policy.controlled` as a table,
  each mode at its own best ρ from a sweep on calibration seeds disjoint from the
  reported seeds.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from .backends import BACKENDS, make_denoiser
from .config import C_OB_KINDS, COST_KINDS, GuidanceParams, PolicyConfig
from .controlled import ControlledProblem, evaluate, train_controlled
from .diffusion import POINTS, STATE, DiffusionPolicyModel
from .guidance import CLOUD_POINTS
from .normalizer import LinearNormalizer

SCHEDULES = (("ddpm", 100), ("ddim", 16))
SHIPPED_CONTROLLED = Path(__file__).resolve().parent / "data" / "controlled"
MODES = (("none", None), ("noisy", None), ("clean", "exact"), ("clean", "cheap"))


def gflop_per_forward(model: DiffusionPolicyModel) -> float:
    """GFLOP of one U-Net forward at batch 1 (torch's FLOP counter: matmuls and convolutions)."""
    from torch.utils.flop_counter import FlopCounterMode

    cfg = model.config
    args = (torch.zeros(1, cfg.horizon, cfg.action_dim), torch.zeros(1, dtype=torch.long),
            torch.zeros(1, cfg.global_cond_dim))
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        model.unet(*args)
    return counter.get_total_flops() / 1e9


def _untrained_model(preset: str) -> DiffusionPolicyModel:
    cfg = PolicyConfig(unet_preset=preset)
    unit = lambda d: LinearNormalizer(torch.zeros(d), torch.ones(d) * 0.2)  # noqa: E731
    return DiffusionPolicyModel(cfg, action_normalizer=unit(10), state_normalizer=unit(10),
                                points_normalizer=unit(3)).eval()


def _time(fn: Callable[[], Any], repeats: int) -> tuple[float, float]:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000)
    return float(np.percentile(times, 50)), float(np.percentile(times, 90))


def _held_offsets(batch: int, n: int = 64) -> np.ndarray:
    """``(batch, n, 3)`` points of a held bottle-sized object below the gripper (end-effector
    frame): a cylinder of radius 3 cm from 2 to 20 cm along the gripper's axis."""
    rng = np.random.default_rng(1)
    angle, depth = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.02, 0.20, n)
    pts = np.stack([0.03 * np.cos(angle), 0.03 * np.sin(angle), depth], axis=-1).astype(np.float32)
    return np.repeat(pts[None], batch, axis=0)


# The backends timed by name; bf16 is timed as a setting of openvino-loop (LOOP_VARIANTS).
TIMED_BACKENDS = tuple(b for b in BACKENDS if b != "openvino-loop-bf16")
LOOP_BACKENDS = ("onnx-loop", "openvino-loop", "openvino-loop-bf16")  # with a one-call DDIM loop

# The one-graph backends' other settings. They and the one-graph backends at their defaults are
# timed on the rows a backend can change: the unguided ones (the whole loop in one call), noisy
# and the cheap gradient with the paper's cost (per-step calls); the exact gradient runs the
# torch network on every backend.
LOOP_VARIANTS = (("onnx-loop", {"threads": 1}), ("onnx-loop", {"spinning": False}),
                 ("openvino-loop", {"threads": 1}), ("openvino-loop", {"precision": "bf16"}))


def _variants(backends: tuple[str, ...], spinning: tuple[bool, ...], threads: int) -> list[tuple[str, dict, bool]]:
    """``(backend, settings, every row)`` to time: torch, onnx per spinning setting, each one-graph
    backend at its defaults and in :data:`LOOP_VARIANTS`."""
    out = [("torch", {}, True)] if "torch" in backends else []
    out += [("onnx", {"spinning": spin}, True) for spin in spinning if "onnx" in backends]
    for backend in (b for b in backends if b in LOOP_BACKENDS):
        out.append((backend, {}, False))
        out += [(backend, settings, False) for name, settings in LOOP_VARIANTS if name == backend]
    return out


def _openvino_missing() -> str | None:
    try:
        import openvino  # noqa: F401
    except ImportError:
        return "openvino is not installed (`pip install openvino`, part of `make setup`)"
    return None


def bench_policy(*, preset: str = "default", threads: int = 2, repeats_ddim: int = 20, repeats_ddpm: int = 5,
                 backends: tuple[str, ...] = TIMED_BACKENDS, schedulers: tuple[str, ...] = ("ddpm", "ddim"),
                 spinning: tuple[bool, ...] = (True,)) -> dict[str, Any]:
    """Latency of one inference: ``{"threads", "model": {...}, "results": [rows]}`` (ms).

    Clean-mode rows come with each cost (``ee``; ``carried``, 64 held points) and each ``c_ob``
    (``once``; ``per_waypoint``, a full obstacle cloud). ``spinning``: ONNX Runtime's thread
    spinning settings to time (one set of onnx rows each, marked ``"spinning"``). The one-graph
    backends (``*-loop``) time DDIM only (their loop is DDIM's), at their defaults and in each of
    :data:`LOOP_VARIANTS` (rows marked ``"intra_op_threads"``, ``"spinning"`` or ``"precision"``);
    a row marked ``"history": true`` also records the denoising history, as the studio does.
    ``"encoder"``: the observation encoder's share (torch, once per inference). The openvino rows are left out, with a note in ``"skipped"``, when openvino is missing."""
    torch.set_num_threads(threads)
    model = _untrained_model(preset)
    cfg = model.config
    rng = np.random.default_rng(0)
    obs1 = {POINTS: rng.normal(0, 0.1, (1, cfg.n_obs_steps, cfg.n_points, 3)).astype(np.float32),
            STATE: rng.normal(0, 0.1, (1, cfg.n_obs_steps, cfg.state_dim)).astype(np.float32)}
    obs2 = {k: np.concatenate([v, v]) for k, v in obs1.items()}
    c_ob = np.zeros(3, dtype=np.float32)
    cloud = rng.normal(0, 0.1, (2, CLOUD_POINTS, 3)).astype(np.float32)  # for c_ob = per_waypoint (a full search)
    held = _held_offsets(2)
    info = {"preset": preset, "down_dims": list(cfg.down_dims),
            "params": sum(p.numel() for p in model.parameters()), "gflop_per_forward": round(gflop_per_forward(model), 4)}
    skipped = {}
    if any(b.startswith("openvino") for b in backends) and (why := _openvino_missing()):
        skipped = {b: why for b in backends if b.startswith("openvino")}
        backends = tuple(b for b in backends if b not in skipped)
    results = []
    for backend, settings, every in _variants(backends, spinning, threads):
        denoiser = make_denoiser(model, backend, **{"threads": threads, **settings})
        marks = {"intra_op_threads": settings["threads"]} if "threads" in settings else {}
        if backend.startswith("onnx"):
            marks["spinning"] = settings.get("spinning", True)
        if "precision" in settings:
            marks["precision"] = settings["precision"]
        for kind, steps in [(k, n) for k, n in SCHEDULES if k in schedulers]:
            if backend in LOOP_BACKENDS and kind != "ddim":
                continue  # the one-graph loop is DDIM's; DDPM runs as the per-step backend would
            repeats = repeats_ddim if kind == "ddim" else repeats_ddpm
            cases = _guided_cases(kind, steps) if every else [
                c for c in _guided_cases(kind, steps) if c[0].mode in ("none", "noisy") or
                (c[0].grad == "cheap" and c[0].cost == "ee" and c[0].c_ob == "once")]
            for g, batch in cases:
                obs, guidance = (obs1, g) if batch == 1 else (obs2, [g, None])
                p50, p90 = _time(lambda: model.sample(obs, guidance=guidance, c_ob=c_ob, seed=0, denoiser=denoiser,
                                                      carried=held[:batch], obstacle_cloud=cloud[:batch]), repeats)
                row = {"backend": backend, "scheduler": kind, "steps": steps, "mode": g.mode, "batch": batch,
                       "ms_p50": round(p50, 2), "ms_p90": round(p90, 2)}
                if g.mode == "clean":
                    row["grad"] = g.grad
                    if g.grad == "exact" and backend != "torch":
                        row["note"] = "exact gradient runs the torch network"
                if g.cost != "ee":
                    row["cost"] = g.cost
                if g.c_ob != "once":
                    row["c_ob"] = g.c_ob
                results.append({**row, **marks})
            results += _project_rows(model, denoiser, kind, steps, obs1, obs2, c_ob, held, rng, repeats, backend, marks)
    with torch.no_grad():  # the encoder runs once per inference, in torch, before any backend
        encoder = {f"batch{b}_ms_p50": round(_time(lambda: model.encode_obs(o), repeats_ddim)[0], 2)
                   for b, o in ((1, obs1), (2, obs2))}
    doc = {"threads": threads, "model": info, "encoder": encoder, "results": results}
    if skipped:
        doc["skipped"] = skipped
    return doc


def _guided_cases(kind: str, steps: int) -> list[tuple[GuidanceParams, int]]:
    """Each mode's guidance and batch (batch 2 = one guided + one unguided member, side by side)."""
    cases = []
    for mode, grad in MODES:
        # clean mode also with the held object's points and with each waypoint's own C_ob
        shapes = [(c, p) for c in COST_KINDS for p in C_OB_KINDS] if mode == "clean" else [("ee", "once")]
        for cost, point in shapes:
            g = GuidanceParams(mode=mode, grad=grad or "exact", rho=0.01, q_star=1e3, scheduler=kind,
                               steps=steps, cost=cost, c_ob=point)
            cases += [(g, batch) for batch in (1, 2) if batch == 1 or mode == "clean"]
    return cases


def _project_rows(model: DiffusionPolicyModel, denoiser: Any, kind: str, steps: int, obs1: dict, obs2: dict,
                  c_ob: np.ndarray, held: np.ndarray, rng: np.random.Generator, repeats: int, backend: str,
                  marks: dict[str, Any]) -> list[dict[str, Any]]:
    """Mode project (beyond the paper): sampled unguided, then corrected; the obstacle cloud lies
    on the plan, so the correction runs, with 64 held points and 13 arm spheres (their inverse
    kinematics is the closed loop's and is not timed here). Batch 2 with the history too: the
    studio's default side-by-side inference."""
    arm = lambda i, plan: np.tile(np.array([[0.0, 0.0, 0.1 * k] for k in range(13)], np.float32),  # noqa: E731
                                  (len(plan), 1, 1))
    g = GuidanceParams(mode="project", scheduler=kind, steps=steps)
    rows = []
    for batch, history in ((1, False), (2, False), (2, True)):
        obs, guidance = (obs1, g) if batch == 1 else (obs2, [g, None])
        plan = model.sample(obs1, seed=0, denoiser=denoiser).actions[0, :, :3]
        on_plan = (plan[rng.integers(0, len(plan), CLOUD_POINTS)] + rng.normal(0, 0.01, (CLOUD_POINTS, 3)))
        blocking = np.repeat(on_plan[None].astype(np.float32), 2, axis=0)
        iterations = []

        def run() -> None:
            out = model.sample(obs, guidance=guidance, c_ob=c_ob, seed=0, denoiser=denoiser, carried=held[:batch],
                               obstacle_cloud=blocking[:batch], arm=arm, return_history=history)
            iterations.append(out.projection[0].iterations)

        p50, p90 = _time(run, repeats)
        row = {"backend": backend, "scheduler": kind, "steps": steps, "mode": "project", "batch": batch,
               "ms_p50": round(p50, 2), "ms_p90": round(p90, 2), "iterations_median": int(np.median(iterations)),
               "note": "arm spheres given; their IK runs in the closed loop"}
        if history:
            row["history"] = True
        rows.append({**row, **marks})
    return rows


def bench_guidance(
    *,
    model: DiffusionPolicyModel | None = None,
    checkpoint: str | Path | None = None,
    train_steps: int = 3000,
    rho_grid: tuple[float, ...] = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0),
    n_calibration: int = 50,
    n_samples: int = 100,
    threads: int = 2,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The controlled guidance problem as a table (see module docstring).

    The model: ``model``, else ``checkpoint``, else the shipped one (``policy/data/controlled``,
    regenerated by ``python -m policy.controlled``), else one trained for ``train_steps``.
    """
    from .checkpoint import load_model

    torch.set_num_threads(threads)
    problem = ControlledProblem()
    source = "given"
    if model is None:
        if checkpoint is None and SHIPPED_CONTROLLED.is_dir():
            checkpoint = SHIPPED_CONTROLLED
        if checkpoint is not None:
            model, source = load_model(checkpoint), str(checkpoint)
        else:
            model = train_controlled(problem, problem.config(), steps=train_steps)
            source = f"trained {train_steps} steps"
    calibration = list(range(n_calibration))
    reported = list(range(100_000, 100_000 + n_samples))
    results = []
    for kind, steps in SCHEDULES:
        rows = [("none", "exact", True)] + [
            (mode, grad, last) for mode, grad in (("noisy", "exact"), ("clean", "exact"), ("clean", "cheap"))
            for last in (True, False)
        ]
        for mode, grad, last in rows:
            base = GuidanceParams(mode=mode, grad=grad, q_star=problem.q_star, scheduler=kind, steps=steps,
                                  last_step=last, rho=0.0)
            best_rho, best = 0.0, None
            if mode != "none":
                for rho in rho_grid:
                    score = evaluate(model, problem, base.replace(rho=rho), calibration)
                    if best is None or (score["clear_rate"], score["mean_min_dist"]) > (best["clear_rate"], best["mean_min_dist"]):
                        best_rho, best = rho, score
            final = evaluate(model, problem, base.replace(rho=best_rho), reported)
            row = {"scheduler": kind, "steps": steps, "mode": mode, "last_step": last, "rho": best_rho,
                   "clear_rate": final["clear_rate"], "mean_min_dist": round(final["mean_min_dist"], 4)}
            if mode == "clean":
                row["grad"] = grad
            if best is not None:
                row["calibration_clear_rate"] = best["clear_rate"]
            results.append(row)
            if progress:
                progress(str(row))
    return {
        "rho": {"grid": list(rho_grid), "selection": f"best clear rate on calibration seeds 0..{n_calibration - 1}"},
        "q_star": problem.q_star,
        "radius": problem.radius,
        "samples_per_row": n_samples,
        "model": source,
        "results": results,
    }
