"""training/checkpointing.py without a fit: CovisCheckpoint's hooks driven one by one on a stand-in trainer
(the real Lightning ModelCheckpoint machinery beneath, files in tmp_path), atomic_save_checkpoint and the
checkpoint.* settings check. The fits that show the same rules end to end are tests/training/test_checkpointing.py."""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from lightning.pytorch.trainer.states import TrainerFn

from covis_lightning.errors import ConfigError
from covis_lightning.training.checkpointing import CovisCheckpoint, atomic_save_checkpoint, check_checkpoint_settings

LOGGER = "covis_lightning.training.checkpointing"


class StandInTrainer:
    """What CovisCheckpoint and Lightning's ModelCheckpoint read of a Trainer in a fit; each save writes
    ``step N weights_only W`` and is recorded by its (temporary) file name."""

    def __init__(
        self,
        *,
        step: int = 0,
        epoch: int = 0,
        score: float | None = None,
        max_steps: int = -1,
        batches: int = 7,
        done: int | None = None,
        val_batches: int = 2,
        val_check_interval: float = 1.0,
        rank0: bool = True,
        ckpt_path: str | None = None,
    ) -> None:
        self.global_step, self.current_epoch = step, epoch
        self.callback_metrics = {} if score is None else {"val/auc": torch.tensor(score)}
        self.max_steps, self.num_training_batches = max_steps, batches
        progress = SimpleNamespace(current=SimpleNamespace(completed=batches if done is None else done))
        self.fit_loop = SimpleNamespace(
            epoch_loop=SimpleNamespace(batch_progress=progress, val_loop=SimpleNamespace(_has_run=True))
        )
        self.state = SimpleNamespace(fn=TrainerFn.FITTING)
        self.sanity_checking = False
        self.fast_dev_run = False
        self.is_global_zero = rank0
        self.loggers: list = []
        self.ckpt_path = ckpt_path
        self.check_val_every_n_epoch = 1
        self.num_val_batches = [val_batches]
        self.val_check_interval = val_check_interval
        self.barriers: list = []
        self.saves: list[tuple[str, bool]] = []
        self.strategy = SimpleNamespace(
            barrier=self.barriers.append,
            broadcast=lambda obj, src=0: obj,
            reduce_boolean_decision=lambda decision, all=True: decision,
            remove_checkpoint=os.remove,
        )

    def save_checkpoint(self, path, weights_only: bool = False) -> None:
        Path(path).write_text(f"step {self.global_step} weights_only {weights_only}")
        self.saves.append((Path(path).name, weights_only))


def _callback(tmp_path: Path, **kwargs) -> CovisCheckpoint:
    """The project's checkpoint settings (run_callbacks.add_callback_options), monitor val/auc."""
    settings = {
        "dirpath": str(tmp_path / "ck"),
        "monitor": "val/auc",
        "mode": "max",
        "save_last": True,
        "filename": "best-epoch{epoch:03d}",
        "auto_insert_metric_name": False,
        **kwargs,
    }
    return CovisCheckpoint(**settings)


def _files(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(folder.iterdir())} if folder.is_dir() else {}


def _written(trainer: StandInTrainer) -> list[str]:
    return [name for name, _ in trainer.saves]


MODULE = SimpleNamespace(automatic_optimization=True)


