"""How much room a trained policy leaves guidance: its spread and what survives of a push.

Two numbers for one observation (issue 18's probe):

- **spread**: the per-waypoint standard deviation of the sampled positions over several noise
  seeds (unguided). A near-deterministic conditional (forty demonstrations of one path) gives
  a tenth of a millimetre; guidance can only move what the conditional lets vary.
- **push survival**: after denoising step ``i`` every waypoint is pushed ``push`` metres
  along a direction; the share of that push still in the final trajectory (1.0: all of it
  survives; 0.0: the later steps erased it). An accurate denoiser of a narrow conditional
  pulls every earlier push back to the demonstrations' path, so only the last steps count;
  this is why guidance on the clean estimate must act late or on a policy with spread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch


@dataclass
class ProbeResult:
    spread_mm: float  # mean over waypoints of the norm of the per-waypoint std of positions, mm
    spread_max_mm: float  # the largest waypoint's
    survival: list[float]  # per denoising step, the share of the push left at the end
    timesteps: list[int]
    seeds: int
    push: float

    def to_dict(self) -> dict[str, Any]:
        return {"spread_mm": round(self.spread_mm, 3), "spread_max_mm": round(self.spread_max_mm, 3),
                "survival": [round(v, 4) for v in self.survival], "timesteps": self.timesteps,
                "seeds": self.seeds, "push_m": self.push}


def probe(model: Any, obs: Mapping[str, np.ndarray], *, seeds: int = 16, push: float = 0.03,
          direction: tuple[float, float, float] = (1.0, 0.0, 0.0), scheduler: str = "ddim", steps: int = 16,
          seed: int = 0) -> ProbeResult:
    """Spread over ``seeds`` noise seeds and push survival per denoising step, for one
    observation ``obs`` (one member: ``points (1, To, N, 3)``, ``state (1, To, Ds)``)."""
    from policy.config import GuidanceParams

    if seeds < 2:
        raise ValueError(f"the spread needs at least 2 noise seeds, got {seeds=}")
    if not push > 0:
        raise ValueError(f"push must be a positive distance in metres, got {push=}")
    with torch.no_grad():
        cond = model.encode_obs(obs)
    if cond.shape[0] != 1:
        raise ValueError(f"probe takes one observation (batch 1), got a batch of {cond.shape[0]}")
    # 1. spread: unguided samples from `seeds` noise seeds
    unguided = GuidanceParams(mode="none", scheduler=scheduler, steps=steps)
    many = model.sample({}, guidance=unguided, seed=list(range(seed, seed + seeds)), cond=cond.repeat(seeds, 1)).actions
    std = many[..., :3].std(axis=0)  # (Ta, 3)
    per_wp = np.linalg.norm(std, axis=-1) * 1000.0
    # 2. survival: member i is pushed after step i; the last member is never pushed
    sched = model.scheduler(scheduler, steps)
    timesteps = [int(t) for t in sched.timesteps]
    k = len(timesteps)
    b = k + 1
    cfg = model.config
    s = model.action_normalizer.half_range
    d = torch.tensor(direction, dtype=torch.float32)
    d = d / d.norm()
    shift = push * d / s[:3]  # the push in normalised units, (3,)
    gens = [torch.Generator().manual_seed(seed) for _ in range(b)]  # one A_T and one z for all
    a_k = torch.cat([torch.randn((1, cfg.horizon, cfg.action_dim), generator=g) for g in gens])
    conds = cond.repeat(b, 1)
    with torch.no_grad():
        for i, t in enumerate(timesteps):
            out = model.unet(a_k, torch.full((b,), t, dtype=torch.long), conds)
            a_k = sched.step(out, t, a_k, generator=gens).prev_sample
            a_k[i, :, :3] += shift
    final = model.action_normalizer.unnormalize(a_k).numpy()[..., :3]
    moved = ((final[:k] - final[k]) @ d.numpy()).mean(axis=-1)  # metres along the push, per member
    return ProbeResult(spread_mm=float(per_wp.mean()), spread_max_mm=float(per_wp.max()),
                       survival=[float(v / push) for v in moved], timesteps=timesteps, seeds=seeds, push=push)
