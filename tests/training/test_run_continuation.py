"""training/run_continuation.py without a fit: the logger version a resumed fit gets (hand-made configs), the
metrics.csv rows it keeps (hand-made rows and checkpoint dicts) and the file it leaves (a real CSVLogger on a
stand-in trainer). The resumed fits are tests/reliability/test_resume_folder.py."""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from lightning.pytorch.loggers import CSVLogger

from covis_lightning.training.pending_validation import PENDING_KEY
from covis_lightning.training.run_continuation import continue_logger_version, continue_metrics_csv, rows_to_keep

LOGGER = "covis_lightning.training.run_continuation"
CSV = "lightning.pytorch.loggers.CSVLogger"


def _config(*loggers, checkpoint: dict | None = None, **trainer) -> dict:
    config: dict = {"trainer": {"logger": list(loggers) if len(loggers) != 1 else loggers[0], **trainer}}
    if checkpoint is not None:
        config["checkpoint"] = checkpoint
    return config


def _logger(class_path: str = CSV, **args) -> dict:
    return {"class_path": class_path, "init_args": args}


# --------------------------------------------------------------------------- continue_logger_version
@pytest.mark.parametrize(
    ("class_path", "folder", "version"),
    [
        (CSV, "version_3", 3),
        ("lightning.pytorch.loggers.TensorBoardLogger", "version_0", 0),
        ("CSVLogger", "version_12", 12),
        (CSV, "mine", "mine"),  # a named version: the name
        (CSV, "version_03", "version_03"),  # not a name the loggers give version 3 (that is version_3)
        (CSV, "version_x", "version_x"),
    ],
)
def test_a_resume_writes_into_the_checkpoints_run_folder(tmp_path, caplog, class_path, folder, version):
    config = _config(_logger(class_path, save_dir=str(tmp_path / "runs"), name="x"))
    ckpt = tmp_path / "runs" / "x" / folder / "checkpoints" / "last.ckpt"
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert continue_logger_version(config, ckpt) == tmp_path / "runs" / "x" / folder
    assert config == _config(_logger(class_path, save_dir=str(tmp_path / "runs"), name="x", version=version))
    assert caplog.records == []


def test_the_run_folder_is_found_under_the_trainers_root_or_the_working_folder(tmp_path, monkeypatch):
    config = _config(_logger(save_dir=None, name="x"), default_root_dir=str(tmp_path / "root"))
    ckpt = tmp_path / "root" / "x" / "version_1" / "checkpoints" / "last.ckpt"
    assert continue_logger_version(config, ckpt) == ckpt.parent.parent
    assert config["trainer"]["logger"]["init_args"]["version"] == 1
    monkeypatch.chdir(tmp_path)
    config = _config(_logger(name="x"))
    assert continue_logger_version(config, Path("x/version_2/checkpoints/last.ckpt")) == Path("x/version_2")
    assert config["trainer"]["logger"]["init_args"]["version"] == 2


@pytest.mark.parametrize("name", [None, ""])
def test_a_logger_without_a_name_has_its_versions_in_its_save_dir(tmp_path, name):
    config = _config(_logger(save_dir=str(tmp_path / "runs"), name=name))
    ckpt = tmp_path / "runs" / "version_4" / "checkpoints" / "last.ckpt"
    assert continue_logger_version(config, ckpt) == ckpt.parent.parent
    assert config["trainer"]["logger"]["init_args"] == {"save_dir": str(tmp_path / "runs"), "name": name, "version": 4}


def test_the_save_dir_wins_over_the_trainers_root(tmp_path):
    config = _config(_logger(save_dir=str(tmp_path / "runs"), name="x"), default_root_dir=str(tmp_path / "root"))
    assert continue_logger_version(config, tmp_path / "root" / "x" / "version_1" / "checkpoints" / "a.ckpt") is None
    assert continue_logger_version(config, tmp_path / "runs" / "x" / "version_1" / "checkpoints" / "a.ckpt")


def test_only_the_first_logger_decides_the_run_folder(tmp_path):
    csv = _logger(save_dir=str(tmp_path / "runs"), name="x")
    config = _config(_logger("lightning.pytorch.loggers.WandbLogger", project="p"), csv)
    assert continue_logger_version(config, tmp_path / "runs" / "x" / "version_3" / "checkpoints" / "last.ckpt") is None
    assert config == _config(_logger("lightning.pytorch.loggers.WandbLogger", project="p"), csv)
    config = _config(dict(csv), _logger(save_dir=str(tmp_path / "runs"), name="y"))
    assert continue_logger_version(config, tmp_path / "runs" / "x" / "version_3" / "checkpoints" / "last.ckpt")
    assert [item["init_args"].get("version") for item in config["trainer"]["logger"]] == [3, None]