# --------------------------------------------------------------------------- settings
@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (
            {"every_n_train_steps": -1},
            "checkpoint.every_n_train_steps must be an integer >= 0 (0 = off), got -1",
        ),
        ({"every_n_train_steps": 2.5}, "checkpoint.every_n_train_steps must be an integer >= 0 (0 = off), got 2.5"),
        ({"every_n_epochs": -1}, "checkpoint.every_n_epochs must be an integer >= 0 (0 = off), got -1"),
        ({"every_n_epochs": 1.0}, "checkpoint.every_n_epochs must be an integer >= 0 (0 = off), got 1.0"),
        ({"save_top_k": -2}, "checkpoint.save_top_k must be an integer >= -1 (-1 = all), got -2"),
        ({"save_top_k": 1.0}, "checkpoint.save_top_k must be an integer >= -1 (-1 = all), got 1.0"),
        ({"save_top_k": None}, "checkpoint.save_top_k must be an integer >= -1 (-1 = all), got None"),
    ],
)
def test_a_checkpoint_setting_lightning_would_refuse_is_one_line_naming_its_key(settings, message):
    with pytest.raises(ConfigError) as caught:
        check_checkpoint_settings(settings)
    assert str(caught.value) == message
    with pytest.raises(ConfigError) as caught:
        CovisCheckpoint(**settings)  # the callback checks its own arguments
    assert str(caught.value) == message


@pytest.mark.parametrize(
    "settings",
    [
        {},
        {"every_n_train_steps": None, "every_n_epochs": None},
        {"every_n_train_steps": 0, "every_n_epochs": 0, "save_top_k": 0},
        {"every_n_train_steps": 1, "save_top_k": -1},
        {"every_n_epochs": 1, "save_top_k": -1},
    ],
)
def test_checkpoint_settings_at_their_bounds_and_unset_pass(settings):
    check_checkpoint_settings(settings)
    CovisCheckpoint(**settings)


# --------------------------------------------------------------------------- atomic_save_checkpoint
def test_atomic_save_passes_weights_only_and_ends_with_a_named_barrier(tmp_path):
    trainer = StandInTrainer(step=3)
    atomic_save_checkpoint(trainer, tmp_path / "a.ckpt", weights_only=True)
    atomic_save_checkpoint(trainer, tmp_path / "b.ckpt")
    assert trainer.saves == [(".a.ckpt.partial", True), (".b.ckpt.partial", False)]
    assert _files(tmp_path) == {"a.ckpt": "step 3 weights_only True", "b.ckpt": "step 3 weights_only False"}
    assert trainer.barriers == ["atomic_save_checkpoint", "atomic_save_checkpoint"]


def test_a_non_zero_rank_writes_its_part_and_leaves_the_rename_to_rank_zero(tmp_path):
    trainer = StandInTrainer(step=3, rank0=False)
    atomic_save_checkpoint(trainer, tmp_path / "last.ckpt")
    assert _files(tmp_path) == {".last.ckpt.partial": "step 3 weights_only False"}
    assert trainer.barriers == ["atomic_save_checkpoint"]


# --------------------------------------------------------------------------- resuming: load_state_dict
def _saved_state(dirpath, monitor: str | None = "val/auc", best: float | None = 0.75, **extra) -> dict:
    state = {
        "monitor": monitor,
        "best_model_score": None if best is None else torch.tensor(best),
        "best_model_path": f"{dirpath}/best-epoch001.ckpt",
        "current_score": torch.tensor(0.5),
        "dirpath": dirpath,
        "best_k_models": {f"{dirpath}/best-epoch001.ckpt": torch.tensor(0.75)},
        "kth_best_model_path": f"{dirpath}/best-epoch001.ckpt",
        "kth_value": torch.tensor(0.75),
        "last_model_path": f"{dirpath}/last.ckpt",
    }
    state.update(extra)
    return state


def _state_of(callback: CovisCheckpoint) -> dict:
    return {
        "best_model_score": callback.best_model_score,
        "best_model_path": callback.best_model_path,
        "best_k_models": callback.best_k_models,
        "kth_best_model_path": callback.kth_best_model_path,
        "kth_value": callback.kth_value,
        "last_model_path": callback.last_model_path,
    }


def _load_quietly(callback: CovisCheckpoint, state: dict) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning of Lightning's that was not filtered fails the test
        callback.load_state_dict(state)


