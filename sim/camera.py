"""A calibrated pinhole camera rendered by pybullet, and the named views of the workcell.

The camera is data: intrinsics (``fx, fy, cx, cy, width, height``) and extrinsics
(``world_T_camera``, 4x4, OpenCV convention: x right, y down, z forward). Rendering turns
these into pybullet's OpenGL view/projection matrices, so back-projection through the
same numbers lands on the rendered geometry. ``render`` returns RGB (uint8), metric depth
(float32 metres, linearised from the z-buffer) and per-pixel body ids (-1 background).

Views: ``front`` faces the robot across the table (the training view, 120x120 as in the
paper's RLBench runs); ``front_left``, ``front_right`` and ``overhead`` are shifted views
used only to test view-shift generalisation. ``D415Noise`` roughly imitates a RealSense
D415's depth: error growing with the square of depth, edge dropout and random holes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

# The point the views look at: the middle of the robot's side of the table.
LOOK_AT = np.array([0.42, 0.0, 0.12])


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """world_T_camera (4, 4) for a camera at ``eye`` looking at ``target`` (OpenCV axes)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight down: pick the robot's x as "up"
        x = np.cross(z, (1.0, 0.0, 0.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


@dataclass
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, fov_y_deg: float) -> "Intrinsics":
        fy = 0.5 * height / np.tan(np.deg2rad(fov_y_deg) / 2)
        return cls(width, height, fy, fy, width / 2.0, height / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


@dataclass
class D415Noise:
    """Depth noise resembling a RealSense D415 (per-pixel, seeded by the caller's rng).

    sigma(z) = base + scale * z^2 (about 1 mm at 0.5 m, 5 mm at 1.2 m), pixels next to
    a depth edge drop out with ``edge_dropout`` probability, and ``holes`` of the rest.
    """

    base: float = 0.0005
    scale: float = 0.003
    edge_dropout: float = 0.5
    edge_jump: float = 0.02
    holes: float = 0.01

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        noisy = depth + rng.normal(size=depth.shape) * (self.base + self.scale * depth**2)
        gy, gx = np.gradient(depth)
        edge = np.hypot(gx, gy) > self.edge_jump
        drop = (edge & (rng.random(depth.shape) < self.edge_dropout)) | (rng.random(depth.shape) < self.holes)
        drop |= depth <= 0  # no reading stays no reading
        noisy[drop] = 0.0  # 0 = no reading, as the RealSense reports
        return noisy.astype(np.float32)


@dataclass
class Camera:
    name: str
    intrinsics: Intrinsics
    world_T_camera: np.ndarray
    near: float = 0.05
    far: float = 3.0
    noise: D415Noise | None = None

    # Calibration as data -------------------------------------------------------------

    def calibration(self) -> dict:
        """JSON-able calibration (stored with every demonstration)."""
        i = self.intrinsics
        return {
            "name": self.name,
            "width": i.width, "height": i.height,
            "fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy,
            "world_T_camera": np.asarray(self.world_T_camera).round(9).tolist(),
            "near": self.near, "far": self.far,
        }

    # pybullet matrices ----------------------------------------------------------------

    def _gl_view(self) -> list[float]:
        # OpenGL camera axes: x right, y up, z backward = OpenCV's with y and z flipped.
        flip = np.diag([1.0, -1.0, -1.0, 1.0])
        camera_T_world = np.linalg.inv(self.world_T_camera @ flip)
        return camera_T_world.T.reshape(-1).tolist()  # column-major

    def _gl_projection(self) -> list[float]:
        i, n, f = self.intrinsics, self.near, self.far
        P = np.zeros((4, 4))
        P[0, 0] = 2 * i.fx / i.width
        P[1, 1] = 2 * i.fy / i.height
        P[0, 2] = 1 - 2 * i.cx / i.width
        P[1, 2] = 2 * i.cy / i.height - 1
        P[2, 2] = -(f + n) / (f - n)
        P[2, 3] = -2 * f * n / (f - n)
        P[3, 2] = -1
        return P.T.reshape(-1).tolist()

    # Rendering ------------------------------------------------------------------------

    def render(self, cid: int, *, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8, depth (H, W) float32 metres, body ids (H, W) int32."""
        i = self.intrinsics
        _, _, rgba, zbuf, seg = p.getCameraImage(
            i.width, i.height, self._gl_view(), self._gl_projection(),
            renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK * 0,
            shadow=0, physicsClientId=cid,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(i.height, i.width, 4)[..., :3]
        z = np.asarray(zbuf, dtype=np.float64).reshape(i.height, i.width)
        depth = (self.far * self.near / (self.far - (self.far - self.near) * z)).astype(np.float32)
        seg = np.asarray(seg, dtype=np.int32).reshape(i.height, i.width)
        seg = np.where(seg < 0, -1, seg & ((1 << 24) - 1))
        depth[seg < 0] = 0.0  # background: no reading
        if self.noise is not None:
            depth = self.noise.apply(depth, rng if rng is not None else np.random.default_rng())
        return rgb, depth, seg

    def backproject(self, depth: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """World points (M, 3) of the pixels in ``mask`` with a depth reading."""
        i = self.intrinsics
        valid = depth > 0
        if mask is not None:
            valid &= mask
        v, u = np.nonzero(valid)
        z = depth[v, u].astype(np.float64)
        # Pixel centres at +0.5 (the renderer samples them there).
        x = (u + 0.5 - i.cx) / i.fx * z
        y = (v + 0.5 - i.cy) / i.fy * z
        cam = np.stack([x, y, z], axis=1)
        T = self.world_T_camera
        return (cam @ T[:3, :3].T + T[:3, 3]).astype(np.float32)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (M, 2) (u, v) of world points (M, 3)."""
        T = np.linalg.inv(self.world_T_camera)
        cam = points @ T[:3, :3].T + T[:3, 3]
        i = self.intrinsics
        return np.stack([cam[:, 0] / cam[:, 2] * i.fx + i.cx - 0.5, cam[:, 1] / cam[:, 2] * i.fy + i.cy - 0.5], 1)


def _orbit(azimuth_deg: float, elevation_deg: float, distance: float) -> np.ndarray:
    """Eye position on a sphere around LOOK_AT; azimuth 0 = across the table (+x)."""
    a, e = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    return LOOK_AT + distance * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


# Named views: (azimuth, elevation, distance, vertical field of view).
VIEWS: dict[str, tuple[float, float, float, float]] = {
    "front": (0.0, 40.0, 1.05, 55.0),
    "front_left": (35.0, 42.0, 1.05, 55.0),
    "front_right": (-35.0, 42.0, 1.05, 55.0),
    "overhead": (0.0, 70.0, 1.0, 55.0),
}
TRAINING_VIEW = "front"


def make_camera(view: str = TRAINING_VIEW, *, width: int = 120, height: int = 120, noise: bool = False) -> Camera:
    """A named view at the given resolution; unknown names raise with the list of views."""
    if view not in VIEWS:
        raise ValueError(f"unknown camera view {view!r}; views: {', '.join(VIEWS)}")
    if width < 8 or height < 8:
        raise ValueError(f"camera resolution must be at least 8x8, got {width}x{height}")
    az, el, dist, fov = VIEWS[view]
    return Camera(
        name=view,
        intrinsics=Intrinsics.from_fov(width, height, fov),
        world_T_camera=look_at(_orbit(az, el, dist), LOOK_AT),
        noise=D415Noise() if noise else None,
    )
