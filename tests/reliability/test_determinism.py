"""Determinism: the same seed gives identical metrics and checkpoints (data order, augmentation,
dropout and worker seeding included); another seed gives different ones."""

from __future__ import annotations

import pytest
import torch
from run_helpers import (
    assert_same_tensors,
    final_val_metrics,
    run_dirs,
    tiny_config,
    trained_tensors,
    write_yaml,
)

from covis_lightning.cli import main


def _fit(root, tmp, name: str, *extra: str):
    cfg = write_yaml(tmp / f"{name}.yaml", tiny_config(root, tmp, name=name, trainer={"max_epochs": 1}))
    main(["fit", "-c", str(cfg), *extra])
    run = run_dirs(tmp / "runs", name)[-1]
    return final_val_metrics(run), trained_tensors(run / "checkpoints" / "last.ckpt")


# What a validation epoch must have logged: equal dicts prove nothing when both are empty or partial.
REQUIRED = ("val/loss", "val/auc_per_graph", "val/iou_star_per_graph", "val/auc_pooled", "val/ece", "val/brier")


def assert_same_metrics(a: dict[str, float], b: dict[str, float]) -> None:
    missing = [key for key in REQUIRED if key not in a or key not in b]
    assert not missing, f"not logged: {missing}"
    assert a == b


@pytest.mark.parametrize("workers", [2])  # 0 workers: test_worker_count_does_not_change_the_run
def test_same_seed_same_metrics_and_checkpoint(synthetic_root, tmp_path, workers):
    args = [f"--data.num_workers={workers}"]
    metrics_a, weights_a = _fit(synthetic_root, tmp_path, "a", *args)
    metrics_b, weights_b = _fit(synthetic_root, tmp_path, "b", *args)
    assert_same_metrics(metrics_a, metrics_b)
    assert_same_tensors(weights_a, weights_b)


def test_worker_count_does_not_change_the_run(synthetic_root, tmp_path):
    """Augmentation seeds travel with the sample index, so 0 and 2 workers train the same model."""
    metrics_a, weights_a = _fit(synthetic_root, tmp_path, "w0", "--data.num_workers=0")
    metrics_b, weights_b = _fit(synthetic_root, tmp_path, "w2", "--data.num_workers=2")
    assert_same_metrics(metrics_a, metrics_b)
    assert_same_tensors(weights_a, weights_b)


def test_another_seed_changes_the_run(synthetic_root, tmp_path):
    metrics_a, weights_a = _fit(synthetic_root, tmp_path, "s7", "--seed_everything=7")
    metrics_b, weights_b = _fit(synthetic_root, tmp_path, "s8", "--seed_everything=8")
    assert any(not torch.equal(weights_a[k], weights_b[k]) for k in weights_a)
    assert all(key in metrics_a and key in metrics_b for key in REQUIRED) and metrics_a != metrics_b


def test_data_seed_changes_order_and_augmentation(synthetic_root, tmp_path):
    """data.seed drives order and augmentation (independent of the init seed)."""
    _, weights_a = _fit(synthetic_root, tmp_path, "d1", "--data.seed=1")
    _, weights_b = _fit(synthetic_root, tmp_path, "d2", "--data.seed=2")
    assert any(not torch.equal(weights_a[k], weights_b[k]) for k in weights_a)
