"""The one duration format of progress lines (predict's ETA and sfm's SIFT progress)."""

from __future__ import annotations

import math

import pytest

from covis_lightning.durations import format_duration


@pytest.mark.parametrize(
    ("seconds", "text"),
    [
        (0.4, "0 s"),
        (89.4, "89 s"),
        (90.0, "1.5 min"),
        (5399.0, "90.0 min"),
        (5400.0, "1.5 h"),
        (math.inf, "?"),
        (math.nan, "?"),
    ],
)
def test_a_duration_reads_in_the_unit_a_person_expects(seconds: float, text: str) -> None:
    assert format_duration(seconds) == text
