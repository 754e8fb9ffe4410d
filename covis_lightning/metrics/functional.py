"""Pure torch functions behind the graph-IoU metrics (no state, no distributed code).

Everything here works from *threshold histograms*: for a grid ``thresholds [T]`` (sorted,
strictly increasing) each score ``p`` gets the bucket ``k = #{j : thresholds[j] <= p}`` in
``0..T``. Then ``p >= thresholds[j]`` exactly when ``j < k``, so per-threshold counts of
predicted positives and true positives are reverse cumulative sums of bucket counts. The
result is exact for the grid (the same ``>=`` comparison as the paper and the research code)
while the state is only ``T + 1`` integers per graph, and histograms from different batches or
ranks simply add.

Conventions (see docs/metrics.md):
- a pair is positive when ``label > 0.5``; non-finite labels must be filtered by the caller;
- ``IoU(tau) = inter / (union + eps)``, and ``IoU = 0`` where ``union == 0`` (for any eps);
- ``IoU* = max_tau IoU(tau)``, ``tau*`` its first arg-max on the grid;
- ``AUC`` = trapezoid integral of the curve over the grid (``[0, 1]`` for the presets).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "make_thresholds",
    "score_buckets",
    "threshold_histograms",
    "grouped_threshold_histograms",
    "counts_from_histograms",
    "iou_from_counts",
    "iou_star",
    "trapezoid_auc",
    "graph_iou_curve",
]


def make_thresholds(thresholds: int | Sequence[float] | np.ndarray | Tensor) -> Tensor:
    """Threshold grid as float64 ``[T]``.

    An int ``n`` gives ``np.linspace(0, 1, n)`` (n >= 2). A sequence must be finite and strictly
    increasing. float64 so that float32 scores compare against the grid exactly as numpy's
    ``probs >= np.linspace(...)[j]`` does (numpy promotes to float64 too).
    """
    if isinstance(thresholds, (int, np.integer)) and not isinstance(thresholds, bool):
        if thresholds < 2:
            raise ValueError(f"thresholds: an int grid needs at least 2 points, got {thresholds}")
        # numpy's linspace, not torch's: they differ in the last bit for some points, and the
        # research preset must compare scores against exactly the research code's grid.
        return torch.from_numpy(np.linspace(0.0, 1.0, int(thresholds), dtype=np.float64))
    grid = torch.as_tensor(np.asarray(thresholds, dtype=np.float64)).flatten()
    if grid.numel() < 2:
        raise ValueError(f"thresholds: need at least 2 values, got {grid.numel()}")
    if not torch.isfinite(grid).all():
        raise ValueError("thresholds: values must be finite")
    if not (grid[1:] > grid[:-1]).all():
        raise ValueError("thresholds: values must be strictly increasing")
    return grid


def score_buckets(probs: Tensor, thresholds: Tensor) -> Tensor:
    """Bucket of each score: ``k[p] = #{j : thresholds[j] <= p}`` in ``0..T``. probs [P] -> [P] long."""
    # right=True: a score equal to a threshold counts as ">=" that threshold.
    return torch.bucketize(probs.detach().to(torch.float64), thresholds.to(probs.device), right=True)


def threshold_histograms(probs: Tensor, positive: Tensor, thresholds: Tensor) -> tuple[Tensor, Tensor]:
    """Bucket counts of all pairs and of positive pairs.

    probs [P] float, positive [P] bool, thresholds [T] -> (all_hist [T+1], pos_hist [T+1]) long.
    """
    buckets = score_buckets(probs, thresholds)
    size = thresholds.numel() + 1
    all_hist = torch.bincount(buckets, minlength=size)
    pos_hist = torch.bincount(buckets[positive], minlength=size)
    return all_hist, pos_hist


