"""training/resume.py without a fit: ExactResume's hooks on stand-in trainers (the RNG states it stores and
restores, the pending validation it records and re-runs, its warnings), the W&B run id file WandbResume writes
and read_wandb_id / continue_wandb_run read. The resumed fits are tests/reliability/test_resume.py and
test_wandb_resume.py."""

from __future__ import annotations

import io
import logging
import random
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from lightning.pytorch.trainer.states import TrainerFn

from covis_lightning.training.resume import (
    WANDB_ID_FILE,
    ExactResume,
    WandbResume,
    continue_wandb_run,
    read_wandb_id,
    wandb_id_file,
)

LOGGER = "covis_lightning.training.resume"
MODULE = SimpleNamespace()


@pytest.fixture(autouse=True)
def _global_rng_kept():
    """These tests seed and restore the global RNGs: the tests after them find them as they were."""
    states = (torch.get_rng_state(), np.random.get_state(), random.getstate())
    yield
    torch.set_rng_state(states[0])
    np.random.set_state(states[1])
    random.setstate(states[2])


def _trainer(
    fn: TrainerFn = TrainerFn.FITTING,
    *,
    sanity: bool = False,
    processed: int = 3,
    completed: int = 3,
    validate_next: bool = False,
    restarted_mid_epoch: bool = True,
    loader: object = None,
    epoch: int = 2,
) -> SimpleNamespace:
    """What ExactResume and pending_validation.validation_pending read of a Trainer."""
    progress = SimpleNamespace(current=SimpleNamespace(processed=processed, completed=completed))
    epoch_loop = SimpleNamespace(batch_progress=progress, _should_check_val_fx=lambda fetcher: validate_next)
    return SimpleNamespace(
        state=SimpleNamespace(fn=fn),
        sanity_checking=sanity,
        fit_loop=SimpleNamespace(
            epoch_loop=epoch_loop, _data_fetcher=object(), restarted_mid_epoch=restarted_mid_epoch
        ),
        train_dataloader=loader,
        current_epoch=epoch,
    )


# --------------------------------------------------------------------------- the pending validation
@pytest.mark.parametrize(
    ("fn", "sanity", "validating"),
    [
        (TrainerFn.FITTING, False, True),
        (TrainerFn.FITTING, True, False),  # the sanity check is no fit validation
        (TrainerFn.VALIDATING, False, False),
    ],
)
def test_a_fit_validation_is_under_way_from_its_start_to_its_end(fn, sanity, validating):
    callback = ExactResume()
    callback.on_validation_start(_trainer(fn, sanity=sanity), MODULE)
    assert callback._validating is validating
    checkpoint: dict = {}
    callback.on_save_checkpoint(_trainer(), MODULE, checkpoint)
    assert checkpoint == {"covis_validation_pending": validating}
    callback.on_validation_end(_trainer(fn, sanity=sanity), MODULE)
    assert callback._validating is False
    callback.on_save_checkpoint(_trainer(), MODULE, checkpoint)
    assert checkpoint == {"covis_validation_pending": False}


def test_a_checkpoint_saved_before_any_validation_is_not_pending():
    checkpoint: dict = {}
    ExactResume().on_save_checkpoint(_trainer(), MODULE, checkpoint)
    assert checkpoint == {"covis_validation_pending": False}


def test_a_checkpoint_saved_at_the_batch_before_a_validation_is_pending():
    # saved from on_train_batch_end (processed, not completed) when Lightning validates next
    checkpoint: dict = {}
    ExactResume().on_save_checkpoint(_trainer(processed=7, completed=6, validate_next=True), MODULE, checkpoint)
    assert checkpoint == {"covis_validation_pending": True}


def _loops() -> dict:
    counts = {"ready": 7, "started": 7, "processed": 7, "completed": 6}
    val = {"ready": 0, "started": 0, "processed": 0, "completed": 0}
    return {
        "fit_loop": {
            "epoch_loop.batch_progress": {"total": dict(counts), "current": dict(counts), "is_last_batch": True},
            "epoch_loop.val_loop.batch_progress": {"total": dict(val), "current": dict(val), "is_last_batch": True},
        }
    }


