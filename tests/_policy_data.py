"""Small policy data the policy tests share: episodes whose actions follow the state (so a tiny
model has something to learn), a micro U-Net config, and an observation batch."""

from __future__ import annotations

import numpy as np

from policy import PolicyConfig

N = 32  # points per cloud


def make_episodes(n: int = 3, t: int = 24, seed: int = 0, **extra_keys: bool) -> list[dict[str, np.ndarray]]:
    """Episodes whose actions follow the state (so there is something to learn)."""
    rng = np.random.default_rng(seed)
    episodes = []
    for _ in range(n):
        state = np.cumsum(rng.normal(0, 0.01, (t, 10)), axis=0).astype(np.float32) + 0.3
        ep = {
            "point_cloud": (rng.normal(0, 0.02, (t, N, 3)) + [0.5, 0.0, 0.1]).astype(np.float32),
            "state": state,
            "action": np.roll(state, -1, axis=0),
        }
        if extra_keys.get("scene"):
            ep["scene_point_cloud"] = rng.normal(0, 0.2, (t, 48, 3)).astype(np.float32)
        if extra_keys.get("rgb"):
            ep["img"] = rng.integers(0, 255, (t, 40, 40, 3), dtype=np.uint8)
        episodes.append(ep)
    return episodes


def small_config(**kw) -> PolicyConfig:
    values = dict(unet_preset="micro", n_points=N, encoder_dim=16, step_embed_dim=32)
    values.update(kw)
    return PolicyConfig(**values)


def obs_batch(episodes: list[dict], b: int = 2, key: str = "point_cloud") -> dict[str, np.ndarray]:
    return {key: np.stack([episodes[0][key][:2]] * b), "state": np.stack([episodes[0]["state"][:2]] * b)}


def reach_target_checkpoint(folder) -> str:
    """An untrained micro policy for reach_target, normalised on two scripted episodes (64 points):
    the cheapest checkpoint the eval commands accept. Returns its path."""
    import policy
    import sim
    from policy.train import build_model

    env = sim.Env("reach_target", n_points=64)
    episodes = []
    for seed in (1000, 1001):
        obs = env.reset(seed)
        expert = env.make_expert()
        rows = {"point_cloud": [], "state": [], "action": []}
        while (a := expert.act(obs)) is not None:
            rows["point_cloud"].append(obs.points)
            rows["state"].append(obs.state)
            rows["action"].append(a)
            obs, info = env.step(a)
        episodes.append({k: np.asarray(v, np.float32) for k, v in rows.items()})
    env.close()
    config = policy.PolicyConfig(unet_preset="micro", n_points=64, task="reach_target")
    return str(policy.save_checkpoint(build_model(episodes, config), folder / "checkpoint"))
