"""The controlled guidance problem: does cost guidance steer a trained policy around an obstacle?

Demonstrations are straight end-effector lines along +x, from a start region to a goal
region, at a lateral offset ``y ~ U(-spread, spread)`` that varies across demonstrations
while the observation stays the same (so the learned distribution has room to move
sideways; with one deterministic line a perfect denoiser would map every ``A_k`` back onto
it). A spherical obstacle of radius ``r`` sits on the central line; a sample is *clear*
when no point of its linearly interpolated trajectory comes within ``r`` of the centre.

Used by the tests (orderings between modes) and by ``lan-o3dp bench guidance`` (rates).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import torch

from .config import GuidanceParams, PolicyConfig
from .diffusion import ACTION, POINTS, STATE, DiffusionPolicyModel
from .train import EMA, build_model

ROT6D_IDENTITY = np.array([1, 0, 0, 0, 1, 0], dtype=np.float32)


@dataclass(frozen=True)
class ControlledProblem:
    """Geometry of the problem, world metres."""

    start_x: float = 0.30
    end_x: float = 0.60
    z: float = 0.20
    spread: float = 0.03  # lateral offsets of the demonstrations, +-
    radius: float = 0.05  # obstacle radius r
    q_star: float = 0.10  # safety distance Q*
    n_points: int = 8

    @property
    def obstacle(self) -> np.ndarray:
        """(3,) obstacle centre, on the central line halfway."""
        return np.array([(self.start_x + self.end_x) / 2, 0.0, self.z], dtype=np.float32)

    def config(self, **overrides: Any) -> PolicyConfig:
        """Policy config for the problem: tiny U-Net, epsilon prediction.

        ``clip_sample`` stays on (unclipped DDPM-100 diverges with an imperfect denoiser),
        with a margin of 3 half-ranges: the demonstrations span y = +-0.03 m, and a detour
        around the obstacle needs |y| > 0.05 m, which the default margin (0.5) would erase.
        """
        values: dict[str, Any] = dict(
            unet_preset="tiny", n_points=self.n_points, prediction_type="epsilon", clip_sample=True,
            normalizer_margin=3.0,
            encoder_dim=16, step_embed_dim=32, guidance=GuidanceParams(q_star=self.q_star), task="controlled",
        )
        values.update(overrides)
        return PolicyConfig(**values)

    def actions(self, offsets: np.ndarray, horizon: int) -> np.ndarray:
        """Demonstration trajectories ``(B, Ta, 10)`` at lateral ``offsets (B,)``."""
        b = len(offsets)
        out = np.zeros((b, horizon, 10), dtype=np.float32)
        out[..., 0] = np.linspace(self.start_x, self.end_x, horizon, dtype=np.float32)
        out[..., 1] = offsets[:, None]
        out[..., 2] = self.z
        out[..., 3:9] = ROT6D_IDENTITY
        return out

    def observation(self, batch: int, n_obs_steps: int) -> dict[str, np.ndarray]:
        """The one observation of the problem: a small goal cloud and the start state, ``(B, To, ...)``."""
        rng = np.random.default_rng(1234)
        cloud = rng.normal(0, 0.01, (self.n_points, 3)).astype(np.float32) + [self.end_x, 0, self.z - 0.05]
        state = np.concatenate([[self.start_x - 0.02, 0.0, self.z], ROT6D_IDENTITY, [0.04]]).astype(np.float32)
        return {
            POINTS: np.broadcast_to(cloud, (batch, n_obs_steps, self.n_points, 3)).copy(),
            STATE: np.broadcast_to(state, (batch, n_obs_steps, 10)).copy(),
        }

    def episodes(self, n: int, horizon: int, n_obs_steps: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
        """``n`` one-window episodes (for normaliser fitting and the training loop)."""
        rng = np.random.default_rng(seed)
        acts = self.actions(rng.uniform(-self.spread, self.spread, n), horizon)
        obs = self.observation(1, horizon)
        return [{POINTS: obs[POINTS][0], STATE: obs[STATE][0], ACTION: a} for a in acts]

    def min_distance(self, actions: np.ndarray) -> np.ndarray:
        """``(B,)`` closest approach of each trajectory's polyline (positions) to the obstacle centre."""
        p = np.asarray(actions)[..., :3].astype(np.float64)  # (B, Ta, 3)
        a, b = p[:, :-1], p[:, 1:]
        ab = b - a
        t = np.clip(((self.obstacle - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
        closest = a + t[..., None] * ab
        return np.linalg.norm(closest - self.obstacle, axis=-1).min(axis=1)

    def clear(self, actions: np.ndarray) -> np.ndarray:
        """``(B,)`` bool: the trajectory never comes within ``radius`` of the obstacle centre."""
        return self.min_distance(actions) > self.radius


def train_controlled(
    problem: ControlledProblem,
    config: PolicyConfig,
    *,
    steps: int = 1500,
    batch_size: int = 128,
    lr: float = 1e-3,
    seed: int = 0,
    progress: Callable[[int, float], None] | None = None,
) -> DiffusionPolicyModel:
    """Train on fresh demonstrations every step (AdamW, cosine decay, EMA); returns the EMA model.

    ``progress(step, mean_loss)`` is called every 100 steps when given.
    """
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = build_model(problem.episodes(256, config.horizon, config.n_obs_steps, seed), config).train()
    optim = torch.optim.AdamW(model.parameters(), lr=lr, betas=(0.95, 0.999), weight_decay=1e-6)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(optim, steps)
    ema = EMA(model)
    obs = {k: torch.as_tensor(v) for k, v in problem.observation(batch_size, config.n_obs_steps).items()}
    losses: list[float] = []
    for step in range(steps):
        acts = problem.actions(rng.uniform(-problem.spread, problem.spread, batch_size), config.horizon)
        loss = model.compute_loss({**obs, ACTION: torch.as_tensor(acts)})
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        sched.step()
        ema.update(model)
        losses.append(loss.item())
        if progress is not None and (step + 1) % 100 == 0:
            progress(step + 1, float(np.mean(losses[-100:])))
    return ema.model.eval()


def evaluate(
    model: DiffusionPolicyModel,
    problem: ControlledProblem,
    guidance: GuidanceParams,
    seeds: Sequence[int],
    *,
    chunk: int = 100,
) -> dict[str, float]:
    """Clear rate and mean closest approach over one sample per seed (C_ob = obstacle centre)."""
    dists = []
    for i in range(0, len(seeds), chunk):
        part = list(seeds[i : i + chunk])
        obs = problem.observation(len(part), model.config.n_obs_steps)
        result = model.sample(obs, guidance=guidance, c_ob=problem.obstacle, seed=part)
        dists.append(problem.min_distance(result.actions))
    d = np.concatenate(dists)
    return {"clear_rate": float((d > problem.radius).mean()), "mean_min_dist": float(d.mean())}


def main(argv: Sequence[str] | None = None) -> int:
    """Regenerate the shipped controlled-problem checkpoint.

    ``python -m policy.controlled --out policy/data/controlled --steps 5000`` (about 4 min
    on 2 CPU threads; seed 0, batch 64, lr 2e-3, float16 weights).
    """
    import argparse

    from .checkpoint import save_checkpoint

    parser = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="checkpoint folder to write")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    problem = ControlledProblem()
    model = train_controlled(problem, problem.config(), steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                             seed=args.seed, progress=lambda s, l: print(f"step {s} loss {l:.4f}", flush=True))
    save_checkpoint(model, args.out, fp16=True, extra={"training": vars(args)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
