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
from .inputs import batch_inputs, member_inputs
from .projection import executed_steps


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
        self._side: np.ndarray | None = None  # the project mode's detour side, kept between inferences
        self._last: np.ndarray | None = None  # the last queued action's position (the projection's anchor)

    def reset(self) -> None:
        """Forget the observation history and the queued actions (call at episode start)."""
        self._obs.clear()
        self._actions.clear()
        self.last_result = None
        self.last_c_ob = None
        self._side = None
        self._last = None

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
                ``cost`` is ``carried`` or whose mode is ``project`` (None or empty: nothing held).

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
        state = history[-1][STATE]
        member = member_inputs(guidance, obstacle_points, state[:3], state[3:9], carried_points)
        params, c_ob, carried, cloud = batch_inputs([member], state[None, :3])
        seed = int(self._rng.integers(0, 2**62))
        with torch.no_grad():
            cond = self.model.encode_obs(batch)
        result = self.model.sample(
            batch, guidance=params, c_ob=c_ob, seed=seed, return_history=self.record_history,
            denoiser=self.denoiser, cond=cond, carried=carried, obstacle_cloud=cloud, sides=[self._side],
            anchors=None if self._last is None else self._last[None],
        )
        self.last_result, self.last_c_ob = result, None if c_ob is None else c_ob[0]
        start = self.config.n_obs_steps - 1
        n = executed_steps(self.config.n_action_steps, params, result.projection)
        projection = result.projection[0] if result.projection else None
        if projection is not None:
            self._side = projection.side
        for action in result.actions[0, start : start + n]:
            self._actions.append(action.astype(np.float32))
        self._last = result.actions[0, start + n - 1, :3].astype(np.float64)
