"""Pair selection: which of the N(N-1)/2 image pairs of a scene go to feature matching.

All policies read an N x N score matrix (co-visibility probability, cosine similarity, ...),
use only its upper triangle i < j (the matrix is symmetrised by averaging, the diagonal is
ignored) and return pairs ``(i, j)`` with ``i < j``.

Ranking and tie-breaking are deterministic everywhere: pairs are ordered by descending
score, then ascending ``i``, then ascending ``j``. The returned list is in that order.

Budgets given as a fraction (``topk_percent``, ``mst_budget``, ``random_pairs``) are turned
into a pair count by :func:`budget_count` (``ceil(fraction * M)``, at least 1), so every
method compared at "30 %" matches exactly the same number of pairs.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from covis_lightning.errors import ConfigError

log = logging.getLogger(__name__)

POLICIES = ("threshold", "topk_percent", "topk_per_image", "mst_budget")

Pair = tuple[int, int]


def num_pairs(n_images: int) -> int:
    """Number of unordered pairs of ``n_images`` images."""
    return n_images * (n_images - 1) // 2


def check_policy(policy: str, value: float, policy_key: str = "policy", value_key: str = "value") -> None:
    """A policy and value that cannot select a meaningful pair set: one ``ConfigError`` naming the
    setting, before any image is scored (``model.predict_budget -1`` was accepted and failed after the
    whole inference). Fractions (``topk_percent``, ``mst_budget``) in (0, 1]; ``topk_per_image`` an
    integer k >= 1; ``threshold`` a probability in [0, 1] (above 1 nothing is kept)."""
    if policy not in POLICIES:
        raise ConfigError(f"{policy_key} must be one of {', '.join(POLICIES)}, got {policy!r}")
    number = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan
    if policy in ("topk_percent", "mst_budget"):
        ok, wanted = 0.0 < number <= 1.0, "a fraction in (0, 1] (0.3 = 30% of the pairs)"
    elif policy == "topk_per_image":
        ok, wanted = number >= 1 and math.isfinite(number) and number == int(number), "an integer k >= 1"
    else:
        ok, wanted = 0.0 <= number <= 1.0, "a probability in [0, 1]"
    if not ok:
        raise ConfigError(f"{value_key} must be {wanted} for {policy_key}={policy!r}, got {value!r}")


def budget_count(n_images: int, fraction: float) -> int:
    """Pairs kept by a budget ``fraction`` in (0, 1]: ``ceil(fraction * M)``, at least 1.

    ``ceil`` (not ``round``) so that a budget never falls below the stated fraction; the
    ``1e-9`` guard stops float noise (0.3 * 10 = 3.0000000000000004) from adding a pair.
    """
    if not (0.0 < float(fraction) <= 1.0):
        raise ValueError(f"budget fraction must be in (0, 1] (e.g. 0.3 for 30%), got {fraction!r}")
    total = num_pairs(n_images)
    if total == 0:
        return 0
    return max(1, min(total, math.ceil(fraction * total - 1e-9)))


def all_pairs(n_images: int) -> list[Pair]:
    """Exhaustive matching: every unordered pair, in (i, j) order."""
    return [(i, j) for i in range(n_images) for j in range(i + 1, n_images)]


def _check_scores(scores: np.ndarray) -> np.ndarray:
    """Validate ``scores`` [N, N]; return the symmetrised float64 matrix."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 2 or scores.shape[0] != scores.shape[1]:
        raise ValueError(f"scores must be a square N x N matrix, got shape {scores.shape}")
    n = scores.shape[0]
    iu, ju = np.triu_indices(n, k=1)
    upper, lower = scores[iu, ju], scores[ju, iu]
    bad = ~(np.isfinite(upper) & np.isfinite(lower))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"scores must be finite off the diagonal; pair ({iu[k]}, {ju[k]}) is "
            f"{scores[iu[k], ju[k]]!r} / {scores[ju[k], iu[k]]!r}"
        )
    if not np.allclose(upper, lower, rtol=1e-5, atol=1e-6):
        # A pairwise model may score (i, j) and (j, i) slightly differently; a pair is one
        # matching job for COLMAP, so it gets one score.
        log.debug("scores matrix is not symmetric; using the mean of (i, j) and (j, i)")
    return (scores + scores.T) / 2.0


