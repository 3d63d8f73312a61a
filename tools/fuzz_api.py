"""Fuzz the studio's HTTP API with schemathesis against its own /openapi.json (`make fuzz`).

    python tools/fuzz_api.py [--max-examples 20] [--task pour] [--seed N] [--json OUT.json]

Starts ``lan-o3dp studio`` on free loopback ports and runs ``st run`` with every check and a
1 s response-time limit, twice:

1. viewer: no control token, positive and negative data (``--mode all``): schemathesis sends
   requests without credentials and with generated (wrong) bearer tokens, undeclared methods,
   missing headers and bodies the schema refuses;
2. controller: the token, schema-valid data only, on a freshly started studio (the first run's
   wrong tokens have the rate limiter refusing that address for a while).

It fails on any 5xx, any response that does not match its documented schema (status, body,
headers), a schema-valid request refused, a schema-invalid one taken, and any response over 1 s.
Every request and response is kept in a HAR file per run; the summary counts them by status.
"""

from __future__ import annotations

import argparse
import collections
import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _studio import StudioProcess  # noqa: E402

HERE = Path(__file__).resolve().parent
CONFIG = HERE / "schemathesis.toml"
RUNS = {
    "viewer": {"mode": "all", "token": False},
    "controller": {"mode": "positive", "token": True},
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max-examples", type=int, default=20, help="test cases per operation and phase (default 20)")
    ap.add_argument("--max-response-time", type=float, default=1.0, help="seconds a response may take (default 1)")
    ap.add_argument("--task", default="pour", help="the task the studio opens on (default pour)")
    ap.add_argument("--seed", type=int, default=None, help="schemathesis's random seed (default: a fresh one)")
    ap.add_argument("--runs", default="viewer,controller", help="which runs, comma-separated (default both)")
    ap.add_argument("--out", default=None, help="folder for the HAR files and logs (default: a temporary one)")
    ap.add_argument("--json", default=None, help="write the summary as JSON here")
    args = ap.parse_args(argv)
    if args.max_examples < 1:
        ap.error(f"--max-examples must be at least 1, got {args.max_examples}")
    if not args.max_response_time > 0:
        ap.error(f"--max-response-time must be positive, got {args.max_response_time}")
    runs = [r.strip() for r in args.runs.split(",") if r.strip()]
    unknown = [r for r in runs if r not in RUNS]
    if unknown or not runs:
        ap.error(f"--runs takes {', '.join(RUNS)}; got {args.runs!r}")
    args.runs = runs
    return args


def st_command(args: argparse.Namespace, run: str, api: str, token: str | None, har: Path) -> list[str]:
    """The ``st run`` command line of one run (the token, when given, as a bearer header)."""
    st = shutil.which("st", path=os.path.dirname(sys.executable)) or shutil.which("st") or "st"
    cmd = [st, "--config-file", str(CONFIG), "--no-color", "run", f"{api}/openapi.json",
           "--checks", "all", "--max-response-time", f"{args.max_response_time:g}",
           "--mode", RUNS[run]["mode"], "--max-examples", str(args.max_examples), "--workers", "1",
           "--generation-database", "none", "--report", "har", "--report-har-path", str(har)]
    if token is not None:
        cmd += ["--header", f"Authorization: Bearer {token}"]
    if args.seed is not None:
        cmd += ["--seed", str(args.seed)]
    return cmd


SUMMARY = re.compile(r"(\d+) generated(?:, (\d+) found (\d+) unique failures?)?(?:, (\d+) skipped)?")


def summarise(stdout: str, har: Path) -> dict[str, Any]:
    """Case counts from st's summary line, and the HAR file's requests by status."""
    out: dict[str, Any] = {}
    tail = stdout[stdout.rfind("Test cases:"):] if "Test cases:" in stdout else ""
    m = SUMMARY.search(tail)
    if m:
        out["cases_generated"] = int(m.group(1))
        out["cases_failed"] = int(m.group(2) or 0)
        out["unique_failures"] = int(m.group(3) or 0)
        out["cases_skipped"] = int(m.group(4) or 0)
    codes = re.findall(r"^\s*❌ (ST\d+ [^:]+): (\d+)", stdout, re.M)
    out["failures"] = {name: int(n) for name, n in codes}
    try:
        entries = json.loads(har.read_text())["log"]["entries"]
    except (OSError, ValueError, KeyError):
        entries = []
    statuses = collections.Counter(str(e["response"]["status"]) for e in entries)
    with_token = sum(any(h["name"].lower() == "authorization" for h in e["request"]["headers"]) for e in entries)
    times = sorted(float(e.get("time", 0.0)) for e in entries)
    out.update({
        "requests": len(entries), "requests_with_authorization": with_token,
        "statuses": dict(sorted(statuses.items())),
        "slowest_ms": round(times[-1], 1) if times else None,
    })
    return out


def fuzz(args: argparse.Namespace, run: str, out_dir: Path) -> dict[str, Any]:
    """One run on a freshly started studio; returns its summary (``passed``: st exited 0)."""
    har, log = out_dir / f"{run}.har", out_dir / f"{run}-studio.log"
    t0 = time.monotonic()
    with StudioProcess(args.task, log=log) as studio:
        started = time.monotonic() - t0
        cmd = st_command(args, run, studio.api, studio.token if RUNS[run]["token"] else None, har)
        print(f"[{run}] studio up in {started:.0f} s on {studio.api}; running schemathesis "
              f"(--mode {RUNS[run]['mode']}, {'with' if RUNS[run]['token'] else 'without'} the token)", flush=True)
        proc = subprocess.run(cmd, cwd=out_dir, capture_output=True, text=True, timeout=3600)
        alive = studio.proc.poll() is None
    (out_dir / f"{run}.txt").write_text(proc.stdout + proc.stderr)
    summary = {"run": run, "mode": RUNS[run]["mode"], "token": RUNS[run]["token"],
               "passed": proc.returncode == 0 and alive, "exit_code": proc.returncode, "studio_alive": alive,
               "seconds": round(time.monotonic() - t0 - started, 1), **summarise(proc.stdout, har)}
    if not summary["passed"]:
        print(proc.stdout[-12000:] + proc.stderr[-4000:], flush=True)
    return summary


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if importlib.util.find_spec("schemathesis") is None:
        raise SystemExit("schemathesis is not installed: `make fuzz` installs it (pip install -e '.[fuzz]')")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # so the studio child is stopped too
    out_dir = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="lan-o3dp-fuzz-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    results = [fuzz(args, run, out_dir) for run in args.runs]
    report = {"command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
              "max_examples": args.max_examples, "max_response_time_s": args.max_response_time,
              "task": args.task, "passed": all(r["passed"] for r in results), "runs": results,
              "files": str(out_dir)}
    for r in results:
        print(f"[{r['run']}] {'PASSED' if r['passed'] else 'FAILED'}: {r.get('cases_generated', '?')} cases, "
              f"{r['requests']} requests ({r['requests_with_authorization']} with an Authorization header), "
              f"statuses {r['statuses']}, slowest {r['slowest_ms']} ms"
              + (f"; failures {r['failures']}" if r["failures"] else ""), flush=True)
    print(f"HAR files and logs: {out_dir}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
