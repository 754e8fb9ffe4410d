"""Calibration and pair-classification metrics for co-visibility probabilities.

ECE / MCE are torchmetrics' ``BinaryCalibrationError`` (norm "l1" / "max") with uniform bins
(default 15, the common choice for reliability diagrams and torchmetrics' own default). The
reliability-diagram data, Brier score and accuracy / F1 at tau* come from small additive sum
states here, so they are exact and DDP-safe without storing scores.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.classification import (
    BinaryAccuracy,
    BinaryAUROC,
    BinaryAveragePrecision,
    BinaryCalibrationError,
    BinaryF1Score,
)

from covis_lightning.metrics import functional as F
from covis_lightning.metrics._sync import ListStateSync
from covis_lightning.metrics.graph_iou import DEFAULT_THRESHOLDS, check_inputs

DEFAULT_CALIBRATION_BINS = 15


class _CalibrationError(ListStateSync, BinaryCalibrationError):
    _list_state_dtypes = {"confidences": torch.float32, "accuracies": torch.long}


class _AUROC(ListStateSync, BinaryAUROC):
    _list_state_dtypes = {"preds": torch.float32, "target": torch.long}


class _AveragePrecision(ListStateSync, BinaryAveragePrecision):
    _list_state_dtypes = {"preds": torch.float32, "target": torch.long}


class BrierScore(Metric):
    """Mean squared error between probability and {0, 1} label. update(probs [P], labels [P])."""

    full_state_update = False
    higher_is_better = False
    sum_sq: Tensor
    count: Tensor

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("sum_sq", default=torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, probs: Tensor, labels: Tensor) -> None:
        self.sum_sq += ((probs.double() - labels.double()) ** 2).sum()
        self.count += probs.numel()

    def compute(self) -> Tensor:
        if self.count == 0:
            return torch.tensor(float("nan"), dtype=torch.float64)
        return self.sum_sq / self.count


class ReliabilityDiagram(Metric):
    """Per-bin mean confidence, accuracy (positive rate) and count on uniform bins over [0, 1].

    Bin b holds ``edges[b] <= p < edges[b+1]``; p == 1 falls in the last bin (torchmetrics'
    calibration error gives p == 1 an extra bin of its own — identical whenever no p == 1).
    compute() -> {"edges" [B+1], "confidence" [B], "accuracy" [B], "count" [B]} (nan in empty bins).
    """

    full_state_update = False
    count: Tensor
    sum_conf: Tensor
    sum_pos: Tensor

    def __init__(self, n_bins: int = DEFAULT_CALIBRATION_BINS, **kwargs) -> None:
        super().__init__(**kwargs)
        if n_bins < 1:
            raise ValueError(f"n_bins must be >= 1, got {n_bins}")
        self.n_bins = n_bins
        self.add_state("count", default=torch.zeros(n_bins, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("sum_conf", default=torch.zeros(n_bins, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("sum_pos", default=torch.zeros(n_bins, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, probs: Tensor, labels: Tensor) -> None:
        # the same boundaries and bucketize rule as torchmetrics' calibration error
        edges = torch.linspace(0, 1, self.n_bins + 1, dtype=probs.dtype, device=probs.device)
        bins = (torch.bucketize(probs, edges, right=True) - 1).clamp_(0, self.n_bins - 1)
        self.count += torch.bincount(bins, minlength=self.n_bins)
        self.sum_conf.index_add_(0, bins, probs.double())
        self.sum_pos.index_add_(0, bins, (labels > 0.5).double())

    def compute(self) -> dict[str, Tensor]:
        count = self.count.double()
        return {
            "edges": torch.linspace(0, 1, self.n_bins + 1, dtype=torch.float64),
            "confidence": self.sum_conf / count,
            "accuracy": self.sum_pos / count,
            "count": self.count.clone(),
        }


class ThresholdStats(Metric):
    """Pooled confusion counts on a threshold grid (exact, bounded): accuracy / F1 at any grid tau.

    compute() -> {"thresholds" [T], "accuracy" [T], "f1" [T], "precision" [T], "recall" [T]}.
    """

    full_state_update = False
    thresholds: Tensor
    all_hist: Tensor
    pos_hist: Tensor

    def __init__(self, thresholds: int | Sequence[float] = DEFAULT_THRESHOLDS, **kwargs) -> None:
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
        nan = torch.tensor(float("nan"), dtype=torch.float64, device=total.device)
        return {
            "thresholds": self.thresholds.clone(),
            "accuracy": (true_pos + true_neg) / total if total > 0 else torch.full_like(pred_pos, float("nan")),
            "f1": torch.where(n_pos + pred_pos > 0, 2 * true_pos / (n_pos + pred_pos), nan),
            "precision": torch.where(pred_pos > 0, true_pos / pred_pos, nan),
            "recall": torch.where(n_pos > 0, true_pos / n_pos, nan).expand_as(pred_pos),
        }

    def at(self, tau: float | Tensor) -> dict[str, Tensor]:
        """Accuracy and F1 at the grid point nearest to ``tau`` (tau* always lies on the grid)."""
        stats = self.compute()
        index = int(torch.argmin((self.thresholds - float(tau)).abs()))
        return {"accuracy": stats["accuracy"][index], "f1": stats["f1"][index]}


class CalibrationMetrics(torch.nn.Module):
    """ECE, MCE, Brier, reliability data, ROC-AUC, PR-AUC, accuracy / F1 at tau and at tau*.

    Pairs with non-finite labels are ignored. ROC-AUC / PR-AUC / ECE / MCE reuse torchmetrics
    (exact; they keep the scores: 8 bytes per pair, ~1.7 MB for 210k HM3D pairs).
    Note: torchmetrics' accuracy / F1 binarise with ``p > tau``; the ``*_at_tau_star`` values use
    ``p >= tau`` like the IoU grid. They differ only for scores exactly equal to tau.

    update(probs [P], labels [P]); compute(tau_star=None) -> dict of scalars + "reliability".
    """

    def __init__(
        self,
        n_bins: int = DEFAULT_CALIBRATION_BINS,
        tau: float = 0.5,
        thresholds: int | Sequence[float] = DEFAULT_THRESHOLDS,
    ) -> None:
        super().__init__()
        self.tau = float(tau)
        self.ece = _CalibrationError(n_bins=n_bins, norm="l1")
        self.mce = _CalibrationError(n_bins=n_bins, norm="max")
        self.brier = BrierScore()
        self.reliability = ReliabilityDiagram(n_bins=n_bins)
        self.accuracy = BinaryAccuracy(threshold=self.tau)
        self.f1 = BinaryF1Score(threshold=self.tau)
        self.roc_auc = _AUROC()
        self.pr_auc = _AveragePrecision()
        self.threshold_stats = ThresholdStats(thresholds)

    def _metrics(self) -> dict[str, Metric]:
        return {name: child for name, child in self.named_children() if isinstance(child, Metric)}

    def update(self, probs: Tensor, labels: Tensor) -> None:
        check_inputs(probs, labels)
        keep = torch.isfinite(labels)
        probs, labels = probs[keep].float(), labels[keep]
        if probs.numel() == 0:
            return
        targets = (labels > 0.5).long()
        for metric in self._metrics().values():
            metric.update(probs, targets)

    def compute(self, tau_star: float | Tensor | None = None) -> dict[str, Tensor | dict]:
        out: dict[str, Tensor | dict] = {
            "ece": self.ece.compute(),
            "mce": self.mce.compute(),
            "brier": self.brier.compute(),
            "accuracy": self.accuracy.compute(),
            "f1": self.f1.compute(),
            "roc_auc": self.roc_auc.compute(),
            "pr_auc": self.pr_auc.compute(),
            "reliability": self.reliability.compute(),
        }
        if tau_star is not None and torch.isfinite(torch.as_tensor(tau_star)):
            at_star = self.threshold_stats.at(tau_star)
            out["accuracy_at_tau_star"] = at_star["accuracy"]
            out["f1_at_tau_star"] = at_star["f1"]
        return out

    def reset(self) -> None:
        for metric in self._metrics().values():
            metric.reset()
