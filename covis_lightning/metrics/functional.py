"""Pure torch functions behind the metrics (no state, no distributed code), and the functional
form of each metric class: ``graph_iou`` / ``graph_auc`` / ``graph_iou_summary`` beside
``GraphIoU`` / ``GraphAUC``, ``brier_score`` / ``reliability_diagram`` / ``calibration_scores``
beside the calibration classes. A class and its function give the same numbers (tested).

The graph-IoU functions work from *threshold histograms*: for a grid ``thresholds [T]`` (sorted,
strictly increasing) each score ``p`` gets the bucket ``k = #{j : thresholds[j] <= p}`` in
``0..T``. Then ``p >= thresholds[j]`` exactly when ``j < k``, so per-threshold counts of
predicted positives and true positives are reverse cumulative sums of bucket counts. The
result is exact for the grid (the same ``>=`` comparison as the paper and the research code)
while the state is only ``T + 1`` integers per graph, and histograms from different batches or
ranks simply add.

Conventions (see docs/metrics.md):
- a pair is positive when ``label > 0.5``; non-finite labels are dropped (the low-level
  histogram functions expect the caller to have dropped them);
- ``IoU(tau) = inter / (union + eps)``, and ``IoU = 0`` where ``union == 0`` (for any eps);
- ``IoU* = max_tau IoU(tau)``, ``tau*`` its first arg-max on the grid;
- ``AUC`` = trapezoid integral of the curve over the grid (``[0, 1]`` for the presets);
- the IoU floor = the positive rate = IoU at tau = 0 (every pair predicted positive): on a grid
  that starts at 0 no scorer gets an IoU* below it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "check_inputs",
    "make_thresholds",
    "score_buckets",
    "threshold_histograms",
    "grouped_threshold_histograms",
    "counts_from_histograms",
    "iou_from_counts",
    "iou_star",
    "trapezoid_auc",
    "histogram_curve",
    "summarise_histograms",
    "graph_iou_curve",
    "graph_iou_summary",
    "graph_iou",
    "graph_auc",
    "brier_score",
    "reliability_bins",
    "reliability_diagram",
    "calibration_scores",
]

Grid = int | Sequence[float] | np.ndarray | Tensor


def check_inputs(probs: Tensor, labels: Tensor, **others: Tensor | None) -> None:
    """One clear error for shape / value problems in metric inputs.

    >>> check_inputs(torch.tensor([0.2, 0.9]), torch.tensor([0.0, 1.0]))
    >>> check_inputs(torch.tensor([0.2, 0.9]), torch.tensor([1.0]))
    Traceback (most recent call last):
    ...
    ValueError: labels must have the shape of probs (2,), got (1,)
    """
    if probs.ndim != 1:
        raise ValueError(f"probs must be 1-D [P], got shape {tuple(probs.shape)}")
    for name, value in {"labels": labels, **others}.items():
        if value is not None and tuple(value.shape) != tuple(probs.shape):
            raise ValueError(f"{name} must have the shape of probs {tuple(probs.shape)}, got {tuple(value.shape)}")
    if not torch.isfinite(probs).all():
        raise ValueError("probs contain nan or inf")


def make_thresholds(thresholds: Grid) -> Tensor:
    """Threshold grid as float64 ``[T]``.

    An int ``n`` gives ``np.linspace(0, 1, n)`` (n >= 2). A sequence must be finite and strictly
    increasing. float64 so that float32 scores compare against the grid exactly as numpy's
    ``probs >= np.linspace(...)[j]`` does (numpy promotes to float64 too).

    >>> make_thresholds(5)
    tensor([0.0000, 0.2500, 0.5000, 0.7500, 1.0000], dtype=torch.float64)
    >>> make_thresholds([0.0, 0.5, 1.0]).tolist()
    [0.0, 0.5, 1.0]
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
    """Bucket of each score: ``k[p] = #{j : thresholds[j] <= p}`` in ``0..T``. probs [P] -> [P] long.

    >>> score_buckets(torch.tensor([0.0, 0.4, 0.5, 1.0]), make_thresholds([0.0, 0.5, 1.0])).tolist()
    [1, 1, 2, 3]
    """
    # right=True: a score equal to a threshold counts as ">=" that threshold.
    return torch.bucketize(probs.detach().to(torch.float64), thresholds.to(probs.device), right=True)


