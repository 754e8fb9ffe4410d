"""Co-visible fractions of view pairs by depth reprojection with an occlusion test.

Pose convention (default, Habitat-like; every field is configurable in `PoseConvention`):

- a row of ``saved_pose.npy`` is ``[x, y, z, 0, yaw_degrees, 0]``: the camera position in a
  world frame with +y up, and the yaw about world +y (right-handed, counter-clockwise seen
  from above); yaw 0 looks along world -z;
- the camera frame is OpenGL-like: x right, y up, the camera looks along its -z;
- ``saved_dep.npy`` holds z-depth (distance along the optical axis, metres; 0 = no hit), one
  map per view, N x H x W, the same size as the RGB views;
- pinhole with square pixels, horizontal field of view ``hfov_deg`` (90), principal point at
  the image centre, pixel (u, v) has its centre at (u + 0.5, v + 0.5), v grows downwards.

A pixel of view i is co-visible in view j when its back-projected point lies in front of
camera j, projects inside view j, and view j's depth at that pixel agrees with the point's
depth within ``occlusion_tolerance`` (relative); otherwise something is in front of it
(occluded) or the point is outside. With ``backface_test`` a point whose surface normal
(from depth finite differences) faces away from camera j does not count either: the far
face of a thin wall lies within the depth tolerance of its near face. ``fraction_ij`` =
co-visible pixels / all pixels of view i. The benchmark's label rule is ``fraction_ij * fraction_ji > 0.01``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

OverlapReduce = Literal["mean", "min", "max", "product", "geometric"]
LABEL_PRODUCT_THRESHOLD = 0.01  # the Co-VisiON benchmark's rule: (o1/A)(o2/A) > 0.01


@dataclass(frozen=True)
class PoseConvention:
    """How ``saved_pose.npy`` rows and ``saved_dep.npy`` maps are read (see module docstring)."""

    hfov_deg: float = 90.0
    position_indices: tuple[int, int, int] = (0, 1, 2)
    yaw_index: int = 4
    yaw_in_degrees: bool = True
    yaw_sign: float = 1.0  # -1 flips the rotation sense (clockwise yaw)
    camera_height: float = 0.0  # added to y when the pose stores the agent's floor position
    depth_scale: float = 1.0  # metres per stored depth unit (e.g. 10 for depth normalised by 10 m)
    depth_is_ray_length: bool = False  # True when depth is the distance along the pixel ray
    occlusion_tolerance: float = 0.05
    backface_test: bool = True  # a point whose surface faces away from view j is not seen by j
    min_depth: float = 1e-3

    def key(self) -> str:
        """Stable text for cache keys."""
        return repr(self)


def focal_length(width: int, hfov_deg: float) -> float:
    return (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


def yaw_rotation(yaw_rad: float) -> np.ndarray:
    """Rotation about world +y; maps camera axes to world axes. [3, 3]"""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def camera_to_world(pose: ArrayLike, convention: PoseConvention) -> tuple[np.ndarray, np.ndarray]:
    """Pose row -> (R [3, 3], t [3]) with world = R @ camera + t."""
    row = np.asarray(pose, dtype=np.float64).reshape(-1)
    t = row[list(convention.position_indices)].copy()
    t[1] += convention.camera_height
    yaw = float(row[convention.yaw_index]) * convention.yaw_sign
    if convention.yaw_in_degrees:
        yaw = math.radians(yaw)
    return yaw_rotation(yaw), t


def pose_row(position: ArrayLike, yaw_deg: float) -> np.ndarray:
    """The default convention's pose row ``[x, y, z, 0, yaw_deg, 0]`` (used by the generator)."""
    x, y, z = np.asarray(position, dtype=np.float64).reshape(3)
    return np.array([x, y, z, 0.0, yaw_deg, 0.0])


