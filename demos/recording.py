"""Recording one episode: what the store keeps of each step, and the episode's record.

Row ``t`` of an episode holds the observation and the raw simulator state *before*
action ``t`` was applied, and action ``t`` itself (robosuite keeps raw states for the same
reason: replay and re-rendering). An episode begins at its first recorded step, not at
reset: teleoperation starts recording when the operator starts, scripted collection at
the first expert action.
"""

from __future__ import annotations

import datetime as _dt
from typing import TYPE_CHECKING, Any

import numpy as np

from demos.store import ACTION, DEPTH, IMG, POINT_CLOUD, POINT_COUNT, SCENE_POINT_CLOUD, SIM_STATE, STATE

if TYPE_CHECKING:
    from sim.env import Env
    from sim.types import Observation

SOURCES = ("scripted", "teleop")


class EpisodeRecorder:
    """Accumulates the steps of one episode and hands them over as the store's arrays."""

    def __init__(self) -> None:
        self._rows: dict[str, list[np.ndarray]] = {}

    def add(self, obs: "Observation", action: np.ndarray, sim_state: np.ndarray) -> None:
        """Record one step: ``obs`` and ``sim_state`` before ``action`` (Da,) was applied."""
        row = {
            POINT_CLOUD: np.asarray(obs.points, np.float32),
            POINT_COUNT: np.int32(obs.points_count),
            STATE: np.asarray(obs.state, np.float32),
            ACTION: np.asarray(action, np.float32).reshape(-1),
            SIM_STATE: np.asarray(sim_state, np.float64).reshape(-1),
        }
        if obs.rgb is not None:
            row[IMG] = np.asarray(obs.rgb, np.uint8)
        if obs.depth is not None:
            row[DEPTH] = np.asarray(obs.depth, np.float32)
        if obs.scene_points is not None:
            row[SCENE_POINT_CLOUD] = np.asarray(obs.scene_points, np.float32)
        if self._rows and set(row) != set(self._rows):
            raise ValueError(f"step {len(self)} records {sorted(row)}; earlier steps recorded {sorted(self._rows)}")
        for key, value in row.items():
            self._rows.setdefault(key, []).append(value)

    def __len__(self) -> int:
        return len(self._rows.get(ACTION, []))

    @property
    def sim_state_dim(self) -> int:
        """Length of the scene's raw state vector (0 before the first step)."""
        rows = self._rows.get(SIM_STATE)
        return len(rows[0]) if rows else 0

    def arrays(self, *, sim_state_width: int | None = None) -> dict[str, np.ndarray]:
        """The episode as ``key -> (L, ...)`` arrays.

        Args:
            sim_state_width: pad ``sim_state`` rows with NaN up to this width (a store keeps
                one width; scenes with fewer bodies have shorter states).
        """
        out = {key: np.stack(rows) for key, rows in self._rows.items()}
        if sim_state_width is not None and SIM_STATE in out:
            width = out[SIM_STATE].shape[1]
            if width > sim_state_width:
                raise ValueError(
                    f"this scene's raw state has {width} values, more than the store's {sim_state_width}; "
                    "collect it into a new store"
                )
            pad = np.full((len(out[SIM_STATE]), sim_state_width - width), np.nan)
            out[SIM_STATE] = np.concatenate([out[SIM_STATE], pad], axis=1)
        return out


def episode_record(
    env: "Env", *, source: str, success: bool, scene: dict[str, Any], sim_state_dim: int, **extra: Any
) -> dict[str, Any]:
    """The JSON record of an episode recorded in ``env`` (scene described at its first step)."""
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    return {
        "task": env.task.name,
        "instruction": env.instruction,
        "targets": list(env.task.target_names(env)),
        "obstacles": list(env.names_by_role("obstacle")),
        "seed": env.seed,
        "variation": env.task.variation,
        "source": source,
        "camera": env.camera.calibration(),
        "n_points": env.n_points,
        "image_size": list(env.image_size),
        "control_hz": env.control_hz,
        "recorded_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "success": bool(success),
        "sim_state_dim": int(sim_state_dim),
        "scene": scene,
        **extra,
    }
