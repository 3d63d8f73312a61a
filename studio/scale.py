"""Episodes on Ray: ``eval success|avoidance|calibrate --engine ray``.

One Ray task is one scene: a seed with every mode of the batch, run as the sides of one
closed loop, so the paired comparison between modes is the same as in a sequential run.
Scenes go to actors (one per CPU) that each load the checkpoint and build their envs once
(:class:`studio.evaluation.SceneRunner`); an actor that dies is restarted and its scene
retried. Records come back in seed order, equal to a sequential run's.

Ray is an optional extra (``pip install -e '.[scale]'``); only this module imports it, and
only ``--engine ray`` imports this module.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from typing import Any, Sequence

from studio.evaluation import EvalSpec, SceneRunner

RETRIES = 2  # restarts of a dead actor, and retries of the scene it was running


class ScaleError(RuntimeError):
    """The engine cannot start (Ray missing, no cluster at the address): a user error."""


class _SceneActor:
    """Ray actor body: a :class:`SceneRunner` built at the first scene of each new batch."""

    def __init__(self) -> None:
        self.runner: SceneRunner | None = None

    def run(self, spec: EvalSpec, seed: int) -> list[dict[str, Any]]:
        if self.runner is None or self.runner.key != SceneRunner.loop_key(spec):
            if self.runner is not None:
                self.runner.close()
            self.runner = SceneRunner(spec)
        return self.runner.run(spec, seed)


class RayEngine:
    """A context manager: connect to (or start) Ray, make the actors, run scenes, shut down.

    Args:
        workers: actors (one CPU each); None: every CPU of the cluster.
        address: an existing cluster (``ray start --head`` prints it); None starts a local
            instance with ``workers`` CPUs that lives as long as this engine.
        total: scenes the whole command will run, for its one progress bar (None: unknown).
        progress: draw the bar on stderr.
    """

    def __init__(self, workers: int | None = None, address: str | None = None, *,
                 total: int | None = None, progress: bool = True) -> None:
        self.workers, self.address, self.total, self.progress = workers, address, total, progress
        self.actors: list[Any] = []
        self._bar: Any = None
        self._stdout: Any = None

    def __enter__(self) -> "RayEngine":
        try:
            import ray
        except ImportError:
            raise ScaleError("--engine ray needs Ray: pip install -e '.[scale]' (or 'ray[default]>=2.9')") from None
        from tqdm import tqdm

        options: dict[str, Any] = {
            # Workers' own output stays in Ray's log folder, so stdout holds only the command's
            # document; Ray's messages go to stderr at WARNING and above.
            "log_to_driver": False, "logging_level": logging.WARNING, "configure_logging": True,
            "include_dashboard": False,
        }
        if self.address is None:
            # Ray starts its workers at nice 15, as if they shared the machine with more urgent
            # work; here they are the command's work. Beside one busy process per core they
            # starved: a three-scene evaluation that takes a minute had not ended after five.
            options.update(num_cpus=self.workers or os.cpu_count() or 1, object_store_memory=200 * 2**20,
                           _system_config={"worker_niceness": 0})
        # Ray prints the errors it hears from its nodes ("(raylet) A worker died ...") to
        # sys.stdout; while it runs, that is stderr, so stdout keeps one JSON document.
        self._stdout = contextlib.redirect_stdout(sys.stderr)
        self._stdout.__enter__()
        try:
            ray.init(address=self.address, **options)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            self._stdout.__exit__(None, None, None)
            where = f"the Ray cluster at {self.address}" if self.address else "a local Ray instance"
            raise ScaleError(f"cannot start {where}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        n = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        actor = ray.remote(num_cpus=1, max_restarts=RETRIES, max_task_retries=RETRIES)(_SceneActor)
        self.actors = [actor.remote() for _ in range(n)]
        self._bar = tqdm(total=self.total, desc="scenes", unit="scene", file=sys.stderr, disable=not self.progress)
        return self

    def __exit__(self, *exc: Any) -> None:
        import ray

        if self._bar is not None:
            self._bar.close()
        for a in self.actors:
            ray.kill(a, no_restart=True)
        self.actors = []
        ray.shutdown()  # a local instance stops; a cluster only loses this driver
        self._stdout.__exit__(None, None, None)

    def run(self, spec: EvalSpec, seeds: Sequence[int]) -> list[list[dict[str, Any]]]:
        """Per seed (in order), the per-mode records; each seed one task on the next free actor."""
        import ray
        from ray.util import ActorPool

        seeds = [int(s) for s in seeds]
        ref = ray.put(spec)
        by_seed: dict[int, list[dict[str, Any]]] = {}
        pool = ActorPool(self.actors)
        try:
            for recs in pool.map_unordered(lambda a, s: a.run.remote(ref, s), seeds):
                by_seed[recs[0]["seed"]] = recs
                self._bar.update(1)
        except ray.exceptions.RayTaskError as exc:
            if isinstance(exc.cause, ValueError):  # a scene error a user caused, as the local engine raises it
                raise ValueError(str(exc.cause)) from None
            raise
        except ray.exceptions.RayActorError as exc:
            raise ScaleError(f"a Ray worker died {RETRIES + 1} times and its scene was given up: "
                             f"{str(exc).splitlines()[0]}") from None
        return [by_seed[s] for s in seeds]


__all__ = ["RayEngine", "ScaleError", "RETRIES"]
