"""`lan-o3dp demos collect|info|replay|delete`: the demonstration store from the command line.

    lan-o3dp demos collect --task pick_and_lift --episodes 40 --out demos/pick.zarr [--seed 0] [--camera front]
    lan-o3dp demos info demos/pick.zarr --json
    lan-o3dp demos replay demos/pick.zarr --episode 3 [--render --camera left --points 512 --out other.zarr]
    lan-o3dp demos delete demos/pick.zarr --episode 3
    lan-o3dp demos repair demos/pick.zarr   # cut the tail a killed write left (info warns of one)

``replay`` exits 1 when the replayed episode does not succeed again.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from studio.cli import CliError, add_json_flag, emit


def _store_errors() -> tuple[type[Exception], ...]:
    from demos.store import StoreError

    return (StoreError,)


def _check_task(task: str) -> None:
    from sim.tasks import task_names

    if task not in task_names():
        raise CliError(f"unknown task {task!r}; tasks: {', '.join(task_names())}")


def _collect(args: argparse.Namespace) -> int:
    from demos.collect import collect

    _check_task(args.task)
    if args.episodes < 1:
        raise CliError(f"--episodes must be at least 1, got {args.episodes}")
    if args.seed < 0:
        raise CliError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.points < 1:
        raise CliError(f"--points must be positive, got {args.points}")
    if args.max_attempts is not None and args.max_attempts < 1:
        raise CliError(f"--max-attempts must be at least 1, got {args.max_attempts}")
    if not str(args.out).strip() or str(args.out) == ".":
        raise CliError(f"--out must name a store, e.g. runs/demos/{args.task}.zarr; got {str(args.out)!r}")
    try:
        report = collect(
            args.task, args.episodes, args.out, seed=args.seed, camera=args.camera, n_points=args.points,
            scene_cloud=not args.no_scene_cloud, style=args.style, max_attempts=args.max_attempts, progress=not args.no_progress,
        )
    except _store_errors() as exc:
        raise CliError(str(exc)) from None
    except ValueError as exc:  # camera names and the like, worded by sim
        raise CliError(str(exc)) from None
    doc = report.to_dict()
    lines = [f"{report.path}: kept {len(report.kept)} {args.task} episodes "
             f"(seeds {report.kept[0] if report.kept else '-'}..{report.kept[-1] if report.kept else '-'}), "
             f"{len(report.failures)} failed; the store now holds {report.episodes} episodes, {report.steps} steps "
             f"({report.seconds:.1f} s)"]
    if report.recovered:
        lines.append(f"note: opening discarded a killed run's unfinished episode ({report.recovered})")
    lines += [f"failed: seed {f.seed} after {f.steps} steps: {f.reason}" for f in report.failures]
    emit(args, doc, "\n".join(lines))
    return 0 if len(report.kept) == args.episodes else 1


def _repair(args: argparse.Namespace) -> int:
    store = _open(args.path, "r+")  # opening as the writer cuts the tail (the store's recovery)
    try:
        note = store.recovered
        doc = {"path": str(store.path), "episodes": len(store), "steps": store.n_steps, "discarded": note}
    finally:
        store.close()
    emit(args, doc, f"{doc['path']}: " + (f"discarded {note}" if note else "nothing to repair")
         + f"; {doc['episodes']} episodes, {doc['steps']} steps committed")
    return 0


def _open(path: str, mode: str = "r") -> Any:
    from demos.store import DemoStore

    try:
        return DemoStore.open(path, mode)  # type: ignore[arg-type]
    except _store_errors() as exc:
        raise CliError(str(exc)) from None


def _tail_note(doc: dict[str, Any], path: str) -> str:
    if not doc.get("uncommitted_rows"):
        return ""
    rows = max(doc["uncommitted_rows"].values())
    return (f"\nwarning: {rows} uncommitted rows past the last episode (a write was killed); diffusion_policy's and "
            f"DP3's readers refuse the store until `lan-o3dp demos repair {path}` cuts them (nothing committed is lost)")


def _info(args: argparse.Namespace) -> int:
    store = _open(args.path)
    doc = store.info()
    keys = "\n".join(f"  {name:18s} {tuple(shape)}" for name, shape in doc["keys"].items())
    text = (f"{doc['path']}: {doc['episodes']} episodes, {doc['steps']} steps\n"
            f"tasks: {doc['tasks']}\nsources: {doc['sources']}\nkeys:\n{keys}" + _tail_note(doc, args.path))
    emit(args, doc, text)
    return 0


def _replay(args: argparse.Namespace) -> int:
    from demos.replay import replay

    store = _open(args.path)
    if (args.camera or args.points or args.out) and not args.render:
        raise CliError("--camera, --points and --out re-render observations; add --render")
    if args.camera:
        from sim.camera import make_camera

        try:
            make_camera(args.camera)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    if args.points is not None and args.points < 1:
        raise CliError(f"--points must be positive, got {args.points}")
    out = _open(args.out, "a") if args.out else None
    try:
        report = replay(store, args.episode, render=args.render, camera=args.camera, n_points=args.points, out=out)
    except _store_errors() as exc:
        raise CliError(str(exc)) from None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    finally:
        if out is not None:
            out.close()
    doc = report.to_dict()
    verdict = "succeeded again" if report.success else "did NOT succeed"
    text = (f"episode {report.episode} ({report.task}, {report.steps} steps) {verdict}; "
            f"end-effector within {report.max_position_error * 1000:.2f} mm of the recording")
    if args.render:
        text += f"; re-rendered with camera {report.camera}, N={report.n_points}"
        if report.written_to is not None:
            text += f", written to {args.out} as episode {report.written_to}"
    emit(args, doc, text)
    return 0 if report.success else 1


def _delete(args: argparse.Namespace) -> int:
    store = _open(args.path, "r+")
    with store:
        try:
            index = store.delete(args.episode)
        except _store_errors() as exc:
            raise CliError(str(exc)) from None
        doc = {"path": str(store.path), "deleted": index, "episodes": len(store), "steps": store.n_steps}
    emit(args, doc, f"{doc['path']}: deleted episode {index}; {doc['episodes']} episodes remain")
    return 0


def register(commands: argparse._SubParsersAction, bench: argparse._SubParsersAction) -> None:
    """Add ``demos`` and its sub-commands to the top-level parser."""
    demos = commands.add_parser("demos", help="demonstration store: collect, info, replay, delete")
    sub = demos.add_subparsers(dest="demos_command", metavar="ACTION", parser_class=type(demos))
    demos.set_defaults(handler=lambda a: demos.print_help() or 0)

    p = sub.add_parser("collect", help="run a task's scripted expert into a store")
    p.add_argument("--task", required=True, help="task name (lan-o3dp sim info lists them)")
    p.add_argument("--episodes", type=int, required=True, help="successful episodes to add")
    p.add_argument("--out", required=True, type=Path, help="store path (PATH.zarr; created or appended to)")
    p.add_argument("--seed", type=int, default=0, help="first seed; consecutive seeds give the variations")
    p.add_argument("--camera", default="front", help="camera view of the observations")
    p.add_argument("--points", type=int, default=256, help="N, points per object-centric cloud")
    p.add_argument("--no-scene-cloud", action="store_true", help="skip the scene cloud (no --obs scene training)")
    p.add_argument("--style", default="human", choices=["human", "scripted"],
                   help="expert variation: human (a teleoperator's spread of paths, speeds and corrections; default) "
                        "or scripted (the task's one deterministic path, as stores before it were collected)")
    p.add_argument("--max-attempts", type=int, default=None, help="seeds to try at most (default 2*episodes+10)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_json_flag(p)
    p.set_defaults(handler=_collect)

    p = sub.add_parser("info", help="episodes, steps, tasks, sources and array shapes of a store")
    p.add_argument("path", help="store path")
    add_json_flag(p)
    p.set_defaults(handler=_info)

    p = sub.add_parser("repair", help="cut the uncommitted rows a killed write left, so every reader opens the store")
    p.add_argument("path", help="store path")
    add_json_flag(p)
    p.set_defaults(handler=_repair)

    p = sub.add_parser("replay", help="replay an episode's actions in simulation and check success")
    p.add_argument("path", help="store path")
    p.add_argument("--episode", type=int, required=True, help="episode index (negative counts from the end)")
    p.add_argument("--render", action="store_true", help="re-render observations during the replay")
    p.add_argument("--camera", default=None, help="camera view to re-render with (default: the recorded one)")
    p.add_argument("--points", type=int, default=None, help="N for re-rendered clouds (default: the recorded N)")
    p.add_argument("--out", default=None, help="append the re-rendered episode to this store")
    add_json_flag(p)
    p.set_defaults(handler=_replay)

    p = sub.add_parser("delete", help="remove one episode atomically")
    p.add_argument("path", help="store path")
    p.add_argument("--episode", type=int, required=True, help="episode index (negative counts from the end)")
    add_json_flag(p)
    p.set_defaults(handler=_delete)
