import itertools
import logging

import numpy as np
import pytest

from covis_lightning.pairs.selection import (
    all_pairs,
    budget_count,
    candidate_shortlist,
    is_connected,
    maximum_spanning_tree,
    random_pairs,
    random_scores,
    select_pairs,
    select_scored_pairs,
)


def sym(n, values):
    """Symmetric matrix from {(i, j): score}, zeros elsewhere, junk on the diagonal."""
    m = np.zeros((n, n))
    for (i, j), v in values.items():
        m[i, j] = m[j, i] = v
    np.fill_diagonal(m, 99.0)  # must be ignored
    return m


# Four images: two tight clusters {0,1} and {2,3} bridged only weakly by (1, 2).
CLUSTERS = sym(4, {(0, 1): 0.9, (2, 3): 0.8, (0, 2): 0.05, (0, 3): 0.02, (1, 2): 0.1, (1, 3): 0.04})


def test_threshold_keeps_pairs_at_or_above_t_in_rank_order():
    assert select_pairs(CLUSTERS, "threshold", 0.8) == [(0, 1), (2, 3)]
    assert select_pairs(CLUSTERS, "threshold", 0.1) == [(0, 1), (2, 3), (1, 2)]
    assert select_pairs(CLUSTERS, "threshold", 0.95) == []


def test_topk_percent_uses_ceil_budget_and_ignores_diagonal():
    assert budget_count(4, 0.3) == 2  # ceil(0.3 * 6) = 2
    assert budget_count(5, 0.3) == 3  # 0.3 * 10 = 3.0000000000000004 -> 3, not 4
    assert select_pairs(CLUSTERS, "topk_percent", 0.3) == [(0, 1), (2, 3)]
    assert len(select_pairs(CLUSTERS, "topk_percent", 1.0)) == 6
    with pytest.raises(ValueError, match="0.3 for 30%"):
        select_pairs(CLUSTERS, "topk_percent", 30)


def test_ties_break_by_i_then_j_and_asymmetry_is_averaged():
    flat = np.full((4, 4), 0.5)
    assert select_pairs(flat, "topk_percent", 0.5) == [(0, 1), (0, 2), (0, 3)]
    asym = np.zeros((3, 3))
    asym[0, 1], asym[1, 0] = 1.0, 0.0  # mean 0.5
    asym[1, 2], asym[2, 1] = 0.6, 0.6
    assert select_pairs(asym, "topk_percent", 0.33) == [(1, 2)]


def test_topk_per_image_gives_each_image_its_best_partners():
    # 5 images: 0-1-2 strongly linked, image 4's best partner (3) is weak globally.
    m = sym(5, {(0, 1): 0.9, (1, 2): 0.85, (0, 2): 0.8, (3, 4): 0.2, (2, 3): 0.15, (0, 4): 0.1})
    pairs = select_pairs(m, "topk_per_image", 1)
    assert pairs == [(0, 1), (1, 2), (3, 4)]
    degree = np.zeros(5, int)
    for i, j in pairs:
        degree[[i, j]] += 1
    assert (degree >= 1).all()
    # k = 2: image 3's second partner is (2, 3), image 4's is (0, 4)
    assert set(select_pairs(m, "topk_per_image", 2)) == {(0, 1), (1, 2), (0, 2), (3, 4), (2, 3), (0, 4)}
    with pytest.raises(ValueError, match="integer k"):
        select_pairs(m, "topk_per_image", 0.5)


def test_maximum_spanning_tree_is_maximal_and_spanning():
    rng = np.random.default_rng(0)
    n = 7
    m = rng.random((n, n))
    tree = maximum_spanning_tree(m)
    assert len(tree) == n - 1 and is_connected(n, tree)
    s = (m + m.T) / 2
    # brute force over all spanning trees is too many; compare with every tree from
    # swapping one edge: none may be heavier (cut optimality of the MST)
    for out in tree:
        rest = [e for e in tree if e != out]
        for cand in all_pairs(n):
            if cand not in tree and is_connected(n, rest + [cand]):
                assert s[cand] <= s[out] + 1e-12


def test_mst_budget_connects_what_topk_leaves_fragmented():
    topk = select_pairs(CLUSTERS, "topk_percent", 0.3)
    assert not is_connected(4, topk)  # the two clusters stay apart
    mst = select_pairs(CLUSTERS, "mst_budget", 0.3)
    assert is_connected(4, mst)
    assert set(mst) == {(0, 1), (2, 3), (1, 2)}  # tree (3 pairs) beats the 2-pair budget
    # a larger budget is filled by score after the tree
    assert select_pairs(CLUSTERS, "mst_budget", 0.7) == [(0, 1), (2, 3), (1, 2), (0, 2), (1, 3)]