def threshold_histograms(probs: Tensor, positive: Tensor, thresholds: Tensor) -> tuple[Tensor, Tensor]:
    """Bucket counts of all pairs and of positive pairs.

    probs [P] float, positive [P] bool, thresholds [T] -> (all_hist [T+1], pos_hist [T+1]) long.

    >>> all_hist, pos_hist = threshold_histograms(
    ...     torch.tensor([0.9, 0.6, 0.2]), torch.tensor([True, False, False]), make_thresholds([0.0, 0.5, 1.0])
    ... )
    >>> all_hist.tolist(), pos_hist.tolist()
    ([0, 1, 2, 0], [0, 0, 1, 0])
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

    >>> ids, all_hist, pos_hist = grouped_threshold_histograms(
    ...     torch.tensor([0.9, 0.2, 0.7]), torch.tensor([True, False, True]), torch.tensor([5, 5, 2]),
    ...     make_thresholds([0.0, 0.5, 1.0]),
    ... )
    >>> ids.tolist(), all_hist.tolist(), pos_hist.tolist()
    ([2, 5], [[0, 0, 1, 0], [0, 1, 1, 0]], [[0, 0, 1, 0], [0, 0, 1, 0]])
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

    >>> pred_pos, true_pos, n_pos = counts_from_histograms(torch.tensor([0, 1, 2, 0]), torch.tensor([0, 0, 1, 0]))
    >>> pred_pos.tolist(), true_pos.tolist(), int(n_pos)
    ([3, 2, 0], [1, 1, 0], 1)
    """
    # reverse cumulative sum over buckets, then drop bucket 0 (scores below every threshold)
    pred_pos = all_hist.flip(-1).cumsum(-1).flip(-1)[..., 1:]
    true_pos = pos_hist.flip(-1).cumsum(-1).flip(-1)[..., 1:]
    n_pos = pos_hist.sum(-1)
    return pred_pos, true_pos, n_pos


def iou_from_counts(pred_pos: Tensor, true_pos: Tensor, n_pos: Tensor, eps: float = 0.0) -> Tensor:
    """IoU per threshold: ``inter / (union + eps)``, 0 where the union is empty.

    pred_pos, true_pos [..., T], n_pos [...] -> float64 [..., T].

    >>> iou_from_counts(torch.tensor([3, 2, 0]), torch.tensor([1, 1, 0]), torch.tensor(1))
    tensor([0.3333, 0.5000, 0.0000], dtype=torch.float64)
    """
    inter = true_pos.double()  # float64 (counts exact to 2**53); the sum below follows it
    union = n_pos.double().unsqueeze(-1) + pred_pos - inter
    iou = inter / (union + eps)
    return torch.where(union > 0, iou, torch.zeros_like(iou))


def iou_star(curve: Tensor, thresholds: Tensor) -> tuple[Tensor, Tensor]:
    """Best IoU and its threshold (first arg-max, like ``np.argmax``). curve [T] -> (scalar, scalar).

    >>> iou_star(torch.tensor([0.5, 0.25, 0.5]), make_thresholds([0.0, 0.5, 1.0]))
    (tensor(0.5000), tensor(0., dtype=torch.float64))
    """
    best = int(torch.argmax(curve))
    return curve[best], thresholds.to(curve.device, torch.float64)[best]


def trapezoid_auc(curve: Tensor, thresholds: Tensor) -> Tensor:
    """Trapezoid integral of the curve over the grid. curve [..., T], thresholds [T] -> [...].

    >>> trapezoid_auc(torch.tensor([0.5, 0.25, 0.0]), make_thresholds([0.0, 0.5, 1.0]))
    tensor(0.2500, dtype=torch.float64)
    """
    return torch.trapezoid(curve.double(), thresholds.to(curve.device, torch.float64), dim=-1)


