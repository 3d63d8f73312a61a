"""Run ``lan-o3dp`` in the test's own process.

A subprocess spends seconds importing torch, pybullet and the embedding model before it reads
its first argument; a test that checks what a command answers needs none of that. The answer
has a subprocess's shape (``returncode``, ``stdout``, ``stderr``), so a test reads the same
either way. Each command keeps one test that runs it in a subprocess, for the entry point
itself.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any


@dataclass
class Ran:
    returncode: int
    stdout: str
    stderr: str


def run_here(capsys: Any, monkeypatch: Any, *args: str, env: dict[str, str] | None = None) -> Ran:
    """``lan-o3dp *args`` through :func:`studio.cli.main`, with ``env`` set for the call."""
    import torch

    from studio.cli import main

    for key, value in (env or {}).items():
        monkeypatch.setenv(key, value)
    monkeypatch.setattr(sys, "argv", ["lan-o3dp", *args])  # argparse names the program from it
    capsys.readouterr()
    threads, rng = torch.get_num_threads(), torch.random.get_rng_state()  # train and eval set both
    try:
        code = main(list(args))
    except SystemExit as exc:  # argparse's --help and usage errors
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    finally:
        torch.set_num_threads(threads)
        torch.random.set_rng_state(rng)
    out = capsys.readouterr()
    if code == 130:  # main() turns Ctrl-C into its exit code; the test run should stop instead
        raise KeyboardInterrupt
    return Ran(int(code), out.out, out.err)
