"""Linear normaliser: per-dimension limits of the demonstrations mapped to [-1, 1].

As in diffusion_policy, the normaliser is part of the model (its statistics are buffers
saved with the weights and written into the checkpoint's JSON). ``margin`` does not move
the data: it sets how far beyond [-1, 1] the sampler may place a clean estimate
(``clip_range = 1 + margin``), so that a guided detour outside the demonstrations' range
is not erased by ``clip_sample``.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

MIN_HALF_RANGE = 1e-2  # a dimension that never varies (constant gripper) keeps unit-ish scale


class LinearNormalizer(nn.Module):
    """``x_norm = (x - centre) / half_range`` per last-axis dimension."""

    def __init__(self, centre: torch.Tensor, half_range: torch.Tensor, *, margin: float = 0.0) -> None:
        super().__init__()
        if centre.shape != half_range.shape or centre.ndim != 1:
            raise ValueError(f"centre and half_range must be equal 1-D shapes, got {centre.shape} and {half_range.shape}")
        self.register_buffer("centre", centre.float().clone())
        self.register_buffer("half_range", half_range.float().clamp_min(MIN_HALF_RANGE))
        self.margin = float(margin)

    @classmethod
    def fit(cls, data: np.ndarray | torch.Tensor, *, margin: float = 0.0) -> "LinearNormalizer":
        """Fit to ``data`` (..., D): its per-dimension min and max map to -1 and 1."""
        flat = torch.as_tensor(np.asarray(data, dtype=np.float32)).reshape(-1, np.shape(data)[-1])
        if flat.shape[0] == 0 or not torch.isfinite(flat).all():
            raise ValueError(f"cannot fit a normaliser to empty or non-finite data of shape {tuple(np.shape(data))}")
        lo, hi = flat.min(0).values, flat.max(0).values
        return cls((lo + hi) / 2, (hi - lo) / 2, margin=margin)

    @property
    def dim(self) -> int:
        return int(self.centre.shape[0])

    @property
    def clip_range(self) -> float:
        """Bound of the normalised clean estimate when the sampler clips."""
        return 1.0 + self.margin

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """World units -> normalised; any leading shape, last axis D."""
        return (x - self.centre) / self.half_range

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised -> world units; any leading shape, last axis D."""
        return x * self.half_range + self.centre

    def stats(self) -> dict[str, Any]:
        """JSON form of the statistics."""
        return {"centre": self.centre.tolist(), "half_range": self.half_range.tolist(), "margin": self.margin}

    @classmethod
    def from_stats(cls, stats: Mapping[str, Any]) -> "LinearNormalizer":
        """Inverse of :meth:`stats`."""
        return cls(torch.tensor(stats["centre"]), torch.tensor(stats["half_range"]), margin=stats.get("margin", 0.0))
