"""training.Plateau: the per-head plateau schedule is torch's ReduceLROnPlateau rule (mode max)."""

from __future__ import annotations

import pytest
import torch

from covis_lightning.training import Plateau


def test_plateau_rule_matches_torch_reduce_lr_on_plateau():
    values = [0.5, 0.6, 0.6, 0.59, 0.61, 0.61, 0.7, 0.69, 0.68, 0.67]
    param = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.SGD([param], lr=1.0)
    reference = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, mode="max", patience=1, factor=0.5)
    ours, group = Plateau(patience=1, factor=0.5), {"lr": 1.0}
    for value in values:
        reference.step(value)
        ours.step(value, [group])
        assert group["lr"] == pytest.approx(optimizer.param_groups[0]["lr"])
    assert group["lr"] < 1.0  # the sequence did stall
