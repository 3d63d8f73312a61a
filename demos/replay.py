"""Replay: play an episode's stored actions back in the simulator from its recorded start.

The scene is rebuilt from the episode's scene description (``Env.reset_from_scene``) and
the raw state of its first step is restored (``Env.set_state``); then every stored action
is stepped. pybullet in DIRECT mode is deterministic, so a faithful store replays to the
same states and the same success. With ``render`` the observations are rendered anew,
optionally with another camera or point count, and can be written to another store: one
collection serves several representation experiments.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from demos.recording import EpisodeRecorder
from demos.store import ACTION, SCENE_POINT_CLOUD, SIM_STATE, STATE, DemoStore, StoreError


@dataclass
class ReplayReport:
    """How a replay went."""

    episode: int
    task: str
    steps: int
    success: bool  # the task's success check after the last stored action
    recorded_success: bool
    first_success_step: int | None  # first step after which the task counted as done
    max_position_error: float  # metres between replayed and recorded end-effector positions
    seconds: float
    camera: str | None = None  # the view rendered with (``render`` only)
    n_points: int | None = None
    mean_real_points: float | None = None  # mean real points per re-rendered cloud
    written_to: int | None = None  # episode index in the output store

    def to_dict(self) -> dict[str, Any]:
        out = dict(vars(self))
        out["seconds"] = round(self.seconds, 3)
        return out


def _executed(meta: dict[str, Any]) -> Callable[[np.ndarray], np.ndarray]:
    """What collection executed for each recorded action: a scripted episode of a style with
    DART noise ran the noisy action (the record keeps the expert's own), drawn from the
    episode seed's noise stream, so the replay meets the recorded states again."""
    from sim.experts import STYLES, noise_rng

    style = STYLES.get(str(meta.get("expert_style", "")))
    if style is None or style.noise == 0 or meta.get("source") != "scripted":
        return lambda action: action
    noise = noise_rng(int(meta["seed"]))
    return lambda action: style.perturb(action, noise)


def replay(
    store: DemoStore,
    index: int,
    *,
    render: bool = False,
    camera: str | None = None,
    n_points: int | None = None,
    out: DemoStore | None = None,
) -> ReplayReport:
    """Replay episode ``index`` of ``store``.

    Args:
        store: the store to read.
        index: the episode (negative counts from the end).
        render: render observations during the replay (otherwise physics only, faster).
        camera: view to render with (default: the recorded camera's name).
        n_points: N for the re-rendered clouds (default: the recorded N).
        out: with ``render``, a writable store that receives the re-rendered episode.
    """
    from sim.env import Env

    if out is not None and not render:
        raise ValueError("writing a replay to another store needs render=True")
    t0 = time.perf_counter()
    episode = store.episode(index)
    meta = episode.meta
    for key in ("task", "scene", "sim_state_dim"):
        if key not in meta:
            raise StoreError(store.path, f"episode {episode.index} has no '{key}' in its record, so it cannot be replayed")
    view = camera or meta.get("camera", {}).get("name", "front")
    n = n_points or int(meta.get("n_points", 256))
    with_scene = render and SCENE_POINT_CLOUD in episode.data
    env = Env(meta["task"], camera=view, n_points=n, render=render, scene_cloud=with_scene)
    try:
        env.reset_from_scene(meta["scene"])
        env.set_state(episode.data[SIM_STATE][0][: int(meta["sim_state_dim"])])
        obs = env.observe()
        recorder = EpisodeRecorder()
        actions, recorded_state = episode.data[ACTION], episode.data[STATE]
        errors = [float(np.linalg.norm(obs.state[:3] - recorded_state[0][:3]))]
        first_success, counts, info = None, [], None
        executed = _executed(meta)
        for t, action in enumerate(actions):
            if render:
                recorder.add(obs, action, env.get_state())
                counts.append(obs.points_count)
            obs, info = env.step(executed(action))
            if info.success and first_success is None:
                first_success = t + 1
            if t + 1 < len(actions):
                errors.append(float(np.linalg.norm(obs.state[:3] - recorded_state[t + 1][:3])))
        report = ReplayReport(
            episode=episode.index,
            task=meta["task"],
            steps=len(actions),
            success=bool(info.success) if info is not None else False,
            recorded_success=bool(meta.get("success", True)),
            first_success_step=first_success,
            max_position_error=max(errors),
            seconds=0.0,
        )
        if render:
            report.camera, report.n_points = view, n
            report.mean_real_points = float(np.mean(counts)) if counts else 0.0
            if out is not None:
                data = recorder.arrays(sim_state_width=episode.data[SIM_STATE].shape[1])
                record = {k: v for k, v in meta.items() if k != "length"}
                record.update(camera=env.camera.calibration(), n_points=n,
                              replayed_from={"path": str(store.path), "episode": episode.index})
                report.written_to = out.append(data, record)
    finally:
        env.close()
    report.seconds = time.perf_counter() - t0
    return report
