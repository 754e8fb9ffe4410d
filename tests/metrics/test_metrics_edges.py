"""Edges of the metric functions the other metric tests pass over: the smallest grids, dtypes that keep
counts exact, messages whole, the empty summary's keys, and where the threshold grid is moved. Written
against the survivors of the metrics/ mutation run after test_metrics_exact.py (docs/testing.md)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from covis_lightning.metrics import functional as F
from covis_lightning.metrics.graph_iou import GraphIoU


class MoveWatch(torch.Tensor):
    """A tensor that records each ``.to(...)`` it is given: CI has no GPU, so a grid moved to the
    scores' device (a no-op on one CPU) is checked by the device it is sent to."""

    moves: list = []

    @classmethod
    def __torch_function__(cls, func, types, args=(), kwargs=None):
        if func is torch.Tensor.to:
            cls.moves.append((args[1:], dict(kwargs or {})))
        return super().__torch_function__(func, types, args, kwargs or {})


@pytest.fixture
def watched_grid():
    MoveWatch.moves = []
    return F.make_thresholds([0.0, 0.5, 1.0]).as_subclass(MoveWatch)


def test_the_grid_goes_to_the_scores_device(watched_grid):
    probs = torch.tensor([0.2, 0.6])
    assert F.score_buckets(probs, watched_grid).tolist() == [1, 2]
    assert MoveWatch.moves == [((probs.device,), {})]


def test_the_grid_goes_to_the_curves_device_in_float64(watched_grid):
    curve = torch.tensor([0.5, 0.75, 0.0], dtype=torch.float64)
    best, tau = F.iou_star(curve, watched_grid)
    assert (float(best), float(tau)) == (0.75, 0.5)
    auc = F.trapezoid_auc(curve, watched_grid)
    assert float(auc) == pytest.approx(0.5 * (0.5 + 0.75) / 2 + 0.5 * 0.75 / 2)
    assert MoveWatch.moves == [((curve.device, torch.float64), {})] * 2


def test_tau_star_is_float64_whatever_the_grids_dtype():
    _, tau = F.iou_star(torch.tensor([0.1, 0.9]), torch.tensor([0.0, 0.3], dtype=torch.float32))
    assert tau.dtype == torch.float64 and float(tau) == pytest.approx(0.3, abs=1e-7)


def test_float32_scores_meet_the_grid_in_float64_like_numpy():
    # float32(0.7) = 0.699999988 < 0.7: numpy's probs >= linspace puts it below the 0.7 threshold
    assert F.score_buckets(torch.tensor([0.7]), F.make_thresholds([0.0, 0.7, 1.0])).tolist() == [1]
    assert (np.float32(0.7) >= np.array([0.0, 0.7, 1.0])).sum() == 1


def test_iou_from_counts_of_one_curve_in_float64_without_smoothing():
    iou = F.iou_from_counts(torch.tensor([3, 2, 0]), torch.tensor([1, 1, 0]), torch.tensor(1))  # n_pos 0-d
    assert iou.dtype == torch.float64 and iou.tolist() == pytest.approx([1 / 3, 0.5, 0.0])
    assert F.iou_from_counts(torch.tensor([[1]]), torch.tensor([[1]]), torch.tensor([2])).tolist() == [[0.5]]


def test_the_smallest_grids_and_the_grid_errors_whole():
    assert F.make_thresholds(2).tolist() == [0.0, 1.0] and F.make_thresholds([0.0, 1.0]).tolist() == [0.0, 1.0]
    for given in (np.array([0.0, 0.5], dtype=np.float32), [0, 1]):
        assert F.make_thresholds(given).dtype == torch.float64
    assert F.make_thresholds(np.int64(3)).tolist() == [0.0, 0.5, 1.0]
    errors = {
        1: "thresholds: an int grid needs at least 2 points, got 1",
        (0.5,): "thresholds: need at least 2 values, got 1",
        (0.0, float("nan")): "thresholds: values must be finite",
        (0.5, 0.5): "thresholds: values must be strictly increasing",
    }
    for given, message in errors.items():
        with pytest.raises(ValueError) as raised:
            F.make_thresholds(given)
        assert str(raised.value) == message


def test_input_errors_whole():
    with pytest.raises(ValueError) as raised:
        F.check_inputs(torch.zeros(2, 1), torch.zeros(2, 1))
    assert str(raised.value) == "probs must be 1-D [P], got shape (2, 1)"
    with pytest.raises(ValueError) as raised:
        F.check_inputs(torch.tensor([0.5, float("nan")]), torch.zeros(2))
    assert str(raised.value) == "probs contain nan or inf"


def test_a_summary_without_pairs_has_every_key_as_a_float64_nan_where_the_grid_is():
    grid = F.make_thresholds(3)
    full = F.summarise_histograms(torch.tensor([[0, 1, 1, 0]]), torch.tensor([[0, 0, 1, 0]]), grid, 0.0)
    for rows in (0, 2):  # no row, and rows that hold no pair
        empty_hist = torch.zeros(rows, 4, dtype=torch.long)
        with torch.device("meta"):
            empty = F.summarise_histograms(empty_hist, empty_hist, grid, 0.0)
        assert list(empty) == list(full)
        for key in ("iou_star", "tau_star", "auc", "iou_star_avg_of_graphs", "iou_floor"):
            value = empty[key]
            assert value.dtype == torch.float64 and value.device.type == "cpu" and torch.isnan(value), key
        counts = F.summarise_histograms(empty_hist, empty_hist, grid, 0.0)
        assert (int(counts["num_graphs"]), int(counts["num_pairs"])) == (0, 0)


def test_the_iou_floor_of_a_graph_with_one_pair_is_its_label():
    grid = F.make_thresholds(3)
    one_positive = F.summarise_histograms(torch.tensor([[0, 1, 0, 0]]), torch.tensor([[0, 1, 0, 0]]), grid, 0.0)
    assert float(one_positive["iou_floor"]) == 1.0
    two_graphs = F.summarise_histograms(
        torch.tensor([[0, 1, 0, 0], [0, 0, 3, 1]]), torch.tensor([[0, 0, 0, 0], [0, 0, 1, 1]]), grid, 0.0
    )
    assert float(two_graphs["iou_floor"]) == pytest.approx((0 + 2 / 4) / 2)


def test_graph_iou_keeps_its_preset_and_its_states_are_exact_counts():
    assert GraphIoU(preset="research").preset == "research" and GraphIoU().preset is None
    pooled = GraphIoU(protocol="pooled", thresholds=3)
    assert (pooled.all_hist.dtype, pooled.pos_hist.dtype) == (torch.long, torch.long)
    for metric in (pooled, GraphIoU(protocol="per_graph", thresholds=3)):
        assert "thresholds" not in metric.state_dict()  # the grid is a setting, not a checkpointed state
