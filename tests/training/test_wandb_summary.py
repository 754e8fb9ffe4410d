"""training.wandb_summary: the W&B summary of every monitored metric is its best value so far.

Driven directly: a stand-in W&B run (``define_metric`` recorded, a ``summary`` dict) behind a
logger class named ``WandbLogger`` (the callback tells W&B loggers by that class name), real
ModelCheckpoint / EarlyStopping monitors, SimpleNamespace trainers. A real offline W&B run through
a fit is in tests/reliability/test_wandb_runs.py."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch
from lightning.pytorch import Callback
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint

from covis_lightning.training import WandbBestSummary
from covis_lightning.training.wandb_summary import STEP_METRIC, _better, monitored_metrics


class Run:
    def __init__(self):
        self.defined = []
        self.summary = {}

    def define_metric(self, name, **kwargs):
        self.defined.append((name, kwargs))


class WandbLogger:  # the name the callback looks for
    def __init__(self, run):
        self.experiment = run


class CSVLogger:
    @property
    def experiment(self):
        raise AssertionError("a logger that is not W&B is never asked for its run")


def trainer(*, loggers=(), callbacks=(), global_zero=True, sanity=False, metrics=None):
    return SimpleNamespace(
        loggers=list(loggers),
        callbacks=list(callbacks),
        is_global_zero=global_zero,
        sanity_checking=sanity,
        callback_metrics=dict(metrics or {}),
    )


def test_the_stand_in_has_lightnings_class_name():
    from lightning.pytorch.loggers import WandbLogger as Real

    assert Real.__name__ == WandbLogger.__name__


def test_the_step_metric_is_lightnings_global_step():
    assert STEP_METRIC == "trainer/global_step"


# ----------------------------------------------------------------------------- monitored_metrics


def test_monitors_of_the_module_and_the_callbacks():
    module = SimpleNamespace(monitors={"val/a/auc_per_graph": "max", "val/b/auc_per_graph": "max"})
    callbacks = [
        ModelCheckpoint(monitor="val/a/auc_per_graph", mode="min"),  # a callback's mode wins
        EarlyStopping(monitor="val/loss", mode="min"),
        ModelCheckpoint(),  # no monitor: last.ckpt only
        Callback(),
    ]
    found = monitored_metrics(trainer(callbacks=callbacks), module)
    assert found == {"val/a/auc_per_graph": "min", "val/b/auc_per_graph": "max", "val/loss": "min"}
    assert module.monitors == {"val/a/auc_per_graph": "max", "val/b/auc_per_graph": "max"}  # not edited


@pytest.mark.parametrize("module", [SimpleNamespace(), SimpleNamespace(monitors=None), SimpleNamespace(monitors={})])
def test_a_module_without_monitors(module):
    assert monitored_metrics(trainer(callbacks=[EarlyStopping(monitor="val/auc", mode="max")]), module) == {
        "val/auc": "max"
    }
    assert monitored_metrics(trainer(), module) == {}


# ----------------------------------------------------------------------------- _better


@pytest.mark.parametrize(
    ("value", "best", "mode", "better"),
    [
        (0.5, None, "max", True),
        (0.5, None, "min", True),
        (0.6, 0.5, "max", True),
        (0.5, 0.5, "max", False),
        (0.4, 0.5, "max", False),
        (0.4, 0.5, "min", True),
        (0.5, 0.5, "min", False),
        (0.6, 0.5, "min", False),
    ],
)
def test_better(value, best, mode, better):
    assert _better(value, best, mode) is better


# ----------------------------------------------------------------------------- setup


def test_setup_defines_each_monitor_without_a_summary_on_every_run():
    runs = [Run(), Run()]
    callback = WandbBestSummary()
    t = trainer(
        loggers=[CSVLogger(), WandbLogger(runs[0]), WandbLogger(runs[1])],
        callbacks=[ModelCheckpoint(monitor="val/auc", mode="max"), EarlyStopping(monitor="val/loss", mode="min")],
    )
    callback.setup(t, SimpleNamespace(), "fit")
    assert callback._modes == {"val/auc": "max", "val/loss": "min"}
    for run in runs:
        assert run.defined == [
            ("val/auc", {"summary": "none", "step_metric": "trainer/global_step", "step_sync": True}),
            ("val/loss", {"summary": "none", "step_metric": "trainer/global_step", "step_sync": True}),
        ]


def test_setup_defines_the_modules_own_monitors():
    run = Run()
    callback = WandbBestSummary()
    module = SimpleNamespace(monitors={"val/h1/auc_per_graph": "max"})
    callback.setup(trainer(loggers=[WandbLogger(run)]), module, "fit")
    assert callback._modes == {"val/h1/auc_per_graph": "max"}
    assert run.defined == [
        ("val/h1/auc_per_graph", {"summary": "none", "step_metric": "trainer/global_step", "step_sync": True})
    ]


def test_without_a_wandb_logger_nothing_is_set_up():
    callback = WandbBestSummary()
    callback.setup(trainer(loggers=[CSVLogger()], callbacks=[ModelCheckpoint(monitor="val/auc")]), None, "fit")
    assert callback._modes == {}


def test_other_ranks_have_no_run():
    run = Run()
    callback = WandbBestSummary()
    t = trainer(loggers=[WandbLogger(run)], callbacks=[ModelCheckpoint(monitor="val/auc")], global_zero=False)
    callback.setup(t, None, "fit")
    assert callback._modes == {} and run.defined == []
    assert WandbBestSummary._runs(t) == []


# ----------------------------------------------------------------------------- on_validation_end


def set_up(**modes):
    callback = WandbBestSummary()
    callback._modes = dict(modes)
    return callback


def test_the_summary_keeps_each_metrics_best():
    run = Run()
    callback = set_up(**{"val/auc": "max", "val/loss": "min"})
    t = trainer(loggers=[WandbLogger(run)])
    for auc, loss in [(0.6, 0.9), (0.7, 1.0), (0.65, 0.8)]:
        t.callback_metrics = {"val/auc": torch.tensor(auc), "val/loss": torch.tensor(loss), "val/other": 5.0}
        callback.on_validation_end(t, None)
    assert callback.best == {"val/auc": pytest.approx(0.7), "val/loss": pytest.approx(0.8)}
    assert run.summary == {"val/auc": pytest.approx(0.7), "val/loss": pytest.approx(0.8)}
    assert all(type(v) is float for v in run.summary.values())


def test_every_run_gets_the_summary_and_its_own_copy():
    runs = [Run(), Run()]
    callback = set_up(**{"val/auc": "max"})
    t = trainer(loggers=[WandbLogger(runs[0]), WandbLogger(runs[1])], metrics={"val/auc": 0.5})
    callback.on_validation_end(t, None)
    assert runs[0].summary == runs[1].summary == {"val/auc": 0.5}
    runs[0].summary["val/auc"] = 0.0
    assert callback.best == {"val/auc": 0.5}


def test_a_missing_or_non_finite_value_is_skipped():
    run = Run()
    callback = set_up(**{"val/a": "max", "val/b": "max", "val/c": "max", "val/d": "min"})
    callback.best = {"val/b": 0.5}
    t = trainer(
        loggers=[WandbLogger(run)],
        metrics={"val/b": torch.tensor(math.nan), "val/c": math.inf, "val/d": torch.tensor(0.25)},
    )
    callback.on_validation_end(t, None)
    assert callback.best == {"val/b": 0.5, "val/d": 0.25}
    assert run.summary == {"val/b": 0.5, "val/d": 0.25}


def test_a_non_finite_value_first_does_not_stop_the_others():
    run = Run()
    callback = set_up(**{"val/a": "max", "val/b": "max"})
    callback.on_validation_end(trainer(loggers=[WandbLogger(run)], metrics={"val/a": -math.inf, "val/b": 0.5}), None)
    assert run.summary == {"val/b": 0.5}


def test_the_sanity_check_writes_no_summary():
    run = Run()
    callback = set_up(**{"val/auc": "max"})
    callback.on_validation_end(trainer(loggers=[WandbLogger(run)], sanity=True, metrics={"val/auc": 0.9}), None)
    assert callback.best == {} and run.summary == {}


def test_without_a_run_no_best_is_kept():
    callback = set_up(**{"val/auc": "max"})
    callback.on_validation_end(trainer(loggers=[CSVLogger()], metrics={"val/auc": 0.9}), None)
    assert callback.best == {}
    callback.on_validation_end(trainer(loggers=[WandbLogger(Run())], global_zero=False, metrics={"val/auc": 0.9}), None)
    assert callback.best == {}


def test_a_fresh_callback_writes_an_empty_summary():
    run = Run()
    WandbBestSummary().on_validation_end(trainer(loggers=[WandbLogger(run)], metrics={"val/auc": 0.9}), None)
    assert run.summary == {}


def test_a_resumed_best_is_kept_until_beaten():
    run = Run()
    callback = set_up(**{"val/auc": "max"})
    callback.load_state_dict({"best": {"val/auc": 0.8}})
    t = trainer(loggers=[WandbLogger(run)], metrics={"val/auc": 0.7})
    callback.on_validation_end(t, None)
    assert run.summary == {"val/auc": 0.8}
    t.callback_metrics = {"val/auc": 0.85}
    callback.on_validation_end(t, None)
    assert run.summary == {"val/auc": 0.85}


# ----------------------------------------------------------------------------- state


def test_the_state_is_a_copy_of_the_best_values():
    callback = WandbBestSummary()
    callback.best = {"val/auc": 0.7}
    state = callback.state_dict()
    assert state == {"best": {"val/auc": 0.7}}
    callback.best["val/auc"] = 0.9
    assert state == {"best": {"val/auc": 0.7}}


def test_load_state_reads_names_and_numbers():
    callback = WandbBestSummary()
    callback.load_state_dict({"best": {"val/auc": 1, 3: torch.tensor(0.5).item()}})
    assert callback.best == {"val/auc": 1.0, "3": 0.5}
    assert [type(k) for k in callback.best] == [str, str]
    assert [type(v) for v in callback.best.values()] == [float, float]


def test_load_state_without_best_values():
    callback = WandbBestSummary()
    callback.best = {"val/auc": 0.7}
    callback.load_state_dict({})
    assert callback.best == {}
