"""Graph IoU* / AUC broken down by difficulty (the paper's Table 3 and its AUC counterpart).

Edge level: each labelled pair is binned by its overlap ratio o (fraction in [0, 1]):
easy o >= 0.5, medium 0.1 <= o < 0.5, hard o < 0.1. The IoU of a bin is the graph IoU
restricted to the bin's pairs: E_b = positive pairs in the bin, E_hat_b(tau) = pairs in the bin
with p >= tau, IoU_b(tau) = |E_b & E_hat_b| / |E_b | E_hat_b|. By default the bin's pairs are
pooled over the split (edge_protocol="pooled"), because per graph a bin often holds a few pairs
that are all negative, where the empty-union rule (IoU = 0) would punish correct rejections.

Graph level: each graph is binned by its mean overlap over its labelled pairs with known
overlap: easy m >= 0.10, medium 0.04 <= m < 0.10, hard m < 0.04; the graph's full IoU curve
enters its bin (graph_protocol="per_graph": unweighted mean over the bin's graphs).

IoU* and tau* are taken on each bin's own curve. Pairs with unknown (nan) overlap are left out
of edge bins and counted ("edge_unknown_overlap"); graphs without any known overlap are left
out of graph bins and counted ("graph_unknown_overlap"). See docs/metrics.md.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torchmetrics import Metric

from covis_lightning.metrics import functional as F
from covis_lightning.metrics._rows import RowStateMixin
from covis_lightning.metrics.graph_iou import DEFAULT_THRESHOLDS, Protocol, check_inputs, summarise_histograms

BIN_NAMES = ("easy", "medium", "hard")
EDGE_BOUNDS = (0.1, 0.5)  # hard < 0.1 <= medium < 0.5 <= easy
GRAPH_BOUNDS = (0.04, 0.10)  # hard < 0.04 <= medium < 0.10 <= easy


def difficulty_bin(values: Tensor, bounds: tuple[float, float]) -> Tensor:
    """Bin index per value: 0 easy (>= hi), 1 medium (lo <= v < hi), 2 hard (< lo); -1 for nan."""
    low, high = bounds
    out = torch.full(values.shape, -1, dtype=torch.long, device=values.device)
    out[values >= high] = 0
    out[(values >= low) & (values < high)] = 1
    out[values < low] = 2
    return out


class DifficultyIoU(RowStateMixin, Metric):
    """IoU* and AUC per edge-level and graph-level difficulty bin.

    update(probs [P], labels [P], graph [P] long, overlap [P] float (nan = unknown)).
    compute() -> dict with, for b in easy/medium/hard:
      "edge_{b}_iou_star", "edge_{b}_tau_star", "edge_{b}_auc", "edge_{b}_num_pairs", "edge_{b}_curve",
      "graph_{b}_iou_star", "graph_{b}_tau_star", "graph_{b}_auc", "graph_{b}_num_graphs", "graph_{b}_curve",
    plus "edge_unknown_overlap" (pairs) and "graph_unknown_overlap" (graphs); "thresholds" [T].
    Empty bins give nan scores and zero counts.
    """

    full_state_update = False
    thresholds: Tensor
    edge_unknown: Tensor

    def __init__(
        self,
        thresholds: int | Sequence[float] = DEFAULT_THRESHOLDS,
        eps: float = 0.0,
        edge_bounds: tuple[float, float] = EDGE_BOUNDS,
        graph_bounds: tuple[float, float] = GRAPH_BOUNDS,
        edge_protocol: Protocol = "pooled",
        graph_protocol: Protocol = "per_graph",
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        for name, value in {"edge_protocol": edge_protocol, "graph_protocol": graph_protocol}.items():
            if value not in ("per_graph", "pooled"):
                raise ValueError(f"{name} must be 'per_graph' or 'pooled', got {value!r}")
        for name, (low, high) in {"edge_bounds": edge_bounds, "graph_bounds": graph_bounds}.items():
            if not low < high:
                raise ValueError(f"{name} must be (low, high) with low < high, got {(low, high)}")
        self.eps = float(eps)
        self.edge_bounds = (float(edge_bounds[0]), float(edge_bounds[1]))
        self.graph_bounds = (float(graph_bounds[0]), float(graph_bounds[1]))
        self.edge_protocol, self.graph_protocol = edge_protocol, graph_protocol
        self.register_buffer("thresholds", F.make_thresholds(thresholds), persistent=False)
        size = self.thresholds.numel() + 1
        # edge rows: [key, all_hist, pos_hist]; key = graph * 3 + bin (per_graph) or bin (pooled)
        self._add_row_state("edge_rows", 1 + 2 * size, torch.long)
        # graph rows (float64 keeps counts exact to 2**53): [graph, overlap sum, overlap count, all, pos]
        self._add_row_state("graph_rows", 3 + 2 * size, torch.float64)
        self.add_state("edge_unknown", default=torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, probs: Tensor, labels: Tensor, graph: Tensor, overlap: Tensor) -> None:
        check_inputs(probs, labels, graph=graph, overlap=overlap)
        keep = torch.isfinite(labels)
        probs, positive, graph, overlap = probs[keep], labels[keep] > 0.5, graph[keep].long(), overlap[keep].double()
        known = torch.isfinite(overlap)
        self.edge_unknown += (~known).sum()

        bins = difficulty_bin(overlap[known], self.edge_bounds)
        key = graph[known] * 3 + bins if self.edge_protocol == "per_graph" else bins
        ids, all_hist, pos_hist = F.grouped_threshold_histograms(probs[known], positive[known], key, self.thresholds)
        self._append_rows("edge_rows", torch.cat([ids.unsqueeze(1), all_hist, pos_hist], dim=1))

        ids, inverse = torch.unique(graph, return_inverse=True)
        overlap_sum = torch.zeros(ids.numel(), dtype=torch.float64, device=probs.device)
        overlap_sum.index_add_(0, inverse[known], overlap[known])
        overlap_count = torch.bincount(inverse[known], minlength=ids.numel()).double()
        _, all_hist, pos_hist = F.grouped_threshold_histograms(probs, positive, graph, self.thresholds)
        rows = torch.cat(
            [
                ids.unsqueeze(1).double(),
                overlap_sum.unsqueeze(1),
                overlap_count.unsqueeze(1),
                all_hist.double(),
                pos_hist.double(),
            ],
            dim=1,
        )
        self._append_rows("graph_rows", rows)

    def compute(self) -> dict[str, Tensor]:
        size = self.thresholds.numel() + 1
        out: dict[str, Tensor] = {
            "thresholds": self.thresholds.clone(),
            "edge_unknown_overlap": self.edge_unknown.clone(),
        }

        edge = self._rows("edge_rows")
        edge_bin = edge[:, 0] % 3
        for index, name in enumerate(BIN_NAMES):
            rows = edge[edge_bin == index]
            summary = summarise_histograms(rows[:, 1 : 1 + size], rows[:, 1 + size :], self.thresholds, self.eps)
            self._emit(out, f"edge_{name}", summary, count_key="num_pairs")

        graph = self._rows("graph_rows")
        mean_overlap = graph[:, 1] / graph[:, 2]  # nan where no pair of the graph has known overlap
        graph_bin = difficulty_bin(mean_overlap, self.graph_bounds)
        out["graph_unknown_overlap"] = (graph_bin < 0).sum()
        for index, name in enumerate(BIN_NAMES):
            rows = graph[graph_bin == index]
            all_hist, pos_hist = rows[:, 3 : 3 + size].long(), rows[:, 3 + size :].long()
            if self.graph_protocol == "pooled":
                all_hist, pos_hist = all_hist.sum(0, keepdim=True), pos_hist.sum(0, keepdim=True)
            summary = summarise_histograms(all_hist, pos_hist, self.thresholds, self.eps)
            summary["num_graphs"] = torch.tensor(rows.shape[0])
            self._emit(out, f"graph_{name}", summary, count_key="num_graphs")
        return out

    @staticmethod
    def _emit(out: dict[str, Tensor], prefix: str, summary: dict[str, Tensor], count_key: str) -> None:
        for key in ("iou_star", "tau_star", "auc", "curve"):
            out[f"{prefix}_{key}"] = summary[key]
        out[f"{prefix}_{count_key}"] = summary[count_key]
        if count_key == "num_graphs":
            out[f"{prefix}_num_pairs"] = summary["num_pairs"]
