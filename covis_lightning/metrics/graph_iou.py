"""Graph IoU over a threshold grid: IoU(tau) curve, IoU*, tau* and AUC, per graph or pooled.

State choice: fixed-size threshold histograms (``T + 1`` int64 counts per graph; one vector for
the pooled protocol) rather than concatenated scores. Counting ``p >= tau`` through histograms
is exact on the grid, memory does not grow with the number of pairs (210k HM3D pairs cost the
same as 2k), and histograms add across batches and DDP ranks with uneven sizes. The only thing
given up is evaluation at thresholds off the grid, which no protocol here needs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import torch
from torch import Tensor
from torchmetrics import Metric

from covis_lightning.metrics import functional as F
from covis_lightning.metrics._rows import RowStateMixin

Protocol = Literal["per_graph", "pooled"]
Preset = Literal["paper", "research"]

DEFAULT_THRESHOLDS = 101  # linspace(0, 1, 101): step 0.01, contains 0.5

PRESETS: dict[str, dict] = {
    # The paper and the Co-VisiON benchmark: per graph, unweighted mean, IoU = 0 on empty union.
    "paper": {"protocol": "per_graph", "thresholds": DEFAULT_THRESHOLDS, "eps": 0.0},
    # The research code exactly: all pairs pooled, np.linspace(0, 1, 100), inter / (union + 1e-6).
    "research": {"protocol": "pooled", "thresholds": 100, "eps": 1e-6},
}


def check_inputs(probs: Tensor, labels: Tensor, **others: Tensor | None) -> None:
    """One clear error for shape / value problems in metric inputs."""
    if probs.ndim != 1:
        raise ValueError(f"probs must be 1-D [P], got shape {tuple(probs.shape)}")
    for name, value in {"labels": labels, **others}.items():
        if value is not None and tuple(value.shape) != tuple(probs.shape):
            raise ValueError(f"{name} must have the shape of probs {tuple(probs.shape)}, got {tuple(value.shape)}")
    if not torch.isfinite(probs).all():
        raise ValueError("probs contain nan or inf")


class GraphIoU(RowStateMixin, Metric):
    """IoU-threshold curve of predicted vs ground-truth co-visibility graphs.

    Args:
        protocol: "per_graph" (IoU per graph id, unweighted mean over graphs; default) or
            "pooled" (all pairs as one graph). ``None`` = the preset's protocol, else per_graph.
        thresholds: int n -> linspace(0, 1, n), or a strictly increasing sequence. Default 101.
        preset: "paper" (per_graph, 101 points, eps 0) or "research" (pooled, 100 points,
            eps 1e-6). A preset cannot be combined with a conflicting protocol/thresholds/eps.
        eps: added to the union (IoU = inter / (union + eps)); 0 where union == 0 either way.

    update(probs [P] float in [0, 1], labels [P] float {0, 1} (non-finite labels are ignored),
    graph [P] long (needed for per_graph; ignored for pooled)).

    compute() -> dict: "iou_star", "tau_star", "auc" (scalars, float64), "curve" [T],
    "thresholds" [T], "num_graphs", "num_pairs", and "iou_star_avg_of_graphs": each graph's own
    best IoU (its own threshold), averaged over graphs (the second reading of "computed per
    scenario and averaged"; equal to iou_star for pooled, docs/metrics.md).
    """

    thresholds: Tensor
    all_hist: Tensor  # pooled protocol only
    pos_hist: Tensor

    full_state_update = False
    higher_is_better = True
    is_differentiable = False

    def __init__(
        self,
        protocol: Protocol | None = None,
        thresholds: int | Sequence[float] | None = None,
        preset: Preset | None = None,
        eps: float | None = None,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        settings: dict[str, Any] = {"protocol": "per_graph", "thresholds": DEFAULT_THRESHOLDS, "eps": 0.0}
        if preset is not None:
            if preset not in PRESETS:
                raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
            settings = dict(PRESETS[preset])
            for name, value in {"protocol": protocol, "thresholds": thresholds, "eps": eps}.items():
                if value is not None and not _same_setting(value, settings[name]):
                    raise ValueError(f"preset {preset!r} fixes {name}={settings[name]!r}; got {name}={value!r}")
        else:
            settings.update(
                {k: v for k, v in {"protocol": protocol, "thresholds": thresholds, "eps": eps}.items() if v is not None}
            )
        if settings["protocol"] not in ("per_graph", "pooled"):
            raise ValueError(f"protocol must be 'per_graph' or 'pooled', got {settings['protocol']!r}")
        self.protocol: str = settings["protocol"]
        self.preset = preset
        self.eps = float(settings["eps"])
        self.register_buffer("thresholds", F.make_thresholds(settings["thresholds"]), persistent=False)
        size = self.thresholds.numel() + 1
        if self.protocol == "pooled":
            self.add_state("all_hist", default=torch.zeros(size, dtype=torch.long), dist_reduce_fx="sum")
            self.add_state("pos_hist", default=torch.zeros(size, dtype=torch.long), dist_reduce_fx="sum")
        else:
            # row = [graph id, all_hist (T+1), pos_hist (T+1)]
            self._add_row_state("graph_rows", 1 + 2 * size, torch.long)

    def update(self, probs: Tensor, labels: Tensor, graph: Tensor | None = None) -> None:
        check_inputs(probs, labels, graph=graph)
        keep = torch.isfinite(labels)
        probs, positive = probs[keep], labels[keep] > 0.5
        if self.protocol == "pooled":
            all_hist, pos_hist = F.threshold_histograms(probs, positive, self.thresholds)
            self.all_hist += all_hist
            self.pos_hist += pos_hist
            return
        if graph is None:
            raise ValueError("GraphIoU(protocol='per_graph').update needs graph ids [P]")
        ids, all_hist, pos_hist = F.grouped_threshold_histograms(probs, positive, graph[keep].long(), self.thresholds)
        self._append_rows("graph_rows", torch.cat([ids.unsqueeze(1), all_hist, pos_hist], dim=1))

    def histograms(self) -> tuple[Tensor, Tensor]:
        """(all_hist, pos_hist) as [G, T+1] (G = 1 for pooled) from the current (synced) state."""
        if self.protocol == "pooled":
            return self.all_hist.unsqueeze(0), self.pos_hist.unsqueeze(0)
        rows = self._rows("graph_rows")
        size = self.thresholds.numel() + 1
        return rows[:, 1 : 1 + size], rows[:, 1 + size :]

    def compute(self) -> dict[str, Tensor]:
        all_hist, pos_hist = self.histograms()
        return summarise_histograms(all_hist, pos_hist, self.thresholds, self.eps)


def summarise_histograms(all_hist: Tensor, pos_hist: Tensor, thresholds: Tensor, eps: float) -> dict[str, Tensor]:
    """Mean IoU curve over rows of histograms [G, T+1] and its IoU*, tau*, AUC (nan if G == 0 or no pairs)."""
    num_pairs = all_hist.sum()
    if all_hist.shape[0] == 0 or num_pairs == 0:
        nan = torch.tensor(float("nan"), dtype=torch.float64, device=thresholds.device)
        return {
            "iou_star": nan,
            "iou_star_avg_of_graphs": nan.clone(),
            "tau_star": nan.clone(),
            "auc": nan.clone(),
            "curve": torch.full_like(thresholds, float("nan")),
            "thresholds": thresholds.clone(),
            "num_graphs": torch.tensor(0),
            "num_pairs": torch.tensor(0),
        }
    curves = F.iou_from_counts(*F.counts_from_histograms(all_hist, pos_hist), eps=eps)  # [G, T]
    curve = curves.mean(0)
    best, tau = F.iou_star(curve, thresholds)
    return {
        "iou_star": best,
        # max then mean (each graph at its own tau*) >= mean then max (one tau* for the split)
        "iou_star_avg_of_graphs": curves.max(dim=1).values.mean(),
        "tau_star": tau,
        "auc": F.trapezoid_auc(curve, thresholds),
        "curve": curve,
        "thresholds": thresholds.clone(),
        "num_graphs": torch.tensor(all_hist.shape[0]),
        "num_pairs": num_pairs.clone(),
    }


def _same_setting(value, preset_value) -> bool:
    if isinstance(value, (int, float, str)) and isinstance(preset_value, (int, float, str)):
        return value == preset_value
    return torch.equal(F.make_thresholds(value), F.make_thresholds(preset_value))
