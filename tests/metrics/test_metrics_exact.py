"""Exact values of the metric helpers that the other metric tests check only loosely: the plots'
every artist, the DDP sync blocks (dtype, shape, device, what reaches the gather), the empty and
one-pair edge cases of the functional forms, and the logged key names. Each test was written
against a survivor of the metrics/ mutation run (docs/testing.md)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from covis_lightning.metrics import functional as F  # noqa: E402
from covis_lightning.metrics.calibration import _AUROC, CalibrationMetrics  # noqa: E402
from covis_lightning.metrics.collection import scalar_keys  # noqa: E402
from covis_lightning.metrics.graph_iou import GraphIoU  # noqa: E402
from covis_lightning.metrics.plotting import plot_iou_curve, plot_reliability  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


# ----------------------------------------------------------------------------- plots
def test_the_iou_curve_plot_draws_every_part_exactly():
    x = torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0], dtype=torch.float32)
    y = torch.tensor([0.5, 0.75, float("nan"), 0.25, 0.0], dtype=torch.float32)
    fig, ax = plot_iou_curve(x, y, label="run", floor=0.4)
    assert tuple(fig.get_size_inches()) == (5.5, 4.0)
    curve, best, floor = ax.lines
    assert curve.get_xdata().dtype == curve.get_ydata().dtype == y.numpy().astype("float64").dtype  # float64
    assert curve.get_xdata().tolist() == x.double().tolist()
    assert curve.get_ydata()[[0, 1, 3, 4]].tolist() == [0.5, 0.75, 0.25, 0.0]
    # IoU* at the best FINITE point (the nan is passed over), auc of the finite trapezoids: nan here
    assert curve.get_label() == "run: IoU*=0.750 @ 0.25, AUC=nan"
    assert (list(best.get_xdata()), list(best.get_ydata()), best.get_marker()) == ([0.25], [0.75], "o")
    assert best.get_color() == curve.get_color() == floor.get_color()
    assert (list(floor.get_ydata()), floor.get_linestyle(), floor.get_linewidth()) == ([0.4, 0.4], ":", 1.0)
    assert floor.get_label() == "IoU floor 0.400"
    assert (ax.get_xlim(), ax.get_ylim()) == ((0.0, 1.0), (0.0, 1.0))
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("threshold tau", "graph IoU")
    legend = ax.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == [curve.get_label(), "IoU floor 0.400"]
    assert legend.get_texts()[0].get_fontsize() == 7.0 and legend._loc == 3  # "lower left"


def test_the_iou_curve_plot_without_label_floor_or_finite_point():
    x = torch.tensor([0.0, 0.5, 1.0])
    _, ax = plot_iou_curve(x, torch.tensor([0.25, 0.5, 0.0]))
    (curve, best) = ax.lines  # no floor line
    assert curve.get_label() == "IoU*=0.500 @ 0.50, AUC=0.312"
    _, ax = plot_iou_curve(x, torch.full((3,), float("nan")))
    assert ax.lines[0].get_label() == "IoU*=nan @ 0.00, AUC=nan"  # best defaults to the first point
    _, ax = plot_iou_curve(x, torch.tensor([-0.5, -1.5, float("nan")]))  # below the -1 fill: still finite
    assert ax.lines[0].get_label().startswith("IoU*=-0.500 @ 0.00")


def test_the_reliability_plot_draws_the_filled_bins_only():
    reliability = {
        "edges": torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0]),
        "confidence": torch.tensor([0.1, float("nan"), 0.6, 0.9]),
        "accuracy": torch.tensor([0.2, float("nan"), 0.5, 1.0]),
        "count": torch.tensor([3, 0, 2, 1]),
    }
    fig, ax = plot_reliability(reliability)
    assert tuple(fig.get_size_inches()) == (5.5, 4.0)
    bars = ax.patches
    assert [round(b.get_x() + b.get_width() / 2, 6) for b in bars] == [0.125, 0.625, 0.875]
    assert [b.get_width() for b in bars] == [0.25, 0.25, 0.25]
    assert [b.get_height() for b in bars] == pytest.approx([0.2, 0.5, 1.0])
    assert all(b.get_edgecolor() == (0.0, 0.0, 0.0, 0.7) and b.get_alpha() == 0.7 for b in bars)
    diagonal, points = ax.lines
    assert (list(diagonal.get_xdata()), list(diagonal.get_ydata())) == ([0, 1], [0, 1])
    assert (diagonal.get_linestyle(), diagonal.get_color()) == ("--", "k")
    assert points.get_xdata().tolist() == pytest.approx([0.1, 0.6, 0.9])
    assert points.get_ydata().tolist() == pytest.approx([0.2, 0.5, 1.0])
    assert (points.get_marker(), points.get_linestyle(), points.get_color()) == ("o", "-", "tab:orange")
    assert (ax.get_xlim(), ax.get_ylim()) == ((0.0, 1.0), (0.0, 1.0))
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_title()) == (
        "predicted probability",
        "fraction positive",
        "reliability diagram",
    )
    legend = ax.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == [
        "perfect calibration",
        "(bin mean confidence, positive rate)",
        "positive rate",
    ]
    assert legend.get_texts()[0].get_fontsize() == 7.0 and legend._loc == 2  # "upper left"


def test_metric_plots_pass_their_values_label_and_axes():
    probs = torch.tensor([0.9, 0.2, 0.7, 0.4])
    labels = torch.tensor([1.0, 0.0, 1.0, 1.0])
    metric = GraphIoU(protocol="pooled", thresholds=5)
    metric.update(probs, labels)
    fig, ax = plt.subplots()
    assert metric.plot(ax=ax) == (fig, ax)
    assert ax.lines[0].get_label().startswith("GraphIoU (pooled): IoU*=")
    assert ax.lines[2].get_label() == f"IoU floor {float(metric.summary()['iou_floor']):.3f}"
    given = (torch.tensor([0.0, 1.0]), torch.tensor([0.5, 0.5]))
    _, ax = metric.plot(given)
    assert len(ax.lines) == 2 and ax.lines[0].get_ydata().tolist() == [0.5, 0.5]  # a given curve: no floor
    calibration = CalibrationMetrics(n_bins=4)
    calibration.update(probs, labels)
    # a new dict: torchmetrics hands back its cached compute() result, which must stay as it is
    values = {**calibration.reliability(), "accuracy": torch.tensor([0.0, 0.25, 0.5, 0.75])}
    values["count"] = torch.tensor([1, 1, 1, 1])  # the plot draws what it is given
    _, ax = calibration.plot(values)
    assert [b.get_height() for b in ax.patches] == [0.0, 0.25, 0.5, 0.75]
    _, ax = calibration.reliability_bins.plot(values)
    assert [b.get_height() for b in ax.patches] == [0.0, 0.25, 0.5, 0.75]


# ----------------------------------------------------------------------------- DDP sync blocks
def test_list_state_blocks_have_their_dtype_shape_and_the_metrics_device():
    metric = _AUROC()
    empty = metric._sync_blocks()
    assert {k: (v.dtype, tuple(v.shape)) for k, v in empty.items()} == {
        "preds": (torch.float32, (0,)),
        "target": (torch.long, (0,)),
    }
    with torch.device("meta"):  # another default device: the block still goes where the metric is
        assert {v.device.type for v in metric._sync_blocks().values()} == {"cpu"}
    metric.update(torch.tensor([0.2, 0.8]), torch.tensor([0, 1]))
    metric.target = [torch.tensor([0.0]), torch.tensor([1.0])]  # a float list state is sent as long
    blocks = metric._sync_blocks()
    assert blocks["preds"].tolist() == pytest.approx([0.2, 0.8]) and blocks["preds"].dtype == torch.float32
    assert blocks["target"].tolist() == [0, 1] and blocks["target"].dtype == torch.long


def test_sync_dist_gathers_one_typed_block_per_state_even_from_an_idle_rank():
    sent = []

    def two_ranks(tensor, group=None):
        sent.append((tensor.dtype, tuple(tensor.shape), group))
        return [tensor, tensor]

    idle = _AUROC()
    idle._sync_dist(dist_sync_fn=two_ranks, process_group="group-1")
    assert sorted(sent, key=str) == sorted([(torch.float32, (0,), "group-1"), (torch.long, (0,), "group-1")], key=str)
    sent.clear()
    busy = _AUROC()
    busy.update(torch.tensor([0.2, 0.8, 0.6]), torch.tensor([0, 1, 1]))
    busy._sync_dist(dist_sync_fn=two_ranks)
    assert sorted(sent, key=str) == sorted([(torch.float32, (3,), None), (torch.long, (3,), None)], key=str)
    assert torch.cat(list(busy.target) if isinstance(busy.target, list) else [busy.target]).tolist() == [0, 1, 1] * 2


def test_row_state_blocks_are_the_compacted_rows():
    metric = GraphIoU(protocol="per_graph", thresholds=3)
    metric.update(torch.tensor([0.9, 0.2]), torch.tensor([1.0, 0.0]), torch.tensor([4, 2]))
    metric.update(torch.tensor([0.6]), torch.tensor([1.0]), torch.tensor([4]))
    (name,) = metric._row_specs
    blocks = metric._sync_blocks()
    assert list(blocks) == [name] and torch.equal(blocks[name], metric._rows(name))
    assert blocks[name][:, 0].tolist() == [2, 4]  # one row per graph after compaction


# ----------------------------------------------------------------------------- functional edge cases
def test_no_labelled_pair_gives_a_zero_curve_and_a_nan_brier():
    curve = F.graph_iou_curve(torch.tensor([0.3]), torch.tensor([float("nan")]), [0.0, 0.5, 1.0], protocol="pooled")
    assert curve.dtype == torch.float64 and curve.tolist() == [0.0, 0.0, 0.0]
    curve = F.graph_iou_curve(torch.tensor([0.3]), torch.tensor([float("nan")]), 4, torch.tensor([1]))
    assert curve.dtype == torch.float64 and curve.tolist() == [0.0, 0.0, 0.0, 0.0]
    brier = F.brier_score(torch.tensor([0.3]), torch.tensor([float("nan")]))
    assert brier.dtype == torch.float64 and torch.isnan(brier)
    one = F.brier_score(torch.tensor([0.75]), torch.tensor([1.0]))  # one pair is a score, not "none"
    assert one.dtype == torch.float64 and float(one) == 0.0625


def test_a_label_of_exactly_one_half_is_negative():
    assert F.brier_score(torch.tensor([0.0]), torch.tensor([0.5])).item() == 0.0  # target 0
    out = F.reliability_diagram(torch.tensor([0.9]), torch.tensor([0.5]), n_bins=2)
    assert out["accuracy"].tolist()[1] == 0.0


def test_functional_defaults_are_the_documented_ones():
    probs = torch.tensor([0.405, 0.9, 0.1])
    labels = torch.tensor([1.0, 1.0, 0.0])
    # 101 points (0.00, 0.01, ...): 0.405 is predicted positive up to tau = 0.40
    assert float(F.graph_iou(probs, labels, protocol="pooled")) == float(
        F.graph_iou(probs, labels, protocol="pooled", thresholds=101)
    )
    assert F.graph_iou_summary(probs, labels, protocol="pooled")["tau_star"].item() == pytest.approx(0.11)
    out = F.reliability_diagram(probs, labels)
    assert len(out["count"]) == 15 and out["edges"].dtype == torch.float64 and len(out["edges"]) == 16
    # every bin counted, the empty ones too (bincount's minlength)
    assert F.reliability_diagram(torch.tensor([0.1]), torch.tensor([1.0]), n_bins=4)["count"].tolist() == [1, 0, 0, 0]


def test_ece_is_the_mean_not_the_max_calibration_error():
    probs = torch.tensor([0.9, 0.8, 0.3, 0.1])
    out = F.calibration_scores(probs, torch.tensor([1.0, 1.0, 0.0, 0.0]))
    assert (round(float(out["ece"]), 4), round(float(out["mce"]), 4)) == (0.175, 0.3)


def test_calibration_forward_of_one_pair_returns_its_scores():
    metric = CalibrationMetrics(n_bins=2)
    out = metric(torch.tensor([0.75]), torch.tensor([1.0]))
    assert float(out["brier"]) == 0.0625
    assert metric(torch.tensor([0.75]), torch.tensor([float("nan")])) == {}


# ----------------------------------------------------------------------------- logged names
def test_scalar_keys_prefix_is_joined_with_one_slash():
    assert scalar_keys("val/", difficulty=False)[0] == "val/iou_star_per_graph"
    assert scalar_keys("/val", difficulty=False)[0] == "/val/iou_star_per_graph"
    assert scalar_keys("", difficulty=False)[0] == "iou_star_per_graph"
    assert scalar_keys("XX", difficulty=False)[0] == "XX/iou_star_per_graph"


def test_graph_iou_inputs_protocol_and_grid_are_checked_and_used():
    probs = torch.tensor([0.9, 0.2])
    with pytest.raises(ValueError, match=r"^labels must have the shape of probs \(2,\), got \(1,\)$"):
        F.graph_iou(probs, torch.tensor([1.0]), protocol="pooled")
    with pytest.raises(ValueError, match=r"^graph must have the shape of probs \(2,\), got \(3,\)$"):
        F.graph_iou(probs, torch.tensor([1.0, 0.0]), torch.tensor([0, 0, 1]))
    with pytest.raises(ValueError, match=r"^labels must have the shape of probs \(2,\), got \(1,\)$"):
        F.brier_score(probs, torch.tensor([1.0]))
    with pytest.raises(ValueError, match=r"^protocol must be 'per_graph' or 'pooled', got 'both'$"):
        F.graph_iou(probs, torch.tensor([1.0, 0.0]), protocol="both")
    with pytest.raises(ValueError, match=r"^protocol 'per_graph' needs graph ids$"):
        F.graph_iou(probs, torch.tensor([1.0, 0.0]))
    # a label of exactly 0.5 is negative: the pair at 0.9 is then a false positive at every tau
    assert float(F.graph_iou(probs, torch.tensor([0.5, 1.0]), protocol="pooled")) == 0.5
    # the default grid is 101 points: tau = 0.40 and 0.41 cannot split 0.4 from 0.406 (102 points can)
    split = (torch.tensor([0.406, 0.4]), torch.tensor([1.0, 0.0]))
    assert float(F.graph_iou(*split, protocol="pooled")) == 0.5
    assert float(F.graph_iou(*split, protocol="pooled", thresholds=102)) == 1.0


def test_eval_metrics_keys_and_full_results():
    from covis_lightning.metrics.collection import EvalMetrics

    assert EvalMetrics("").key("auc") == "auc" and EvalMetrics("val/").key("auc") == "val/auc"
    metric = EvalMetrics("val", thresholds=5, difficulty=False)
    metric.update(torch.tensor([0.9, 0.2, 0.7, 0.4]), torch.tensor([1.0, 0.0, 1.0, 0.0]), torch.tensor([0, 0, 1, 1]))
    full = metric.compute_full()
    assert list(full) == ["per_graph", "pooled", "calibration", "difficulty"] and full["difficulty"] == {}
    assert {"thresholds", "curve"} <= set(full["pooled"]) and full["pooled"]["curve"].shape == (5,)
    assert {"reliability", "accuracy_at_tau_star", "f1_at_tau_star"} <= set(full["calibration"])
    assert full["calibration"]["reliability"]["count"].sum() == 4


def test_threshold_stats_of_no_pair_and_difficulty_curves_keep_their_keys_and_eps():
    from covis_lightning.metrics.calibration import ThresholdStats
    from covis_lightning.metrics.difficulty import DifficultyIoU

    stats = ThresholdStats(thresholds=3).compute()
    assert list(stats) == ["thresholds", "accuracy", "f1", "precision", "recall"]
    assert all(v.dtype == torch.float64 for v in stats.values()) and torch.isnan(stats["f1"]).all()
    empty = ThresholdStats(thresholds=3)
    with torch.device("meta"):  # the ratios are made where the counts are, not on the default device
        f1 = empty.compute()["f1"]
    assert f1.device.type == "cpu" and torch.isnan(f1).all()
    args = (torch.tensor([0.9, 0.2]), torch.tensor([1.0, 0.0]), torch.tensor([0, 0]), torch.tensor([0.5, 0.5]))
    plain, smoothed = DifficultyIoU(thresholds=3), DifficultyIoU(thresholds=3, eps=1.0)
    plain.update(*args)
    smoothed.update(*args)
    a, b = plain.curves(), smoothed.curves()
    assert "thresholds" in a and a["thresholds"].tolist() == [0.0, 0.5, 1.0]
    assert any(k != "thresholds" and not torch.equal(a[k].nan_to_num(-1), b[k].nan_to_num(-1)) for k in a)


def test_threshold_stats_of_one_pair_is_a_number_not_nan():
    from covis_lightning.metrics.calibration import ThresholdStats

    stats = ThresholdStats(thresholds=[0.0, 0.5, 1.0])
    stats.update(torch.tensor([0.7]), torch.tensor([1.0]))
    out = stats.compute()
    assert out["accuracy"].tolist() == [1.0, 1.0, 0.0] and out["f1"].tolist() == [1.0, 1.0, 0.0]
    # one pair predicted positive, one positive label: ratios over a count of exactly 1
    assert out["precision"][:2].tolist() == [1.0, 1.0] and torch.isnan(out["precision"][2])
    assert out["recall"].tolist() == [1.0, 1.0, 0.0]


def test_threshold_stats_precision_and_recall_are_ratios():
    from covis_lightning.metrics.calibration import ThresholdStats

    stats = ThresholdStats(thresholds=[0.0, 0.5, 1.0])
    stats.update(torch.tensor([0.7, 0.6, 0.2]), torch.tensor([1.0, 1.0, 0.0]))
    out = stats.compute()
    assert out["precision"][:2].tolist() == pytest.approx([2 / 3, 1.0]) and torch.isnan(out["precision"][2])
    assert out["recall"].tolist() == [1.0, 1.0, 0.0]


def test_eval_metrics_options_reach_every_part():
    from covis_lightning.metrics.collection import EvalMetrics

    grid = [0.0, 0.5, 1.0]
    metric = EvalMetrics("aX//", thresholds=grid, eps=0.5, n_bins=4, tau=0.3, difficulty=True, sync_on_compute=False)
    assert metric.prefix == "aX"
    calibration = metric.calibration  # a wrapper: its children hold the states
    for part in (metric.per_graph, metric.pooled, calibration.threshold_stats, calibration.reliability_bins):
        assert part.sync_on_compute is False  # torchmetrics' options reach every part (default True)
    assert metric.difficulty.sync_on_compute is False
    for name, score in calibration.scores.items():
        assert score.sync_on_compute is False, name
    assert EvalMetrics("a").pooled.sync_on_compute is True
    assert (metric.per_graph.protocol, metric.pooled.protocol) == ("per_graph", "pooled")
    for part in (metric.per_graph, metric.pooled, metric.difficulty):
        assert part.thresholds.tolist() == grid and part.eps == 0.5
    assert metric.calibration.threshold_stats.thresholds.tolist() == grid
    assert metric.calibration.reliability_bins.n_bins == 4 and metric.calibration.tau == 0.3
    assert EvalMetrics("a", difficulty=False).difficulty is None


def test_eval_metrics_forward_returns_the_batch_under_the_same_options():
    """forward() gives the batch's own values, computed with every option of the metric: each option
    reset to its default alone gives other numbers (or keys), so a batch metric missing any one of
    them differs."""
    from covis_lightning.metrics.collection import EvalMetrics

    options = dict(thresholds=[0.0, 0.3, 0.6, 1.0], eps=0.5, n_bins=3, tau=0.35, difficulty=False)
    defaults = dict(thresholds=101, eps=0.0, n_bins=15, tau=0.5, difficulty=True)
    probs = torch.tensor([0.9, 0.32, 0.5, 0.2, 0.62, 0.1])
    labels = torch.tensor([1.0, 1.0, 0.0, 1.0, 0.0, 0.0])
    graph = torch.tensor([0, 0, 0, 1, 1, 1])
    overlap = torch.tensor([0.6, 0.3, 0.0, 0.2, 0.05, 0.0])

    def computed(**chosen):
        metric = EvalMetrics("v", **chosen)
        metric.update(probs, labels, graph, overlap)
        return {key: value.nan_to_num(-7) for key, value in metric.compute().items()}

    metric = EvalMetrics("v", **options)
    metric(probs[:2], labels[:2], graph[:2], overlap[:2])  # an earlier batch: forward returns the new batch alone
    got = {key: value.nan_to_num(-7) for key, value in metric(probs, labels, graph, overlap).items()}
    expected = computed(**options)
    assert set(got) == set(expected) and not any(key.startswith("v/edge_") for key in got)
    assert all(torch.equal(got[key], value) for key, value in expected.items())
    for name, default in defaults.items():
        other = computed(**{**options, name: default})
        assert set(other) != set(expected) or any(not torch.equal(other[k], expected[k]) for k in expected), name


def test_a_difficulty_bin_of_one_pair_is_logged():
    from covis_lightning.metrics.collection import EvalMetrics

    metric = EvalMetrics("v", thresholds=3)
    overlap = torch.tensor([0.8, 0.7, 0.3])  # two easy pairs, ONE medium pair, no hard pair
    metric.update(torch.tensor([0.9, 0.2, 0.6]), torch.tensor([1.0, 0.0, 1.0]), torch.tensor([0, 0, 0]), overlap)
    out = metric.compute()
    assert float(out["v/edge_medium_iou_star"]) == 1.0 and "v/edge_easy_iou_star" in out
    assert not any(key.startswith("v/edge_hard") for key in out)


def test_difficulty_bins_are_long_indices_with_minus_one_for_unknown():
    from covis_lightning.metrics.difficulty import difficulty_bin

    values = torch.tensor([0.7, 0.5, 0.49, 0.1, 0.09, float("nan")], dtype=torch.float64)
    bins = difficulty_bin(values, (0.1, 0.5))
    assert bins.dtype == torch.long and bins.tolist() == [0, 0, 1, 1, 2, -1]
    with torch.device("meta"):  # made where the values are, not on the default device
        assert difficulty_bin(values, (0.1, 0.5)).device.type == "cpu"


def test_difficulty_update_checks_every_input_shape():
    from covis_lightning.metrics.difficulty import DifficultyIoU

    good = dict(probs=torch.tensor([0.5, 0.6]), labels=torch.tensor([1.0, 0.0]), graph=torch.tensor([0, 0]))
    good["overlap"] = torch.tensor([0.2, 0.3])
    for name in ("labels", "graph", "overlap"):
        bad = {**good, name: good[name][:1]}
        with pytest.raises(ValueError, match=rf"^{name} must have the shape of probs \(2,\), got \(1,\)$"):
            DifficultyIoU(thresholds=3).update(**bad)


def test_pooled_graph_difficulty_sums_the_bins_graphs_before_the_curve():
    """graph_protocol="pooled": one curve from the summed pairs of the bin's graphs (per_graph: the mean
    of the graphs' curves). Two easy graphs: graph 0 has 1 positive of 1 pair, graph 1 has 3 pairs, 1
    positive; at tau = 0.5 the pooled IoU is 2 / 3, the per-graph mean (1 + 1/2) / 2."""
    from covis_lightning.metrics.difficulty import DifficultyIoU

    args = (
        torch.tensor([0.9, 0.8, 0.6, 0.1]),
        torch.tensor([1.0, 1.0, 0.0, 0.0]),
        torch.tensor([0, 1, 1, 1]),
        torch.tensor([0.5, 0.5, 0.5, 0.5]),
    )
    pooled, per_graph = DifficultyIoU(thresholds=3, graph_protocol="pooled"), DifficultyIoU(thresholds=3)
    pooled.update(*args)
    per_graph.update(*args)
    assert pooled.curves()["graph_easy"].tolist() == pytest.approx([0.5, 2 / 3, 0.0])
    assert per_graph.curves()["graph_easy"].tolist() == pytest.approx([(1 + 1 / 3) / 2, 0.75, 0.0])
    out = pooled.compute()
    assert int(out["graph_easy_num_graphs"]) == 2 and int(out["graph_easy_num_pairs"]) == 4
    assert float(out["graph_easy_iou_star"]) == pytest.approx(2 / 3) and float(out["graph_easy_tau_star"]) == 0.5


def test_difficulty_settings_are_checked_by_name():
    from covis_lightning.metrics.difficulty import DifficultyIoU

    for name in ("edge_protocol", "graph_protocol"):
        with pytest.raises(ValueError, match=rf"^{name} must be 'per_graph' or 'pooled', got 'mean'$"):
            DifficultyIoU(**{name: "mean"})
    for name in ("edge_bounds", "graph_bounds"):
        with pytest.raises(ValueError, match=rf"^{name} must be \(low, high\) with low < high, got \(0.3, 0.3\)$"):
            DifficultyIoU(**{name: (0.3, 0.3)})
    metric = DifficultyIoU(thresholds=3)
    assert "thresholds" not in metric.state_dict()  # the grid is a setting, not a checkpointed state
    assert metric.edge_unknown.dtype == torch.long


def test_difficulty_counts_a_label_of_one_half_as_negative_and_unknown_overlap_as_long():
    from covis_lightning.metrics.difficulty import DifficultyIoU

    metric = DifficultyIoU(thresholds=[0.0, 0.5, 1.0])
    metric.update(
        torch.tensor([0.9, 0.8, 0.7]),
        torch.tensor([1.0, 0.5, 0.0]),
        torch.tensor([0, 0, 0]),
        torch.tensor([0.6, 0.7, float("nan")]),
    )
    out = metric.compute()
    # easy bin: pairs 0 (positive) and 1 (label 0.5: negative), both predicted positive at tau 0.5
    assert metric.curves()["edge_easy"].tolist() == [0.5, 0.5, 0.0]
    assert out["edge_unknown_overlap"].dtype == torch.long and int(out["edge_unknown_overlap"]) == 1


def test_brier_before_any_pair_is_nan_and_reliability_edges_are_float64_where_the_counts_are():
    from covis_lightning.metrics.calibration import BrierScore, ReliabilityDiagram

    brier = BrierScore().compute()
    assert brier.dtype == torch.float64 and brier.ndim == 0 and torch.isnan(brier)
    diagram = ReliabilityDiagram(n_bins=4)
    diagram.update(torch.tensor([0.1, 0.9]), torch.tensor([0.0, 1.0]))
    with torch.device("meta"):  # not on the default device
        edges = diagram.compute()["edges"]
    assert edges.device.type == "cpu" and edges.dtype == torch.float64
    assert edges.tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]


def test_compact_rows_sums_rows_of_one_id_keeping_dtype_device_and_empty_input():
    from covis_lightning.metrics._rows import compact_rows

    rows = torch.tensor([[3, 1, 2], [1, 5, 5], [3, 10, 20]], dtype=torch.long)
    with torch.device("meta"):  # made where the rows are
        out = compact_rows(rows)
    assert out.device.type == "cpu" and out.dtype == torch.long and out.tolist() == [[1, 5, 5], [3, 11, 22]]
    empty = compact_rows(torch.zeros(0, 4, dtype=torch.float64))
    assert empty.shape == (0, 4) and empty.dtype == torch.float64
    assert compact_rows(torch.tensor([[2.0, 0.5]])).tolist() == [[2.0, 0.5]]


def test_row_states_compact_every_16_blocks_and_take_rows_after_a_tensor_state():
    from covis_lightning.metrics._rows import COMPACT_EVERY

    assert COMPACT_EVERY == 16
    metric = GraphIoU(protocol="per_graph", thresholds=3)
    for step in range(COMPACT_EVERY - 1):
        metric.update(torch.tensor([0.7]), torch.tensor([1.0]), torch.tensor([step % 2]))
    assert len(metric.graph_rows) == COMPACT_EVERY - 1  # not compacted yet
    metric.update(torch.tensor([0.7]), torch.tensor([1.0]), torch.tensor([0]))
    assert len(metric.graph_rows) == 1 and metric.graph_rows[0].shape[0] == 2  # one block, one row per graph

    # after a sync or merge torchmetrics may leave the list state as one tensor: rows still add to it
    merged = GraphIoU(protocol="per_graph", thresholds=3)
    merged.update(torch.tensor([0.9]), torch.tensor([1.0]), torch.tensor([4]))
    merged.graph_rows = merged._rows("graph_rows")
    merged.update(torch.tensor([0.1]), torch.tensor([0.0]), torch.tensor([5]))
    assert isinstance(merged.graph_rows, list) and len(merged.graph_rows) == 2
    assert merged._rows("graph_rows")[:, 0].tolist() == [4, 5]
    assert int(merged.summary()["num_graphs"]) == 2


def test_calibration_checks_label_shape_and_counts_a_label_of_one_half_negative():
    metric = CalibrationMetrics(n_bins=2, thresholds=[0.0, 0.5, 1.0])
    with pytest.raises(ValueError, match=r"^labels must have the shape of probs \(2,\), got \(1,\)$"):
        metric.update(torch.tensor([0.5, 0.6]), torch.tensor([1.0]))
    metric.update(torch.tensor([0.9, 0.8]), torch.tensor([1.0, 0.5]))
    assert float(metric.compute()["accuracy"]) == 0.5  # both predicted positive; 0.5 is a negative label
    assert metric.reliability()["accuracy"].tolist()[1] == 0.5


def test_reliability_bins_follow_the_rule_edges_b_le_p_lt_edges_b_plus_1_in_the_probs_dtype():
    edges_hit = torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0])  # each edge joins the bin above; 1 the last
    assert F.reliability_bins(edges_hit, 4).tolist() == [0, 1, 2, 3, 3]
    assert F.reliability_bins(torch.tensor([-0.25, 1.5]), 4).tolist() == [0, 3]  # out of range: end bins
    # float64 scores meet float64 edges: 0.1 is exactly edge 1 of 10 (a float32 edge 0.1 is larger)
    assert F.reliability_bins(torch.tensor([0.1], dtype=torch.float64), 10).tolist() == [1]
    scores = torch.tensor([0.3])
    with torch.device("meta"):  # made where the scores are
        bins = F.reliability_bins(scores, 4)
    assert bins.device.type == "cpu" and bins.tolist() == [1]


def test_calibration_children_count_a_label_of_one_half_negative_and_keep_their_own_states():
    from covis_lightning.metrics.calibration import ReliabilityDiagram, ThresholdStats

    probs, labels = torch.tensor([0.9, 0.8]), torch.tensor([1.0, 0.5])
    diagram, stats = ReliabilityDiagram(n_bins=2), ThresholdStats(thresholds=[0.0, 0.5, 1.0])
    diagram.update(probs, labels)
    stats.update(probs, labels)
    assert diagram.compute()["accuracy"].tolist()[1] == 0.5
    assert stats.compute()["precision"].tolist()[:2] == [0.5, 0.5]
    metric = CalibrationMetrics(n_bins=3)
    metric.update(torch.tensor([0.9, 0.2]), torch.tensor([1.0, 0.0]))
    assert metric.scores.compute_groups == {}  # no compute groups: each child syncs its own states


def test_row_states_before_any_update_and_after_an_untyped_block():
    metric = GraphIoU(protocol="per_graph", thresholds=3)
    with torch.device("meta"):
        empty = metric._rows("graph_rows")
    assert empty.shape == (0, 9) and empty.dtype == torch.long and empty.device.type == "cpu"
    assert int(metric.summary()["num_graphs"]) == 0
    metric.update(torch.tensor([0.7]), torch.tensor([1.0]), torch.tensor([2]))
    metric.graph_rows.append(torch.zeros(0, 9))  # a float block, as an idle rank's gather can give
    rows = metric._rows("graph_rows")
    assert rows.dtype == torch.long and rows[:, 0].tolist() == [2]


def test_calibration_states_count_exactly_and_the_diagram_needs_a_bin():
    from covis_lightning.metrics.calibration import BrierScore, ReliabilityDiagram

    brier, diagram = BrierScore(), ReliabilityDiagram(n_bins=1)  # one bin is a diagram too
    assert (brier.sum_sq.dtype, brier.count.dtype) == (torch.float64, torch.long)  # exact past 2**24 pairs
    assert diagram.count.dtype == torch.long and diagram.count.tolist() == [0]
    with pytest.raises(ValueError, match=r"^n_bins must be >= 1, got 0$"):
        ReliabilityDiagram(n_bins=0)


def test_threshold_stats_states_are_exact_counts_and_its_grid_no_checkpoint_state():
    from covis_lightning.metrics.calibration import ThresholdStats

    stats = ThresholdStats(thresholds=3)
    assert (stats.all_hist.dtype, stats.pos_hist.dtype) == (torch.long, torch.long)
    assert "thresholds" not in stats.state_dict()


def test_histogram_curve_defaults_to_no_smoothing_and_is_nan_without_rows():
    all_hist, pos_hist = torch.tensor([[0, 1, 1, 0]]), torch.tensor([[0, 0, 1, 0]])
    assert F.histogram_curve(all_hist, pos_hist).tolist() == [0.5, 1.0, 0.0]  # eps 0: IoU 0 at the top
    empty = torch.zeros(0, 4, dtype=torch.long)
    with torch.device("meta"):
        curve = F.histogram_curve(empty, empty)
    assert curve.dtype == torch.float64 and curve.device.type == "cpu" and curve.shape == (3,)
    assert torch.isnan(curve).all()


def test_graph_iou_preset_settings_given_again_and_its_errors_whole():
    metric = GraphIoU(preset="research", protocol="pooled", thresholds=100, eps=1e-6)  # the preset's own values
    assert (metric.protocol, metric.thresholds.numel(), metric.eps) == ("pooled", 100, 1e-6)
    with pytest.raises(ValueError, match=r"^preset 'research' fixes eps=1e-06; got eps=0.0$"):
        GraphIoU(preset="research", eps=0.0)
    with pytest.raises(ValueError, match=r"^protocol must be 'per_graph' or 'pooled', got 'mean'$"):
        GraphIoU(protocol="mean")
    with pytest.raises(ValueError, match=r"^GraphIoU\(protocol='per_graph'\)\.update needs graph ids \[P\]$"):
        GraphIoU().update(torch.tensor([0.5]), torch.tensor([1.0]))


def test_graph_iou_checks_the_graph_shape_and_counts_a_label_of_one_half_negative():
    metric = GraphIoU(protocol="per_graph", thresholds=[0.0, 0.5, 1.0])
    with pytest.raises(ValueError, match=r"^graph must have the shape of probs \(2,\), got \(1,\)$"):
        metric.update(torch.tensor([0.5, 0.6]), torch.tensor([1.0, 0.0]), torch.tensor([0]))
    metric.update(torch.tensor([0.9, 0.8]), torch.tensor([1.0, 0.5]), torch.tensor([0, 0]))
    assert metric.curve()[1].tolist() == [0.5, 0.5, 0.0]  # 0.5 is negative: 1 of 2 predicted is positive