def test_a_resume_in_the_same_folder_named_otherwise_restores_the_whole_ranking(tmp_path, monkeypatch, caplog):
    (tmp_path / "ck").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "ck")
    monkeypatch.chdir(tmp_path)
    for saved_dir in ("ck", str(tmp_path / "link")):  # relative, or through a symlink: the same folder
        callback = _callback(tmp_path)
        with caplog.at_level(logging.WARNING, logger=LOGGER):
            _load_quietly(callback, _saved_state(saved_dir))
        assert _state_of(callback) == {
            "best_model_score": torch.tensor(0.75),
            "best_model_path": f"{saved_dir}/best-epoch001.ckpt",
            "best_k_models": {f"{saved_dir}/best-epoch001.ckpt": torch.tensor(0.75)},
            "kth_best_model_path": f"{saved_dir}/best-epoch001.ckpt",
            "kth_value": torch.tensor(0.75),
            "last_model_path": f"{saved_dir}/last.ckpt",
        }
        assert callback.dirpath == str(tmp_path / "ck")
    assert caplog.records == []


@pytest.mark.parametrize("where", ["no dirpath saved", "no dirpath yet"])
def test_a_resume_without_a_folder_to_compare_restores_the_whole_ranking(tmp_path, where):
    if where == "no dirpath saved":
        callback, state = _callback(tmp_path), _saved_state("elsewhere")
        del state["dirpath"]
    else:
        callback, state = _callback(tmp_path, dirpath=None), _saved_state(str(tmp_path / "elsewhere"))
    _load_quietly(callback, state)
    assert callback.best_model_score == torch.tensor(0.75)
    assert callback.last_model_path == state["last_model_path"]
    assert callback.best_k_models == state["best_k_models"]


def test_a_resume_into_another_folder_carries_the_best_score_over_and_says_so(tmp_path, caplog):
    callback = _callback(tmp_path)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        _load_quietly(callback, _saved_state("/old/ck"))
    assert _state_of(callback) == {
        "best_model_score": torch.tensor(0.75),
        "best_model_path": "/old/ck/best-epoch001.ckpt",
        "best_k_models": {"/old/ck/best-epoch001.ckpt": torch.tensor(0.75)},
        "kth_best_model_path": "/old/ck/best-epoch001.ckpt",
        "kth_value": torch.tensor(0.75),
        "last_model_path": "",  # this folder's last.ckpt is its own
    }
    assert [(r.levelname, r.getMessage()) for r in caplog.records] == [
        (
            "WARNING",
            f"resuming into {tmp_path / 'ck'}, not the checkpoint's folder /old/ck: the best val/auc so far (0.7500, "
            "/old/ck/best-epoch001.ckpt) is carried over; a best file is written here only when an epoch beats it",
        )
    ]


def test_a_resume_into_another_folder_carries_only_the_keys_the_checkpoint_has(tmp_path):
    callback = _callback(tmp_path)
    state = _saved_state("/old/ck")
    del state["kth_value"], state["kth_best_model_path"]
    _load_quietly(callback, state)
    assert callback.best_model_score == torch.tensor(0.75)
    assert callback.best_k_models == {"/old/ck/best-epoch001.ckpt": torch.tensor(0.75)}
    assert callback.kth_best_model_path == ""
    assert callback.kth_value == torch.tensor(-float("inf"))  # (mode max's start)


@pytest.mark.parametrize(("monitor", "best"), [("val/loss", 0.75), (None, 0.75), ("val/auc", None)])
def test_a_resume_into_another_folder_carries_nothing_of_another_metric_or_no_score(tmp_path, caplog, monitor, best):
    callback = _callback(tmp_path)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        _load_quietly(callback, _saved_state("/old/ck", monitor=monitor, best=best))
    assert _state_of(callback) == {
        "best_model_score": None,
        "best_model_path": "/old/ck/best-epoch001.ckpt",  # (Lightning's own reload)
        "best_k_models": {},
        "kth_best_model_path": "",
        "kth_value": torch.tensor(-float("inf")),
        "last_model_path": "",
    }
    assert caplog.records == []