def grouped_threshold_histograms(
    probs: Tensor, positive: Tensor, group: Tensor, thresholds: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Per-group bucket counts.

    probs [P], positive [P] bool, group [P] long (any ids) ->
    (ids [G] long sorted unique, all_hist [G, T+1], pos_hist [G, T+1]) long.
    """
    ids, inverse = torch.unique(group, return_inverse=True)
    size = thresholds.numel() + 1
    flat = inverse * size + score_buckets(probs, thresholds)
    all_hist = torch.bincount(flat, minlength=ids.numel() * size).view(ids.numel(), size)
    pos_hist = torch.bincount(flat[positive], minlength=ids.numel() * size).view(ids.numel(), size)
    return ids, all_hist, pos_hist


def counts_from_histograms(all_hist: Tensor, pos_hist: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Per-threshold counts from bucket counts.

    all_hist, pos_hist [..., T+1] -> (pred_pos [..., T], true_pos [..., T], n_pos [...]).
    ``pred_pos[j] = #{p >= thresholds[j]}`` = sum of buckets ``k > j``.
    """
    # reverse cumulative sum over buckets, then drop bucket 0 (scores below every threshold)
    pred_pos = all_hist.flip(-1).cumsum(-1).flip(-1)[..., 1:]
    true_pos = pos_hist.flip(-1).cumsum(-1).flip(-1)[..., 1:]
    n_pos = pos_hist.sum(-1)
    return pred_pos, true_pos, n_pos


def iou_from_counts(pred_pos: Tensor, true_pos: Tensor, n_pos: Tensor, eps: float = 0.0) -> Tensor:
    """IoU per threshold: ``inter / (union + eps)``, 0 where the union is empty.

    pred_pos, true_pos [..., T], n_pos [...] -> float64 [..., T].
    """
    inter = true_pos.to(torch.float64)
    union = n_pos.to(torch.float64).unsqueeze(-1) + pred_pos.to(torch.float64) - inter
    iou = inter / (union + eps)
    return torch.where(union > 0, iou, torch.zeros_like(iou))


def iou_star(curve: Tensor, thresholds: Tensor) -> tuple[Tensor, Tensor]:
    """Best IoU and its threshold (first arg-max, like ``np.argmax``). curve [T] -> (scalar, scalar)."""
    best = int(torch.argmax(curve))
    return curve[best], thresholds.to(curve.device, torch.float64)[best]


def trapezoid_auc(curve: Tensor, thresholds: Tensor) -> Tensor:
    """Trapezoid integral of the curve over the grid. curve [..., T], thresholds [T] -> [...]."""
    return torch.trapezoid(curve.to(torch.float64), thresholds.to(curve.device, torch.float64), dim=-1)


def graph_iou_curve(
    probs: Tensor,
    labels: Tensor,
    thresholds: Tensor,
    graph: Tensor | None = None,
    protocol: str = "per_graph",
    eps: float = 0.0,
) -> Tensor:
    """IoU(tau) curve in one call (used by analysis and tests). Returns float64 [T].

    protocol "pooled": all pairs form one graph. "per_graph": IoU per graph id, then the
    unweighted mean over graphs (``graph`` required). Non-finite labels are dropped.
    """
    keep = torch.isfinite(labels)
    probs, positive = probs[keep], labels[keep] > 0.5
    if protocol == "pooled":
        all_hist, pos_hist = threshold_histograms(probs, positive, thresholds)
        return iou_from_counts(*counts_from_histograms(all_hist, pos_hist), eps=eps)
    if protocol != "per_graph":
        raise ValueError(f"protocol must be 'per_graph' or 'pooled', got {protocol!r}")
    if graph is None:
        raise ValueError("protocol 'per_graph' needs graph ids")
    _, all_hist, pos_hist = grouped_threshold_histograms(probs, positive, graph[keep], thresholds)
    if all_hist.shape[0] == 0:
        return torch.zeros(thresholds.numel(), dtype=torch.float64)
    return iou_from_counts(*counts_from_histograms(all_hist, pos_hist), eps=eps).mean(0)
