"""`lan-o3dp sim ...`: the workcell's tasks, scenes and scripted experts; `bench sim`."""

from __future__ import annotations

import argparse
import time

from studio.cli import CliError, add_json_flag, emit


def parse_seeds(text: str) -> range:
    """'A:B' -> range(A, B); 'S' -> range(S, S + 1)."""
    try:
        if ":" in text:
            a, b = (int(v) for v in text.split(":", 1))
        else:
            a = int(text)
            b = a + 1
    except ValueError:
        raise CliError(f"--seeds must be A:B (e.g. 0:5) or one seed, got {text!r}") from None
    if a < 0 or b <= a:
        raise CliError(f"--seeds A:B needs 0 <= A < B, got {text!r}")
    return range(a, b)


def _int_at_least(text: str, low: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < low:
        raise argparse.ArgumentTypeError(f"{what}, got {text!r}")
    return value


def seed_arg(text: str) -> int:
    """argparse type: a non-negative integer seed."""
    return _int_at_least(text, 0, "a seed is a non-negative integer")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1, "expected an integer >= 1")


def _check_task(name: str) -> str:
    from sim.tasks import task_names

    if name not in task_names():
        raise CliError(f"unknown task {name!r}; tasks: {', '.join(task_names())}")
    return name


def _info(args: argparse.Namespace) -> int:
    from sim.env import Env
    from sim.tasks import task_class, task_names

    tasks = []
    with Env(task_names()[0], render=False) as env:
        for name in task_names():
            cls = task_class(name)
            env.task = cls()
            env.reset(0)
            objects = [{"name": o["name"], "category": o["category"], "color": o["color"]} for o in env.objects_json()]
            tasks.append({"name": name, "description": cls.description, "target_categories": list(cls.target_categories), "objects": objects})
    lines = [f"{t['name']:<16} {t['description']}" for t in tasks]
    emit(args, {"tasks": tasks}, "\n".join(lines))
    return 0


def _scene(args: argparse.Namespace) -> int:
    from sim.env import Env

    with Env(_check_task(args.task), render=False, gui=args.gui) as env:
        env.reset(args.seed, perturb=args.perturb)
        doc = {"task": args.task, "seed": args.seed, "instruction": env.instruction, "objects": env.objects_json()}
    emit(args, doc)
    return 0


def _expert(args: argparse.Namespace) -> int:
    from sim.env import Env
    from sim.experts import STYLES
    from sim.episode import run_episode, styled_expert

    if args.style not in STYLES:
        raise CliError(f"unknown --style {args.style!r}; styles: {', '.join(STYLES)}")
    results = []
    with Env(_check_task(args.task), render=args.render, gui=args.gui) as env:
        for seed in parse_seeds(args.seeds):
            r = run_episode(env, seed, styled_expert(args.style), perturb=args.perturb)
            results.append({"seed": seed, "success": r.success, "steps": r.steps, "reason": r.reason})
            if not args.json:
                print(f"seed {seed}: {'success' if r.success else 'FAIL'} in {r.steps} steps" + (f" ({r.reason})" if r.reason else ""))
    if args.json:
        emit(args, {"task": args.task, "style": args.style, "success_rate": sum(r["success"] for r in results) / max(len(results), 1),
                    "results": results})
    return 0


def _blocked(args: argparse.Namespace) -> int:
    from sim import ObstacleRequest
    from sim.blocked_path import PLACEMENT_TASKS, iter_scenes, write_list

    if args.task not in PLACEMENT_TASKS:
        raise CliError(f"the blocked-path rule needs a grasp-to-place transfer; tasks: {', '.join(PLACEMENT_TASKS)}")
    obstacles = [o.strip() for o in args.obstacles.split(",") if o.strip()]
    try:
        for o in obstacles:
            ObstacleRequest.parse(o)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    seeds = parse_seeds(args.seeds)
    rows = []
    for obstacle in obstacles:
        verdicts = []
        for verdict in iter_scenes(args.task, obstacle, seeds.start, use_list=not (args.write or args.recheck)):
            verdicts.append(verdict)
            if not args.json:
                print(f"{obstacle} seed {verdict.seed}: " + (f"accepted, detour {verdict.detour}" if verdict.accepted
                                                             else f"rejected: {verdict.reason}"), flush=True)
            if verdict.seed + 1 >= seeds.stop:
                break
        accepted = [v.seed for v in verdicts if v.accepted]
        if args.write:
            written = write_list(args.task, obstacle, verdicts)
            if not args.json:
                print(f"wrote {len(verdicts)} verdicts to {written}")
        rows.append({"obstacle": obstacle, "seeds": [seeds.start, seeds.stop], "tried": len(verdicts),
                     "accepted": len(accepted), "acceptance_rate": round(len(accepted) / len(verdicts), 4),
                     "accepted_seeds": accepted, "scenes": [v.to_dict() for v in verdicts]})
        if not args.json:
            print(f"{args.task} / {obstacle}: {len(accepted)} of {len(verdicts)} scenes accepted: {accepted}")
    if args.json:
        emit(args, {"task": args.task, "rule": "blocked", "obstacles": rows})
    return 0


