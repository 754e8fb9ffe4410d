"""Co-visibility scores as a pair-selection front end for COLMAP / hloc.

Light imports only (numpy): pycolmap is loaded lazily by :mod:`covis_lightning.sfm.colmap`. The
selection policies and the pairs.txt format live one level down, in :mod:`covis_lightning.pairs`
(the predict writer uses them too); they are re-exported here for SfM users.
"""

from covis_lightning.pairs import (
    POLICIES,
    all_pairs,
    budget_count,
    colmap_image_name,
    is_connected,
    maximum_spanning_tree,
    random_pairs,
    read_pairs,
    select_pairs,
    write_index_pairs,
    write_pairs,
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