def histogram_curve(all_hist: Tensor, pos_hist: Tensor, eps: float = 0.0) -> Tensor:
    """Mean IoU curve over the rows (graphs) of histograms [G, T+1] -> float64 [T] (nan if G == 0).

    >>> # the docs/metrics.md worked example, grid {0, 0.5, 1}: graph A [1/3, 1/2, 0], graph B [2/3, 0, 0]
    >>> histogram_curve(torch.tensor([[0, 1, 2, 0], [0, 3, 0, 0]]), torch.tensor([[0, 0, 1, 0], [0, 2, 0, 0]]))
    tensor([0.5000, 0.2500, 0.0000], dtype=torch.float64)
    """
    return iou_from_counts(*counts_from_histograms(all_hist, pos_hist), eps=eps).mean(0)  # mean of no row: nan


def summarise_histograms(all_hist: Tensor, pos_hist: Tensor, thresholds: Tensor, eps: float) -> dict[str, Tensor]:
    """IoU*, tau*, AUC, the IoU floor and counts of the mean curve over rows [G, T+1] (scalars).

    Keys: "iou_star", "tau_star", "auc", "iou_star_avg_of_graphs" (each row at its own best
    threshold, averaged), "iou_floor" (the positive rate: each row's share of positive pairs,
    averaged over rows = IoU at tau = 0 with eps 0), "num_graphs", "num_pairs". nan scores (and
    zero counts) when there are no rows or no pairs.

    >>> out = summarise_histograms(
    ...     torch.tensor([[0, 1, 2, 0], [0, 3, 0, 0]]), torch.tensor([[0, 0, 1, 0], [0, 2, 0, 0]]),
    ...     make_thresholds([0.0, 0.5, 1.0]), eps=0.0,
    ... )
    >>> {key: round(float(value), 4) for key, value in out.items()}  # doctest: +NORMALIZE_WHITESPACE
    {'iou_star': 0.5, 'tau_star': 0.0, 'auc': 0.25, 'iou_star_avg_of_graphs': 0.5833, 'iou_floor': 0.5,
     'num_graphs': 2.0, 'num_pairs': 6.0}
    """
    num_pairs = all_hist.sum()
    if num_pairs == 0:  # no row, or rows without a pair
        nan = torch.tensor(float("nan"), dtype=torch.float64, device=thresholds.device)
        return {
            "iou_star": nan,
            "tau_star": nan.clone(),
            "auc": nan.clone(),
            "iou_star_avg_of_graphs": nan.clone(),
            "iou_floor": nan.clone(),
            "num_graphs": torch.tensor(0),
            "num_pairs": torch.tensor(0),
        }
    curves = iou_from_counts(*counts_from_histograms(all_hist, pos_hist), eps=eps)  # [G, T]
    curve = curves.mean(0)
    best, tau = iou_star(curve, thresholds)
    # the floor comes from the LABELS only (positives / pairs of each row), whatever was predicted
    floor = (pos_hist.sum(-1).double() / all_hist.sum(-1).double().clamp(min=1)).mean()
    return {
        "iou_star": best,
        "tau_star": tau,
        "auc": trapezoid_auc(curve, thresholds),
        # max then mean (each graph at its own tau*) >= mean then max (one tau* for the split)
        "iou_star_avg_of_graphs": curves.max(dim=1).values.mean(),
        "iou_floor": floor,
        "num_graphs": torch.tensor(all_hist.shape[0]),
        "num_pairs": num_pairs.clone(),
    }


def _labelled_histograms(
    probs: Tensor, labels: Tensor, graph: Tensor | None, protocol: str, thresholds: Tensor
) -> tuple[Tensor, Tensor]:
    """[G, T+1] histograms of the labelled pairs (G = 1 for pooled)."""
    check_inputs(probs, labels, graph=graph)
    keep = torch.isfinite(labels)
    probs, positive = probs[keep], labels[keep] > 0.5
    if protocol == "pooled":
        all_hist, pos_hist = threshold_histograms(probs, positive, thresholds)
        return all_hist.unsqueeze(0), pos_hist.unsqueeze(0)
    if protocol != "per_graph":
        raise ValueError(f"protocol must be 'per_graph' or 'pooled', got {protocol!r}")
    if graph is None:
        raise ValueError("protocol 'per_graph' needs graph ids")
    _, all_hist, pos_hist = grouped_threshold_histograms(probs, positive, graph[keep].long(), thresholds)
    return all_hist, pos_hist


