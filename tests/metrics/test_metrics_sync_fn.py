"""``synced`` (metrics/_sync.py): summary() / curve() gather with the metric's own torchmetrics sync
settings. A one-process gloo group makes torchmetrics sync for real (it syncs only when
torch.distributed is initialised), so the gather function a metric is given can be watched."""

from __future__ import annotations

import socket

import pytest
import torch
import torch.distributed as dist

from covis_lightning.metrics import GraphIoU


@pytest.fixture
def one_process_group():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=0, world_size=1)
    try:
        yield
    finally:
        dist.destroy_process_group()


def recording_gather(calls: list):
    def gather(tensor, group=None):
        calls.append(tuple(tensor.shape))
        return [tensor]

    return gather


def test_summary_and_curve_gather_with_the_metrics_own_gather_function(one_process_group):
    calls: list = []
    metric = GraphIoU(protocol="per_graph", thresholds=3, dist_sync_fn=recording_gather(calls))
    metric.update(torch.tensor([0.9, 0.2]), torch.tensor([1.0, 0.0]), torch.tensor([0, 1]))
    assert float(metric.summary()["num_graphs"]) == 2
    assert calls == [(2, 9)]  # the one compacted row block: graphs 0 and 1, 1 + 2 x 4 columns
    thresholds, curve = metric.curve()
    assert len(calls) == 2 and curve.tolist() == [0.5, 0.5, 0.0]
    assert len(metric.graph_rows) == 1  # the local state is back after the sync


def test_a_metric_told_not_to_sync_gathers_nothing(one_process_group):
    calls: list = []
    metric = GraphIoU(protocol="pooled", thresholds=3, sync_on_compute=False, dist_sync_fn=recording_gather(calls))
    metric.update(torch.tensor([0.9, 0.2]), torch.tensor([1.0, 0.0]))
    assert float(metric.summary()["iou_star"]) == 1.0 and metric.curve()[1].shape == (3,)
    assert calls == []
