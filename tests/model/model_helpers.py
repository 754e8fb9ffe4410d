"""Helpers of the model tests: a folder of random-noise photos for predict runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image


def random_photos(folder: Path, n: int = 9, seed: int = 1) -> Path:
    """``n`` 32x32 random-noise PNGs ``img0.png`` ... in a new ``folder`` (the same pixels for a seed)."""
    folder.mkdir()
    rng = np.random.default_rng(seed)
    for k in range(n):
        Image.fromarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)).save(folder / f"img{k}.png")
    return folder