def graph_iou_curve(
    probs: Tensor,
    labels: Tensor,
    thresholds: Grid,
    graph: Tensor | None = None,
    protocol: str = "per_graph",
    eps: float = 0.0,
) -> Tensor:
    """IoU(tau) curve in one call. Returns float64 [T] (zeros when no pair is labelled).

    protocol "pooled": all pairs form one graph. "per_graph": IoU per graph id, then the
    unweighted mean over graphs (``graph`` required). Non-finite labels are dropped.

    >>> graph_iou_curve(torch.tensor([0.9, 0.6, 0.2]), torch.tensor([1.0, 0.0, 0.0]), [0.0, 0.5, 1.0],
    ...                 protocol="pooled")
    tensor([0.3333, 0.5000, 0.0000], dtype=torch.float64)
    """
    grid = make_thresholds(thresholds)
    all_hist, pos_hist = _labelled_histograms(probs, labels, graph, protocol, grid)
    if all_hist.shape[0] == 0:
        return torch.zeros(grid.numel(), dtype=torch.float64)
    return histogram_curve(all_hist, pos_hist, eps)


def graph_iou_summary(
    probs: Tensor,
    labels: Tensor,
    graph: Tensor | None = None,
    protocol: str = "per_graph",
    thresholds: Grid = 101,
    eps: float = 0.0,
) -> dict[str, Tensor]:
    """Every scalar of ``GraphIoU.summary()`` in one call (keys of :func:`summarise_histograms`).

    >>> out = graph_iou_summary(torch.tensor([0.9, 0.6, 0.2, 0.4, 0.3, 0.1]),
    ...                         torch.tensor([1.0, 0, 0, 1, 1, 0]), torch.tensor([0, 0, 0, 1, 1, 1]),
    ...                         thresholds=[0.0, 0.5, 1.0])
    >>> round(float(out["iou_star"]), 4), round(float(out["iou_star_avg_of_graphs"]), 4), float(out["iou_floor"])
    (0.5, 0.5833, 0.5)
    """
    grid = make_thresholds(thresholds)
    all_hist, pos_hist = _labelled_histograms(probs, labels, graph, protocol, grid)
    return summarise_histograms(all_hist, pos_hist, grid, eps)


def graph_iou(
    probs: Tensor,
    labels: Tensor,
    graph: Tensor | None = None,
    protocol: str = "per_graph",
    thresholds: Grid = 101,
    eps: float = 0.0,
) -> Tensor:
    """IoU* (best IoU of the mean curve over the grid): the functional form of ``GraphIoU``.

    >>> graph_iou(torch.tensor([0.9, 0.8, 0.1, 0.2]), torch.tensor([1.0, 1, 0, 0]), protocol="pooled")
    tensor(1., dtype=torch.float64)
    """
    return graph_iou_summary(probs, labels, graph, protocol, thresholds, eps)["iou_star"]


def graph_auc(
    probs: Tensor,
    labels: Tensor,
    graph: Tensor | None = None,
    protocol: str = "per_graph",
    thresholds: Grid = 101,
    eps: float = 0.0,
) -> Tensor:
    """Area under the IoU-threshold curve: the functional form of ``GraphAUC``.

    >>> graph_auc(torch.tensor([0.9, 0.8, 0.1, 0.2]), torch.tensor([1.0, 1, 0, 0]), protocol="pooled",
    ...           thresholds=[0.0, 0.5, 1.0])
    tensor(0.6250, dtype=torch.float64)
    """
    return graph_iou_summary(probs, labels, graph, protocol, thresholds, eps)["auc"]


