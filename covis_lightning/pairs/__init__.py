"""Image pairs: which pairs of a scene to match (selection policies) and the pairs.txt file.

Plain numpy + covis_lightning.io / errors: the predict writer (model) and the SfM experiment (sfm) both
read from here, so neither imports the other.
"""

from covis_lightning.pairs.pairs_file import colmap_image_name, read_pairs, write_index_pairs, write_pairs
from covis_lightning.pairs.selection import (
    POLICIES,
    all_pairs,
    budget_count,
    candidate_shortlist,
    check_policy,
    is_connected,
    maximum_spanning_tree,
    num_pairs,
    random_pairs,
    select_pairs,
    select_scored_pairs,
    transitive_candidates,
)

__all__ = [
    "POLICIES",
    "all_pairs",
    "budget_count",
    "candidate_shortlist",
    "check_policy",
    "colmap_image_name",
    "is_connected",
    "maximum_spanning_tree",
    "num_pairs",
    "random_pairs",
    "read_pairs",
    "select_pairs",
    "select_scored_pairs",
    "transitive_candidates",
    "write_index_pairs",
    "write_pairs",
]