@pytest.mark.parametrize("seed", range(5))
def test_mst_budget_connected_on_random_matrices(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 12))
    m = rng.random((n, n)) ** 4  # heavy-tailed: top-k alone often fragments
    for fraction in (0.05, 0.3, 0.6):
        pairs = select_pairs(m, "mst_budget", fraction)
        assert is_connected(n, pairs)
        assert len(pairs) == max(n - 1, budget_count(n, fraction))
        assert len(set(pairs)) == len(pairs) and all(i < j for i, j in pairs)


def test_random_pairs_seeded_and_budgeted():
    a, b, c = random_pairs(8, 0.3, seed=1), random_pairs(8, 0.3, seed=1), random_pairs(8, 0.3, seed=2)
    assert a == b and a != c and len(a) == budget_count(8, 0.3) == 9
    assert set(a) <= set(itertools.combinations(range(8), 2))


def test_bad_matrices_raise_one_clear_error():
    with pytest.raises(ValueError, match="square"):
        select_pairs(np.zeros((3, 4)))
    m = np.zeros((3, 3))
    m[0, 2] = np.nan
    with pytest.raises(ValueError, match=r"pair \(0, 2\)"):
        select_pairs(m)
    with pytest.raises(ValueError, match="unknown pair-selection policy"):
        select_pairs(np.zeros((3, 3)), "best")


def test_candidate_shortlist_is_each_images_nearest_plus_the_spanning_tree():
    """Each image's nearest partner alone leaves the clusters apart: the tree's bridge joins them."""
    assert candidate_shortlist(CLUSTERS, per_image=1) == [(0, 1), (1, 2), (2, 3)]
    assert candidate_shortlist(CLUSTERS, per_image=2) == [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3)]
    assert candidate_shortlist(CLUSTERS, per_image=10) == all_pairs(4)  # capped at n - 1 partners
    assert candidate_shortlist(np.ones((1, 1)), per_image=3) == [] and candidate_shortlist(np.ones((0, 0)), 1) == []


def test_scored_pairs_never_returns_an_unscored_pair_and_budgets_count_all_pairs():
    scores = CLUSTERS.copy()
    scores[0, 1] = scores[1, 0] = np.nan  # the best pair was never scored
    assert select_scored_pairs(scores, "topk_percent", 0.5) == [(2, 3), (1, 2), (0, 2)]  # 3 of 6
    # the tree of the scored graph; unscored pairs rank below the lowest score (even a negative one)
    scores[2, 3] = scores[3, 2] = -5.0
    assert select_scored_pairs(scores, "mst_budget", 0.5) == [(1, 2), (0, 2), (1, 3)]
    assert select_scored_pairs(CLUSTERS, "mst_budget", 0.5) == select_pairs(CLUSTERS, "mst_budget", 0.5)
    nothing = np.full((3, 3), np.nan)
    assert select_scored_pairs(nothing, "topk_percent", 1.0) == []


def test_random_scores_are_a_seeded_symmetric_uniform_matrix():
    a = random_scores(6, seed=3)
    assert np.array_equal(a, random_scores(6, seed=3)) and not np.array_equal(a, random_scores(6, seed=4))
    assert np.array_equal(a, a.T) and np.all(np.diag(a) == 1.0)
    off = a[~np.eye(6, dtype=bool)]
    assert off.min() >= 0.0 and off.max() < 1.0 and len(set(off.tolist())) == 15


def test_is_connected_follows_edges_both_ways():
    assert is_connected(1, []) and is_connected(0, []) and not is_connected(2, [])
    assert is_connected(4, [(2, 3), (1, 2), (0, 1)]) and is_connected(3, [(1, 0), (2, 1)])
    assert not is_connected(4, [(0, 1), (2, 3)]) and not is_connected(3, [(1, 2)])


def test_budget_count_is_at_least_one_pair_and_at_most_all():
    assert budget_count(1, 0.5) == 0 and budget_count(0, 1.0) == 0  # nothing to match
    assert budget_count(100, 1e-6) == 1 and budget_count(4, 1.0) == 6 and budget_count(3, 0.34) == 2
    for bad in (0.0, -0.1, 1.01):
        with pytest.raises(ValueError) as err:
            budget_count(4, bad)
        assert str(err.value) == f"budget fraction must be in (0, 1] (e.g. 0.3 for 30%), got {bad!r}"