def pixel_rays(width: int, height: int, hfov_deg: float, stride: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame directions with z = -1 for a pixel grid.

    Returns (dirs [h, w, 3], rows [h], cols [w]) where rows/cols index the full image; with
    z = -1 the ray parameter equals the z-depth.
    """
    f = focal_length(width, hfov_deg)
    rows = np.arange(0, height, stride)
    cols = np.arange(0, width, stride)
    x = (cols + 0.5 - width / 2.0) / f
    y = -(rows + 0.5 - height / 2.0) / f
    dirs = np.empty((len(rows), len(cols), 3))
    dirs[..., 0] = x[None, :]
    dirs[..., 1] = y[:, None]
    dirs[..., 2] = -1.0
    return dirs, rows, cols


def backproject(
    depth: np.ndarray, pose: Sequence[float], convention: PoseConvention, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Depth map [H, W] -> world points [h*w, 3] on the strided grid and their validity [h*w]."""
    points, valid, _ = _backproject_grid(depth, pose, convention, stride, normals=False)
    return points, valid


def _backproject_grid(
    depth: np.ndarray, pose: ArrayLike, convention: PoseConvention, stride: int, normals: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Points [h*w, 3], validity [h*w] and (optionally) unit normals [h*w, 3] facing the camera.

    Normals come from finite differences of the FULL-resolution point grid, then are
    subsampled with the points.
    """
    height, width = depth.shape
    dirs, rows, cols = pixel_rays(width, height, convention.hfov_deg, 1)
    d = depth.astype(np.float64) * convention.depth_scale
    if convention.depth_is_ray_length:
        d = d / np.linalg.norm(dirs, axis=-1)
    valid = np.isfinite(d) & (d > convention.min_depth)
    cam = dirs * np.where(valid, d, 0.0)[..., None]
    rot, t = camera_to_world(pose, convention)
    world = cam @ rot.T + t  # [H, W, 3]
    normal = None
    if normals:
        du = np.gradient(world, axis=1)
        dv = np.gradient(world, axis=0)
        normal = np.cross(du, dv)
        normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
        # orient towards the camera that saw the point
        flip = np.einsum("hwc,hwc->hw", normal, t - world) < 0
        normal[flip] *= -1
        normal = normal[::stride, ::stride].reshape(-1, 3)
    return world[::stride, ::stride].reshape(-1, 3), valid[::stride, ::stride].reshape(-1), normal


def project(
    points: np.ndarray, pose: ArrayLike, width: int, height: int, convention: PoseConvention
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points [M, 3] -> (u [M], v [M] continuous pixel coords, z-depth [M]) in a camera."""
    rot, t = camera_to_world(pose, convention)
    cam = (points - t) @ rot  # R^T (p - t)
    z = -cam[:, 2]
    f = focal_length(width, convention.hfov_deg)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = f * cam[:, 0] / z + width / 2.0
        v = -f * cam[:, 1] / z + height / 2.0
    return u, v, z


def _visible_from(
    points: np.ndarray,
    valid: np.ndarray,
    normals: np.ndarray | None,
    depth_dst: np.ndarray,
    pose_dst: ArrayLike,
    convention: PoseConvention,
) -> float:
    """Fraction of the given source points [M, 3] that a camera with depth_dst sees."""
    height, width = depth_dst.shape
    u, v, z = project(points, pose_dst, width, height, convention)
    inside = valid & (z > convention.min_depth) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    if normals is not None:
        # the far side of a thin wall is within the depth tolerance of its near side
        _, centre_dst = camera_to_world(pose_dst, convention)
        inside &= np.einsum("mc,mc->m", normals, centre_dst - points) > 0
    visible = np.zeros_like(inside)
    if inside.any():
        # Compare with the 4 pixel centres around the projection, not only the nearest one:
        # a surface seen at a grazing angle changes depth by more than the tolerance within
        # one pixel at low resolution, and a single lookup would call it occluded.
        zi = z[inside]
        u0 = np.floor(u[inside] - 0.5).astype(np.int64)
        v0 = np.floor(v[inside] - 0.5).astype(np.int64)
        best = np.full(zi.shape, np.inf)
        f = focal_length(width, convention.hfov_deg)
        for du in (0, 1):
            for dv in (0, 1):
                ui = np.clip(u0 + du, 0, width - 1)
                vi = np.clip(v0 + dv, 0, height - 1)
                d = depth_dst[vi, ui].astype(np.float64) * convention.depth_scale
                if convention.depth_is_ray_length:
                    d = d / np.sqrt(((ui + 0.5 - width / 2) / f) ** 2 + ((vi + 0.5 - height / 2) / f) ** 2 + 1.0)
                err = np.where(d > convention.min_depth, np.abs(d - zi) / zi, np.inf)
                best = np.minimum(best, err)
        visible[inside] = best <= convention.occlusion_tolerance
    return float(visible.sum()) / float(visible.size)


def covisible_fraction(
    depth_src: np.ndarray,
    pose_src: Sequence[float],
    depth_dst: np.ndarray,
    pose_dst: Sequence[float],
    convention: PoseConvention = PoseConvention(),
    stride: int = 1,
) -> float:
    """Fraction of view src's pixels (on the strided grid) that view dst also sees."""
    points, valid, normals = _backproject_grid(depth_src, pose_src, convention, stride, convention.backface_test)
    return _visible_from(points, valid, normals, depth_dst, pose_dst, convention)


def pair_fractions(
    depths: np.ndarray,
    poses: np.ndarray,
    pairs: Sequence[tuple[int, int]],
    convention: PoseConvention = PoseConvention(),
    stride: int = 1,
) -> np.ndarray:
    """depths [N, H, W], poses [N, K], pairs [(i, j)] -> fractions [P, 2] = (f_ij, f_ji)."""
    used = sorted({k for p in pairs for k in p})
    grids = {k: _backproject_grid(depths[k], poses[k], convention, stride, convention.backface_test) for k in used}
    out = np.zeros((len(pairs), 2))
    for p, (i, j) in enumerate(pairs):
        out[p, 0] = _visible_from(*grids[i], depths[j], poses[j], convention)
        out[p, 1] = _visible_from(*grids[j], depths[i], poses[i], convention)
    return out


def reduce_fractions(fractions: np.ndarray, how: OverlapReduce = "mean") -> np.ndarray:
    """[P, 2] per-view fractions -> [P] one overlap value per pair."""
    fractions = np.asarray(fractions, dtype=np.float64).reshape(-1, 2)
    if how == "mean":
        return fractions.mean(axis=1)
    if how == "min":
        return fractions.min(axis=1)
    if how == "max":
        return fractions.max(axis=1)
    if how == "product":
        return fractions.prod(axis=1)
    if how == "geometric":
        return np.sqrt(fractions.prod(axis=1))
    raise ValueError(f"overlap reduce {how!r} is not one of mean, min, max, product, geometric")


def benchmark_label(fractions: np.ndarray) -> np.ndarray:
    """[P, 2] fractions -> [P] int labels by the benchmark rule (o1/A)(o2/A) > 0.01."""
    fractions = np.asarray(fractions, dtype=np.float64).reshape(-1, 2)
    return (fractions.prod(axis=1) > LABEL_PRODUCT_THRESHOLD).astype(np.int64)
