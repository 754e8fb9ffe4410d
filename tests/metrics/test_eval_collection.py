"""build_eval_metrics: prefixed scalar keys, consistency with the single metrics."""

import pytest
import torch

from covis_lightning.metrics import GraphIoU, build_eval_metrics, scalar_keys


def synthetic(n=300, seed=0):
    gen = torch.Generator().manual_seed(seed)
    labels = (torch.rand(n, generator=gen) < 0.5).float()
    probs = (0.6 * labels + 0.4 * torch.rand(n, generator=gen)).clamp(0, 1)
    graph = torch.randint(0, 9, (n,), generator=gen)
    overlap = torch.where(labels > 0, torch.rand(n, generator=gen), torch.zeros(n))
    return probs, labels, graph, overlap


def test_keys_and_values():
    probs, labels, graph, overlap = synthetic()
    metrics = build_eval_metrics("val")
    metrics.update(probs, labels, graph, overlap)
    out = metrics.compute()
    assert set(out) <= set(scalar_keys("val"))
    for key in (
        "val/iou_star_per_graph",
        "val/auc_per_graph",
        "val/iou_star_pooled",
        "val/auc_pooled",
        "val/ece",
        "val/accuracy_at_tau_star",
    ):
        assert key in out and isinstance(out[key], torch.Tensor) and out[key].ndim == 0
    reference = GraphIoU(protocol="per_graph")
    reference.update(probs, labels, graph)
    assert out["val/auc_per_graph"] == reference.summary()["auc"]
    assert "val/edge_hard_iou_star" in out and "val/graph_easy_auc" in out


def test_iou_floor_is_the_positive_rate_of_the_labels_for_each_protocol():
    # graph 0: 1 of 3 pairs positive; graph 1: 3 of 4 (one unlabelled pair ignored). The scores
    # disagree with the labels on purpose: the floor must not depend on what was predicted.
    probs = torch.tensor([0.9, 0.8, 0.7, 0.1, 0.2, 0.3, 0.9, 0.5])
    labels = torch.tensor([1.0, 0, 0, 1, 1, 1, 0, float("nan")])
    graph = torch.tensor([0, 0, 0, 1, 1, 1, 1, 1])
    metrics = build_eval_metrics("val")
    metrics.update(probs, labels, graph)
    out = metrics.compute()
    assert float(out["val/iou_floor_per_graph"]) == pytest.approx((1 / 3 + 3 / 4) / 2)
    assert float(out["val/iou_floor_pooled"]) == pytest.approx(4 / 7)
    # no scorer falls below it: IoU at tau = 0 predicts every pair positive
    for protocol in ("per_graph", "pooled"):
        assert float(out[f"val/iou_star_{protocol}"]) >= float(out[f"val/iou_floor_{protocol}"]) - 1e-12
    assert {"val/iou_floor_per_graph", "val/iou_floor_pooled"} <= set(scalar_keys("val"))


def test_adding_the_floor_keeps_the_monitored_key():
    from covis_lightning.metrics.collection import MONITOR, MONITORED_METRIC

    assert (MONITOR, MONITORED_METRIC) == ("val/auc_per_graph", "auc_per_graph")
    probs, labels, graph, _ = synthetic()
    metrics = build_eval_metrics("val")
    metrics.update(probs, labels, graph)
    out = metrics.compute()
    reference = GraphIoU(protocol="per_graph")
    reference.update(probs, labels, graph)
    assert out[MONITOR] == reference.summary()["auc"]


def test_both_iou_star_readings_are_logged_under_distinct_keys():
    # the docs/metrics.md worked example: one threshold for the split vs one per graph
    probs = torch.tensor([0.9, 0.6, 0.2, 0.4, 0.3, 0.1])
    labels = torch.tensor([1.0, 0, 0, 1, 1, 0])
    metrics = build_eval_metrics("val", thresholds=[0.0, 0.5, 1.0])
    metrics.update(probs, labels, torch.tensor([0, 0, 0, 1, 1, 1]))
    out = metrics.compute()
    assert out["val/iou_star_per_graph"] == 0.5
    assert abs(out["val/iou_star_avg_of_graphs"] - (1 / 2 + 2 / 3) / 2) < 1e-12


def test_no_overlap_gives_no_difficulty_keys_and_reset_works():
    probs, labels, graph, _ = synthetic()
    metrics = build_eval_metrics("test/")
    metrics.update(probs, labels, graph)
    out = metrics.compute()
    assert not any("edge_" in key or "graph_" in key for key in out)
    assert all(key.startswith("test/") and "//" not in key for key in out)
    first = out["test/auc_pooled"]
    metrics.reset()
    metrics.update(probs, 1 - labels, graph)
    assert metrics.compute()["test/auc_pooled"] != first


def test_forwards_batch_metric_is_moved_to_the_inputs_device(monkeypatch):
    """On a GPU the batch metric of forward() must hold its states where the batch is (a CPU metric
    given CUDA tensors fails in update). CI has no GPU, so the move itself is recorded: the batch
    metric is sent to exactly the inputs' device, once."""
    from covis_lightning.metrics.collection import EvalMetrics

    moved: list[object] = []
    original = EvalMetrics.to

    def record(self, *args, **kwargs):
        moved.append((args, kwargs))
        return original(self, *args, **kwargs)

    metrics = build_eval_metrics("val", thresholds=11)
    monkeypatch.setattr(EvalMetrics, "to", record)
    probs, labels, graph, overlap = synthetic(n=40)
    out = metrics(probs, labels, graph, overlap)
    assert moved == [((probs.device,), {})]
    assert out["val/auc_per_graph"].device == probs.device
