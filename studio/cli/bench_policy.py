"""`lan-o3dp bench policy` and `lan-o3dp bench guidance`: the policy's latency and guidance tables."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from studio.cli import CliError, add_json_flag, emit


def _bench_policy(args: argparse.Namespace) -> int:
    from policy.benchmark import TIMED_BACKENDS as timed
    from policy.benchmark import bench_policy
    from policy.config import UNET_PRESETS

    if args.preset not in UNET_PRESETS:
        raise CliError(f"no U-Net preset {args.preset!r}; presets are {sorted(UNET_PRESETS)}")
    backends = tuple(args.backends.split(",")) if args.backends else timed
    if "openvino-loop-bf16" in backends:
        raise CliError("the benchmark times bf16 as a setting of openvino-loop (its rows say \"precision\": "
                       "\"bf16\"); name openvino-loop in --backends")
    unknown = [b for b in backends if b not in timed]
    if unknown:
        raise CliError(f"unknown backend(s) {unknown}; backends are {list(timed)}")
    if args.repeats < 1 or args.threads < 1:
        raise CliError(f"--repeats and --threads must be >= 1, got {args.repeats} and {args.threads}")
    schedulers = tuple(args.schedulers.split(","))
    if not schedulers or any(k not in ("ddpm", "ddim") for k in schedulers):
        raise CliError(f"--schedulers must be a comma-separated subset of ddpm,ddim, got {args.schedulers!r}")
    settings = args.onnx_spinning.split(",")
    if any(v not in ("on", "off") for v in settings) or len(set(settings)) != len(settings):
        raise CliError(f"--onnx-spinning must be off, on, or both (off,on), got {args.onnx_spinning!r}")
    if settings != ["on"] and "onnx" not in backends:
        raise CliError(f"--onnx-spinning {args.onnx_spinning} times the onnx backend; add onnx to --backends")
    doc = bench_policy(preset=args.preset, threads=args.threads, repeats_ddim=args.repeats,
                       repeats_ddpm=max(1, args.repeats // 4), backends=backends, schedulers=schedulers,
                       spinning=tuple(v == "on" for v in settings))
    lines = [f"{doc['model']} threads={doc['threads']}"]
    for r in doc["results"]:
        lines.append(f"{r['backend']:6s} {r['scheduler']}-{r['steps']:<4d} {r['mode']:6s} {r.get('grad', ''):6s} "
                     f"B={r['batch']}  p50 {r['ms_p50']:8.2f} ms  p90 {r['ms_p90']:8.2f} ms"
                     + ("  carried" if r.get("cost") == "carried" else "")
                     + ("  C_ob per waypoint" if r.get("c_ob") == "per_waypoint" else "")
                     + (f"  spinning {'on' if r['spinning'] else 'off'}" if "spinning" in r else ""))
    emit(args, doc, "\n".join(lines))
    return 0


def _bench_guidance(args: argparse.Namespace) -> int:
    if args.checkpoint is not None and not Path(args.checkpoint).exists():
        raise CliError(f"checkpoint {args.checkpoint} does not exist; give a folder written by "
                       "`python -m policy.controlled --out DIR` or leave --checkpoint out")
    from policy.benchmark import bench_guidance
    from policy.checkpoint import CheckpointError

    if args.samples < 1 or args.train_steps < 1:
        raise CliError(f"--samples and --train-steps must be >= 1, got {args.samples} and {args.train_steps}")
    say = None if args.json else (lambda line: print(line, file=sys.stderr, flush=True))
    try:
        doc = bench_guidance(checkpoint=args.checkpoint, train_steps=args.train_steps, n_samples=args.samples,
                             threads=args.threads, progress=say)
    except CheckpointError as exc:
        raise CliError(str(exc)) from exc
    lines = [f"q_star={doc['q_star']} radius={doc['radius']} rho grid {doc['rho']['grid']}"]
    for r in doc["results"]:
        lines.append(f"{r['scheduler']}-{r['steps']:<4d} {r['mode']:6s} {r.get('grad', ''):6s} last_step={r['last_step']!s:5s} "
                     f"rho={r['rho']:<6} clear {r['clear_rate']:.2f}  mean min dist {r['mean_min_dist']:.3f} m")
    emit(args, doc, "\n".join(lines))
    return 0


def register(commands: Any, bench: Any) -> None:
    """Add `bench policy` and `bench guidance`."""
    p = bench.add_parser("policy", help="policy inference latency per backend, scheduler and guidance mode")
    p.add_argument("--preset", default="default", help="U-Net preset (default: default)")
    p.add_argument("--threads", type=int, default=2, help="CPU threads for torch and ONNX Runtime")
    p.add_argument("--repeats", type=int, default=20, help="timed repeats per DDIM row (DDPM rows: a quarter)")
    p.add_argument("--backends", default="", help="comma-separated subset of torch,onnx,onnx-loop,openvino-loop (default: all; bf16 is timed as an openvino-loop setting)")
    p.add_argument("--schedulers", default="ddpm,ddim", help="rows for DDPM-100 and/or DDIM-16 (default: both)")
    p.add_argument("--onnx-spinning", default="on",
                   help="ONNX Runtime's thread spinning for the onnx rows: on (the backend's default), off, or off,on")
    add_json_flag(p)
    p.set_defaults(handler=_bench_policy)

    g = bench.add_parser("guidance", help="clear rates of guided sampling on the controlled obstacle problem")
    g.add_argument("--checkpoint", default=None, help="controlled-problem checkpoint (default: the shipped one)")
    g.add_argument("--train-steps", type=int, default=3000, help="training steps when no checkpoint is given")
    g.add_argument("--samples", type=int, default=100, help="samples per reported row")
    g.add_argument("--threads", type=int, default=2, help="CPU threads")
    add_json_flag(g)
    g.set_defaults(handler=_bench_guidance)
