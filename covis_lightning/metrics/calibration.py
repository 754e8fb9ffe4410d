"""Calibration and pair-classification metrics for co-visibility probabilities.

ECE / MCE are torchmetrics' ``BinaryCalibrationError`` (norm "l1" / "max") with uniform bins
(default 15, the common choice for reliability diagrams and torchmetrics' own default). The
reliability-diagram data, Brier score and accuracy / F1 at tau* come from small additive sum
states here, so they are exact and DDP-safe without storing scores.

``CalibrationMetrics`` is a torchmetrics wrapper metric: its children keep and sync their own
states, ``compute()`` returns a dict of scalar tensors (``self.log_dict`` ready), the reliability
data come through ``reliability()`` and ``plot()`` draws the reliability diagram.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric, MetricCollection
from torchmetrics.classification import (
    BinaryAccuracy,
    BinaryAUROC,
    BinaryAveragePrecision,
    BinaryCalibrationError,
    BinaryF1Score,
)
from torchmetrics.wrappers.abstract import WrapperMetric

from covis_lightning.metrics import functional as F
from covis_lightning.metrics._sync import ListStateSync
from covis_lightning.metrics.functional import check_inputs
from covis_lightning.metrics.graph_iou import DEFAULT_THRESHOLDS

DEFAULT_CALIBRATION_BINS = 15


class _CalibrationError(ListStateSync, BinaryCalibrationError):
    _list_state_dtypes = {"confidences": torch.float32, "accuracies": torch.long}


class _AUROC(ListStateSync, BinaryAUROC):
    _list_state_dtypes = {"preds": torch.float32, "target": torch.long}


class _AveragePrecision(ListStateSync, BinaryAveragePrecision):
    _list_state_dtypes = {"preds": torch.float32, "target": torch.long}


class BrierScore(Metric):
    """Mean squared error between probability and {0, 1} label. update(probs [P], labels [P]).

    Example:

        >>> import torch
        >>> from covis_lightning.metrics import BrierScore
        >>> metric = BrierScore()
        >>> metric.update(torch.tensor([0.9, 0.6]), torch.tensor([1.0, 0.0]))
        >>> metric.update(torch.tensor([0.2, 0.4]), torch.tensor([0.0, 1.0]))
        >>> metric.compute()
        tensor(0.1925, dtype=torch.float64)
    """

    full_state_update = False
    higher_is_better = False
    is_differentiable = False
    sum_sq: Tensor
    count: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("sum_sq", default=torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, probs: Tensor, labels: Tensor) -> None:
        self.sum_sq += ((probs.double() - labels.double()) ** 2).sum()
        self.count += probs.numel()

    def compute(self) -> Tensor:
        return self.sum_sq / self.count  # float64: 0 / 0 = nan before any pair (no GPU sync on count)


class ReliabilityDiagram(Metric):
    """Per-bin mean confidence, accuracy (positive rate) and count on uniform bins over [0, 1].

    A curve metric (like torchmetrics' ROC): compute() -> {"edges" [B+1], "confidence" [B],
    "accuracy" [B], "count" [B]} (nan in empty bins); plot() draws the diagram.
    Bin b holds ``edges[b] <= p < edges[b+1]``; p == 1 falls in the last bin (torchmetrics'
    calibration error gives p == 1 an extra bin of its own — identical whenever no p == 1).

    Example:

        >>> import torch
        >>> from covis_lightning.metrics import ReliabilityDiagram
        >>> metric = ReliabilityDiagram(n_bins=2)
        >>> metric.update(torch.tensor([0.1, 0.3, 0.8, 0.9]), torch.tensor([0.0, 1.0, 1.0, 1.0]))
        >>> metric.compute()["accuracy"]
        tensor([0.5000, 1.0000], dtype=torch.float64)
        >>> fig, ax = metric.plot()
        >>> ax.get_title()
        'reliability diagram'
    """

    full_state_update = False
    is_differentiable = False
    count: Tensor
    sum_conf: Tensor
    sum_pos: Tensor

    def __init__(self, n_bins: int = DEFAULT_CALIBRATION_BINS, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if n_bins < 1:
            raise ValueError(f"n_bins must be >= 1, got {n_bins}")
        self.n_bins = n_bins
        self.add_state("count", default=torch.zeros(n_bins, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("sum_conf", default=torch.zeros(n_bins, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("sum_pos", default=torch.zeros(n_bins, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, probs: Tensor, labels: Tensor) -> None:
        bins = F.reliability_bins(probs, self.n_bins)
        self.count += torch.bincount(bins, minlength=self.n_bins)
        self.sum_conf.index_add_(0, bins, probs.double())
        self.sum_pos.index_add_(0, bins, (labels > 0.5).double())

    def compute(self) -> dict[str, Tensor]:
        count = self.count.double()
        return {
            "edges": torch.linspace(0, 1, self.n_bins + 1, dtype=torch.float64, device=count.device),
            "confidence": self.sum_conf / count,
            "accuracy": self.sum_pos / count,
            "count": self.count.clone(),
        }

    def plot(self, val: dict[str, Tensor] | None = None, ax: Any = None) -> tuple[Any, Any]:
        """The reliability diagram of ``val`` (default: compute()); returns (fig, ax)."""
        from covis_lightning.metrics.plotting import plot_reliability

        return plot_reliability(val if val is not None else self.compute(), ax=ax)


class ThresholdStats(Metric):
    """Pooled confusion counts on a threshold grid (exact, bounded): accuracy / F1 at any grid tau.

    A curve metric: compute() -> {"thresholds" [T], "accuracy" [T], "f1" [T], "precision" [T],
    "recall" [T]} with ``p >= tau`` predicted positive; ``at(tau)`` -> accuracy and F1 at a grid point.

    Example:

        >>> import torch
        >>> from covis_lightning.metrics import ThresholdStats
        >>> metric = ThresholdStats(thresholds=[0.0, 0.5, 1.0])
        >>> metric.update(torch.tensor([0.9, 0.6, 0.2, 0.4]), torch.tensor([1.0, 0.0, 0.0, 1.0]))
        >>> metric.compute()["f1"]
        tensor([0.6667, 0.5000, 0.0000], dtype=torch.float64)
        >>> metric.at(0.5)["accuracy"]
        tensor(0.5000, dtype=torch.float64)
    """

    full_state_update = False
    is_differentiable = False
    thresholds: Tensor
    all_hist: Tensor
    pos_hist: Tensor

    def __init__(self, thresholds: int | Sequence[float] = DEFAULT_THRESHOLDS, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.register_buffer("thresholds", F.make_thresholds(thresholds), persistent=False)
        size = self.thresholds.numel() + 1
        self.add_state("all_hist", default=torch.zeros(size, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("pos_hist", default=torch.zeros(size, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, probs: Tensor, labels: Tensor) -> None:
        all_hist, pos_hist = F.threshold_histograms(probs, labels > 0.5, self.thresholds)
        self.all_hist += all_hist
        self.pos_hist += pos_hist

    def compute(self) -> dict[str, Tensor]:
        pred_pos, true_pos, n_pos = (x.double() for x in F.counts_from_histograms(self.all_hist, self.pos_hist))
        total = self.all_hist.sum().double()
        true_neg = (total - n_pos) - (pred_pos - true_pos)
        # float64 division: a ratio with nothing to count (no pair, no positive, none predicted) is
        # 0 / 0 = nan, as its numerator is a subset of its denominator; no guard (or GPU sync) needed
        return {
            "thresholds": self.thresholds.clone(),
            "accuracy": (true_pos + true_neg) / total,
            "f1": 2 * true_pos / (n_pos + pred_pos),
            "precision": true_pos / pred_pos,
            "recall": (true_pos / n_pos).expand_as(pred_pos),
        }

    def at(self, tau: float | Tensor) -> dict[str, Tensor]:
        """Accuracy and F1 at the grid point nearest to ``tau`` (tau* always lies on the grid)."""
        stats = self.compute()
        index = int(torch.argmin((self.thresholds - float(tau)).abs()))
        return {"accuracy": stats["accuracy"][index], "f1": stats["f1"][index]}


class CalibrationMetrics(WrapperMetric):
    """ECE, MCE, Brier, accuracy / F1 at tau, ROC-AUC, PR-AUC; reliability data and accuracy / F1 at any grid tau.

    Pairs with non-finite labels are ignored. ROC-AUC / PR-AUC / ECE / MCE reuse torchmetrics
    (exact; they keep the scores: 8 bytes per pair, ~1.7 MB for 210k HM3D pairs).
    Note: torchmetrics' accuracy / F1 binarise with ``p > tau``; ``at_threshold`` uses
    ``p >= tau`` like the IoU grid. They differ only for scores exactly equal to tau.

    update(probs [P], labels [P]); forward(probs, labels) -> this batch's scalars (and
    accumulates); compute() -> {"ece", "mce", "brier", "accuracy", "f1", "roc_auc", "pr_auc"}
    (scalar tensors); reliability() -> the diagram's per-bin data; at_threshold(tau) ->
    {"accuracy", "f1"} at the grid point nearest tau; plot() -> the reliability diagram.
    Each child syncs its own states under DDP (a torchmetrics wrapper metric).

    Example:

        >>> import torch
        >>> from covis_lightning.metrics import CalibrationMetrics
        >>> metric = CalibrationMetrics(n_bins=10)
        >>> probs, labels = torch.tensor([0.9, 0.8, 0.3, 0.1]), torch.tensor([1.0, 1.0, 0.0, float("nan")])
        >>> {key: round(float(value), 4) for key, value in metric(probs, labels).items()}
        {'accuracy': 1.0, 'brier': 0.0467, 'ece': 0.2, 'f1': 1.0, 'mce': 0.3, 'pr_auc': 1.0, 'roc_auc': 1.0}
        >>> int(metric.reliability()["count"].sum())
        3
        >>> fig, ax = metric.plot()
    """

    full_state_update = False
    is_differentiable = False

    def __init__(
        self,
        n_bins: int = DEFAULT_CALIBRATION_BINS,
        tau: float = 0.5,
        thresholds: int | Sequence[float] = DEFAULT_THRESHOLDS,
        **kwargs: Any,
    ) -> None:
        super().__init__()
        self.tau = float(tau)
        self.scores = MetricCollection(
            {
                "ece": _CalibrationError(n_bins=n_bins, norm="l1", **kwargs),
                "mce": _CalibrationError(n_bins=n_bins, norm="max", **kwargs),
                "brier": BrierScore(**kwargs),
                "accuracy": BinaryAccuracy(threshold=self.tau, **kwargs),
                "f1": BinaryF1Score(threshold=self.tau, **kwargs),
                "roc_auc": _AUROC(**kwargs),
                "pr_auc": _AveragePrecision(**kwargs),
            },
            compute_groups=False,  # each keeps its own states, as before (exactness of the DDP sync)
        )
        self.reliability_bins = ReliabilityDiagram(n_bins=n_bins, **kwargs)
        self.threshold_stats = ThresholdStats(thresholds, **kwargs)

    @staticmethod
    def _labelled(probs: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
        check_inputs(probs, labels)
        keep = torch.isfinite(labels)
        return probs[keep].float(), (labels[keep] > 0.5).long()

    def update(self, probs: Tensor, labels: Tensor) -> None:
        probs, targets = self._labelled(probs, labels)
        if probs.numel() == 0:
            return
        self.scores.update(probs, targets)
        self.reliability_bins.update(probs, targets)
        self.threshold_stats.update(probs, targets)

    def forward(self, probs: Tensor, labels: Tensor) -> dict[str, Tensor]:
        """Accumulate the batch and return its own scalars (torchmetrics' forward contract)."""
        probs, targets = self._labelled(probs, labels)
        if probs.numel() == 0:
            return {}
        self.reliability_bins.update(probs, targets)
        self.threshold_stats.update(probs, targets)
        return self.scores(probs, targets)

    def compute(self) -> dict[str, Tensor]:
        return self.scores.compute()

    def reliability(self) -> dict[str, Tensor]:
        """Per-bin reliability data (``ReliabilityDiagram.compute()``), synced across ranks."""
        return self.reliability_bins.compute()

    def at_threshold(self, tau: float | Tensor) -> dict[str, Tensor]:
        """Accuracy and F1 with ``p >= tau`` at the grid point nearest ``tau``, synced across ranks."""
        return self.threshold_stats.at(tau)

    def plot(self, val: dict[str, Tensor] | None = None, ax: Any = None) -> tuple[Any, Any]:
        """The reliability diagram (``val`` defaults to reliability()); returns (fig, ax)."""
        return self.reliability_bins.plot(val, ax=ax)

    def reset(self) -> None:
        self.scores.reset()
        self.reliability_bins.reset()
        self.threshold_stats.reset()
        super().reset()
