"""The score matrix every selection policy reads (pairs/selection.py): symmetrised as float64,
and a matrix that is not symmetric said once at DEBUG (a pairwise model scores (i, j) and (j, i)
apart; a pair is one matching job, so it gets their mean)."""

import logging

import numpy as np

from covis_lightning.pairs.selection import ranked_pairs

LOGGER = "covis_lightning.pairs.selection"


def test_scores_are_symmetrised_in_float64_whatever_their_dtype():
    scores = np.zeros((3, 3), dtype=np.float32)
    scores[0, 1], scores[1, 0] = 0.1, 0.2
    scores[1, 2] = scores[2, 1] = 0.7
    i, j, values = ranked_pairs(scores)
    assert values.dtype == np.float64
    assert list(zip(i.tolist(), j.tolist())) == [(1, 2), (0, 1), (0, 2)]
    # the mean taken in float64 (in float32 it rounds to another number)
    assert values[1] == (np.float64(np.float32(0.1)) + np.float64(np.float32(0.2))) / 2.0
    assert values[1] != np.float64((np.float32(0.1) + np.float32(0.2)) / np.float32(2.0))


def _debug_lines(caplog, scores) -> list[str]:
    caplog.clear()
    with caplog.at_level(logging.DEBUG, logger=LOGGER):
        ranked_pairs(scores)
    return [r.getMessage() for r in caplog.records if r.name == LOGGER]


def test_a_matrix_that_is_not_symmetric_is_said_once_within_its_tolerance(caplog):
    said = ["scores matrix is not symmetric; using the mean of (i, j) and (j, i)"]
    symmetric = np.array([[0.0, 0.5, 0.2], [0.5, 0.0, 0.3], [0.2, 0.3, 0.0]])
    assert _debug_lines(caplog, symmetric) == []
    apart = symmetric.copy()
    apart[1, 0] = 0.501  # 1e-3 apart: far beyond rtol 1e-5 of 0.5
    assert _debug_lines(caplog, apart) == said
    near_zero = np.zeros((2, 2))
    near_zero[1, 0] = 5e-7  # within atol 1e-6: the same score
    assert _debug_lines(caplog, near_zero) == []
    near_zero[1, 0] = 3e-6  # beyond it
    assert _debug_lines(caplog, near_zero) == said
