"""Training windows cut from episodes given as arrays (no files: the store adapter lives in studio).

Like diffusion_policy's ``SequenceSampler``: a window is ``Ta`` consecutive steps whose
first ``To`` carry the observation; windows may start up to ``To - 1`` steps before an
episode and end up to ``Tx - 1`` steps after it, the missing steps repeating the edge step::

    episode         |s0|s1|s2| ... |s(T-1)|
    first window |s0|s0|s1|...          (start = -(To-1), padded with s0)
    last window                ...|s(T-1)|s(T-1)|... (ends Tx-1 steps past the end)

Optional point-cloud augmentation: Gaussian jitter and a small rotation about the vertical
axis through the cloud's centroid, the same for all ``To`` steps of a window.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from .diffusion import ACTION, IMAGE, POINTS, SCENE_POINTS, STATE

Episode = Mapping[str, np.ndarray]


def validate_episodes(episodes: Sequence[Episode], visual_key: str, state_dim: int, action_dim: int) -> None:
    """Raise ValueError naming the episode and key when shapes do not fit."""
    if len(episodes) == 0:
        raise ValueError("no episodes given: training needs at least one episode")
    for i, ep in enumerate(episodes):
        for key in (visual_key, STATE, ACTION):
            if key not in ep:
                raise ValueError(f"episode {i} lacks key {key!r}; it has {sorted(ep)}")
        t = len(ep[ACTION])
        if t == 0:
            raise ValueError(f"episode {i} is empty")
        expected = {STATE: (t, state_dim), ACTION: (t, action_dim)}
        for key, shape in expected.items():
            if np.shape(ep[key]) != shape:
                raise ValueError(f"episode {i} {key!r} must have shape {shape}, got {np.shape(ep[key])}")
        vis = np.shape(ep[visual_key])
        want = "(T, N, 3)" if visual_key in (POINTS, SCENE_POINTS) else "(T, H, W, 3)"
        if vis[0] != t or vis[-1] != 3 or len(vis) != (3 if visual_key != IMAGE else 4):
            raise ValueError(f"episode {i} {visual_key!r} must have shape {want} with T={t}, got {vis}")


class WindowSampler:
    """All (episode, start) windows of a set of episodes; ``sample(rng, B)`` draws a batch."""

    def __init__(
        self,
        episodes: Sequence[Episode],
        *,
        visual_key: str,
        n_obs_steps: int,
        horizon: int,
        n_action_steps: int,
        point_jitter: float = 0.0,
        point_rot_z: float = 0.0,
    ) -> None:
        self.episodes = episodes
        self.visual_key = visual_key
        self.to, self.ta = n_obs_steps, horizon
        self.point_jitter, self.point_rot_z = point_jitter, point_rot_z
        index = []
        for e, ep in enumerate(episodes):
            t = len(ep[ACTION])
            for start in range(-(n_obs_steps - 1), t - horizon + n_action_steps):
                index.append((e, start))
        if not index:
            raise ValueError("episodes are too short to cut any window")
        self.index = np.asarray(index)

    def __len__(self) -> int:
        return len(self.index)

    def window(self, i: int, rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
        """Window ``i``: ``{visual (To, ...), state (To, Ds), action (Ta, Da)}``, augmented if ``rng``."""
        e, start = self.index[i]
        ep = self.episodes[e]
        t = len(ep[ACTION])
        steps = np.clip(np.arange(start, start + self.ta), 0, t - 1)  # edge padding
        obs_steps = steps[: self.to]
        visual = np.asarray(ep[self.visual_key][obs_steps])
        if rng is not None and self.visual_key != IMAGE:
            visual = self._augment(visual.astype(np.float32), rng)
        return {
            self.visual_key: visual,
            STATE: np.asarray(ep[STATE][obs_steps], dtype=np.float32),
            ACTION: np.asarray(ep[ACTION][steps], dtype=np.float32),
        }

    def _augment(self, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.point_rot_z > 0:
            angle = rng.uniform(-self.point_rot_z, self.point_rot_z)
            c, s = np.cos(angle), np.sin(angle)
            rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float32)
            centre = points.reshape(-1, 3).mean(axis=0)
            points = (points - centre) @ rot.T + centre
        if self.point_jitter > 0:
            points = points + rng.normal(0, self.point_jitter, points.shape).astype(np.float32)
        return points

    def batch(self, indices: np.ndarray, rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
        """Stacked windows ``indices``; keys as :meth:`window`, leading axis B."""
        items = [self.window(int(i), rng) for i in indices]
        return {k: np.stack([it[k] for it in items]) for k in items[0]}


def stack_key(episodes: Sequence[Episode], key: str) -> np.ndarray:
    """All steps of ``key`` over episodes, flattened to (sum T, ..., D) for normaliser fitting."""
    return np.concatenate([np.asarray(ep[key], dtype=np.float32) for ep in episodes]).reshape(-1, np.shape(episodes[0][key])[-1])


__all__ = ["WindowSampler", "validate_episodes", "stack_key"]
