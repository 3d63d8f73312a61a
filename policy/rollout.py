"""Rollout wrapper: observation history, action queue, closed-loop guided inference.

Timeline (To = 2, Ta = 16, Tx = 8), indices relative to the first observation step::

    observations   |o0|o1|
    predicted      |a0|a1|a2|a3|a4|a5|a6|a7|a8|a9|...|a15|
    executed          |a1|a2|a3|a4|a5|a6|a7|a8|
                       ^ first executed action = the step of the newest observation

At every inference the wrapper refreshes ``C_ob`` (the obstacle point nearest to the
current end-effector position ``state[:3]``), so short horizons plus refresh let one
point handle obstacles of any shape and count (paper Sec. "Cost guided generation").
"""

from __future__ import annotations

from collections import deque
from typing import Any, Mapping

import numpy as np
import torch

from .config import GuidanceParams
from .diffusion import OBS_KEY, STATE, Denoiser, DiffusionPolicyModel, SampleResult
from .guidance import carried_offsets, closest_obstacle_point, subsample_cloud


class Policy:
    """A trained model in a closed loop: ``reset()``, then ``select_action(obs)`` every control step."""

    def __init__(
        self,
        model: DiffusionPolicyModel,
        *,
        guidance: GuidanceParams | None = None,
        denoiser: Denoiser | None = None,
        record_history: bool = False,
        seed: int | None = None,
    ) -> None:
        self.model = model.eval()
        self.config = model.config
        self.guidance = guidance if guidance is not None else model.config.guidance
        self.denoiser = denoiser
        self.record_history = record_history
        self._rng = np.random.default_rng(seed)
        self._obs: deque[dict[str, np.ndarray]] = deque(maxlen=self.config.n_obs_steps)
        self._actions: deque[np.ndarray] = deque()
        self.last_result: SampleResult | None = None
        self.last_c_ob: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the observation history and the queued actions (call at episode start)."""
        self._obs.clear()
        self._actions.clear()
        self.last_result = None
        self.last_c_ob = None

    def select_action(
        self,
        obs: Mapping[str, Any],
        *,
        guidance: GuidanceParams | None = None,
        obstacle_points: np.ndarray | None = None,
        carried_points: np.ndarray | None = None,
    ) -> np.ndarray:
        """The next action ``(Da,)`` for one observation step.

        Args:
            obs: one step: the visual key of the config (``point_cloud (N, 3)``,
                ``scene_point_cloud (M, 3)`` or ``img (H, W, 3)`` uint8) and ``state (Ds,)``.
            guidance: overrides the wrapper's guidance when this call runs an inference.
            obstacle_points: ``(M, 3)`` union of obstacle clouds; None or empty = unguided.
            carried_points: ``(J, 3)`` world points of the held object, for guidance whose
                ``cost`` is ``carried`` (None or empty: nothing held).

        Returns:
            ``(Da,)`` absolute action: position (3), rotation 6-D (6), gripper command (1).
        """
        key = OBS_KEY[self.config.obs_type]
        if key not in obs or STATE not in obs:
            raise KeyError(f"observation needs keys {key!r} and {STATE!r}, got {sorted(obs)}")
        step = {key: np.asarray(obs[key]), STATE: np.asarray(obs[STATE], dtype=np.float32)}
        if step[STATE].shape != (self.config.state_dim,):
            raise ValueError(f"state must have shape ({self.config.state_dim},), got {step[STATE].shape}")
        self._obs.append(step)
        if not self._actions:
            self._infer(guidance if guidance is not None else self.guidance, obstacle_points, carried_points)
        return self._actions.popleft()

    def _infer(self, guidance: GuidanceParams, obstacle_points: np.ndarray | None,
               carried_points: np.ndarray | None = None) -> None:
        history = list(self._obs)
        history = [history[0]] * (self.config.n_obs_steps - len(history)) + history  # pad at episode start
        batch = {k: np.stack([h[k] for h in history])[None] for k in history[0]}  # (1, To, ...)
        c_ob, carried, cloud = None, None, None
        state = history[-1][STATE]
        if obstacle_points is not None and len(obstacle_points) > 0 and guidance.active:
            held = np.zeros((0, 3), np.float32)
            if guidance.cost == "carried" and carried_points is not None:
                held = np.asarray(carried_points, np.float32)  # closest_obstacle_point checks its shape
            c_ob = closest_obstacle_point(obstacle_points, state[:3], held)
            carried = carried_offsets(held, state[:3], state[3:9])[None]  # (1, J, 3)
            if guidance.c_ob == "per_waypoint":
                cloud = subsample_cloud(obstacle_points)[None]  # (1, K, 3)
        else:
            guidance = guidance.replace(mode="none")
        seed = int(self._rng.integers(0, 2**62))
        with torch.no_grad():
            cond = self.model.encode_obs(batch)
        result = self.model.sample(
            batch, guidance=guidance, c_ob=c_ob, seed=seed, return_history=self.record_history,
            denoiser=self.denoiser, cond=cond, carried=carried, obstacle_cloud=cloud,
        )
        self.last_result, self.last_c_ob = result, c_ob
        start = self.config.n_obs_steps - 1
        for action in result.actions[0, start : start + self.config.n_action_steps]:
            self._actions.append(action.astype(np.float32))
