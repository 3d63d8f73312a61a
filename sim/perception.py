"""From a rendered frame to the clouds the policy sees.

Segmentation comes from the renderer's per-pixel body ids (the simulated stand-in for
the paper's GroundingDINO + SAM + Cutie masks), back-projected through the calibrated
camera. The object-centric cloud holds the points of the named objects only, cropped to
the workspace and farthest-point sampled with open3d to exactly ``N`` points. An object
seen by fewer than ``N`` pixels (a cube at 120x120 covers tens of pixels, and open3d's
sampler raises then) is padded by repeating its points, and the real count is reported.
A fully occluded object yields no points (count 0); the environment then keeps the last
visible cloud so the policy's input stays finite and the count tells the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d


@dataclass(frozen=True)
class CropBox:
    low: tuple[float, float, float] = (-0.1, -0.7, -0.02)
    high: tuple[float, float, float] = (1.1, 0.7, 0.9)

    def mask(self, points: np.ndarray) -> np.ndarray:
        return np.all((points >= self.low) & (points <= self.high), axis=1)


WORKSPACE = CropBox()
# The scene cloud (DP3 baseline) drops the table top itself.
SCENE_BOX = CropBox(low=(0.0, -0.7, 0.004), high=(1.1, 0.7, 0.9))


def farthest_point_sample(points: np.ndarray, n: int) -> tuple[np.ndarray, int]:
    """Exactly ``n`` points from ``points`` (M, 3) and the number of distinct real points.

    M >= n: open3d's farthest-point sampling (deterministic: it starts at the first point).
    0 < M < n: all M points, then repeats of them in a fixed cycle to fill n rows.
    M == 0: ``n`` zeros and count 0.
    """
    m = len(points)
    if m == 0:
        return np.zeros((n, 3), np.float32), 0
    if m <= n:
        idx = np.arange(n) % m
        return points[idx].astype(np.float32), m
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    sampled = np.asarray(cloud.farthest_point_down_sample(n).points, dtype=np.float32)
    return sampled, n


def segment_points(
    depth: np.ndarray,
    segmentation: np.ndarray,
    backproject,
    body_ids: list[int],
    *,
    crop: CropBox = WORKSPACE,
) -> np.ndarray:
    """World points (M, 3) of the pixels belonging to any of ``body_ids``, cropped."""
    mask = np.isin(segmentation, body_ids)
    pts = backproject(depth, mask)
    return pts[crop.mask(pts)]


def scene_points(depth: np.ndarray, segmentation: np.ndarray, backproject, n: int) -> np.ndarray:
    """The whole scene in the workspace box, table top removed, sampled to ``n`` (DP3)."""
    pts = backproject(depth, segmentation >= 0)
    pts = pts[SCENE_BOX.mask(pts)]
    return farthest_point_sample(pts, n)[0]


def fill_behind(points: np.ndarray, eye: np.ndarray, *, layers: int = 2, max_depth: float = 0.25,
                floor: float | None = None, footprint: bool = False) -> np.ndarray:
    """One object's segmented cloud with the volume behind it: the camera sees the object's
    front surface only, and the object goes on behind it, away from the camera.

    Each point is repeated ``layers`` times, moved along its camera ray by equal fractions of a
    depth taken as the cloud's width across the view (an object about as deep as it is wide),
    at most ``max_depth``. The result over-covers a thin object seen edge-on and under-covers a
    long one seen end-on; what it removes is the back half no camera point measures, which a
    clearance measured from the visible points alone misses by up to the object's depth.

    Args:
        points: ``(M, 3)`` world points of one object.
        eye: ``(3,)`` the camera's position.
        floor: drop filled points below this height (an object resting on the table: z = 0).
        footprint: drop filled points outside the visible points' outline seen from above (an
            object seen from above, its whole outline in view: a bowl or a brush on the table).

    Returns:
        ``(M', 3)`` float32 points, the visible ones first (at most ``(1 + layers) * M``).
    """
    pts = np.asarray(points, np.float64)
    if len(pts) == 0 or layers < 1:
        return pts.astype(np.float32)
    rays = pts - np.asarray(eye, np.float64)
    rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-9)
    view = rays.mean(axis=0)
    view /= max(float(np.linalg.norm(view)), 1e-9)
    across = pts - pts.mean(axis=0)
    across -= (across @ view)[:, None] * view  # spread perpendicular to the view
    width = 2.0 * float(np.linalg.norm(across, axis=1).max())
    depth = min(width, max_depth)
    behind = np.concatenate([pts + rays * (depth * (k + 1) / layers) for k in range(layers)])
    keep = np.ones(len(behind), bool)
    if floor is not None:
        keep &= behind[:, 2] >= floor
    if footprint and len(pts) >= 4:
        from scipy.spatial import Delaunay, QhullError

        try:
            keep &= Delaunay(pts[:, :2]).find_simplex(behind[:, :2]) >= 0
        except QhullError:  # the outline is a line or a point: nothing behind it to keep
            keep[:] = False
    return np.concatenate([pts, behind[keep]]).astype(np.float32)
