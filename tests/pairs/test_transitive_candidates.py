"""pairs.transitive_candidates: the unscored pairs ranked by their best two-hop path through scored
pairs (predict's score-guided candidate expansion, model/predict_expansion.py)."""

from __future__ import annotations

import numpy as np
import pytest

from covis_lightning.pairs import transitive_candidates


def _scores(n: int, pairs: dict[tuple[int, int], float]) -> np.ndarray:
    s = np.full((n, n), np.nan)
    for (i, j), p in pairs.items():
        s[i, j] = s[j, i] = p
    return s


def test_transitive_candidates_rank_by_the_best_two_hop_path_and_never_return_a_scored_pair():
    # via photo 1 (partners 0, 2 at 0.8 and 3, 5 at 0.6) and photo 4 (partners 3, 5 at 0.6); photo 6
    # is scored with nobody. 3-5 has two paths of 0.36 (0.72 if paths were summed), 0-2 one of 0.64.
    s = _scores(7, {(0, 1): 0.8, (1, 2): 0.8, (1, 3): 0.6, (1, 5): 0.6, (3, 4): 0.6, (4, 5): 0.6})
    ranked = transitive_candidates(s, 100)
    # 0.64, then 0.48 x 4 and 0.36 x 2 in (i, j) order; none scored, none without a path (0-4, 6)
    assert ranked == [(0, 2), (0, 3), (0, 5), (2, 3), (2, 5), (1, 4), (3, 5)]
    assert transitive_candidates(s, 2) == [(0, 2), (0, 3)] and transitive_candidates(s, 0) == []
    with pytest.raises(ValueError, match=r"square \[N, N\]"):
        transitive_candidates(np.zeros((3, 4)), 1)


def test_a_finite_diagonal_gives_no_pair_and_leaves_the_ranking():
    s = _scores(7, {(0, 1): 0.8, (1, 2): 0.8, (1, 3): 0.6, (1, 5): 0.6, (3, 4): 0.6, (4, 5): 0.6})
    ranked = transitive_candidates(s, 100)
    np.fill_diagonal(s, 1.0)  # as scores.npy holds it
    assert transitive_candidates(s, 100) == ranked


def test_paths_are_ranked_in_float64_even_for_float32_scores():
    # scores.npy is float32: two paths whose float64 products differ but whose float32 products are
    # equal must keep their float64 order (1-2 via 0: a x b; 4-5 via 3: the next float32s, a bit more)
    a, b = np.float32(0.6), np.float32(0.7)
    c, d = np.nextafter(a, np.float32(1)), np.nextafter(b, np.float32(0))
    assert a * b == c * d and float(a) * float(b) < float(c) * float(d)  # the premise
    s = _scores(6, {(0, 1): a, (0, 2): b, (3, 4): c, (3, 5): d}).astype(np.float32)
    assert transitive_candidates(s, 10) == [(4, 5), (1, 2)]