def _bench(args: argparse.Namespace) -> int:
    import numpy as np

    from sim.env import Env
    from sim.episode import random_policy, run_episode
    from sim.tasks import task_names

    tasks = args.tasks.split(",") if args.tasks else task_names()
    for t in tasks:
        _check_task(t)
    # Control rate: time env.step alone (reset excluded), expert actions, per task.
    rates = []
    for name in tasks:
        row = {"task": name}
        for render in (False, True):
            with Env(name, render=render) as env:
                run_episode(env, 0)  # warm the mesh and decomposition caches
                stepped, spent = 0, 0.0
                for seed in range(args.rate_seeds):
                    obs = env.reset(seed)
                    expert = env.make_expert()
                    while (action := expert.act(obs)) is not None:
                        t0 = time.perf_counter()
                        obs, info = env.step(action)
                        spent += time.perf_counter() - t0
                        stepped += 1
                        if info.done:
                            break
            row["with_render" if render else "no_render"] = round(stepped / spent, 1)
        rates.append(row)
        if not args.json:
            print(f"{name:<16} steps/s no render {row['no_render']:7.1f}   with 120x120 render {row['with_render']:6.1f}", flush=True)
    table = []
    for name in tasks:
        with Env(name, render=False) as env:
            res = [run_episode(env, s) for s in range(args.seeds)]
            rnd = [run_episode(env, s, random_policy) for s in range(args.seeds)]
        row = {
            "task": name,
            "seeds": args.seeds,
            "expert_success": float(np.mean([r.success for r in res])),
            "random_success": float(np.mean([r.success for r in rnd])),
            "mean_steps": float(np.mean([r.steps for r in res])),
            "failed_seeds": [r.seed for r in res if not r.success],
        }
        table.append(row)
        if not args.json:
            print(f"{name:<16} expert {row['expert_success']:6.0%}  random {row['random_success']:5.0%}  steps {row['mean_steps']:5.1f}  failed {row['failed_seeds']}", flush=True)
    doc = {
        "control_steps_per_s": rates,
        "median_steps_per_s": {k: float(np.median([r[k] for r in rates])) for k in ("no_render", "with_render")},
        "camera": "front 120x120 TinyRenderer",
        "expert": table,
    }
    if args.json:
        emit(args, doc)
    else:
        print(f"median control steps/s: {doc['median_steps_per_s']}")
    return 0


def register(commands, bench) -> None:
    sim = commands.add_parser("sim", help="the simulated workcell: tasks, scenes, scripted experts")
    sub = sim.add_subparsers(dest="sim_command", metavar="WHAT")
    sim.set_defaults(handler=lambda a: sim.print_help() or 0)

    info = sub.add_parser("info", help="tasks and their objects")
    add_json_flag(info)
    info.set_defaults(handler=_info)

    scene = sub.add_parser("scene", help="OBJECTS.json of one scene and its instruction")
    scene.add_argument("--task", required=True)
    scene.add_argument("--seed", type=seed_arg, default=0)
    scene.add_argument("--perturb", choices=["clutter", "similar", "instance"], default=None)
    scene.add_argument("--gui", action="store_true", help="open pybullet's GUI (local debugging)")
    add_json_flag(scene)
    scene.set_defaults(handler=_scene)

    expert = sub.add_parser("expert", help="run the scripted expert on seeds")
    expert.add_argument("--task", required=True)
    expert.add_argument("--seeds", default="0:5", help="A:B (B exclusive) or one seed")
    expert.add_argument("--perturb", choices=["clutter", "similar", "instance"], default=None)
    expert.add_argument("--style", default="scripted",
                        help="the expert's variation: scripted (the task's one path) or human (collection's default)")
    expert.add_argument("--render", action="store_true", help="render observations (slower)")
    expert.add_argument("--gui", action="store_true", help="open pybullet's GUI (local debugging)")
    add_json_flag(expert)
    expert.set_defaults(handler=_expert)

    blocked = sub.add_parser("blocked", help="which scenes accept an obstacle by the blocked-path rule, and why not")
    blocked.add_argument("--task", required=True)
    blocked.add_argument("--obstacles", default="bottle,box,kettle,phone,laptop", help="categories or .obj/.stl paths, comma-separated")
    blocked.add_argument("--seeds", default="0:20", help="A:B (B exclusive) or one seed")
    blocked.add_argument("--recheck", action="store_true",
                         help="check every seed in the physics, also those the listed verdicts cover")
    blocked.add_argument("--write", action="store_true",
                         help="check in the physics and add the verdicts to sim/data/blocked/<task>_<obstacle>.json")
    add_json_flag(blocked)
    blocked.set_defaults(handler=_blocked)

    b = bench.add_parser("sim", help="control rate with and without rendering; expert success table")
    b.add_argument("--seeds", type=positive_int, default=50, help="seeds per task for the success table")
    b.add_argument("--rate-seeds", type=positive_int, default=3, help="episodes timed for the control rate")
    b.add_argument("--tasks", default=None, help="comma-separated tasks (default: all)")
    add_json_flag(b)
    b.set_defaults(handler=_bench)
