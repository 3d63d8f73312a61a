"""Running one episode with any action source (the scripted expert, a random or idle policy)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from sim.env import Env
from sim.types import Observation, StepInfo

ActionFn = Callable[[Observation], "np.ndarray | None"]
PolicyFactory = Callable[[Env], ActionFn]  # called after reset, so it may read the scene


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    steps: int
    collision_steps: int
    min_clearance: float
    reason: str | None


def expert_policy(env: Env) -> ActionFn:
    return env.make_expert().act


def styled_expert(style: str) -> PolicyFactory:
    """The expert varied by ``style`` (``sim.experts.STYLES``), executing its DART noise as
    collection does (the recorded actions would be the unperturbed ones)."""
    from sim.experts import expert_style, noise_rng

    chosen = expert_style(style)

    def factory(env: Env) -> ActionFn:
        follower, noise = env.make_expert(style=chosen), noise_rng(env.seed or 0)

        def act(obs: Observation) -> "np.ndarray | None":
            action = follower.act(obs)
            return None if action is None else chosen.perturb(action, noise)

        return act

    return factory


def run_episode(env: Env, seed: int, policy: PolicyFactory = expert_policy, *, max_steps: int | None = None, **reset_kwargs) -> EpisodeResult:
    """Reset to ``seed`` and step ``policy(env)`` (default: the scripted expert) until done.

    An action source returning None ends the episode (the expert has finished).
    """
    obs = env.reset(seed, **reset_kwargs)
    act = policy(env)
    limit = max_steps or env.max_steps
    info: StepInfo | None = None
    clearance = float("inf")
    steps = 0
    while steps < limit:
        action = act(obs)
        if action is None:
            break
        obs, info = env.step(action)
        steps += 1
        clearance = min(clearance, info.min_clearance)
        if info.done:
            break
    success = bool(info.success) if info is not None else bool(env.task.success(env))
    return EpisodeResult(int(seed), success, steps, env.collision_steps, clearance, info.reason if info else None)


def idle_policy(env: Env) -> ActionFn:
    """Holds the start pose: the do-nothing baseline every success check must reject."""
    state = env.robot.state()
    hold = np.concatenate([state.ee_position, state.ee_rot6d, [0.0]]).astype(np.float32)
    return lambda obs: hold


def random_policy(env: Env) -> ActionFn:
    """A random walk of the commanded pose: up to 3 cm and 0.15 rad per step from the
    previous command (the absolute-action analogue of the uniform delta actions of
    RLBench's random agent), kept over the table; the gripper flips with probability 0.1.
    Seeded by the episode's seed."""
    from scipy.spatial.transform import Rotation

    from sim.rotations import matrix_to_rot6d

    rng = np.random.default_rng(env.seed)
    state = env.robot.state()
    pose = {"pos": state.ee_position.copy(), "rot": Rotation.from_quat(state.ee_quaternion), "grip": 0.0}

    def act(obs: Observation) -> np.ndarray:
        pose["pos"] = np.clip(pose["pos"] + rng.uniform(-0.03, 0.03, 3), (0.3, -0.4, 0.0), (0.75, 0.4, 0.45))
        pose["rot"] = Rotation.from_rotvec(rng.uniform(-0.15, 0.15, 3)) * pose["rot"]
        if rng.random() < 0.1:
            pose["grip"] = 1.0 - pose["grip"]
        return np.concatenate([pose["pos"], matrix_to_rot6d(pose["rot"].as_matrix()), [pose["grip"]]]).astype(np.float32)

    return act
