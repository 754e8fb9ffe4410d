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
from covis_lightning.metrics._sync import synced
from covis_lightning.metrics.functional import check_inputs, histogram_curve, summarise_histograms
from covis_lightning.metrics.graph_iou import DEFAULT_THRESHOLDS, Protocol

BIN_NAMES = ("easy", "medium", "hard")
EDGE_BOUNDS = (0.1, 0.5)  # hard < 0.1 <= medium < 0.5 <= easy
GRAPH_BOUNDS = (0.04, 0.10)  # hard < 0.04 <= medium < 0.10 <= easy


def difficulty_bin(values: Tensor, bounds: tuple[float, float]) -> Tensor:
    """Bin index per value: 0 easy (>= hi), 1 medium (lo <= v < hi), 2 hard (< lo); -1 for nan."""
    low, high = bounds
    out = torch.full_like(values, -1, dtype=torch.long)
    out[values >= high] = 0
    out[(values >= low) & (values < high)] = 1
    out[values < low] = 2
    return out


class DifficultyIoU(RowStateMixin, Metric):
    """IoU* and AUC per edge-level and graph-level difficulty bin.

    update(probs [P], labels [P], graph [P] long, overlap [P] float (nan = unknown)).
    compute() -> dict of scalar tensors, for b in easy/medium/hard:
      "edge_{b}_iou_star", "edge_{b}_tau_star", "edge_{b}_auc", "edge_{b}_num_pairs",
      "graph_{b}_iou_star", "graph_{b}_tau_star", "graph_{b}_auc", "graph_{b}_num_graphs", "graph_{b}_num_pairs",
    plus "edge_unknown_overlap" (pairs) and "graph_unknown_overlap" (graphs).
    Empty bins give nan scores and zero counts. curves() -> {"thresholds" [T], "edge_{b}" [T], "graph_{b}" [T]}.

    Example (two graphs: graph 0 has only easy pairs, graph 1 only hard ones):

        >>> import torch
        >>> from covis_lightning.metrics import DifficultyIoU
        >>> metric = DifficultyIoU(thresholds=[0.0, 0.5, 1.0])
        >>> metric.update(
        ...     probs=torch.tensor([0.9, 0.3, 0.7, 0.2]),
        ...     labels=torch.tensor([1.0, 1.0, 0.0, 0.0]),
        ...     graph=torch.tensor([0, 0, 1, 1]),
        ...     overlap=torch.tensor([0.8, 0.6, 0.05, 0.0]),
        ... )
        >>> out = metric.compute()
        >>> float(out["edge_easy_iou_star"]), int(out["edge_easy_num_pairs"]), int(out["graph_hard_num_graphs"])
        (1.0, 2, 1)
        >>> metric.curves()["edge_easy"]
        tensor([1.0000, 0.5000, 0.0000], dtype=torch.float64)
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
        overlap_sum = overlap.new_zeros(ids.numel())  # float64, on the inputs' device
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

    def _bin_histograms(self) -> dict[str, tuple[Tensor, Tensor]]:
        """{"edge_easy": (all_hist, pos_hist) [G, T+1], ...} for every bin, from the current state."""
        size = self.thresholds.numel() + 1
        out: dict[str, tuple[Tensor, Tensor]] = {}
        edge = self._rows("edge_rows")
        edge_bin = edge[:, 0] % 3
        for index, name in enumerate(BIN_NAMES):
            rows = edge[edge_bin == index]
            out[f"edge_{name}"] = (rows[:, 1 : 1 + size], rows[:, 1 + size :])
        graph = self._rows("graph_rows")
        for index, name in enumerate(BIN_NAMES):
            rows = graph[self._graph_bins(graph) == index]
            all_hist, pos_hist = rows[:, 3 : 3 + size].long(), rows[:, 3 + size :].long()
            if self.graph_protocol == "pooled":
                all_hist, pos_hist = all_hist.sum(0, keepdim=True), pos_hist.sum(0, keepdim=True)
            out[f"graph_{name}"] = (all_hist, pos_hist)
        return out

    def _graph_bins(self, graph_rows: Tensor) -> Tensor:
        mean_overlap = graph_rows[:, 1] / graph_rows[:, 2]  # nan where no pair of the graph has known overlap
        return difficulty_bin(mean_overlap, self.graph_bounds)

    def compute(self) -> dict[str, Tensor]:
        graph = self._rows("graph_rows")
        out: dict[str, Tensor] = {
            "edge_unknown_overlap": self.edge_unknown.clone(),
            "graph_unknown_overlap": (self._graph_bins(graph) < 0).sum(),
        }
        for prefix, (all_hist, pos_hist) in self._bin_histograms().items():
            summary = summarise_histograms(all_hist, pos_hist, self.thresholds, self.eps)
            for key in ("iou_star", "tau_star", "auc", "num_pairs"):
                out[f"{prefix}_{key}"] = summary[key]
            if prefix.startswith("graph_"):
                out[f"{prefix}_num_graphs"] = torch.tensor(
                    int((self._graph_bins(graph) == BIN_NAMES.index(prefix[len("graph_") :])).sum())
                )
        return out

    def curves(self) -> dict[str, Tensor]:
        """Each bin's IoU curve [T] (nan for an empty bin) and "thresholds" [T], synced across ranks."""

        def build() -> dict[str, Tensor]:
            out = {"thresholds": self.thresholds.clone()}
            for prefix, (all_hist, pos_hist) in self._bin_histograms().items():
                out[prefix] = histogram_curve(all_hist, pos_hist, self.eps)
            return out

        return synced(self, build)