@pytest.mark.parametrize(
    ("config", "where"),
    [
        ("csv", "runs/x/version_3/elsewhere"),  # not a run folder's checkpoints/
        ("csv", "runs/y/version_3/checkpoints"),  # another logger folder
        ("csv", "version_3/checkpoints"),
        ("dirpath", "runs/x/version_3/checkpoints"),  # checkpoint.dirpath puts the checkpoints elsewhere
        ("no init_args", "runs/x/version_3/checkpoints"),
        ("wandb", "runs/x/version_3/checkpoints"),
        ("similar name", "runs/x/version_3/checkpoints"),
        ("no class", "runs/x/version_3/checkpoints"),
        ("no logger", "runs/x/version_3/checkpoints"),
    ],
)
def test_the_logger_version_is_left_alone_for_another_folder_or_logger(tmp_path, caplog, config, where):
    args = {"save_dir": str(tmp_path / "runs"), "name": "x"}
    cfg = {
        "csv": _config(_logger(**args)),
        "dirpath": _config(_logger(**args), checkpoint={"dirpath": str(tmp_path / "runs/x/version_3/checkpoints")}),
        "no init_args": _config({"class_path": CSV, "init_args": None}),
        "wandb": _config(_logger("lightning.pytorch.loggers.WandbLogger", **args)),
        "similar name": _config(_logger("my.CSVLoggerPlus", **args)),
        "no class": _config({"init_args": dict(args)}),
        "no logger": {"trainer": {}},
    }[config]
    before = repr(cfg)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert continue_logger_version(cfg, tmp_path / where / "last.ckpt") is None
    assert repr(cfg) == before
    assert caplog.records == []


@pytest.mark.parametrize("version", [3, "version_3"])
def test_a_version_of_the_config_that_names_the_checkpoints_folder_is_kept_silently(tmp_path, caplog, version):
    config = _config(_logger(save_dir=str(tmp_path / "runs"), name="x", version=version))
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        ckpt = tmp_path / "runs" / "x" / "version_3" / "checkpoints" / "last.ckpt"
        assert continue_logger_version(config, ckpt) is None
    assert config["trainer"]["logger"]["init_args"]["version"] == version
    assert caplog.records == []  # (a version "version_3" was said to write elsewhere: it is this folder)


@pytest.mark.parametrize("version", [5, "3", "version_5", 0])
def test_a_version_of_the_config_that_names_another_folder_wins_and_is_said(tmp_path, caplog, version):
    config = _config(_logger(save_dir=str(tmp_path / "runs"), name="x", version=version))
    ckpt = tmp_path / "runs" / "x" / "version_3" / "checkpoints" / "last.ckpt"
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert continue_logger_version(config, ckpt) is None
    assert config["trainer"]["logger"]["init_args"]["version"] == version
    assert [(r.levelname, r.getMessage()) for r in caplog.records] == [
        (
            "WARNING",
            f"fit --ckpt_path {ckpt}: the config's logger version {version!r} writes into another folder than the "
            f"checkpoint's {ckpt.parent.parent} (the best score so far is carried over)",
        )
    ]


# --------------------------------------------------------------------------- rows_to_keep
ROWS = [
    {"epoch": "0", "step": "0", "train/loss_step": "0.9", "val/auc": ""},
    {"epoch": "0", "step": "2", "train/loss_step": "0.7", "val/auc": ""},
    {"epoch": "0", "step": "2", "train/loss_step": "", "val/auc": "0.4"},
    {"epoch": "1", "step": "4", "train/loss_step": "0.6", "val/auc": ""},
    {"epoch": "1", "step": "5", "train/loss_step": "", "val/auc": "0.5"},
    {"epoch": "2", "step": "6", "train/loss_step": "0.5", "val/auc": ""},
]


@pytest.mark.parametrize(
    ("checkpoint", "kept"),
    [
        ({"global_step": 6, "epoch": 1, PENDING_KEY: False}, [0, 1, 2, 3, 4]),
        ({"global_step": 6, "epoch": 1}, [0, 1, 2, 3, 4]),
        ({"global_step": 6, "epoch": 1, PENDING_KEY: True}, [0, 1, 2, 3]),  # epoch 1's validation runs again
        ({"global_step": 3, "epoch": 0, PENDING_KEY: True}, [0, 1]),
        ({"global_step": 3, "epoch": 0, PENDING_KEY: False}, [0, 1, 2]),
        ({"global_step": 2, "epoch": 0}, [0]),  # a row of the checkpoint's own step is logged again
        ({"global_step": 1, "epoch": 0}, [0]),
        ({"global_step": 0, "epoch": 0}, []),
        ({"epoch": 0}, []),  # no step: nothing before it
        ({"global_step": 7, "epoch": 2, PENDING_KEY: True}, [0, 1, 2, 3, 4, 5]),
    ],
)
def test_the_rows_a_resume_keeps_are_those_before_its_step_without_a_validation_it_reruns(checkpoint, kept):
    assert rows_to_keep(ROWS, checkpoint) == [ROWS[i] for i in kept]