# --------------------------------------------------------------------------- resuming: on_fit_start
def test_a_fit_resumed_from_a_file_of_its_own_folder_remembers_its_time(tmp_path):
    (tmp_path / "ck").mkdir()
    resumed = tmp_path / "ck" / "last.ckpt"
    resumed.write_text("saved")
    os.utime(resumed, (1000.5, 1000.5))
    callback = _callback(tmp_path)
    callback.on_fit_start(StandInTrainer(ckpt_path=str(resumed)), MODULE)
    assert callback._resumed_from_mtime == 1000.5


@pytest.mark.parametrize("resumed", [None, "", "other/last.ckpt", "ck/missing.ckpt", "ck/sharded.ckpt"])
def test_a_fit_not_resumed_from_a_file_of_its_own_folder_remembers_no_time(tmp_path, resumed):
    (tmp_path / "ck" / "sharded.ckpt").mkdir(parents=True)  # a folder, not a file
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "last.ckpt").write_text("saved")
    callback = _callback(tmp_path)
    callback.on_fit_start(StandInTrainer(ckpt_path=resumed and str(tmp_path / resumed)), MODULE)
    assert callback._resumed_from_mtime is None


def test_a_callback_without_a_folder_never_resumes_here(tmp_path):
    resumed = tmp_path / "last.ckpt"
    resumed.write_text("saved")
    callback = _callback(tmp_path, dirpath=None)
    callback.on_fit_start(StandInTrainer(ckpt_path=str(resumed)), MODULE)
    assert callback._resumed_from_mtime is None


# --------------------------------------------------------------------------- resuming: best file names
def _candidates(epoch: int = 1) -> dict:
    return {"epoch": torch.tensor(epoch), "step": torch.tensor(14), "val/auc": torch.tensor(0.8)}


def _resumed_callback(tmp_path: Path, best_written_at: float, resumed_at: float = 1000.0) -> CovisCheckpoint:
    folder = tmp_path / "ck"
    folder.mkdir()
    (folder / "last.ckpt").write_text("saved")
    os.utime(folder / "last.ckpt", (resumed_at, resumed_at))
    (folder / "best-epoch001.ckpt").write_text("the stopped run's")
    os.utime(folder / "best-epoch001.ckpt", (best_written_at, best_written_at))
    callback = _callback(tmp_path)
    callback.on_fit_start(StandInTrainer(ckpt_path=str(folder / "last.ckpt")), MODULE)
    return callback


@pytest.mark.parametrize("written_at", [1000.0, 1000.5])
def test_a_best_file_written_after_the_resumed_checkpoint_is_replaced_not_versioned(tmp_path, caplog, written_at):
    callback = _resumed_callback(tmp_path, best_written_at=written_at)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        name = callback._get_metric_interpolated_filepath_name(_candidates(), StandInTrainer())
    expected = str(tmp_path / "ck" / "best-epoch001.ckpt")
    assert name == expected
    assert [r.getMessage() for r in caplog.records] == [
        f"{expected} was written after the checkpoint this fit resumed from: replacing it"
    ]


def test_a_best_file_older_than_the_resumed_checkpoint_is_kept_beside_a_versioned_one(tmp_path, caplog):
    callback = _resumed_callback(tmp_path, best_written_at=999.5)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        name = callback._get_metric_interpolated_filepath_name(_candidates(), StandInTrainer())
    assert name == str(tmp_path / "ck" / "best-epoch001-v1.ckpt")  # Lightning's rule
    assert caplog.records == []


def test_a_best_file_of_this_fits_ranking_is_lightnings_to_name(tmp_path):
    callback = _resumed_callback(tmp_path, best_written_at=1000.5)
    callback.best_k_models = {str(tmp_path / "ck" / "best-epoch001.ckpt"): torch.tensor(0.8)}
    name = callback._get_metric_interpolated_filepath_name(_candidates(), StandInTrainer())
    assert name == str(tmp_path / "ck" / "best-epoch001-v1.ckpt")


