"""training.settings: the trainer.*, early_stopping.* and seed_everything values that cannot give a
meaningful run are one ConfigError naming the key; each bound tested at its edge (the lowest value
taken, the next one refused with its whole message). Through the CLI: tests/reliability/test_bad_inputs.py."""

from __future__ import annotations

import math

import pytest

from covis_lightning.errors import ConfigError
from covis_lightning.training.settings import check_run_settings, check_trainer_settings

# key, lowest value taken, the message's "must be ..." for the value below it
INTEGER_KEYS = [
    ("max_epochs", -1),
    ("max_steps", -1),
    ("min_epochs", 0),
    ("min_steps", 0),
    ("accumulate_grad_batches", 1),
    ("check_val_every_n_epoch", 1),
    ("log_every_n_steps", 0),
    ("num_sanity_val_steps", -1),
]
FRACTION_OR_COUNT = ["limit_train_batches", "limit_val_batches", "limit_test_batches", "limit_predict_batches"]


def refused(check, settings) -> str:
    with pytest.raises(ConfigError) as info:
        check(settings)
    return str(info.value)


# ----------------------------------------------------------------------------- integer trainer keys


@pytest.mark.parametrize(("key", "low"), INTEGER_KEYS)
def test_an_integer_key_takes_its_lowest_value_and_none(key, low):
    check_trainer_settings({key: low})
    check_trainer_settings({key: low + 3})
    check_trainer_settings({key: None})


@pytest.mark.parametrize(("key", "low"), INTEGER_KEYS)
def test_an_integer_key_refuses_the_value_below(key, low):
    assert (
        refused(check_trainer_settings, {key: low - 1}) == f"trainer.{key} must be an integer >= {low}, got {low - 1}"
    )


@pytest.mark.parametrize(("key", "low"), INTEGER_KEYS)
def test_an_integer_key_refuses_a_float(key, low):
    value = low + 1.0
    assert refused(check_trainer_settings, {key: value}) == f"trainer.{key} must be an integer >= {low}, got {value!r}"


def test_gradient_clip_val_is_any_number_from_zero():
    for value in (0, 0.0, 0.5, 3):
        check_trainer_settings({"gradient_clip_val": value})
    assert refused(check_trainer_settings, {"gradient_clip_val": -0.5}) == (
        "trainer.gradient_clip_val must be a finite number >= 0, got -0.5"
    )
    assert refused(check_trainer_settings, {"gradient_clip_val": math.inf}) == (
        "trainer.gradient_clip_val must be a finite number >= 0, got inf"
    )


def test_no_trainer_keys_no_error():
    check_trainer_settings({})
    check_trainer_settings({"accelerator": "cpu", "devices": 1, "precision": "bf16-mixed"})


# ----------------------------------------------------------------------------- limit_*_batches


@pytest.mark.parametrize("key", FRACTION_OR_COUNT)
def test_a_limit_is_a_fraction_or_a_count(key):
    for value in (0.0, 0.25, 1.0, 0, 1, 50, None):
        check_trainer_settings({key: value})


@pytest.mark.parametrize("key", FRACTION_OR_COUNT)
@pytest.mark.parametrize("value", [1.5, -0.1, math.nan, -math.inf])
def test_a_limit_fraction_outside_zero_to_one_is_refused(key, value):
    assert refused(check_trainer_settings, {key: value}) == (
        f"trainer.{key} must be a fraction in [0, 1] (or an integer count), got {value!r}"
    )


@pytest.mark.parametrize("key", FRACTION_OR_COUNT)
@pytest.mark.parametrize("value", [-1, True, "10"])
def test_a_limit_count_below_zero_or_of_another_type_is_refused(key, value):
    assert refused(check_trainer_settings, {key: value}) == f"trainer.{key} must be an integer >= 0, got {value!r}"


# ----------------------------------------------------------------------------- val_check_interval


@pytest.mark.parametrize("value", [None, 0.5, 1.0, 2.5, 1, 100, "epoch", {"steps": 3}])
def test_val_check_interval_taken(value):
    check_trainer_settings({"val_check_interval": value})


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (0.0, "trainer.val_check_interval must be a finite number > 0, got 0.0"),
        (-0.5, "trainer.val_check_interval must be a finite number > 0, got -0.5"),
        (math.nan, "trainer.val_check_interval must be a finite number > 0, got nan"),
        (0, "trainer.val_check_interval must be an integer > 0, got 0"),
        (-3, "trainer.val_check_interval must be an integer > 0, got -3"),
        (True, "trainer.val_check_interval must be an integer > 0, got True"),
        ([1], "trainer.val_check_interval must be a finite number > 0, got [1]"),
    ],
)
def test_val_check_interval_refused(value, message):
    assert refused(check_trainer_settings, {"val_check_interval": value}) == message


def test_the_keys_are_checked_in_order():
    assert refused(check_trainer_settings, {"val_check_interval": 0, "limit_val_batches": 2.0, "max_epochs": -2}) == (
        "trainer.max_epochs must be an integer >= -1, got -2"
    )
    assert refused(check_trainer_settings, {"val_check_interval": 0, "limit_val_batches": 2.0}) == (
        "trainer.limit_val_batches must be a fraction in [0, 1] (or an integer count), got 2.0"
    )


# ----------------------------------------------------------------------------- check_run_settings


@pytest.mark.parametrize("seed", [None, True, False, 0, 42, 2**32 - 1])
def test_seeds_taken(seed):
    check_run_settings({"seed_everything": seed})


@pytest.mark.parametrize("seed", [-1, 2**32, 1.5, "7"])
def test_seeds_refused(seed):
    assert refused(check_run_settings, {"seed_everything": seed}) == (
        f"seed_everything must be an integer >= 0 and < 4294967296, got {seed!r}"
    )


@pytest.mark.parametrize(
    "stopping",
    [
        None,
        {},
        {"patience": None},
        {"patience": 0, "min_delta": 0.0},
        {"patience": 5, "min_delta": 0.01},
        {"min_delta": 0},
    ],
)
def test_early_stopping_taken(stopping):
    check_run_settings({"early_stopping": stopping})
    check_run_settings({})


@pytest.mark.parametrize(
    ("stopping", "message"),
    [
        ({"patience": -1}, "early_stopping.patience must be an integer >= 0, got -1"),
        ({"patience": 2.0}, "early_stopping.patience must be an integer >= 0, got 2.0"),
        ({"min_delta": -0.01}, "early_stopping.min_delta must be a finite number >= 0, got -0.01"),
        ({"min_delta": None}, "early_stopping.min_delta must be a finite number >= 0, got None"),
        ({"patience": -1, "min_delta": -1}, "early_stopping.patience must be an integer >= 0, got -1"),
    ],
)
def test_early_stopping_refused(stopping, message):
    assert refused(check_run_settings, {"early_stopping": stopping}) == message


def test_the_trainer_section_is_checked_when_present():
    assert refused(check_run_settings, {"trainer": {"min_epochs": -1}}) == (
        "trainer.min_epochs must be an integer >= 0, got -1"
    )
    check_run_settings({"trainer": None})
    check_run_settings({"trainer": {"max_epochs": 3}})


def test_the_run_keys_come_before_the_trainers():
    config = {"seed_everything": -1, "early_stopping": {"patience": -1}, "trainer": {"max_epochs": -2}}
    assert refused(check_run_settings, config) == "seed_everything must be an integer >= 0 and < 4294967296, got -1"
    config["seed_everything"] = 1
    assert refused(check_run_settings, config) == "early_stopping.patience must be an integer >= 0, got -1"