def test_loading_a_pending_checkpoint_resumes_inside_its_validation(caplog):
    checkpoint = {"covis_validation_pending": True, "epoch": 3, "loops": _loops()}
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        ExactResume().on_load_checkpoint(_trainer(), MODULE, checkpoint)
    fit = checkpoint["loops"]["fit_loop"]
    done = {"ready": 7, "started": 7, "processed": 7, "completed": 7}
    restarted = {"ready": 1, "started": 1, "processed": 0, "completed": 0}
    assert fit["epoch_loop.batch_progress"] == {"total": done, "current": done, "is_last_batch": True}
    assert fit["epoch_loop.val_loop.batch_progress"] == {
        "total": restarted,
        "current": restarted,
        "is_last_batch": False,
    }
    assert caplog.records == []


@pytest.mark.parametrize(
    ("fn", "pending"), [(TrainerFn.VALIDATING, True), (TrainerFn.FITTING, False), (TrainerFn.FITTING, None)]
)
def test_loading_a_checkpoint_not_pending_or_outside_fit_leaves_its_loops(caplog, fn, pending):
    checkpoint = {"epoch": 3, "loops": _loops()}
    if pending is not None:
        checkpoint["covis_validation_pending"] = pending
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        ExactResume().on_load_checkpoint(_trainer(fn), MODULE, checkpoint)
    assert checkpoint["loops"] == _loops()
    assert caplog.records == []


@pytest.mark.parametrize("loops", [None, {}, {"fit_loop": {"epoch_loop.batch_progress": {}}}])
def test_a_pending_checkpoint_of_another_loop_layout_skips_that_validation_and_says_so(caplog, loops):
    checkpoint = {"covis_validation_pending": True, "epoch": 3, "loops": loops}
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        ExactResume().on_load_checkpoint(_trainer(), MODULE, checkpoint)
    assert [(r.levelname, r.getMessage()) for r in caplog.records] == [
        (
            "WARNING",
            "the checkpoint was saved before epoch 3's validation completed, but its loop state is not laid out as "
            "this Lightning version's: that validation is skipped",
        )
    ]


# --------------------------------------------------------------------------- the RNG states
def _draws() -> tuple:
    return (torch.rand(3).tolist(), np.random.rand(3).tolist(), np.random.standard_normal(), random.random())


def test_the_rng_states_are_plain_values_that_load_with_weights_only():
    torch.manual_seed(1)
    np.random.seed(2)
    random.seed(3)
    np.random.standard_normal()  # leaves a cached Gaussian: has_gauss 1
    state = ExactResume().state_dict()
    name, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)
    assert set(state) == {"torch", "python", "numpy"}
    assert torch.equal(state["torch"], torch.get_rng_state())
    assert state["python"] == random.getstate()
    numpy = state["numpy"]
    assert set(numpy) == {"name", "keys", "pos", "has_gauss", "cached"}
    assert (numpy["name"], numpy["pos"], numpy["has_gauss"], numpy["cached"]) == ("MT19937", pos, 1, cached)
    assert (type(numpy["name"]), type(numpy["pos"]), type(numpy["has_gauss"]), type(numpy["cached"])) == (
        str,
        int,
        int,
        float,
    )
    assert numpy["keys"].dtype == torch.int64 and numpy["keys"].tolist() == keys.tolist()
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    torch.load(buffer, weights_only=True)  # no pickled numpy objects


def test_a_resumed_fit_draws_at_its_first_batch_what_the_saved_run_drew_next():
    torch.manual_seed(1)
    np.random.seed(2)
    random.seed(3)
    np.random.standard_normal()
    buffer = io.BytesIO()
    torch.save(ExactResume().state_dict(), buffer)
    expected = _draws()
    buffer.seek(0)
    resumed = ExactResume()
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    _draws()  # what happens between loading and the first step (other seeds, loader iterators)
    resumed.on_train_batch_start(_trainer(), MODULE, None, 0)
    assert _draws() == expected
    then = _draws()
    resumed.on_train_batch_start(_trainer(), MODULE, None, 1)  # once only
    assert _draws() != then
    assert resumed._pending_rng is None