def test_a_new_best_file_name_of_a_resumed_fit_is_the_plain_name(tmp_path):
    callback = _resumed_callback(tmp_path, best_written_at=1000.5)
    name = callback._get_metric_interpolated_filepath_name(_candidates(epoch=2), StandInTrainer())
    assert name == str(tmp_path / "ck" / "best-epoch002.ckpt")


def test_a_fit_that_did_not_resume_versions_an_existing_best_file(tmp_path):
    (tmp_path / "ck").mkdir()
    (tmp_path / "ck" / "best-epoch001.ckpt").write_text("an earlier run's")
    callback = _callback(tmp_path)
    callback.on_fit_start(StandInTrainer(), MODULE)
    name = callback._get_metric_interpolated_filepath_name(_candidates(), StandInTrainer())
    assert name == str(tmp_path / "ck" / "best-epoch001-v1.ckpt")


# --------------------------------------------------------------------------- saving
def test_a_save_is_atomic_records_itself_and_tells_the_loggers_on_rank_zero(tmp_path):
    told: list = []
    logger = SimpleNamespace(after_save_checkpoint=told.append)
    callback = _callback(tmp_path, save_weights_only=True)
    trainer = StandInTrainer(step=9)
    trainer.loggers = [logger, logger]
    (tmp_path / "ck").mkdir()
    target = str(tmp_path / "ck" / "x.ckpt")
    callback._save_checkpoint(trainer, target)
    assert trainer.saves == [(".x.ckpt.partial", True)]
    assert _files(tmp_path / "ck") == {"x.ckpt": "step 9 weights_only True"}
    assert (callback._last_global_step_saved, callback._last_checkpoint_saved) == (9, target)
    assert told == [callback, callback]
    trainer.is_global_zero = False
    callback._save_checkpoint(trainer, target)
    assert told == [callback, callback]  # rank 0 only


def test_a_fresh_fit_replaces_an_earlier_runs_last_ckpt_and_says_so_once(tmp_path, caplog):
    folder = tmp_path / "ck"
    folder.mkdir()
    (folder / "last.ckpt").write_text("an earlier run's")
    callback = _callback(tmp_path)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        callback._refresh_last(StandInTrainer(step=3))
        callback._refresh_last(StandInTrainer(step=5))
    assert _files(folder) == {"last.ckpt": "step 5 weights_only False"}  # never last-v1.ckpt
    assert [r.getMessage() for r in caplog.records] == [
        f"{folder / 'last.ckpt'} is an earlier run's last.ckpt; this fit replaces it with its own state"
    ]
    assert callback.last_model_path == str(folder / "last.ckpt")
    assert callback._last_saved_step == 5


def test_a_fresh_fit_into_an_empty_folder_writes_last_ckpt_silently(tmp_path, caplog):
    callback = _callback(tmp_path)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        callback._refresh_last(StandInTrainer(step=3))
    assert _files(tmp_path / "ck") == {"last.ckpt": "step 3 weights_only False"}
    assert caplog.records == []
    assert callback._last_saved_step == 3


def test_without_save_last_no_last_ckpt_is_written(tmp_path):
    callback = _callback(tmp_path, save_last=False)
    trainer = StandInTrainer(step=3)
    callback._refresh_last(trainer)
    callback._save_last_checkpoint(trainer, {"epoch": torch.tensor(0), "step": torch.tensor(3)})
    callback.on_train_end(trainer, MODULE)
    assert trainer.saves == []
    assert callback.last_model_path == ""
    assert callback._last_saved_step is None


def _off_trainers() -> list[StandInTrainer]:
    smoke, validating, sanity = StandInTrainer(step=3), StandInTrainer(step=3), StandInTrainer(step=3)
    smoke.fast_dev_run = 1
    validating.state.fn = TrainerFn.VALIDATING
    sanity.sanity_checking = True
    return [smoke, validating, sanity]


