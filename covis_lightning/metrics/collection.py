"""Everything the LightningModule logs for a stage, behind one metric with prefixed keys.

Usage in a LightningModule::

    self.val_metrics = build_eval_metrics("val")            # a torchmetrics Metric: moves with the model
    # validation_step:
    self.val_metrics.update(probs, labels, graph, overlap)   # [P] each; overlap optional
    # on_validation_epoch_end:
    self.log_dict(self.val_metrics.compute())                # scalar tensors only, already DDP-synced
    self.val_metrics.reset()

compute() returns scalar tensors keyed ``{prefix}/{name}``; see ``scalar_keys`` and docs/metrics.md.
``compute_full()`` also returns the curves and reliability data (for analysis / plots).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor
from torchmetrics.wrappers.abstract import WrapperMetric

from covis_lightning.metrics.calibration import DEFAULT_CALIBRATION_BINS, CalibrationMetrics
from covis_lightning.metrics.difficulty import BIN_NAMES, DifficultyIoU
from covis_lightning.metrics.graph_iou import DEFAULT_THRESHOLDS, GraphIoU

# per protocol (key_per_graph, key_pooled). iou_floor = the positive rate = IoU at tau = 0: every
# scorer reaches it by predicting every pair positive, so an IoU* at the floor means no skill.
GRAPH_KEYS = ("iou_star", "tau_star", "auc", "iou_floor")
# The one definition of what selects a checkpoint (paper: best validation AUC; per-graph protocol):
# ModelCheckpoint, EarlyStopping and the LR plateau of every head read it (max is better).
MONITORED_METRIC = "auc_per_graph"
MONITOR = f"val/{MONITORED_METRIC}"
GRAPH_AVG_KEY = "iou_star_avg_of_graphs"
CALIBRATION_KEYS = (
    "ece",
    "mce",
    "brier",
    "accuracy",
    "f1",
    "accuracy_at_tau_star",
    "f1_at_tau_star",
    "roc_auc",
    "pr_auc",
)
DIFFICULTY_KEYS = tuple(
    f"{level}_{name}_{key}" for level in ("edge", "graph") for name in BIN_NAMES for key in ("iou_star", "auc")
)


class EvalMetrics(WrapperMetric):
    """Graph IoU (per_graph and pooled), calibration and (optionally) difficulty bins for one stage.

    A torchmetrics wrapper metric: each child (``per_graph``, ``pooled``: :class:`GraphIoU`;
    ``calibration``: :class:`CalibrationMetrics`; ``difficulty``: :class:`DifficultyIoU`) keeps
    and syncs its own states. update(probs, labels, graph, overlap=None); forward(...) ->
    this batch's scalars (and accumulates); compute() -> ``{prefix}/{key}`` scalar tensors.

    accuracy_at_tau_star / f1_at_tau_star use the per_graph protocol's tau* (the paper's headline
    protocol). Difficulty keys are emitted only for bins that received pairs (or graphs), so a run
    without overlap logs no difficulty keys rather than nans.

    Example (the docs/metrics.md worked example):

        >>> import torch
        >>> from covis_lightning.metrics import build_eval_metrics
        >>> metrics = build_eval_metrics("val", thresholds=[0.0, 0.5, 1.0])
        >>> metrics.update(torch.tensor([0.9, 0.6, 0.2, 0.4, 0.3, 0.1]), torch.tensor([1.0, 0, 0, 1, 1, 0]),
        ...                torch.tensor([0, 0, 0, 1, 1, 1]))
        >>> out = metrics.compute()
        >>> out["val/iou_star_per_graph"], out["val/auc_per_graph"]
        (tensor(0.5000, dtype=torch.float64), tensor(0.2500, dtype=torch.float64))
        >>> out["val/iou_floor_per_graph"], out["val/iou_floor_pooled"]  # the positive rate: (1/3 + 2/3) / 2, 3/6
        (tensor(0.5000, dtype=torch.float64), tensor(0.5000, dtype=torch.float64))
    """

    full_state_update = False
    is_differentiable = False

    def __init__(
        self,
        prefix: str,
        thresholds: int | Sequence[float] = DEFAULT_THRESHOLDS,
        eps: float = 0.0,
        n_bins: int = DEFAULT_CALIBRATION_BINS,
        tau: float = 0.5,
        difficulty: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__()
        self.prefix = prefix.rstrip("/")
        self._options: dict[str, Any] = dict(
            thresholds=thresholds, eps=eps, n_bins=n_bins, tau=tau, difficulty=difficulty, **kwargs
        )
        self.per_graph = GraphIoU(protocol="per_graph", thresholds=thresholds, eps=eps, **kwargs)
        self.pooled = GraphIoU(protocol="pooled", thresholds=thresholds, eps=eps, **kwargs)
        self.calibration = CalibrationMetrics(n_bins=n_bins, tau=tau, thresholds=thresholds, **kwargs)
        self.difficulty = DifficultyIoU(thresholds=thresholds, eps=eps, **kwargs) if difficulty else None

    def key(self, name: str) -> str:
        return f"{self.prefix}/{name}" if self.prefix else name

    def update(self, probs: Tensor, labels: Tensor, graph: Tensor, overlap: Tensor | None = None) -> None:
        """probs, labels [P] float, graph [P] long, overlap [P] float (nan unknown) or None."""
        probs, labels = probs.detach().float(), labels.detach().float()
        self.per_graph.update(probs, labels, graph)
        self.pooled.update(probs, labels)  # one pool of all pairs; per_graph checked the graph ids
        self.calibration.update(probs, labels)
        if self.difficulty is not None:
            if overlap is None:
                overlap = torch.full_like(probs, float("nan"))
            self.difficulty.update(probs, labels, graph, overlap.detach().float())

    def forward(self, probs: Tensor, labels: Tensor, graph: Tensor, overlap: Tensor | None = None) -> dict[str, Tensor]:
        """Accumulate the batch and return the batch's own scalars (not synced, like torchmetrics' forward)."""
        self.update(probs, labels, graph, overlap)
        batch = EvalMetrics(self.prefix, **{**self._options, "sync_on_compute": False}).to(probs.device)
        batch.update(probs, labels, graph, overlap)
        return batch.compute()

    def compute_full(self) -> dict[str, dict]:
        """Unprefixed nested results: {"per_graph", "pooled": summary() plus "curve" / "thresholds",
        "calibration": compute() plus "reliability" and the *_at_tau_star values, "difficulty"}."""
        full: dict[str, dict] = {}
        for protocol in ("per_graph", "pooled"):
            metric = getattr(self, protocol)
            thresholds, curve = metric.curve()
            full[protocol] = {**metric.summary(), "thresholds": thresholds, "curve": curve}
        calibration: dict[str, Any] = dict(self.calibration.compute())
        calibration["reliability"] = self.calibration.reliability()
        tau_star = full["per_graph"]["tau_star"]
        if torch.isfinite(tau_star):
            at_star = self.calibration.at_threshold(tau_star)
            calibration["accuracy_at_tau_star"] = at_star["accuracy"]
            calibration["f1_at_tau_star"] = at_star["f1"]
        full["calibration"] = calibration
        full["difficulty"] = self.difficulty.compute() if self.difficulty is not None else {}
        return full

    def compute(self) -> dict[str, Tensor]:
        """Scalar tensors keyed ``{prefix}/...`` ready for ``LightningModule.log_dict``."""
        full = self.compute_full()
        out: dict[str, Tensor] = {}
        for protocol in ("per_graph", "pooled"):
            for key in GRAPH_KEYS:
                out[self.key(f"{key}_{protocol}")] = full[protocol][key]
        # the other reading of IoU*: each graph's own best IoU, averaged (docs/metrics.md)
        out[self.key(GRAPH_AVG_KEY)] = full["per_graph"]["iou_star_avg_of_graphs"]
        for key in CALIBRATION_KEYS:
            if key in full["calibration"]:
                out[self.key(key)] = full["calibration"][key]
        for key in DIFFICULTY_KEYS:
            level, name = key.split("_")[:2]
            count_key = f"{level}_{name}_num_pairs"
            if full["difficulty"] and int(full["difficulty"][count_key]) > 0:
                out[self.key(key)] = full["difficulty"][key]
        return out

    def reset(self) -> None:
        self.per_graph.reset()
        self.pooled.reset()
        self.calibration.reset()
        if self.difficulty is not None:
            self.difficulty.reset()
        super().reset()


def build_eval_metrics(prefix: str, **kwargs) -> EvalMetrics:
    """The metric object a LightningModule keeps per stage (prefix "val", "test", ...)."""
    return EvalMetrics(prefix, **kwargs)


def scalar_keys(prefix: str, difficulty: bool = True) -> list[str]:
    """Every key ``EvalMetrics.compute`` can emit (difficulty keys only for non-empty bins)."""
    names = [f"{key}_{protocol}" for protocol in ("per_graph", "pooled") for key in GRAPH_KEYS]
    names.append(GRAPH_AVG_KEY)
    names += list(CALIBRATION_KEYS)
    if difficulty:
        names += list(DIFFICULTY_KEYS)
    prefix = prefix.rstrip("/")
    return [f"{prefix}/{name}" if prefix else name for name in names]
