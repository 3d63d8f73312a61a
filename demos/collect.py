"""Scripted collection: run a task's expert over consecutive seeds into a store.

Each seed is one variation of the task (``Env.reset(seed)``). Successful episodes are
appended, each atomically, as soon as they end; failures are reported and not stored.
The store is held open as its one writer for the whole run, so a killed collection keeps
every episode it had finished.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from demos.recording import EpisodeRecorder, episode_record
from demos.store import SIM_STATE, DemoStore


@dataclass
class Failure:
    """A seed whose scripted episode was not kept."""

    seed: int
    steps: int
    reason: str


@dataclass
class CollectReport:
    """What a collection run did."""

    path: str
    task: str
    kept: list[int] = field(default_factory=list)  # seeds stored, in order
    failures: list[Failure] = field(default_factory=list)
    episodes: int = 0  # episodes in the store afterwards
    steps: int = 0  # rows in the store afterwards
    seconds: float = 0.0
    recovered: str | None = None  # what opening the store discarded (a killed run's tail)
    skipped: list[int] = field(default_factory=list)  # seeds passed over: already in the store

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "task": self.task,
            "kept": len(self.kept),
            "kept_seeds": self.kept,
            "failed": [vars(f) for f in self.failures],
            "episodes": self.episodes,
            "steps": self.steps,
            "seconds": round(self.seconds, 3),
            "recovered": self.recovered,
            "skipped_seeds": self.skipped,
        }


def run_expert_episode(env: Any, seed: int, style: str = "scripted") -> tuple[EpisodeRecorder, dict[str, Any], str | None]:
    """Reset ``env`` to ``seed`` and record its expert; returns (steps, scene, failure reason).

    ``style`` (``sim.experts.STYLES``) varies the expert's waypoints; its DART noise perturbs
    the executed action while the recorded action stays the expert's own.
    """
    from sim.experts import expert_style, noise_rng

    style = expert_style(style)
    noise = noise_rng(seed)
    obs = env.reset(seed)
    scene = env.scene_description()
    expert = env.make_expert(style=style)
    recorder = EpisodeRecorder()
    info = None
    while len(recorder) < env.max_steps:
        action = expert.act(obs)
        if action is None:
            break
        recorder.add(obs, action, env.get_state())
        obs, info = env.step(style.perturb(action, noise))
        if info.done:
            break
    if info is not None and info.success:
        return recorder, scene, None
    if info is None:
        return recorder, scene, "the expert produced no action"
    if info.reason:
        return recorder, scene, info.reason
    if len(recorder) >= env.max_steps:
        return recorder, scene, f"no success within {env.max_steps} steps"
    return recorder, scene, "the expert finished without success"


def collect(
    task: str,
    episodes: int,
    out: str | Path,
    *,
    seed: int = 0,
    camera: str = "front",
    n_points: int = 256,
    scene_cloud: bool = True,
    style: str = "human",
    max_attempts: int | None = None,
    progress: bool = True,
    on_episode: Callable[[int, int], None] | None = None,
) -> CollectReport:
    """Collect ``episodes`` successful scripted episodes of ``task`` into the store ``out``.

    Args:
        task: a task name of ``sim.tasks``.
        episodes: successful episodes to add.
        out: the store (created if missing; appended to otherwise).
        seed: first seed; seeds ``seed, seed + 1, ...`` give the variations (seeds of ``task``
            already in the store are skipped: a restarted collection resumes).
        camera: camera view the observations are rendered from.
        n_points: N, points per object-centric cloud.
        scene_cloud: also record the cropped scene cloud (``--obs scene`` training).
        style: the expert's variation (``sim.experts.STYLES``): ``human`` (a teleoperator's
            spread of paths, speeds and corrections) or ``scripted`` (the task's one path).
        max_attempts: give up after running this many seeds (default ``2 * episodes + 10``).
        progress: a tqdm bar on stderr.
        on_episode: called with (index in store, seed) after each commit.
    """
    from tqdm import tqdm

    from sim.env import Env

    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if max_attempts is not None and max_attempts < 1:
        raise ValueError(f"max_attempts must be at least 1, got {max_attempts}")
    attempts = max_attempts if max_attempts is not None else 2 * episodes + 10
    t0 = time.perf_counter()
    env = Env(task, camera=camera, n_points=n_points, scene_cloud=scene_cloud)
    with DemoStore.open(out, "a") as store:
        report = CollectReport(path=str(store.path), task=task, recovered=store.recovered)
        width = store.keys.get(SIM_STATE, [0, None])[1] if len(store) else None
        bar = tqdm(total=episodes, desc=f"collect {task}", unit="ep", file=sys.stderr, disable=not progress)
        # A restarted collection resumes: seeds this task already has in the store (scripted or
        # teleoperated, of any style) are skipped and cost no attempt, so no scene is stored twice.
        stored = {int(r["seed"]) for r in store.records() if r.get("task") == task and r.get("seed") is not None}
        s, tried = seed, 0
        while len(report.kept) < episodes and tried < attempts:
            if s in stored:
                report.skipped.append(s)
                s += 1
                continue
            tried += 1
            recorder, scene, reason = run_expert_episode(env, s, style)
            if reason is None:
                state_dim = recorder.sim_state_dim
                data = recorder.arrays(sim_state_width=width)
                width = data[SIM_STATE].shape[1]
                meta = episode_record(env, source="scripted", success=True, scene=scene, sim_state_dim=state_dim,
                                      expert_style=style)
                index = store.append(data, meta)
                report.kept.append(s)
                bar.update(1)
                if on_episode is not None:
                    on_episode(index, s)
            else:
                report.failures.append(Failure(seed=s, steps=len(recorder), reason=reason))
                bar.set_postfix(failed=len(report.failures))
            s += 1
        bar.close()
        report.episodes, report.steps = len(store), store.n_steps
    env.close()
    report.seconds = time.perf_counter() - t0
    return report
