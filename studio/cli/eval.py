"""`lan-o3dp eval success|avoidance|calibrate|probe`: a checkpoint's success rate, its obstacle
avoidance per guidance mode, rho calibration, and the spread guidance can act on, in the
simulated workcell (see studio/evaluation.py and policy/probe.py)."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from typing import Any, Iterator

from studio.cli import CliError, add_backend_flag, add_json_flag, emit

MODES = ("none", "noisy", "clean", "project")  # project: beyond the paper (policy/projection.py)


def _checkpoint(args: argparse.Namespace) -> str:
    from studio.evaluation import default_checkpoint

    if args.checkpoint:
        return args.checkpoint
    path = default_checkpoint(args.task)
    if path is None:
        raise CliError(f"no checkpoint ships for task {args.task!r}; pass --checkpoint RUN_DIR/checkpoint (from lan-o3dp train)")
    return str(path)


def _check(args: argparse.Namespace) -> str:
    from policy import CheckpointError, load_model, read_checkpoint_config
    from sim.tasks import task_names

    if args.task not in task_names():
        raise CliError(f"unknown task {args.task!r}; tasks: {', '.join(task_names())}")
    ckpt = _checkpoint(args)
    try:
        meta = read_checkpoint_config(ckpt)
        trained = meta.get("config", {}).get("task")
        if trained and trained != args.task:
            raise CliError(f"checkpoint {ckpt} was trained on task {trained!r}, not {args.task!r}")
        load_model(ckpt)  # weights too: a truncated file fails here, not in a worker
    except CheckpointError as exc:
        raise CliError(str(exc)) from None
    return ckpt


def _engine_flags(args: argparse.Namespace) -> None:
    """Refuse flag combinations that would be silently ignored."""
    if args.engine == "local" and args.ray_address is not None:
        raise CliError("--ray-address needs --engine ray (the local engine runs a process pool on this machine)")


@contextlib.contextmanager
def _engine(args: argparse.Namespace, scenes: int) -> Iterator[Any]:
    """None for the local engine (the report's own process pool), else an opened RayEngine over
    ``scenes`` scenes, shut down on the way out. Ray is imported only here, only for ``ray``."""
    _engine_flags(args)
    if args.engine == "local":
        yield None
        return
    from studio.scale import RayEngine, ScaleError

    try:
        with RayEngine(args.workers, args.ray_address, total=scenes) as engine:
            yield engine
    except ScaleError as exc:
        raise CliError(str(exc)) from None


def _workers(args: argparse.Namespace) -> int:
    return args.workers or 1


def _run(report, spec, args: argparse.Namespace) -> dict:
    """Run a report; scene errors a user caused (no room for the obstacle, ...) exit 2."""
    try:
        with _engine(args, args.episodes) as engine:
            return report(spec, _seeds(args), workers=_workers(args), engine=engine)
    except ValueError as exc:
        raise CliError(f"evaluation of {args.task} stopped: {exc}") from None


def _seeds(args: argparse.Namespace) -> range:
    return range(args.seed, args.seed + args.episodes)


def _success(args: argparse.Namespace) -> int:
    from studio.evaluation import EvalSpec, success_report

    _engine_flags(args)
    spec = EvalSpec(task=args.task, checkpoint=_check(args), camera=args.camera, perturb=args.perturb, backend=args.backend,
                    max_steps=args.max_steps)
    t0 = time.perf_counter()
    doc = _run(success_report, spec, args)
    doc["seconds"] = round(time.perf_counter() - t0, 1)
    emit(args, doc, f"{args.task}: success {doc['success_rate']:.0%} over {doc['episodes']} episodes (seeds {args.seed}..{args.seed + args.episodes - 1})")
    return 0


def _parse_at(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise CliError(f"--at must be x,y in metres (e.g. 0.5,0.0), got {text!r}") from None
    return (x, y)


def _per_mode(values: str | None, modes: list[str], name: str) -> list[float | None]:
    """'0.05' (all modes) or 'noisy=0.1,clean=0.02' -> one value per mode (None = default)."""
    if values is None:
        return [None] * len(modes)
    if "=" not in values:
        try:
            v = float(values)
        except ValueError:
            raise CliError(f"--{name} must be a number or mode=value pairs, got {values!r}") from None
        return [v] * len(modes)
    table = {}
    for pair in values.split(","):
        mode, _, v = pair.partition("=")
        if mode not in modes:
            raise CliError(f"--{name}: {mode!r} is not one of the evaluated modes ({', '.join(modes)})")
        try:
            table[mode] = float(v)
        except ValueError:
            raise CliError(f"--{name}: {pair!r} needs a number after '='") from None
    return [table.get(m) for m in modes]


def _placement(args: argparse.Namespace) -> str:
    """The placement rule: as given, else blocked where the task has a transfer to block, else slide."""
    from sim.blocked_path import PLACEMENT_TASKS

    if args.placement is not None:
        return args.placement
    return "blocked" if args.task in PLACEMENT_TASKS else "slide"


def _blocked_only(args: argparse.Namespace) -> None:
    from sim.blocked_path import PLACEMENT_TASKS

    if args.obstacle_scale != 1.0:
        raise CliError("--obstacle-scale applies to --placement slide; the blocked-path rule sizes low obstacles itself")
    if args.task not in PLACEMENT_TASKS:
        raise CliError(f"the blocked-path rule places obstacles on a grasp-to-place transfer, which {args.task!r} has not; "
                       f"tasks: {', '.join(PLACEMENT_TASKS)} (or --placement slide, or --at x,y)")


def _avoidance(args: argparse.Namespace) -> int:
    from sim import ObstacleRequest
    from studio.evaluation import EvalSpec, avoidance_report, blocked_spec, slide_clear_spec

    _engine_flags(args)
    ckpt = _check(args)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        raise CliError(f"--modes takes {', '.join(MODES)} (comma-separated), got {args.modes!r}")
    at = _parse_at(args.at)
    try:
        ObstacleRequest.parse(args.obstacle, at, scale=args.obstacle_scale)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    rhos = _per_mode(args.rho, modes, "rho")
    common = _guidance_flags(args)
    guidance = []
    for mode, rho in zip(modes, rhos):
        g = dict(common, **({"rho": rho} if rho is not None else {}))
        _validate(mode, g)
        guidance.append(g)
    rule = _placement(args)
    spec = EvalSpec(task=args.task, checkpoint=ckpt, camera=args.camera, obstacle=args.obstacle, at=at,
                    obstacle_scale=args.obstacle_scale, modes=tuple(modes), guidance=tuple(guidance), backend=args.backend,
                    max_steps=args.max_steps)
    t0 = time.perf_counter()
    if at is None and rule in ("blocked", "slide_clear"):
        if rule == "blocked":
            _blocked_only(args)
        pick = blocked_spec if rule == "blocked" else slide_clear_spec
        try:
            spec, seeds, placement = pick(spec, args.obstacle, args.seed, args.episodes)
            with _engine(args, len(seeds)) as engine:
                doc = avoidance_report(spec, seeds, workers=_workers(args), engine=engine, placement=placement)
        except ValueError as exc:
            raise CliError(f"evaluation of {args.task} stopped: {exc}") from None
    else:
        doc = _run(avoidance_report, spec, args)
    doc["seconds"] = round(time.perf_counter() - t0, 1)
    lines = [f"{r['mode']:<6} success {r['success']:.0%}  collision-free {r['collision_free']:.0%}  both {r['success_and_collision_free']:.0%}" for r in doc["results"]]
    emit(args, doc, "\n".join(lines))
    return 0


def _validate(mode: str, g: dict) -> None:
    from policy import GuidanceParams

    try:
        GuidanceParams(mode=mode, **g)  # validate with the schema's own messages
    except (TypeError, ValueError) as exc:
        raise CliError(f"guidance for mode {mode}: {exc}") from None


def _guidance_flags(args: argparse.Namespace) -> dict:
    return {k: v for k, v in {
        "q_star": args.q_star, "steps": args.steps, "scheduler": args.scheduler, "grad": args.grad,
        "clip": args.clip, "window": args.window, "xy_only": True if args.xy_only else None,
        "last_step": False if args.no_last_step else None, "cost": args.cost, "c_ob": args.c_ob,
        "margin": args.margin, "smooth": args.smooth, "execute": args.execute,
        "hysteresis": False if args.no_hysteresis else None, "arm": args.arm,
        "fill": True if args.fill else None,
    }.items() if v is not None}


def _calibrate(args: argparse.Namespace) -> int:
    from policy import write_guidance_calibration
    from sim import ObstacleRequest
    from studio.evaluation import CALIBRATION_SEED, EVAL_SEED, EvalSpec, calibrate_report

    _engine_flags(args)
    ckpt = _check(args)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in ("noisy", "clean") for m in modes):
        raise CliError(f"--modes takes the guided modes noisy, clean (comma-separated), got {args.modes!r}")
    obstacles = [o.strip() for o in args.obstacles.split(",") if o.strip()]
    if not obstacles:
        raise CliError(f"--obstacles needs at least one category or .obj/.stl path, got {args.obstacles!r}")
    try:
        for o in obstacles:
            ObstacleRequest.parse(o, scale=args.obstacle_scale)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    try:
        rhos = sorted({float(r) for r in args.rhos.split(",") if r.strip()})
    except ValueError:
        raise CliError(f"--rhos must be metres >= 0, comma-separated, got {args.rhos!r}") from None
    if not rhos or any(r < 0 for r in rhos):
        raise CliError(f"--rhos must be metres >= 0, comma-separated, got {args.rhos!r}")
    seeds = _seeds(args)
    if seeds.start < CALIBRATION_SEED and seeds.stop > EVAL_SEED:
        print(f"warning: calibration seeds {seeds.start}..{seeds.stop - 1} overlap the evaluation seeds "
              f"({EVAL_SEED}..{CALIBRATION_SEED - 1}); calibrate from --seed {CALIBRATION_SEED}", file=sys.stderr)
    common = _guidance_flags(args)
    for m in modes:
        _validate(m, common)
    spec = EvalSpec(task=args.task, checkpoint=ckpt, camera=args.camera, obstacle_scale=args.obstacle_scale,
                    modes=tuple(modes), guidance=(common,), backend=args.backend, max_steps=args.max_steps)
    t0 = time.perf_counter()
    placement = _placement(args)
    if placement == "blocked":
        _blocked_only(args)
    try:
        with _engine(args, len(seeds) * len(obstacles)) as engine:
            doc = calibrate_report(spec, obstacles, rhos, seeds, workers=_workers(args), engine=engine, placement=placement)
    except ValueError as exc:
        raise CliError(f"calibration of {args.task} stopped: {exc}") from None
    doc["seconds"] = round(time.perf_counter() - t0, 1)
    if args.write:
        write_guidance_calibration(ckpt, {k: doc[k] for k in ("rho", "grid", "obstacles", "obstacle_scale", "placement", "seeds",
                                                              "seeds_per_obstacle", "guidance", "score")})
        doc["written"] = ckpt
    lines = [f"{m}: best rho {doc['rho'][m]:g} (" + ", ".join(f"{r:g}: {doc['score'][f'{m}@{r:g}']:.0%}" for r in rhos) + ")" for m in modes]
    emit(args, doc, "\n".join(lines) + (f"\nwritten to {ckpt}/config.json" if args.write else ""))
    return 0


def _probe(args: argparse.Namespace) -> int:
    if args.engine != "local" or args.ray_address is not None:
        raise CliError("eval probe runs in this process; --engine ray and --ray-address apply to success, avoidance and calibrate")
    import numpy as np
    import torch

    from policy import load_model
    from policy.probe import probe
    from sim import Env
    from studio.closed_loop import ClosedLoop, env_options

    ckpt = _check(args)
    if args.noise_seeds < 2:
        raise CliError(f"--noise-seeds must be at least 2 (a spread needs two samples), got {args.noise_seeds}")
    if not args.push > 0:
        raise CliError(f"--push must be a positive distance in metres, got {args.push}")
    if args.steps_before < 0:
        raise CliError(f"--steps-before must be 0 or more control steps, got {args.steps_before}")
    torch.set_num_threads(2)
    model = load_model(ckpt)
    t0 = time.perf_counter()
    scenes = []
    with Env(args.task, camera=args.camera, **env_options(model.config)) as env:
        loop = ClosedLoop(model, [env], guidance=[model.config.guidance.replace(mode="none")], record_history=False)
        for seed in _seeds(args):
            loop.reset(seed, noise_seed=seed)
            loop.run(args.steps_before)
            history = list(loop.sides[0].history)[-model.config.n_obs_steps:]
            history = [history[0]] * (model.config.n_obs_steps - len(history)) + history  # pad at the start
            obs = {k: np.stack([h[k] for h in history])[None] for k in history[0]}
            g = model.config.guidance
            result = probe(model, obs, seeds=args.noise_seeds, push=args.push, scheduler=g.scheduler, steps=g.steps)
            scenes.append({"seed": seed, "control_step": loop.control_step, **result.to_dict()})
    survival = np.mean([sc["survival"] for sc in scenes], axis=0)
    doc = {"task": args.task, "checkpoint": ckpt, "steps_before": args.steps_before,
           "spread_mm": round(float(np.mean([sc["spread_mm"] for sc in scenes])), 3),
           "survival": [round(float(v), 4) for v in survival], "scenes": scenes,
           "seconds": round(time.perf_counter() - t0, 1)}
    text = [f"{args.task}: spread {doc['spread_mm']:.2f} mm over {args.noise_seeds} noise seeds "
            f"(mean of {len(scenes)} scenes, after {args.steps_before} control steps)",
            f"share of a {args.push * 100:.0f} cm push after denoising step i that reaches the output:"]
    text += [f"  step {i:2d}: {v:.3f}" for i, v in enumerate(survival)]
    emit(args, doc, "\n".join(text))
    return 0


def _common(p: argparse.ArgumentParser, seed: int = 0) -> None:
    from sim.camera import VIEWS
    from studio.cli.sim import positive_int, seed_arg

    p.add_argument("--task", required=True)
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the task's shipped one)")
    p.add_argument("--episodes", type=positive_int, default=20)
    p.add_argument("--seed", type=seed_arg, default=seed, help=f"first seed (default {seed}; evaluation uses 0+, calibration 500+, demos 1000+)")
    p.add_argument("--camera", choices=list(VIEWS), default="front", help="camera view")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="worker processes (local engine, default 1) or Ray actors (ray engine, default: every CPU)")
    p.add_argument("--engine", choices=["local", "ray"], default="local",
                   help="local: a process pool on this machine; ray: one Ray task per scene, on a local Ray "
                        "instance of --workers CPUs or the cluster at --ray-address (pip install -e '.[scale]'; docs/scale.md)")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (ray start --head prints it), with --engine ray")
    add_backend_flag(p)
    add_json_flag(p)


def _max_steps_arg(p: argparse.ArgumentParser) -> None:
    from studio.cli.sim import positive_int

    p.add_argument("--max-steps", type=positive_int, default=None,
                   help="control steps per episode (default: the task's limit); a smoke run's cap")


def register(commands, bench) -> None:
    ev = commands.add_parser("eval", help="evaluate a checkpoint: success rate, obstacle avoidance, rho calibration")
    sub = ev.add_subparsers(dest="eval_command", metavar="WHAT")
    ev.set_defaults(handler=lambda a: ev.print_help() or 0)

    s = sub.add_parser("success", help="success rate over seeded episodes")
    _common(s)
    _max_steps_arg(s)
    s.add_argument("--perturb", choices=["clutter", "similar", "instance"], default=None)
    s.set_defaults(handler=_success)

    a = sub.add_parser("avoidance", help="success and collisions per guidance mode, with an obstacle")
    _common(a)
    _max_steps_arg(a)
    a.add_argument("--obstacle", required=True, help="a category (bottle, box, kettle, phone, laptop, ...) or an .obj/.stl path")
    a.add_argument("--at", default=None, help="x,y of the obstacle (default: the --placement rule)")
    _placement_arg(a)
    a.add_argument("--obstacle-scale", type=float, default=1.0, help="uniform scale of the obstacle")
    a.add_argument("--modes", default="none,noisy,clean")
    a.add_argument("--rho", default=None,
                   help="metres: one value, or per mode as noisy=0.1,clean=0.02 (default: the checkpoint's calibrated rho per mode)")
    _guidance_args(a)
    a.set_defaults(handler=_avoidance)

    pr = sub.add_parser("probe", help="the policy's spread over noise seeds and what survives of a push per denoising step")
    _common(pr)
    pr.set_defaults(episodes=4)
    pr.add_argument("--steps-before", type=int, default=30, help="unguided control steps before the probed observation")
    pr.add_argument("--noise-seeds", type=int, default=16, help="noise seeds for the spread")
    pr.add_argument("--push", type=float, default=0.03, help="metres every waypoint is pushed (along x)")
    pr.set_defaults(handler=_probe)

    c = sub.add_parser("calibrate", help="each guided mode's best rho on calibration seeds; --write records it in the checkpoint")
    _common(c, seed=500)
    _max_steps_arg(c)
    c.add_argument("--obstacles", default="bottle,box,kettle,phone,laptop", help="categories or .obj/.stl paths, comma-separated")
    c.add_argument("--obstacle-scale", type=float, default=1.0, help="uniform scale of every obstacle")
    _placement_arg(c)
    c.add_argument("--modes", default="noisy,clean", help="guided modes to calibrate")
    c.add_argument("--rhos", default="0.003,0.01,0.03,0.1", help="the rho grid, metres, comma-separated")
    c.add_argument("--write", action="store_true", help="record the best rho per mode in the checkpoint's config.json")
    _guidance_args(c)
    c.set_defaults(handler=_calibrate)


def _placement_arg(a: argparse.ArgumentParser) -> None:
    a.add_argument("--placement", choices=["blocked", "slide", "slide_clear"], default=None,
                   help="blocked (the default for pour, brush, tape_to_drawer): on the expert's transfer path, only "
                        "scenes where the expert touches it and a detour does not, --episodes accepted scenes from "
                        "--seed on; slide (the default for tasks without a transfer): the earlier rule, the path's "
                        "midpoint slid 3 cm clear of the targets (the documents before the blocked-path scenes); "
                        "slide_clear: the slide rule kept 3 cm clear of the robot at rest too (its fixed base)")


def _guidance_args(a: argparse.ArgumentParser) -> None:
    """The guidance schema's flags (default: the checkpoint's own guidance)."""
    a.add_argument("--q-star", type=float, default=None, help="safety distance Q*, metres")
    a.add_argument("--steps", type=int, default=None, help="denoising steps")
    a.add_argument("--scheduler", choices=["ddpm", "ddim"], default=None)
    a.add_argument("--grad", choices=["exact", "cheap"], default=None)
    a.add_argument("--clip", type=float, default=None, help="per-waypoint gradient norm clip")
    a.add_argument("--window", type=int, default=None, help="guide only the last S steps")
    a.add_argument("--xy-only", action="store_true", help="distances in x, y only (the paper's real-robot runs)")
    a.add_argument("--no-last-step", action="store_true", help="no guidance on the final step (ablation)")
    a.add_argument("--cost", choices=["ee", "carried"], default=None,
                   help="ee: the end effector's waypoints (the paper); carried: also the held object's points")
    a.add_argument("--c-ob", choices=["once", "per_waypoint"], default=None,
                   help="once: one obstacle point per inference, nearest the end effector (the paper); "
                        "per_waypoint: each waypoint's own nearest obstacle point")
    project = a.add_argument_group("mode project (beyond the paper: the sampled plan moved out of a margin)")
    project.add_argument("--margin", type=float, default=None, help="metres every moving part keeps from the obstacle")
    project.add_argument("--smooth", type=float, default=None, help="smoothness beta of the correction (0: none)")
    project.add_argument("--execute", type=int, default=None, help="executed steps while a correction is active")
    project.add_argument("--no-hysteresis", action="store_true", help="choose the detour side afresh every inference")
    project.add_argument("--arm", action=argparse.BooleanOptionalAction, default=None,
                         help="check the arm's link spheres too (--arm), or the grasp point and the held object "
                              "only (--no-arm); default: the checkpoint's guidance (pour's: --no-arm)")
    project.add_argument("--fill", action="store_true", help="measure obstacles with the volume behind their visible points")