def ranked_pairs(scores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper-triangle pairs in rank order.

    Returns ``(i [M], j [M], score [M])`` sorted by descending score, ties by (i, j).
    """
    sym = _check_scores(scores)
    iu, ju = np.triu_indices(sym.shape[0], k=1)
    values = sym[iu, ju]
    # lexsort sorts by the LAST key first: score (descending), then i, then j.
    order = np.lexsort((ju, iu, -values))
    return iu[order], ju[order], values[order]


def _as_list(i: np.ndarray, j: np.ndarray) -> list[Pair]:
    return [(int(a), int(b)) for a, b in zip(i, j)]


def select_threshold(scores: np.ndarray, threshold: float) -> list[Pair]:
    """Pairs with ``score >= threshold``."""
    i, j, s = ranked_pairs(scores)
    keep = s >= threshold
    return _as_list(i[keep], j[keep])


def select_topk_percent(scores: np.ndarray, fraction: float) -> list[Pair]:
    """The ``budget_count(N, fraction)`` highest-scoring pairs of the scene."""
    i, j, _ = ranked_pairs(scores)
    k = budget_count(np.asarray(scores).shape[0], fraction)
    return _as_list(i[:k], j[:k])


def select_topk_per_image(scores: np.ndarray, k: int) -> list[Pair]:
    """Union over images of each image's ``k`` best partners (a shared pair counts once).

    Every image gets at least ``min(k, N - 1)`` pairs, so none is left unmatched for k >= 1.
    """
    if int(k) != k or k < 1:
        raise ValueError(f"topk_per_image needs an integer k >= 1, got {k!r}")
    k = int(k)
    i, j, _ = ranked_pairs(scores)
    n = np.asarray(scores).shape[0]
    taken = np.zeros(n, dtype=np.int64)
    chosen = np.zeros(len(i), dtype=bool)
    # Walk the global ranking once: a pair is kept if it is within the top k of either
    # image. Because the walk is in rank order, "taken[x] < k" is exactly that test.
    for idx, (a, b) in enumerate(zip(i, j)):
        if taken[a] < k or taken[b] < k:
            chosen[idx] = True
        taken[a] += 1
        taken[b] += 1
    return _as_list(i[chosen], j[chosen])


def maximum_spanning_tree(scores: np.ndarray) -> list[Pair]:
    """Kruskal's maximum spanning tree on the scores: N - 1 pairs joining all images.

    Deterministic: edges are tried in the global rank order (score desc, then i, j).
    """
    i, j, _ = ranked_pairs(scores)
    n = np.asarray(scores).shape[0]
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]  # path halving
            x = parent[x]
        return x

    tree: list[Pair] = []
    for a, b in zip(i.tolist(), j.tolist()):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            tree.append((a, b))
            if len(tree) == n - 1:
                break
    return tree


def select_mst_budget(scores: np.ndarray, fraction: float) -> list[Pair]:
    """Connectivity first: the maximum spanning tree, then the best other pairs up to the budget.

    The result always contains the N - 1 tree pairs, so the pair graph is connected and no
    image is left unmatched. When the budget is smaller than N - 1 the tree wins (the result
    is larger than the budget) and a warning says so.
    """
    n = np.asarray(scores).shape[0]
    budget = budget_count(n, fraction)
    tree = set(maximum_spanning_tree(scores))
    if budget < len(tree):
        log.warning(
            "mst_budget: budget %d pairs < spanning tree of %d images (%d pairs); "
            "keeping the tree so every image is matched",
            budget,
            n,
            len(tree),
        )
    i, j, _ = ranked_pairs(scores)
    chosen: list[Pair] = []
    extra_left = max(0, budget - len(tree))
    for pair in _as_list(i, j):
        if pair in tree:
            chosen.append(pair)
        elif extra_left > 0:
            chosen.append(pair)
            extra_left -= 1
    return chosen


def select_pairs(scores: np.ndarray, policy: str = "topk_percent", value: float = 0.3) -> list[Pair]:
    """Select pairs from a score matrix ``scores`` [N, N].

    policy / value:
        ``"threshold"``       value = t; pairs with score >= t.
        ``"topk_percent"``    value = fraction in (0, 1] of all pairs (0.3 = top 30 %).
        ``"topk_per_image"``  value = k (int); each image's k best partners, union.
        ``"mst_budget"``      value = fraction; maximum spanning tree, then best pairs to the budget.

    Returns pairs ``(i, j)``, ``i < j``, sorted by descending score (ties by i, then j).

    Example (4 images; 6 pairs, so "30 %" keeps ceil(0.3 * 6) = 2 of them):

        >>> import numpy as np
        >>> from covis_lightning.pairs import select_pairs
        >>> scores = np.array(
        ...     [
        ...         [1.0, 0.9, 0.2, 0.1],
        ...         [0.9, 1.0, 0.7, 0.3],
        ...         [0.2, 0.7, 1.0, 0.8],
        ...         [0.1, 0.3, 0.8, 1.0],
        ...     ]
        ... )
        >>> select_pairs(scores, "topk_percent", 0.3)
        [(0, 1), (2, 3)]
        >>> select_pairs(scores, "threshold", 0.5)
        [(0, 1), (2, 3), (1, 2)]
        >>> select_pairs(scores, "topk_per_image", 1)
        [(0, 1), (2, 3)]
        >>> select_pairs(scores, "mst_budget", 0.5)  # spanning tree (3 pairs) first, then the best others
        [(0, 1), (2, 3), (1, 2)]
        >>> select_pairs(scores, "best")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: unknown pair-selection policy 'best'; choose one of ('threshold', 'topk_percent', ...)
    """
    if policy == "threshold":
        return select_threshold(scores, float(value))
    if policy == "topk_percent":
        return select_topk_percent(scores, float(value))
    if policy == "topk_per_image":
        if int(value) != value:
            raise ValueError(f"topk_per_image needs an integer k >= 1, got {value!r}")
        return select_topk_per_image(scores, int(value))
    if policy == "mst_budget":
        return select_mst_budget(scores, float(value))
    raise ValueError(f"unknown pair-selection policy {policy!r}; choose one of {POLICIES}")


def select_scored_pairs(scores: np.ndarray, policy: str = "mst_budget", value: float = 0.3) -> list[Pair]:
    """:func:`select_pairs` over the SCORED pairs of ``scores`` [N, N]; NaN marks a pair that was
    never scored (predict's candidate stage), and no unscored pair is ever returned.

    The same policies and budgets as :func:`select_pairs` (a fraction budget still counts pairs
    of all N(N-1)/2, so "30 %" is the same pair count with or without a candidate stage; fewer
    are returned when fewer were scored). Unscored pairs rank below every scored one, so the
    spanning tree of ``mst_budget`` is the tree of the scored graph when that graph is connected.
    """
    scores = np.asarray(scores, dtype=np.float64)
    unscored = ~np.isfinite(scores)
    np.fill_diagonal(unscored, False)
    if not unscored.any():
        return select_pairs(scores, policy, value)
    scored_values = scores[np.isfinite(scores)]
    floor = (scored_values.min() if scored_values.size else 0.0) - 1.0
    filled = np.where(unscored, floor, scores)
    return [(i, j) for i, j in select_pairs(filled, policy, value) if not unscored[i, j]]


def candidate_shortlist(similarity: np.ndarray, per_image: int) -> list[Pair]:
    """The pairs worth scoring in a large folder: each image's ``per_image`` most similar
    partners (:func:`select_topk_per_image`), plus the maximum spanning tree of the similarity
    graph, so every image keeps a candidate and the candidate graph is connected.

    Returns pairs ``(i, j)``, ``i < j``, sorted by (i, j).
    """
    n = np.asarray(similarity).shape[0]
    if n < 2:
        return []
    shortlist = set(select_topk_per_image(similarity, min(int(per_image), n - 1)))
    shortlist |= set(maximum_spanning_tree(similarity))
    return sorted(shortlist)


def transitive_candidates(scores: np.ndarray, count: int) -> list[Pair]:
    """The ``count`` unscored pairs most likely co-visible through a scored photo in between.

    ``scores`` [N, N] holds the scored pairs' probabilities and NaN for a pair not scored yet
    (predict's candidate stage). An unscored pair (a, c) is ranked by its best two-hop path,
    ``max_b p(a, b) p(b, c)`` over photos b scored with both: two photos that each overlap a
    third likely overlap each other (COLMAP's transitive matching, here weighted by the head's
    calibrated scores). Pairs without such a path (priority 0) are never returned.

    Returns pairs ``(i, j)``, ``i < j``, by descending priority, ties by (i, j).

    >>> s = np.full((4, 4), np.nan)
    >>> s[0, 1] = s[1, 0] = 0.9; s[1, 2] = s[2, 1] = 0.8; s[2, 3] = s[3, 2] = 0.1
    >>> transitive_candidates(s, 5)  # 0-2 via 1 (0.72), 1-3 via 2 (0.08); 0-3 has no two-hop path
    [(0, 2), (1, 3)]
    """
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 2 or scores.shape[0] != scores.shape[1]:
        raise ValueError(f"scores must be a square [N, N] matrix, got shape {scores.shape}")
    n = scores.shape[0]
    # a finite diagonal (scores.npy holds 1.0) only adds paths to pairs that are scored already
    scored = np.isfinite(scores)
    via = np.zeros((n, n))
    # sparse over each photo's scored partners: O(sum of degree^2), not O(N^3)
    for middle in range(n):
        partners = np.flatnonzero(scored[middle])
        if len(partners) < 2:
            continue
        p = scores[middle, partners]
        block = np.ix_(partners, partners)
        via[block] = np.maximum(via[block], np.outer(p, p))
    via[scored] = 0.0  # scored already
    iu, ju = np.triu_indices(n, k=1)
    priority = via[iu, ju]
    order = np.lexsort((ju, iu, -priority))
    order = order[priority[order] > 0][: max(int(count), 0)]
    return _as_list(iu[order], ju[order])


def random_scores(n_images: int, seed: int) -> np.ndarray:
    """A seeded symmetric matrix of uniform random scores: the random baseline under any policy.

    ``select_pairs(random_scores(n, seed), policy, budget)`` gives a uniformly random pair
    set for ``topk_percent`` and a random spanning tree plus random extra pairs for
    ``mst_budget``, so the random baseline can use the same policy as every other method.
    """
    rng = np.random.default_rng(seed)
    upper = np.triu(rng.random((n_images, n_images)), k=1)
    scores = upper + upper.T
    np.fill_diagonal(scores, 1.0)
    return scores


def random_pairs(n_images: int, fraction: float, seed: int) -> list[Pair]:
    """The random baseline under ``topk_percent``: ``budget_count(n_images, fraction)`` pairs
    drawn without replacement (the top of :func:`random_scores`); returned sorted by (i, j).
    """
    return sorted(select_topk_percent(random_scores(n_images, seed), fraction))


def is_connected(n_images: int, pairs: list[Pair]) -> bool:
    """True when the pair graph on ``n_images`` nodes is connected (1 image: trivially)."""
    if n_images <= 1:
        return True
    adjacency: list[list[int]] = [[] for _ in range(n_images)]
    for a, b in pairs:
        adjacency[a].append(b)
        adjacency[b].append(a)
    seen = {0}
    stack = [0]
    while stack:
        for nxt in adjacency[stack.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return len(seen) == n_images