def test_a_row_with_any_validation_column_is_a_validation_row():
    rows = [
        {"epoch": "1", "step": "4", "val_loss": "0.3"},
        {"epoch": "1", "step": "4", "valid/f1": "0.3", "train/x": ""},
        {"epoch": "1", "step": "4", "train/val": "0.3", "val/auc": ""},  # no value in a val column
        {"epoch": "1", "step": "4", "lr": "0.1"},
    ]
    assert rows_to_keep(rows, {"global_step": 6, "epoch": 1, PENDING_KEY: True}) == rows[2:]


def test_rows_without_a_step_count_as_the_first_step_and_foreign_rows_are_kept():
    rows = [
        {"epoch": "0", "step": "", "lr": "0.1"},
        {"epoch": "0", "lr": "0.2"},
        {"epoch": "0", "step": "3.0", "lr": "0.3"},  # a float step
        {"epoch": "0", "step": "1e1", "lr": "0.4"},
        {"epoch": "0", "step": "n/a", "lr": "0.5"},  # not a row Lightning wrote
    ]
    assert rows_to_keep(rows, {"global_step": 4, "epoch": 0}) == [rows[0], rows[1], rows[2], rows[4]]
    assert rows_to_keep(rows, {"global_step": 1, "epoch": 0}) == [rows[0], rows[1], rows[4]]
    assert rows_to_keep(rows, {"global_step": 11, "epoch": 0}) == rows


# --------------------------------------------------------------------------- continue_metrics_csv
HEADER = "epoch,step,train/loss_step,val/auc"
LINES = [HEADER, "0,0,0.9,", "0,2,0.7,", "0,2,,0.4", "1,4,0.6,", "1,5,,0.5", "2,6,0.5,"]


def _run_folder(tmp_path: Path, version: str = "version_0", lines: list[str] | None = LINES) -> Path:
    folder = tmp_path / "runs" / "x" / version
    (folder / "checkpoints").mkdir(parents=True)
    if lines is not None:
        (folder / "metrics.csv").write_text("\n".join(lines) + "\n")
    return folder


def _checkpoint(folder: Path, **state) -> Path:
    path = folder / "checkpoints" / "last.ckpt"
    torch.save({"epoch": 1, "global_step": 6, PENDING_KEY: True, **state}, path)
    return path


def _trainer(tmp_path: Path, *loggers, rank0: bool = True) -> SimpleNamespace:
    return SimpleNamespace(is_global_zero=rank0, loggers=list(loggers) or [_csv(tmp_path)])


def _csv(tmp_path: Path, version: int | str = 0) -> CSVLogger:
    return CSVLogger(str(tmp_path / "runs"), name="x", version=version)


def _resume(trainer, ckpt, caplog) -> list[tuple[str, str]]:
    with warnings.catch_warnings(), caplog.at_level(logging.INFO, logger=LOGGER):
        warnings.simplefilter("error")  # Lightning's "previous log files ... will be deleted" is not for this
        continue_metrics_csv(trainer, ckpt)
    return [(r.levelname, r.getMessage()) for r in caplog.records]


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_a_resume_keeps_the_rows_its_checkpoint_covers(tmp_path, caplog):
    folder = _run_folder(tmp_path)
    ckpt = _checkpoint(folder)
    assert _resume(_trainer(tmp_path), ckpt, caplog) == [
        ("INFO", f"{folder / 'metrics.csv'}: kept the 4 rows the checkpoint covers, dropped 2 logged after it")
    ]
    assert _lines(folder / "metrics.csv") == LINES[:5]
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoints", "metrics.csv"]


def test_a_resume_that_keeps_every_row_writes_them_back_and_says_nothing(tmp_path, caplog):
    folder = _run_folder(tmp_path)
    ckpt = _checkpoint(folder, global_step=7, epoch=2, **{PENDING_KEY: False})
    assert _resume(_trainer(tmp_path), ckpt, caplog) == []
    assert _lines(folder / "metrics.csv") == LINES
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoints", "metrics.csv"]