@pytest.mark.parametrize("index", [0, 1, 2], ids=["fast_dev_run", "validate", "sanity check"])
def test_no_checkpoint_in_smoke_runs_outside_fit_and_in_the_sanity_check(tmp_path, index):
    trainer = _off_trainers()[index]
    trainer.callback_metrics = {"val/auc": torch.tensor(0.5)}
    assert CovisCheckpoint._off(trainer) is True
    callback = _callback(tmp_path, every_n_train_steps=1)
    callback._refresh_last(trainer)
    callback.on_train_batch_end(trainer, MODULE, None, None, 0)
    callback.on_validation_end(trainer, MODULE)
    trainer.num_val_batches = [0]  # (saves at the epoch's end)
    callback.on_train_epoch_end(trainer, MODULE)
    assert trainer.saves == []
    assert not (tmp_path / "ck").exists()


def test_a_fit_checkpoints_also_with_a_trainer_that_has_no_fast_dev_run(tmp_path):
    trainer = StandInTrainer(step=3)
    assert CovisCheckpoint._off(trainer) is False
    del trainer.fast_dev_run
    assert CovisCheckpoint._off(trainer) is False


# --------------------------------------------------------------------------- hooks: train batches
def test_step_saves_with_a_score_refresh_last_only(tmp_path):
    callback = _callback(tmp_path, every_n_train_steps=5)
    for step in range(1, 11):
        trainer = StandInTrainer(step=step, score=0.5)
        callback.on_train_batch_end(trainer, MODULE, None, None, step - 1)
        assert _written(trainer) == ([".last.ckpt.partial"] if step in (5, 10) else []), step
    assert _files(tmp_path / "ck") == {"last.ckpt": "step 10 weights_only False"}  # no best file: no fresh score


def test_step_saves_every_step(tmp_path):
    callback = _callback(tmp_path, every_n_train_steps=1)
    for step in (1, 2):
        trainer = StandInTrainer(step=step, score=0.5)
        callback.on_train_batch_end(trainer, MODULE, None, None, step - 1)
        assert _written(trainer) == [".last.ckpt.partial"]


def test_step_saves_without_a_score_are_lightnings(tmp_path):
    callback = _callback(tmp_path, monitor=None, filename="step{step}", every_n_train_steps=5)
    for step in (4, 5):
        callback.on_train_batch_end(StandInTrainer(step=step), MODULE, None, None, step - 1)
    assert _files(tmp_path / "ck") == {
        "last.ckpt": "step 5 weights_only False",
        "step5.ckpt": "step 5 weights_only False",
    }


def test_without_step_saves_a_batch_writes_nothing(tmp_path):
    callback = _callback(tmp_path)
    trainer = StandInTrainer(step=5, score=0.5)
    callback.on_train_batch_end(trainer, MODULE, None, None, 4)
    assert trainer.saves == []


@pytest.mark.parametrize("max_steps", [1, 10])
def test_the_stop_on_max_steps_writes_last_ckpt_once_at_that_step(tmp_path, max_steps):
    callback = _callback(tmp_path)
    for step in range(max(1, max_steps - 1), max_steps + 1):
        trainer = StandInTrainer(step=step, max_steps=max_steps, done=step - 1)
        callback.on_train_batch_end(trainer, MODULE, None, None, step - 1)
        assert _written(trainer) == ([".last.ckpt.partial"] if step == max_steps else [])
    again = StandInTrainer(step=max_steps, max_steps=max_steps)
    callback.on_train_batch_end(again, MODULE, None, None, max_steps - 1)
    callback.on_train_end(again, MODULE)
    assert again.saves == []  # already written at this step
    assert _files(tmp_path / "ck") == {"last.ckpt": f"step {max_steps} weights_only False"}


def test_without_max_steps_a_batch_writes_nothing(tmp_path):
    callback = _callback(tmp_path)
    trainer = StandInTrainer(step=5, max_steps=-1)
    callback.on_train_batch_end(trainer, MODULE, None, None, 4)
    assert trainer.saves == []


