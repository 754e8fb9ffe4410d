"""A duration as a person reads it in a progress line: ``42 s``, ``3.5 min``, ``2.1 h``.

Its own module, importing nothing heavy, because the SIFT progress of ``sfm`` runs beside
COLMAP's extraction on the same cores and must not wait for Lightning's import (20 s on two
loaded cores) just to print a time.
"""

from __future__ import annotations

import math


def format_duration(seconds: float) -> str:
    """Seconds below 90, minutes below 90, then hours; ``?`` for an unknown (inf/nan) estimate."""
    if not math.isfinite(seconds):
        return "?"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"
