"""training.Plateau: the per-head plateau schedule is torch's ReduceLROnPlateau rule (mode max)."""

from __future__ import annotations

import math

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


def run(plateau: Plateau, values, groups) -> list[list[float]]:
    """The groups' lrs after each step."""
    seen = []
    for value in values:
        plateau.step(value, groups)
        seen.append([g["lr"] for g in groups])
    return seen


def test_a_fresh_plateau():
    plateau = Plateau(patience=3, factor=0.1)
    assert (plateau.patience, plateau.factor, plateau.threshold, plateau.eps) == (3, 0.1, 1e-4, 1e-8)
    assert plateau.state_dict() == {"best": -math.inf, "num_bad_epochs": 0}


def test_the_lr_drops_after_more_than_patience_bad_epochs_and_the_count_restarts():
    plateau, groups = Plateau(patience=2, factor=0.5), [{"lr": 1.0}, {"lr": 0.25}]
    seen = run(plateau, [0.5, 0.4, 0.4, 0.4, 0.3, 0.3, 0.2], groups)
    assert seen == [[1.0, 0.25], [1.0, 0.25], [1.0, 0.25], [0.5, 0.125], [0.5, 0.125], [0.5, 0.125], [0.25, 0.0625]]
    assert plateau.state_dict() == {"best": 0.5, "num_bad_epochs": 0}


def test_an_improvement_resets_the_bad_epochs():
    plateau, groups = Plateau(patience=1, factor=0.5), [{"lr": 1.0}]
    assert run(plateau, [0.5, 0.4, 0.6, 0.5], groups) == [[1.0], [1.0], [1.0], [1.0]]
    assert plateau.state_dict() == {"best": 0.6, "num_bad_epochs": 1}


def test_patience_zero_drops_at_the_first_bad_epoch():
    plateau, groups = Plateau(patience=0, factor=0.1), [{"lr": 1}]
    assert run(plateau, [0.5, 0.5], groups) == [[1], [pytest.approx(0.1)]]
    assert type(groups[0]["lr"]) is float


def test_the_relative_threshold():
    """Better means above best * (1 + threshold); equal to it is no better."""
    plateau = Plateau(patience=5, factor=0.5, threshold=0.5)
    run(plateau, [1.0, 1.4, 1.5], [])
    assert plateau.state_dict() == {"best": 1.0, "num_bad_epochs": 2}
    run(plateau, [1.6], [])
    assert plateau.state_dict() == {"best": 1.6, "num_bad_epochs": 0}


def test_the_default_threshold_is_one_in_ten_thousand():
    plateau = Plateau(patience=5, factor=0.5)
    run(plateau, [0.5, 0.50004], [])
    assert plateau.state_dict() == {"best": 0.5, "num_bad_epochs": 1}
    run(plateau, [0.50006], [])
    assert plateau.state_dict() == {"best": 0.50006, "num_bad_epochs": 0}


def test_an_equal_value_without_threshold_is_a_bad_epoch():
    plateau = Plateau(patience=5, factor=0.5, threshold=0.0)
    run(plateau, [0.5, 0.5], [])
    assert plateau.state_dict() == {"best": 0.5, "num_bad_epochs": 1}


def test_an_lr_step_not_above_eps_is_skipped():
    groups = [{"lr": 2e-8}, {"lr": 2.2e-8}, {"lr": 1.0}]
    run(Plateau(patience=0, factor=0.5), [0.5, 0.5], groups)  # 2e-8 would drop by exactly eps = 1e-8
    assert groups == [{"lr": 2e-8}, {"lr": 1.1e-8}, {"lr": 0.5}]
    groups = [{"lr": 1.0}]
    run(Plateau(patience=0, factor=0.5, eps=0.5), [0.5, 0.5], groups)
    assert groups == [{"lr": 1.0}]


def test_the_state_round_trip():
    plateau = Plateau(patience=4, factor=0.5)
    run(plateau, [0.7, 0.6, 0.6], [])
    again = Plateau(patience=4, factor=0.5)
    again.load_state_dict(plateau.state_dict())
    assert again.state_dict() == {"best": 0.7, "num_bad_epochs": 2}


def test_load_state_reads_numbers_and_defaults():
    plateau = Plateau(patience=1, factor=0.5)
    plateau.load_state_dict({"best": 1, "num_bad_epochs": 2.0})
    assert plateau.state_dict() == {"best": 1.0, "num_bad_epochs": 2}
    assert type(plateau.best) is float and type(plateau.num_bad_epochs) is int
    plateau.load_state_dict({})
    assert plateau.state_dict() == {"best": -math.inf, "num_bad_epochs": 0}
    run(plateau, [-5.0], [])
    assert plateau.state_dict() == {"best": -5.0, "num_bad_epochs": 0}