def test_a_step_save_at_max_steps_is_not_written_twice(tmp_path):
    callback = _callback(tmp_path, monitor=None, filename="step{step}", every_n_train_steps=5)
    trainer = StandInTrainer(step=5, max_steps=5)
    callback.on_train_batch_end(trainer, MODULE, None, None, 4)
    assert sorted(_written(trainer)) == [".last.ckpt.partial", ".step5.ckpt.partial"]


# --------------------------------------------------------------------------- hooks: epoch end, validation end
def test_validation_end_saves_the_best_file_then_last_ckpt(tmp_path):
    callback = _callback(tmp_path)
    callback._defer_save_until_validation = True
    trainer = StandInTrainer(step=7, score=0.5, val_check_interval=0.5)
    callback.on_validation_end(trainer, MODULE)
    assert _written(trainer) == [".best-epoch000.ckpt.partial", ".last.ckpt.partial"]
    assert callback._defer_save_until_validation is False
    assert callback._last_saved_step == 7
    assert callback.best_model_path == str(tmp_path / "ck" / "best-epoch000.ckpt")


def test_a_worse_validation_refreshes_last_ckpt_only(tmp_path):
    callback = _callback(tmp_path)
    callback.on_validation_end(StandInTrainer(step=7, score=0.5, val_check_interval=0.5), MODULE)
    trainer = StandInTrainer(step=14, epoch=1, score=0.4, val_check_interval=0.5)
    callback.on_validation_end(trainer, MODULE)
    assert _written(trainer) == [".last.ckpt.partial"]  # Lightning alone: nothing (no top-k file saved)
    assert _files(tmp_path / "ck") == {
        "best-epoch000.ckpt": "step 7 weights_only False",
        "last.ckpt": "step 14 weights_only False",
    }


@pytest.mark.parametrize("every", [1, 5])
def test_with_step_saves_the_best_files_are_saved_at_validations(tmp_path, every):
    callback = _callback(tmp_path, every_n_train_steps=every)
    trainer = StandInTrainer(step=7, score=0.5, val_check_interval=0.5)
    callback.on_validation_end(trainer, MODULE)
    assert _written(trainer) == [".best-epoch000.ckpt.partial", ".last.ckpt.partial"]


def test_with_step_saves_and_no_score_a_validation_writes_last_ckpt_only(tmp_path):
    callback = _callback(tmp_path, monitor=None, every_n_train_steps=5)
    trainer = StandInTrainer(step=7, val_check_interval=0.5)
    callback.on_validation_end(trainer, MODULE)
    assert _written(trainer) == [".last.ckpt.partial"]


def test_best_files_every_third_epoch(tmp_path):
    callback = _callback(tmp_path, every_n_epochs=3, save_top_k=-1)
    written = []
    for epoch in range(4):
        trainer = StandInTrainer(step=7 * (epoch + 1), epoch=epoch, score=0.5 + epoch / 10, val_check_interval=0.5)
        callback.on_validation_end(trainer, MODULE)
        written.append(_written(trainer))
    best = [".best-epoch002.ckpt.partial", ".last.ckpt.partial"]
    assert written == [[".last.ckpt.partial"], [".last.ckpt.partial"], best, [".last.ckpt.partial"]]


def test_with_epoch_saves_off_a_validation_writes_last_ckpt_only(tmp_path):
    callback = _callback(tmp_path, every_n_epochs=0)
    trainer = StandInTrainer(step=7, score=0.5, val_check_interval=0.5)
    callback.on_validation_end(trainer, MODULE)
    assert _written(trainer) == [".last.ckpt.partial"]


def test_when_saves_belong_to_the_epoch_end_the_validation_end_writes_nothing(tmp_path):
    callback = _callback(tmp_path, save_on_train_epoch_end=True)
    trainer = StandInTrainer(step=7, score=0.5, val_check_interval=0.5)
    callback.on_validation_end(trainer, MODULE)
    assert trainer.saves == []
    callback.on_train_epoch_end(trainer, MODULE)
    assert _written(trainer) == [".best-epoch000.ckpt.partial", ".last.ckpt.partial"]


