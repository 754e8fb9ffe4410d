"""The embedded demo (experiments/demo.yaml), shortened: it must learn something on held-out scenes.

Runs the real CLI on the demo config in a temporary folder (the synthetic dataset is generated
there on first use), with fewer epochs, then compares the trained head's validation metrics
with the all-positive graph on the same validation pairs.
"""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from covis_lightning.analysis import load_predictions
from covis_lightning.cli import main
from covis_lightning.metrics import GraphIoU

DEMO = Path(__file__).resolve().parents[2] / "experiments" / "demo.yaml"


def all_positive(predictions) -> dict:
    """Per-graph IoU* / AUC of predicting every pair co-visible."""
    metric = GraphIoU(protocol="per_graph")
    metric.update(
        torch.ones(predictions.num_pairs), torch.from_numpy(predictions.labels), torch.from_numpy(predictions.graph)
    )
    return {key: float(value) for key, value in metric.compute().items() if key in ("iou_star", "auc")}


@pytest.mark.slow  # about 4 minutes on 2 cores (dataset generation + 4 epochs)
def test_shortened_demo_beats_all_positive(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shutil.copy(DEMO, tmp_path / "demo.yaml")
    main(
        [
            "fit",
            "-c",
            "demo.yaml",
            "--trainer.max_epochs=4",
            "--trainer.enable_progress_bar=false",
            "--trainer.enable_model_summary=false",
        ]
    )
    run = sorted((tmp_path / "runs" / "demo").glob("version_*"))[-1]
    with open(run / "metrics.csv") as handle:
        rows = [r for r in csv.DictReader(handle) if r.get("val/auc_per_graph")]
    assert len(rows) == 4
    best = max(rows, key=lambda r: float(r["val/auc_per_graph"]))
    predictions = load_predictions(run / "val" / "predictions.npz")
    assert predictions.num_graphs >= 8  # enough held-out graphs for the comparison to mean something
    baseline = all_positive(predictions)
    assert 0.0 < baseline["auc"] < 1.0
    # Both IoU* and the IoU-threshold AUC beat the all-positive graph clearly (docs/demo.md)
    best_iou = max(float(r["val/iou_star_per_graph"]) for r in rows)
    assert best_iou > baseline["iou_star"] + 0.05
    assert float(best["val/auc_per_graph"]) > baseline["auc"] + 0.02
    assert np.isfinite(predictions.probs).all()