def test_bad_scores_are_named_exactly():
    with pytest.raises(ValueError) as err:
        select_pairs(np.zeros(4))
    assert str(err.value) == "scores must be a square N x N matrix, got shape (4,)"
    m = np.zeros((3, 3))
    m[2, 1] = np.inf  # the lower triangle counts too
    with pytest.raises(ValueError) as err:
        select_pairs(m)
    zero, inf = np.float64(0.0), np.float64(np.inf)  # as numpy writes them (numpy 2: np.float64(0.0))
    assert str(err.value) == f"scores must be finite off the diagonal; pair (1, 2) is {zero!r} / {inf!r}"
    m[2, 1], m[0, 0] = 0.0, np.nan  # the diagonal does not
    assert select_pairs(m, "threshold", 0.0) == [(0, 1), (0, 2), (1, 2)]


def test_mst_budget_below_the_tree_says_it_keeps_the_tree(caplog):
    with caplog.at_level(logging.WARNING, logger="covis_lightning.pairs.selection"):
        assert len(select_pairs(CLUSTERS, "mst_budget", 0.1)) == 3
    assert caplog.messages == [
        "mst_budget: budget 1 pairs < spanning tree of 4 images (3 pairs); keeping the tree so every image is matched"
    ]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="covis_lightning.pairs.selection"):
        select_pairs(CLUSTERS, "mst_budget", 0.5)
    assert caplog.messages == []


def test_all_pairs_and_the_default_policy():
    assert all_pairs(4) == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)] and all_pairs(1) == []
    assert select_pairs(CLUSTERS) == [(0, 1), (2, 3)]  # topk_percent 0.3: ceil(1.8) = 2 of 6
    assert budget_count(2, 0.5) == 1  # one pair in all
    with pytest.raises(ValueError) as err:
        select_pairs(CLUSTERS, "topk_per_image", 0)
    assert str(err.value) == "topk_per_image needs an integer k >= 1, got 0"


def test_scored_pairs_defaults_and_an_image_reached_only_by_a_low_score():
    assert select_scored_pairs(CLUSTERS) == select_pairs(CLUSTERS, "mst_budget", 0.3)
    assert select_scored_pairs(CLUSTERS, "topk_percent", 0.5) == [(0, 1), (2, 3), (1, 2)]
    # image 3's only scored pair scores -5: it still ranks above the unscored (0, 3), (1, 3)
    scores = sym(4, {(0, 1): 0.9, (0, 2): 0.5, (1, 2): 0.4, (2, 3): -5.0, (0, 3): np.nan, (1, 3): np.nan})
    assert select_scored_pairs(scores, "mst_budget", 0.5) == [(0, 1), (0, 2), (2, 3)]
    assert candidate_shortlist(sym(2, {(0, 1): 0.3}), per_image=1) == [(0, 1)]


@pytest.mark.parametrize(
    "policy, value, words",
    [
        ("mst_budget", -1, "model.predict_budget must be a fraction in (0, 1]"),
        ("mst_budget", 0, "a fraction in (0, 1]"),
        ("topk_percent", 1.5, "a fraction in (0, 1]"),
        ("mst_budget", float("nan"), "got nan"),
        ("topk_per_image", 0.3, "an integer k >= 1"),
        ("topk_per_image", 2.5, "an integer k >= 1"),
        ("topk_per_image", 0, "an integer k >= 1"),
        ("threshold", 1.2, "a probability in [0, 1]"),
        ("threshold", -0.1, "a probability in [0, 1]"),
        ("best", 0.3, "model.predict_policy must be one of threshold, topk_percent"),
    ],
)
def test_check_policy_refuses_a_value_that_selects_nothing_meaningful(policy, value, words):
    from covis_lightning.errors import ConfigError
    from covis_lightning.pairs import check_policy

    with pytest.raises(ConfigError) as err:
        check_policy(policy, value, "model.predict_policy", "model.predict_budget")
    assert words in str(err.value), err.value


@pytest.mark.parametrize(
    "policy, value",
    [("mst_budget", 1), ("mst_budget", 0.3), ("topk_percent", 1.0), ("topk_per_image", 3.0), ("threshold", 0)],
)
def test_check_policy_accepts_the_documented_ranges(policy, value):
    from covis_lightning.pairs import check_policy

    check_policy(policy, value)
