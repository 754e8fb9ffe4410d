"""Tiny textured rooms rendered by ray casting, for SfM tests (no data package needed).

Each room is an axis-aligned box whose six faces carry a multi-scale noise texture, so
SIFT finds many repeatable corners. Cameras walk along an arc inside the room while they
turn, which gives the baseline (parallax) incremental mapping needs to initialise.
Written in the Co-VisiON layout: ``{root}/temp/More_vis/{scene}-1/0/saved_obs/best_color_{k}.png``
plus ``GroundTruth.csv``; the true co-visibility (from the yaw difference) is returned so a
test can build an "oracle" score matrix.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image

ROOM_HALF = np.array([3.0, 3.0, 1.25])  # box [-hx, hx] x [-hy, hy] x [-hz, hz] in metres
TEXELS_PER_M = 64


def _face_texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """[size, size, 3] float texture: sum of upsampled noise octaves, strongly contrasted."""
    tex = np.zeros((size, size, 3))
    for cells, weight in ((4, 1.0), (12, 0.8), (40, 0.6), (size // 2, 0.4)):
        coarse = rng.random((cells, cells, 3))
        idx = (np.arange(size) * cells // size).clip(0, cells - 1)
        tex += weight * coarse[idx][:, idx]
    tex -= tex.min()
    return tex / tex.max()


def _render(
    textures: list[np.ndarray], position: np.ndarray, yaw: float, width: int, height: int, hfov_deg: float
) -> np.ndarray:
    """Ray-cast one view: [height, width, 3] uint8. Camera looks along yaw in the xy plane."""
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    rays = f * forward + u[..., None] * right + v[..., None] * down  # [H, W, 3]
    best_t = np.full((height, width), np.inf)
    colour = np.zeros((height, width, 3))
    for axis in range(3):
        for side, sign in enumerate((-1.0, 1.0)):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (sign * ROOM_HALF[axis] - position[axis]) / rays[..., axis]
            hit = (t > 0) & (t < best_t)
            if not hit.any():
                continue
            points = position + t[..., None] * rays
            other = [a for a in range(3) if a != axis]
            tex = textures[2 * axis + side]
            size = tex.shape[0]
            s = ((points[..., other[0]] + ROOM_HALF[other[0]]) * TEXELS_PER_M).astype(int) % size
            r = ((points[..., other[1]] + ROOM_HALF[other[1]]) * TEXELS_PER_M).astype(int) % size
            best_t = np.where(hit, t, best_t)
            colour = np.where(hit[..., None], tex[r, s], colour)
    return (colour * 255).clip(0, 255).astype(np.uint8)


def make_room(
    root: Path,
    scene: str,
    n_views: int = 6,
    width: int = 160,
    height: int = 120,
    seed: int = 0,
    hfov_deg: float = 90.0,
    yaw_step_deg: float = 25.0,
    step_m: float = 0.35,
) -> tuple[Path, np.ndarray]:
    """Render one room; returns (saved_obs dir, co-visibility [N, N] in [0, 1])."""
    rng = np.random.default_rng(seed)
    size = int(2 * ROOM_HALF.max() * TEXELS_PER_M)
    textures = [_face_texture(rng, size) for _ in range(6)]
    out = root / "temp" / "More_vis" / f"{scene}-1" / "0" / "saved_obs"
    out.mkdir(parents=True, exist_ok=True)
    yaws = np.radians(yaw_step_deg) * np.arange(n_views)
    for k, yaw in enumerate(yaws):
        # walk sideways (perpendicular to the view) so consecutive views have parallax
        position = np.array([-1.0 + step_m * k * math.sin(yaw), -1.0 - step_m * k * math.cos(yaw) * 0.3, 0.0])
        image = _render(textures, position, float(yaw), width, height, hfov_deg)
        Image.fromarray(image).save(out / f"best_color_{k}.png")
    # horizontal field overlap as a stand-in for co-visibility
    diff = np.abs(yaws[:, None] - yaws[None, :])
    covis = np.clip(1.0 - diff / math.radians(hfov_deg), 0.0, 1.0)
    rows = ["image_1,image_2,label"]
    for i in range(n_views):
        for j in range(i + 1, n_views):
            rows.append(
                f"./temp/More_vis/{scene}-1/0/saved_obs/best_color_{i}.png,"
                f"./temp/More_vis/{scene}-1/0/saved_obs/best_color_{j}.png,{int(covis[i, j] > 0.2)}"
            )
    (out / "GroundTruth.csv").write_text("\n".join(rows) + "\n")
    return out, covis