def test_a_batch_start_without_a_loaded_state_leaves_the_rng_alone():
    torch.manual_seed(5)
    expected = torch.rand(2).tolist()
    torch.manual_seed(5)
    ExactResume().on_train_batch_start(_trainer(), MODULE, None, 0)
    assert torch.rand(2).tolist() == expected


def test_an_empty_rng_state_leaves_the_rng_alone():
    callback = ExactResume()
    callback.load_state_dict({})
    torch.manual_seed(5)
    expected = torch.rand(2).tolist()
    torch.manual_seed(5)
    callback.on_train_batch_start(_trainer(), MODULE, None, 0)
    assert torch.rand(2).tolist() == expected


def test_the_loaded_state_is_a_copy():
    state = ExactResume().state_dict()
    callback = ExactResume()
    callback.load_state_dict(state)
    state.clear()
    assert set(callback._pending_rng or {}) == {"torch", "python", "numpy"}


# --------------------------------------------------------------------------- the mid-epoch resume warning
def _resumed(loaded: bool = True) -> ExactResume:
    callback = ExactResume()
    if loaded:
        callback.load_state_dict(callback.state_dict())
    return callback


@pytest.mark.parametrize("done", [1, 3])
def test_a_mid_epoch_resume_with_a_loader_that_did_not_restore_its_position_says_the_epoch_restarts(caplog, done):
    for loader in (None, SimpleNamespace(resumed_at=None)):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger=LOGGER):
            _resumed().on_train_start(_trainer(processed=done, loader=loader), MODULE)
        assert [(r.levelname, r.getMessage()) for r in caplog.records] == [
            (
                "WARNING",
                f"mid-epoch resume at batch {done}: the train loader did not restore its position (not resumable, "
                "or a checkpoint without one); epoch 2 restarts at batch 0",
            )
        ]


@pytest.mark.parametrize(
    ("loaded", "restarted", "done", "loader"),
    [
        (True, True, 3, SimpleNamespace(resumed_at=3)),  # a ResumableLoader at its saved position
        (True, True, 3, SimpleNamespace(resumed_at=0)),
        (True, True, 0, None),  # resumed at an epoch's start
        (True, False, 3, None),  # not mid-epoch
        (False, True, 3, None),  # not resumed
    ],
)
def test_no_mid_epoch_warning_when_the_position_is_restored_or_not_needed(caplog, loaded, restarted, done, loader):
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        _resumed(loaded).on_train_start(_trainer(processed=done, restarted_mid_epoch=restarted, loader=loader), MODULE)
    assert caplog.records == []


# --------------------------------------------------------------------------- the W&B run id
def test_the_wandb_id_file_lies_in_the_checkpoint_folder(tmp_path):
    assert WANDB_ID_FILE == "wandb_run_id"
    assert wandb_id_file(str(tmp_path)) == tmp_path / "wandb_run_id"


def test_the_wandb_id_is_read_from_beside_the_checkpoint(tmp_path):
    (tmp_path / "wandb_run_id").write_text(" abc123 \n")
    assert read_wandb_id(tmp_path / "last.ckpt") == "abc123"
    assert read_wandb_id(str(tmp_path / "missing.ckpt")) == "abc123"  # (the file is not opened)


@pytest.mark.parametrize("case", ["no path", "empty path", "no file", "a folder", "blank"])
def test_no_wandb_id_without_a_file_holding_one(tmp_path, case):
    if case == "a folder":
        (tmp_path / "wandb_run_id").mkdir()
    if case == "blank":
        (tmp_path / "wandb_run_id").write_text(" \n")
    path = {"no path": None, "empty path": ""}.get(case, tmp_path / "last.ckpt")
    assert read_wandb_id(path) is None