def test_with_validation_at_the_validation_end_the_epoch_end_writes_nothing(tmp_path):
    callback = _callback(tmp_path)
    trainer = StandInTrainer(step=7, score=0.5, val_check_interval=0.5)
    callback.on_train_epoch_end(trainer, MODULE)
    assert trainer.saves == []


@pytest.mark.parametrize(
    ("max_steps", "step", "done", "saved"),
    [
        (10, 10, 6, False),  # max_steps stopped the epoch after 6 of its 7 batches
        (1, 1, 0, False),
        (10, 10, 7, True),  # the last batch: the epoch is complete
        (14, 10, 3, True),  # not at max_steps
        (-1, 10, 3, True),  # no max_steps
    ],
)
def test_an_epoch_stopped_by_max_steps_saves_nothing_at_its_end(tmp_path, max_steps, step, done, saved):
    callback = _callback(tmp_path)
    trainer = StandInTrainer(step=step, score=0.5, max_steps=max_steps, done=done, val_batches=0)
    assert CovisCheckpoint._stopped_mid_epoch(trainer) is not saved
    callback.on_train_epoch_end(trainer, MODULE)
    assert _written(trainer) == ([".best-epoch000.ckpt.partial", ".last.ckpt.partial"] if saved else [])


def test_the_train_end_writes_last_ckpt_unless_written_at_this_step(tmp_path):
    callback = _callback(tmp_path)
    trainer = StandInTrainer(step=7, score=0.5, val_check_interval=0.5)
    callback.on_train_end(trainer, MODULE)
    assert _written(trainer) == [".last.ckpt.partial"]
    callback.on_train_end(trainer, MODULE)
    assert _written(trainer) == [".last.ckpt.partial"]
    later = StandInTrainer(step=8, score=0.5)
    callback.on_train_end(later, MODULE)
    assert _written(later) == [".last.ckpt.partial"]
    assert _files(tmp_path / "ck") == {"last.ckpt": "step 8 weights_only False"}


def test_the_callback_takes_lightnings_positional_arguments(tmp_path):
    callback = CovisCheckpoint(str(tmp_path / "ck"), "best-{epoch}", "val/auc")
    assert (callback.dirpath, callback.filename, callback.monitor) == (str(tmp_path / "ck"), "best-{epoch}", "val/auc")


def test_the_best_file_a_save_replaces_keeps_its_name(tmp_path):
    # top-k full: the file of the k-th best is deleted after this save, so its name is free (Lightning's rule)
    (tmp_path / "ck").mkdir()
    kth = tmp_path / "ck" / "best-epoch001.ckpt"
    kth.write_text("the k-th best")
    callback = _callback(tmp_path)
    name = callback._get_metric_interpolated_filepath_name(_candidates(), StandInTrainer(), del_filepath=str(kth))
    assert name == str(kth)


def test_a_last_name_with_the_epoch_in_it_is_formatted_with_the_fits_values(tmp_path, caplog):
    folder = tmp_path / "ck"
    folder.mkdir()
    (folder / "last-epoch001.ckpt").write_text("an earlier run's")
    callback = _callback(tmp_path)
    callback.CHECKPOINT_NAME_LAST = "last-epoch{epoch:03d}"
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        callback._refresh_last(StandInTrainer(step=10, epoch=1))
    assert [r.getMessage() for r in caplog.records] == [
        f"{folder / 'last-epoch001.ckpt'} is an earlier run's last.ckpt; this fit replaces it with its own state"
    ]
    assert _files(folder) == {"last-epoch001.ckpt": "step 10 weights_only False"}
    callback.on_validation_end(StandInTrainer(step=14, epoch=2, score=0.5, val_check_interval=0.5), MODULE)
    assert _files(folder) == {
        "best-epoch002.ckpt": "step 14 weights_only False",
        "last-epoch002.ckpt": "step 14 weights_only False",  # (Lightning removes the previous last file)
    }
