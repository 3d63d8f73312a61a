"""Observation encoders: one feature vector per observation step.

- :class:`MLPResidualEncoder`: the paper's best (68.8% on 7 RLBench tasks): a per-point
  MLP whose blocks carry residual connections, max-pooled over points.
- :class:`DP3Encoder`: DP3's encoder (Ze et al. 2024): 3 -> 64 -> 128 -> 256 with LayerNorm
  and ReLU, max-pool over points, projection to 64 with LayerNorm (64.1% in the paper).
- :class:`PointNetEncoder`: the PointNet ablation (14.9%). Deviation: no T-Net and no
  BatchNorm (BatchNorm would couple the members of a side-by-side guided batch).
- :class:`ResNet18Encoder`: diffusion_policy's image encoder for the 2-D baseline, written in
  plain torch (torchvision does not import beside this CPU torch): ResNet-18 with GroupNorm
  in place of BatchNorm, random crop in training and centre crop at inference. Deviation:
  global average pooling instead of DP's spatial softmax.

Every point encoder maps ``(B, N, 3) -> (B, out_dim)``; the image encoder maps
``(B, H, W, 3) uint8 -> (B, out_dim)``.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import PolicyConfig


class _ResidualBlock(nn.Module):
    """Linear-LN-ReLU-Linear-LN with a (projected) skip connection, then ReLU."""

    def __init__(self, d_in: int, d_out: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Linear(d_in, d_out), nn.LayerNorm(d_out), nn.ReLU(), nn.Linear(d_out, d_out), nn.LayerNorm(d_out)
        )
        self.skip = nn.Identity() if d_in == d_out else nn.Linear(d_in, d_out, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.body(x) + self.skip(x))


class MLPResidualEncoder(nn.Module):
    """Per-point residual MLP (3 -> 64 -> 128 -> 256), max-pool, projection with LayerNorm."""

    def __init__(self, out_dim: int = 64, dims: tuple[int, ...] = (64, 128, 256)) -> None:
        super().__init__()
        self.stem = nn.Sequential(nn.Linear(3, dims[0]), nn.LayerNorm(dims[0]), nn.ReLU())
        self.blocks = nn.Sequential(*[_ResidualBlock(a, b) for a, b in zip(dims[:-1], dims[1:])])
        self.head = nn.Sequential(nn.Linear(dims[-1], out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``points (B, N, 3) -> (B, out_dim)``."""
        per_point = self.blocks(self.stem(points))  # (B, N, 256)
        return self.head(per_point.max(dim=1).values)


class DP3Encoder(nn.Module):
    """DP3's point encoder: 3 -> 64 -> 128 -> 256 (LayerNorm, ReLU), max-pool, Linear+LN to out_dim."""

    def __init__(self, out_dim: int = 64) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for a, b in ((3, 64), (64, 128), (128, 256)):
            layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.ReLU()]
        self.mlp = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(256, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``points (B, N, 3) -> (B, out_dim)``."""
        return self.head(self.mlp(points).max(dim=1).values)


class PointNetEncoder(nn.Module):
    """Vanilla PointNet: shared MLP 3 -> 64 -> 128 -> 1024, max-pool, MLP 1024 -> 256 -> out_dim."""

    def __init__(self, out_dim: int = 64) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(3, 64), nn.ReLU(), nn.Linear(64, 128), nn.ReLU(), nn.Linear(128, 1024), nn.ReLU()
        )
        self.head = nn.Sequential(nn.Linear(1024, 256), nn.ReLU(), nn.Linear(256, out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``points (B, N, 3) -> (B, out_dim)``."""
        return self.head(self.mlp(points).max(dim=1).values)


def _group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(channels // 16, channels)  # diffusion_policy's replacement of BatchNorm


class _BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.norm1 = _group_norm(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.norm2 = _group_norm(c_out)
        self.down = (
            nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _group_norm(c_out))
            if stride != 1 or c_in != c_out
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.norm1(self.conv1(x)))
        return torch.relu(self.norm2(self.conv2(y)) + self.down(x))


class ResNet18Encoder(nn.Module):
    """ResNet-18 (GroupNorm) on RGB images with random/centre crop; ``(B, H, W, 3) uint8 -> (B, out_dim)``."""

    def __init__(self, out_dim: int = 64, crop_size: tuple[int, int] = (108, 108)) -> None:
        super().__init__()
        self.crop_size = tuple(crop_size)
        self.stem = nn.Sequential(
            nn.Conv2d(3, 64, 7, 2, 3, bias=False), _group_norm(64), nn.ReLU(), nn.MaxPool2d(3, 2, 1)
        )
        stages: list[nn.Module] = []
        c_in = 64
        for c_out, stride in ((64, 1), (128, 2), (256, 2), (512, 2)):
            stages += [_BasicBlock(c_in, c_out, stride), _BasicBlock(c_out, c_out, 1)]
            c_in = c_out
        self.stages = nn.Sequential(*stages)
        self.head = nn.Linear(512, out_dim)
        mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
        std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
        self.register_buffer("mean", mean, persistent=False)
        self.register_buffer("std", std, persistent=False)

    def crop(self, images: torch.Tensor) -> torch.Tensor:
        """Random crop in training mode, centre crop otherwise; ``(B, 3, H, W)``."""
        h, w = images.shape[-2:]
        ch, cw = self.crop_size
        if self.training:
            top = int(torch.randint(0, h - ch + 1, ()).item())
            left = int(torch.randint(0, w - cw + 1, ()).item())
        else:
            top, left = (h - ch) // 2, (w - cw) // 2
        return images[..., top : top + ch, left : left + cw]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``images (B, H, W, 3)`` uint8 (or float in [0, 1]) ``-> (B, out_dim)``."""
        x = images.permute(0, 3, 1, 2).float()  # (B, 3, H, W)
        if images.dtype == torch.uint8:
            x = x / 255.0
        x = (self.crop(x) - self.mean) / self.std
        x = self.stages(self.stem(x))
        return self.head(x.mean(dim=(-2, -1)))


def area_resize(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``(B, H, W, 3)`` uint8 images shrunk to ``size = (h, w)`` by an area filter, rounded back
    to uint8: what `lan-o3dp train --image-size` does to the stored images, and what the policy
    does at inference to images rendered at its ``render_size``."""
    images = torch.as_tensor(images)
    if images.dtype != torch.uint8:
        raise TypeError(f"area_resize filters uint8 camera images, got {images.dtype}")
    x = images.permute(0, 3, 1, 2).float()
    small = nn.functional.interpolate(x, size=tuple(size), mode="area")
    return small.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1)


def build_encoder(config: PolicyConfig) -> nn.Module:
    """The encoder named by ``config.encoder``."""
    if config.encoder == "mlp_residual":
        return MLPResidualEncoder(config.encoder_dim)
    if config.encoder == "dp3_mlp":
        return DP3Encoder(config.encoder_dim)
    if config.encoder == "pointnet":
        return PointNetEncoder(config.encoder_dim)
    return ResNet18Encoder(config.encoder_dim, config.crop_size)