class WandbLogger:
    """Stands in for lightning's WandbLogger (WandbResume knows it by its class name)."""

    def __init__(self, version) -> None:
        self.version = version


class CSVLogger(WandbLogger):
    pass


def _fit(folder, loggers, rank0: bool = True) -> SimpleNamespace:
    return SimpleNamespace(
        is_global_zero=rank0, loggers=loggers, checkpoint_callback=SimpleNamespace(dirpath=folder and str(folder))
    )


def test_a_fit_with_a_wandb_logger_stores_its_run_id_in_the_checkpoint_folder(tmp_path):
    folder = tmp_path / "checkpoints"
    WandbResume().on_fit_start(_fit(folder, [CSVLogger("version_0"), WandbLogger("run7")]), MODULE)
    assert sorted(p.name for p in folder.iterdir()) == ["wandb_run_id"]
    assert (folder / "wandb_run_id").read_text() == "run7\n"


@pytest.mark.parametrize(
    "case", ["other rank", "no wandb logger", "no run id", "no version", "no folder", "no callback"]
)
def test_no_wandb_id_file_without_a_wandb_run_and_a_folder_on_rank_zero(tmp_path, case):
    folder = tmp_path / "checkpoints"
    loggers = (
        [CSVLogger("version_0")] if case == "no wandb logger" else [WandbLogger(None if case == "no run id" else "r")]
    )
    trainer = _fit(None if case == "no folder" else folder, loggers, rank0=case != "other rank")
    if case == "no callback":
        trainer.checkpoint_callback = None
    if case == "no version":
        del loggers[0].version
    WandbResume().on_fit_start(trainer, MODULE)
    assert not folder.exists()
    assert list(tmp_path.iterdir()) == []


def _config(*loggers) -> dict:
    return {"trainer": {"logger": list(loggers) if len(loggers) != 1 else loggers[0]}}


def _wandb(**args) -> dict:
    return {"class_path": "lightning.pytorch.loggers.WandbLogger", "init_args": {"project": "p", **args}}


def test_a_resumed_fit_continues_the_stored_wandb_run(tmp_path, caplog):
    (tmp_path / WANDB_ID_FILE).write_text("stored\n")
    config = _config(_wandb())
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert continue_wandb_run(config, tmp_path / "last.ckpt") == "stored"
    assert config == _config(_wandb(id="stored", resume="allow"))
    assert caplog.records == []


def test_the_first_wandb_logger_of_a_list_continues_the_stored_run(tmp_path):
    (tmp_path / WANDB_ID_FILE).write_text("stored\n")
    csv = {"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": {"save_dir": "runs"}}
    bare = {"class_path": "WandbLogger"}  # no init_args: nothing to set
    config = _config(csv, bare, _wandb(), _wandb())
    assert continue_wandb_run(config, tmp_path / "last.ckpt") == "stored"
    assert config == _config(dict(csv), dict(bare), _wandb(id="stored", resume="allow"), _wandb())


@pytest.mark.parametrize(
    "logger",
    [
        {"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": {"save_dir": "runs"}},
        {"init_args": {"project": "p"}},
        {"class_path": "lightning.pytorch.loggers.WandbLogger", "init_args": None},
        _wandb(id="mine"),
        None,
    ],
)
def test_no_wandb_run_is_continued_without_a_wandb_logger_that_takes_the_id(tmp_path, logger):
    (tmp_path / WANDB_ID_FILE).write_text("stored\n")
    config = _config(logger)
    before = repr(config)
    assert continue_wandb_run(config, tmp_path / "last.ckpt") is None
    assert repr(config) == before


def test_no_wandb_run_is_continued_without_a_stored_id(tmp_path):
    config = _config(_wandb())
    assert continue_wandb_run(config, tmp_path / "last.ckpt") is None
    assert config == _config(_wandb())
    assert continue_wandb_run({}, Path(tmp_path / "last.ckpt")) is None
