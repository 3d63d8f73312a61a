"""A training run the studio's panel starts: ``lan-o3dp train`` in a subprocess, polled for progress.

One :class:`TrainingJob` per studio. ``start`` launches ``python -m studio train`` on the task's
collected demonstrations (its output and log under the data folder), ``poll`` reads the run's
``log.jsonl`` for the epoch count and, when the process has ended, says whether a checkpoint is
ready to load. The panel shows :attr:`TrainingJob.status` and loads the checkpoint.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any


class TrainingJob:
    """At most one ``lan-o3dp train`` subprocess and what it reports.

    Args:
        runs: the folder runs go into (``<data>/train``).
    """

    def __init__(self, runs: Path) -> None:
        self.runs = Path(runs)
        self.status = ""
        self.out: Path | None = None
        self.epochs = 0
        self._proc: subprocess.Popen | None = None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self, task: str, demos: Path, epochs: int) -> None:
        """Train ``task`` on the store ``demos`` for ``epochs`` in the background."""
        if self.running:
            raise RuntimeError("a training job is already running")
        if not Path(demos).exists():
            raise FileNotFoundError(f"no demonstrations for {task} at {demos}: collect some first (Mode: Collect)")
        self.out = self.runs / f"{task}-{time.strftime('%Y%m%d-%H%M%S')}"
        self.runs.mkdir(parents=True, exist_ok=True)
        log = open(self.runs / f"{self.out.name}.log", "w")
        self._proc = subprocess.Popen([sys.executable, "-m", "studio", "train", "--task", task, "--demos", str(demos),
                                       "--out", str(self.out), "--epochs", str(epochs), "--no-progress"],
                                      stdout=log, stderr=subprocess.STDOUT)
        self.epochs = epochs
        self.status = f"training {task}: starting"

    def poll(self) -> Path | None:
        """Update :attr:`status`; the checkpoint folder once a run has just finished well (else None)."""
        proc = self._proc
        if proc is None or self.out is None:
            return None
        log = self.out / "log.jsonl"
        done = len(log.read_text().splitlines()) if log.exists() else 0
        code = proc.poll()
        if code is None:
            self.status = f"training: epoch {done}/{self.epochs}"
            return None
        self._proc = None
        if code != 0:
            self.status = f"training failed (exit {code}); see `{self.runs / (self.out.name + '.log')}`"
            return None
        return self.out / "checkpoint"

    def loaded(self, checkpoint: Path, error: Any = None) -> None:
        """Record what became of a finished run's checkpoint."""
        self.status = (f"trained `{checkpoint}` but could not load it: {error}" if error is not None
                       else f"trained and loaded `{checkpoint}`")
