"""A folder of "phone photos" made at test time: textured ray-cast room views saved as JPEGs
with mixed-case names, mixed sizes and EXIF orientations (portrait shots stored sideways with
an Orientation tag, as phones do), so COLMAP can register them and every folder-listing and
camera-mode rule is exercised."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image
from room_helpers import ROOM_HALF, TEXELS_PER_M, _face_texture, _render

# (file name, rendered width, height, EXIF orientation): 1 = as stored; 6 = stored rotated,
# the viewer turns it 90 degrees clockwise; 8 = 90 degrees counter-clockwise.
PHOTOS = (
    ("B.jpg", 224, 168, 1),
    ("a.jpg", 224, 168, 1),
    ("IMG_10.JPG", 256, 192, 1),
    ("IMG_9.jpeg", 224, 168, 6),
    ("c.png", 224, 168, 1),
    ("d.JPG", 256, 192, 8),
    ("e.jpg", 224, 168, 1),
    ("f.jpg", 224, 168, 1),
)
LISTED = ["a.jpg", "B.jpg", "c.png", "d.JPG", "e.jpg", "f.jpg", "IMG_9.jpeg", "IMG_10.JPG"]


def make_photo_folder(folder: Path, seed: int = 0, yaw_step_deg: float = 20.0, step_m: float = 0.5) -> Path:
    """Write the photos of :data:`PHOTOS` (one walk through one room) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    size = int(2 * ROOM_HALF.max() * TEXELS_PER_M)
    textures = [_face_texture(rng, size) for _ in range(6)]
    for k, (name, width, height, orientation) in enumerate(PHOTOS):
        yaw = math.radians(yaw_step_deg) * k
        position = np.array([-1.0 + step_m * k * math.sin(yaw), -1.0 - step_m * k * math.cos(yaw) * 0.3, 0.0])
        upright = _render(textures, position, yaw, width, height, 90.0)
        if orientation == 6:  # stored so that turning it 90 degrees clockwise shows it upright
            stored = np.rot90(upright, 1)
        elif orientation == 8:
            stored = np.rot90(upright, -1)
        else:
            stored = upright
        image = Image.fromarray(np.ascontiguousarray(stored))
        if name.lower().endswith(".png"):
            image.save(folder / name)
            continue
        exif = Image.Exif()
        exif[0x0112] = orientation
        image.save(folder / name, format="JPEG", quality=95, exif=exif)
    return folder