def _labelled(probs: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
    """(probs float32, targets long {0, 1}) of the pairs with a finite label."""
    check_inputs(probs, labels)
    keep = torch.isfinite(labels)
    return probs[keep].float(), (labels[keep] > 0.5).long()


def brier_score(probs: Tensor, labels: Tensor) -> Tensor:
    """Mean ``(p - y)^2`` over labelled pairs (nan when none). The functional form of ``BrierScore``.

    >>> brier_score(torch.tensor([0.9, 0.6, 0.2, 0.4]), torch.tensor([1.0, 0.0, 0.0, 1.0]))
    tensor(0.1925, dtype=torch.float64)
    """
    probs, targets = _labelled(probs, labels)
    if probs.numel() == 0:
        return torch.tensor(float("nan"), dtype=torch.float64)
    return ((probs.double() - targets.double()) ** 2).mean()


def reliability_bins(probs: Tensor, n_bins: int) -> Tensor:
    """Uniform bin of each probability, 0..n_bins-1 (p == 1 joins the last bin).

    The same boundaries and bucketize rule as torchmetrics' calibration error.

    >>> reliability_bins(torch.tensor([0.0, 0.49, 0.5, 1.0]), 2).tolist()
    [0, 0, 1, 1]
    """
    edges = torch.linspace(0, 1, n_bins + 1, dtype=probs.dtype, device=probs.device)
    return (torch.bucketize(probs, edges, right=True) - 1).clamp_(0, n_bins - 1)


def reliability_diagram(probs: Tensor, labels: Tensor, n_bins: int = 15) -> dict[str, Tensor]:
    """Per-bin mean confidence, positive rate ("accuracy") and count; nan in empty bins.

    The functional form of ``ReliabilityDiagram``: {"edges" [B+1], "confidence" [B],
    "accuracy" [B], "count" [B]}.

    >>> out = reliability_diagram(torch.tensor([0.1, 0.3, 0.8, 0.9]), torch.tensor([0.0, 1.0, 1.0, 1.0]), n_bins=2)
    >>> out["confidence"], out["accuracy"], out["count"]
    (tensor([0.2000, 0.8500], dtype=torch.float64), tensor([0.5000, 1.0000], dtype=torch.float64), tensor([2, 2]))
    """
    probs, targets = _labelled(probs, labels)
    bins = reliability_bins(probs, n_bins)
    count = torch.bincount(bins, minlength=n_bins)
    sum_conf = torch.zeros(n_bins, dtype=torch.float64).index_add_(0, bins, probs.double())
    sum_pos = torch.zeros(n_bins, dtype=torch.float64).index_add_(0, bins, targets.double())
    return {
        "edges": torch.linspace(0, 1, n_bins + 1, dtype=torch.float64),
        "confidence": sum_conf / count.double(),
        "accuracy": sum_pos / count.double(),
        "count": count,
    }


def calibration_scores(probs: Tensor, labels: Tensor, n_bins: int = 15, tau: float = 0.5) -> dict[str, Tensor]:
    """The scalars of ``CalibrationMetrics.compute()`` in one call (torchmetrics' functionals).

    Keys: "ece", "mce", "brier", "accuracy", "f1" (at ``p > tau``, torchmetrics' rule),
    "roc_auc", "pr_auc".

    >>> out = calibration_scores(torch.tensor([0.9, 0.8, 0.3, 0.1]), torch.tensor([1.0, 1.0, 0.0, 0.0]))
    >>> {key: round(float(value), 4) for key, value in out.items()}  # doctest: +NORMALIZE_WHITESPACE
    {'ece': 0.175, 'mce': 0.3, 'brier': 0.0375, 'accuracy': 1.0, 'f1': 1.0, 'roc_auc': 1.0, 'pr_auc': 1.0}
    """
    from torchmetrics.functional.classification import (
        binary_accuracy,
        binary_auroc,
        binary_average_precision,
        binary_calibration_error,
        binary_f1_score,
    )

    preds, targets = _labelled(probs, labels)
    return {
        "ece": binary_calibration_error(preds, targets, n_bins=n_bins, norm="l1"),
        "mce": binary_calibration_error(preds, targets, n_bins=n_bins, norm="max"),
        "brier": brier_score(probs, labels),
        "accuracy": binary_accuracy(preds, targets, threshold=tau),
        "f1": binary_f1_score(preds, targets, threshold=tau),
        "roc_auc": binary_auroc(preds, targets),
        "pr_auc": binary_average_precision(preds, targets),
    }
