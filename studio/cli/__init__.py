"""The `lan-o3dp` command line: one entry point, one sub-command module per concept.

Each command module (``studio/_cmd_*.py``) exposes ``register(commands, bench)`` that adds
its sub-parsers to the top-level ``commands`` and to ``bench``; a sub-parser's handler is
set with ``set_defaults(handler=fn)`` and receives the parsed namespace. Heavy imports
(torch, pybullet) stay inside handlers so that ``lan-o3dp --help`` is instant.

Contract (docs/design.md): ``--json`` prints exactly one JSON document on stdout; a user error
raises :class:`CliError`, which exits 2 and, under ``--json``, prints ``{"error": ...}``.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import json
import sys
from typing import Any, Callable, Sequence

# Command modules, in the order `--help` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "studio.cli.studio",
    "studio.cli.sim",
    "studio.cli.demos",
    "studio.cli.train",
    "studio.cli.parse",
    "studio.cli.eval",
    "studio.cli.bench_policy",
)


class CliError(Exception):
    """A mistake the user can fix; the message says what was wrong and what would be right."""


def emit(args: argparse.Namespace, document: Any, text: str | None = None) -> None:
    """Print ``document`` as JSON under ``--json``, otherwise ``text`` (or pretty JSON)."""
    if getattr(args, "json", False) or text is None:
        print(json.dumps(document, indent=None if getattr(args, "json", False) else 2))
    else:
        print(text)


def add_json_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")


# The closed loop's denoisers (policy.BACKENDS, spelled out so parsing a command imports no torch;
# a test keeps the two equal).
BACKEND_CHOICES = ("auto", "torch", "onnx", "onnx-loop", "openvino-loop", "openvino-loop-bf16")


def add_backend_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", choices=BACKEND_CHOICES, default="auto",
                        help="the closed loop's denoiser: auto (ONNX Runtime when it imports, else torch; in the "
                             "studio the faster of ONNX Runtime and OpenVINO, timed at start), torch, "
                             "onnx (one runtime call a denoising step), onnx-loop or openvino-loop (every unguided "
                             "step in one call; openvino-loop is the fastest measured, docs/results.md section 7, "
                             "and compiles for about 10 s at start), openvino-loop-bf16 (the same at bf16: faster "
                             "where the CPU has AVX-512 BF16 or AMX, plans within millimetres of f32's); exact "
                             "gradients run torch whatever this says")


def add_side_processes_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--side-processes", choices=("auto", "on", "off"), default="auto",
                        help="the unguided side's simulation in its own process, so the two sides' physics and "
                             "rendering run on two cores: auto (on where there are two or more CPUs), on, off")


def side_processes(choice: str) -> bool:
    """``--side-processes`` as a bool: ``auto`` is on where this machine has two or more CPUs."""
    import os

    return choice == "on" or (choice == "auto" and (os.cpu_count() or 1) >= 2)


class _Parser(argparse.ArgumentParser):
    """argparse that honours the JSON error contract for bad arguments too."""

    def error(self, message: str) -> None:  # type: ignore[override]
        if "--json" in sys.argv[1:]:
            print(json.dumps({"error": f"{self.prog}: {message}"}))
            sys.exit(2)
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="lan-o3dp", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    bench_parser = commands.add_parser("bench", help="latency and throughput figures")
    bench = bench_parser.add_subparsers(dest="bench", metavar="WHAT", parser_class=_Parser)
    bench_parser.set_defaults(handler=lambda a: bench_parser.print_help() or 0)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # not written yet
                continue
            raise
        module.register(commands, bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int | None] | None = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 0
    try:
        return int(handler(args) or 0)
    except CliError as exc:
        return _fail(args, str(exc))
    except OSError as exc:
        # A path the user gave that the OS refuses (too long a name, a folder where a file
        # should be, no permission): say which, rather than a traceback deep inside a library.
        if exc.errno in _USER_PATH_ERRORS:
            where = f" {exc.filename!r}" if exc.filename else ""
            return _fail(args, f"cannot use the path{where}: {exc.strerror or exc}; give a shorter or writable path")
        raise
    except KeyboardInterrupt:
        return 130


_USER_PATH_ERRORS = {errno.ENAMETOOLONG, errno.EISDIR, errno.ENOTDIR, errno.EACCES, errno.EROFS}


def _fail(args: argparse.Namespace, message: str) -> int:
    if getattr(args, "json", False):
        print(json.dumps({"error": message}))
    else:
        print(f"error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