def test_the_rows_of_a_resume_killed_earlier_are_read_from_where_they_waited(tmp_path, caplog):
    folder = _run_folder(tmp_path, lines=["epoch,step,lr", "0,0,0.1"])  # the killed resume's new file
    (folder / "metrics.csv.before-resume").write_text("\n".join(LINES) + "\n")
    assert _resume(_trainer(tmp_path), _checkpoint(folder), caplog)
    assert _lines(folder / "metrics.csv") == LINES[:5]
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoints", "metrics.csv"]


def test_a_resume_into_a_run_folder_without_metrics_writes_none(tmp_path, caplog):
    folder = _run_folder(tmp_path, lines=None)
    assert _resume(_trainer(tmp_path), _checkpoint(folder), caplog) == []
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoints"]


def test_a_resume_that_keeps_no_row_leaves_no_file(tmp_path, caplog):
    folder = _run_folder(tmp_path)
    assert _resume(_trainer(tmp_path), _checkpoint(folder, global_step=0, epoch=0), caplog) == [
        ("INFO", f"{folder / 'metrics.csv'}: kept the 0 rows the checkpoint covers, dropped 6 logged after it")
    ]
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoints"]


def test_the_csv_logger_of_the_checkpoints_folder_keeps_its_rows_among_others(tmp_path, caplog):
    folder = _run_folder(tmp_path)
    other = _run_folder(tmp_path, version="version_1")
    others = [SimpleNamespace(log_dir=str(other)), _csv(tmp_path, version=1)]  # not a CSVLogger; another folder
    assert _resume(_trainer(tmp_path, *others, _csv(tmp_path)), _checkpoint(folder), caplog)
    assert _lines(folder / "metrics.csv") == LINES[:5]
    assert _lines(other / "metrics.csv") == LINES


@pytest.mark.parametrize("case", ["no checkpoint", "empty path", "other rank", "another folder", "no csv logger"])
def test_metrics_csv_is_left_alone_without_a_resume_in_its_folder_on_rank_zero(tmp_path, caplog, case):
    folder = _run_folder(tmp_path)
    ckpt = _checkpoint(folder)
    elsewhere = _checkpoint(_run_folder(tmp_path, version="version_1", lines=None))
    trainer = _trainer(tmp_path, rank0=case != "other rank")
    if case == "no csv logger":
        trainer.loggers = [SimpleNamespace(log_dir=str(folder))]
    path = {"no checkpoint": None, "empty path": "", "another folder": elsewhere}.get(case, ckpt)
    assert _resume(trainer, path, caplog) == []
    assert _lines(folder / "metrics.csv") == LINES
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoints", "metrics.csv"]


def test_the_checkpoints_folder_is_compared_as_a_folder_not_as_a_name(tmp_path, caplog, monkeypatch):
    folder = _run_folder(tmp_path)
    _checkpoint(folder)
    monkeypatch.chdir(tmp_path)
    os.symlink(folder, tmp_path / "link")
    assert _resume(_trainer(tmp_path), Path("link/checkpoints/last.ckpt"), caplog)
    assert _lines(folder / "metrics.csv") == LINES[:5]


def test_a_field_with_a_line_break_comes_back_as_it_was(tmp_path, caplog):
    # not a value Lightning logs, but rows it did not write are left as they are
    lines = ["epoch,note,step", '0,"two\r\nlines",2', "1,,8"]
    folder = _run_folder(tmp_path)
    (folder / "metrics.csv").write_bytes(("\r\n".join(lines) + "\r\n").encode())
    _resume(_trainer(tmp_path), _checkpoint(folder), caplog)
    assert (folder / "metrics.csv").read_bytes() == ("\r\n".join(lines[:2]) + "\r\n").encode()


def test_a_checkpoint_refused_as_unsafe_names_the_option_and_the_rows_wait(tmp_path):
    from covis_lightning.errors import UnsafeCheckpointError

    folder = _run_folder(tmp_path)
    ckpt = folder / "checkpoints" / "last.ckpt"
    torch.save({"global_step": 6, "epoch": 1, "callback": SimpleNamespace()}, ckpt)
    with pytest.raises(UnsafeCheckpointError) as caught:
        continue_metrics_csv(_trainer(tmp_path), ckpt)
    assert str(caught.value).startswith(
        f"--ckpt_path {ckpt}: refused to load: it contains pickled Python objects beyond tensors and plain values"
    )
    assert _lines(folder / "metrics.csv.before-resume") == LINES  # the next resume reads them there
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoints", "metrics.csv.before-resume"]
