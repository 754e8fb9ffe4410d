"""Co-visibility scores as a pair-selection front end for COLMAP / hloc.

Light imports only (numpy): pycolmap is loaded lazily by :mod:`covis_lightning.sfm.colmap`.
"""

from covis_lightning.sfm.pairs_io import colmap_image_name, read_pairs, write_index_pairs, write_pairs
from covis_lightning.sfm.selection import (
    POLICIES,
    all_pairs,
    budget_count,
    is_connected,
    maximum_spanning_tree,
    random_pairs,
    select_pairs,
)

__all__ = [
    "POLICIES",
    "all_pairs",
    "budget_count",
    "colmap_image_name",
    "is_connected",
    "maximum_spanning_tree",
    "random_pairs",
    "read_pairs",
    "select_pairs",
    "write_index_pairs",
    "write_pairs",
]
