"""`lan-o3dp parse` (instruction -> plan) and `lan-o3dp bench parse` (warm parse latency).

    lan-o3dp parse "pour the bowl into the skillet, avoid the teapot" --objects OBJECTS.json --json
    lan-o3dp bench parse --json

The bench times the offline parser over the regression instructions of
``tests/data/parse_regression.json`` with the model loaded and the vocabulary embedded,
but with each sentence's own phrases not cached (the cache is cleared before each parse).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from studio.cli import CliError, add_json_flag, emit

REGRESSION = Path(__file__).resolve().parents[2] / "tests" / "data" / "parse_regression.json"


def _parse(args: argparse.Namespace) -> int:
    from studio.language import ParseError, load_objects, parse

    from studio.language import LLMConfig

    skills = [s for s in args.skills.split(",")] if args.skills is not None else None
    try:
        scene = load_objects(args.objects)
        llm = LLMConfig.from_env(base_url=args.llm_url, model=args.llm_model) if args.backend == "llm" else None
        plan = parse(args.text, scene, skills=skills, backend=args.backend, llm=llm)
    except ParseError as exc:
        raise CliError(str(exc)) from None
    document = plan.to_dict()
    lines = [f"skill: {plan.skill}", f"targets: {', '.join(plan.targets)}",
             f"obstacles: {', '.join(plan.obstacles) or '(none)'}", f"source: {plan.source}"]
    lines += [f"warning: {w}" for w in plan.warnings]
    emit(args, document, "\n".join(lines))
    return 0


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    k = (len(ordered) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


def _bench(args: argparse.Namespace) -> int:
    from studio.language import ParseError, default_embedder
    from studio.language._parse import offline_parser

    path = Path(args.cases)
    if not path.is_file():
        raise CliError(f"no regression file at {path}; pass --cases PATH")
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    scenes = data["scenes"]
    cases = [c for c in data["cases"] if c["scene"] in scenes]
    parser = offline_parser()
    embedder = default_embedder()
    t0 = time.perf_counter()
    parser.parse("pour the bowl into the pan", [dict(name="bowl", category="bowl", color="", position=[0.5, 0, 0]),
                                                dict(name="pan", category="pan", color="", position=[0.6, 0, 0])])
    load_s = time.perf_counter() - t0
    for scene in scenes.values():  # embed each scene's vocabulary once (what "warm" means)
        try:
            parser.parse("press it", scene)
        except ParseError:
            pass
    times: list[float] = []
    for _ in range(args.repeat):
        for case in cases:
            embedder.clear_cache(keep_pinned=True)
            start = time.perf_counter()
            try:
                parser.parse(case["text"], scenes[case["scene"]], skills=case.get("skills"))
            except ParseError:
                pass
            times.append((time.perf_counter() - start) * 1000.0)
    result = {"parses": len(times), "median_ms": round(_percentile(times, 0.5), 2),
              "p90_ms": round(_percentile(times, 0.9), 2), "max_ms": round(max(times), 2),
              "cold_load_s": round(load_s, 2), "cases": str(path)}
    emit(args, result, f"parse latency over {len(times)} parses: median {result['median_ms']} ms, "
                       f"p90 {result['p90_ms']} ms, max {result['max_ms']} ms (model load {load_s:.1f} s)")
    return 0


def register(commands: argparse._SubParsersAction, bench: argparse._SubParsersAction) -> None:
    parser = commands.add_parser("parse", help="turn an instruction into a plan: skill, targets, obstacles",
                                 description="Parse an instruction against a scene's objects.")
    parser.add_argument("text", help="the instruction, e.g. 'pour the bowl into the pan, avoid the kettle'")
    parser.add_argument("--objects", required=True, help="OBJECTS.json: a list of {name, category, color, position}")
    parser.add_argument("--skills", default=None,
                        help="comma-separated skills the plan may use (default: all skills of the registry)")
    parser.add_argument("--backend", choices=("offline", "llm"), default="offline",
                        help="offline (default, embedded) or llm (OpenAI-compatible server, "
                             "LAN_O3DP_LLM_BASE_URL / _MODEL / _API_KEY)")
    parser.add_argument("--llm-url", default=None, help="chat server base URL (overrides LAN_O3DP_LLM_BASE_URL)")
    parser.add_argument("--llm-model", default=None, help="model name (overrides LAN_O3DP_LLM_MODEL)")
    add_json_flag(parser)
    parser.set_defaults(handler=_parse)

    b = bench.add_parser("parse", help="warm latency of the offline instruction parser")
    b.add_argument("--cases", default=str(REGRESSION), help="regression JSON with scenes and cases")
    b.add_argument("--repeat", type=int, default=3, help="passes over the cases")
    add_json_flag(b)
    b.set_defaults(handler=_bench)
