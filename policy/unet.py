"""1-D temporal U-Net with FiLM conditioning (Chi et al., Diffusion Policy, CNN variant).

Every residual block receives ``[step_embedding ; global_cond]`` and turns it into a
per-channel scale and bias (FiLM, Perez et al.) applied after its first convolution.
Shapes: ``sample (B, Ta, Da)``, ``timestep (B,)``, ``global_cond (B, G)`` -> ``(B, Ta, Da)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    """Transformer-style sinusoidal embedding of the diffusion step."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / (half - 1))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        """``t (B,) -> (B, dim)``."""
        angles = t.float()[:, None] * self.freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int) -> None:
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2), nn.GroupNorm(n_groups, c_out), nn.Mish()
        )


class FiLMResidualBlock1D(nn.Module):
    """Two conv blocks; FiLM scale/bias from ``cond`` after the first; 1x1 skip if widths differ."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.block1 = Conv1dBlock(c_in, c_out, kernel_size, n_groups)
        self.block2 = Conv1dBlock(c_out, c_out, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.c_out = c_out

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``x (B, C_in, T)``, ``cond (B, cond_dim)`` -> ``(B, C_out, T)``."""
        return self.modulated(x, self.film(cond))

    def modulated(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` from the FiLM output ``film (B, 2 C_out)`` (``self.film(cond)``)."""
        scale, bias = film.unsqueeze(-1).chunk(2, dim=1)  # (B, C_out, 1) each
        y = self.block1(x) * scale + bias
        return self.block2(y) + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """The denoiser eps_theta / x0_theta of the diffusion policy."""

    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        *,
        down_dims: tuple[int, ...] = (64, 128, 256),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 128,
    ) -> None:
        super().__init__()
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        dims = (action_dim, *down_dims)
        pairs = list(zip(dims[:-1], dims[1:]))
        block = lambda a, b: FiLMResidualBlock1D(a, b, cond_dim, kernel_size, n_groups)  # noqa: E731

        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            last = i == len(pairs) - 1
            down = nn.Identity() if last else nn.Conv1d(b, b, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([block(a, b), block(b, b), down]))
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]), block(down_dims[-1], down_dims[-1])])
        self.up = nn.ModuleList()
        # As in diffusion_policy: every up level upsamples; the first level's skip is unused.
        for a, b in reversed(pairs[1:]):
            self.up.append(nn.ModuleList([block(2 * b, a), block(a, a), nn.ConvTranspose1d(a, a, 4, stride=2, padding=1)]))
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups), nn.Conv1d(down_dims[0], action_dim, 1)
        )

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        """``sample (B, Ta, Da)``, ``timestep (B,)``, ``global_cond (B, G)`` -> ``(B, Ta, Da)``."""
        cond = torch.cat([self.step_encoder(timestep), global_cond], dim=-1)
        return self.forward_film(sample, [block.film(cond) for block in self.film_blocks()])

    def film_blocks(self) -> list[FiLMResidualBlock1D]:
        """The residual blocks in the order :meth:`forward_film` takes their FiLM outputs."""
        blocks = [b for res1, res2, _ in self.down for b in (res1, res2)] + list(self.mid)
        return blocks + [b for res1, res2, _ in self.up for b in (res1, res2)]

    def forward_film(self, sample: torch.Tensor, films: list[torch.Tensor]) -> torch.Tensor:
        """:meth:`forward` from every block's FiLM output (``block.film(cond)``, in
        :meth:`film_blocks` order). The FiLM input ``[step ; global_cond]`` enters each block
        through a Mish and a linear map, so an exported loop of a fixed schedule computes the
        global part once per inference and holds each step's part as a constant."""
        x = sample.transpose(1, 2)  # (B, Da, Ta)
        films = iter(films)
        skips = []
        for res1, res2, down in self.down:
            x = res2.modulated(res1.modulated(x, next(films)), next(films))
            skips.append(x)
            x = down(x)
        for res in self.mid:
            x = res.modulated(x, next(films))
        for res1, res2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(res2.modulated(res1.modulated(x, next(films)), next(films)))
        return self.final(x).transpose(1, 2)
