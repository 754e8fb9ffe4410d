"""training.config_saver: RunConfigSaver writes the resolved config into the run's own folder
(config.1.yaml, ... beside an earlier one, never a refusal) or a W&B run's files dir, and pushes it
into the W&B run config. Driven directly: a real jsonargparse parser, SimpleNamespace trainers and
a stand-in W&B logger. Through the CLI: tests/cli/ and tests/reliability/test_wandb_runs.py."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from jsonargparse import ArgumentParser

from covis_lightning.training.config_saver import RunConfigSaver, _unique_path

TEXT = "lr: 0.1\nhead: null\nname: run\n"  # the dump keeps the None (skip_none=False)


def saver(**kwargs) -> RunConfigSaver:
    parser = ArgumentParser()
    parser.add_argument("--lr", type=float, default=0.1)
    parser.add_argument("--head", type=str | None, default=None)
    parser.add_argument("--name", type=str, default="run")
    return RunConfigSaver(parser, parser.parse_args([]), **kwargs)


class WandbLogger:  # the class name RunConfigSaver looks for
    def __init__(self, save_dir, files_dir):
        self.updates = []
        self.experiment = SimpleNamespace(
            config=SimpleNamespace(update=lambda values, **kwargs: self.updates.append((values, kwargs))),
            dir=str(files_dir),
        )
        self.save_dir, self.name, self.version = str(save_dir), "project", "run-id"


def trainer(root, *, loggers=(), global_zero=True):
    broadcasts = []

    def broadcast(value):
        broadcasts.append(value)
        return value

    return SimpleNamespace(
        loggers=list(loggers),
        default_root_dir=str(root),
        is_global_zero=global_zero,
        strategy=SimpleNamespace(broadcast=broadcast),
        broadcasts=broadcasts,
    )


MODULE = SimpleNamespace(hparams={})


def files(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# ----------------------------------------------------------------------------- _unique_path


def test_unique_path_numbers_the_name_past_the_existing_ones(tmp_path):
    assert _unique_path(tmp_path, "config.yaml") == tmp_path / "config.yaml"
    (tmp_path / "config.yaml").write_text("")
    assert _unique_path(tmp_path, "config.yaml") == tmp_path / "config.1.yaml"
    (tmp_path / "config.1.yaml").write_text("")
    (tmp_path / "config.2.yaml").write_text("")
    assert _unique_path(tmp_path, "config.yaml") == tmp_path / "config.3.yaml"


def test_unique_path_of_a_name_without_a_suffix(tmp_path):
    (tmp_path / "config").write_text("")
    assert _unique_path(tmp_path, "config") == tmp_path / "config.1"


# ----------------------------------------------------------------------------- setup


def test_the_config_is_saved_in_the_run_folder(tmp_path):
    run = tmp_path / "runs" / "r"  # not there yet
    t = trainer(run)
    callback = saver()
    callback.setup(t, MODULE, "fit")
    assert (run / "config.yaml").read_text(encoding="utf-8") == TEXT
    assert files(run) == ["config.yaml"]
    assert t.broadcasts == [str(run)] and callback.already_saved is True


def test_a_second_run_in_the_folder_gets_the_next_number(tmp_path):
    (tmp_path / "config.yaml").write_text("first\n")
    saver().setup(trainer(tmp_path), MODULE, "fit")
    saver().setup(trainer(tmp_path), MODULE, "validate")
    assert (tmp_path / "config.yaml").read_text() == "first\n"
    assert (tmp_path / "config.1.yaml").read_text() == TEXT == (tmp_path / "config.2.yaml").read_text()
    assert files(tmp_path) == ["config.1.yaml", "config.2.yaml", "config.yaml"]


def test_the_callbacks_own_file_name(tmp_path):
    saver(config_filename="run.yaml").setup(trainer(tmp_path), MODULE, "fit")
    assert files(tmp_path) == ["run.yaml"]


def test_once_saved_nothing_more(tmp_path):
    callback = saver()
    callback.setup(trainer(tmp_path), MODULE, "fit")
    t = trainer(tmp_path)
    callback.setup(t, MODULE, "test")
    assert files(tmp_path) == ["config.yaml"] and t.broadcasts == []


def test_a_predict_into_its_own_folder_saves_no_config(tmp_path):
    t = trainer(tmp_path / "run")
    callback = saver()
    callback.setup(t, SimpleNamespace(hparams={"predict_dir": str(tmp_path / "out")}), "predict")
    assert callback.already_saved is True and t.broadcasts == []
    assert files(tmp_path) == []


@pytest.mark.parametrize(
    ("stage", "hparams"), [("predict", {}), ("predict", {"predict_dir": None}), ("fit", {"predict_dir": "/x"})]
)
def test_other_runs_save_their_config(tmp_path, stage, hparams):
    saver().setup(trainer(tmp_path), SimpleNamespace(hparams=hparams), stage)
    assert files(tmp_path) == ["config.yaml"]


def test_other_ranks_join_the_broadcast_and_write_nothing(tmp_path):
    t = trainer(tmp_path, global_zero=False)
    callback = saver()
    callback.setup(t, MODULE, "fit")
    assert t.broadcasts == [str(tmp_path)] and callback.already_saved is True
    assert files(tmp_path) == []


def test_a_wandb_run_gets_the_config_in_its_files_and_its_run_config(tmp_path):
    logger = WandbLogger(tmp_path / "logs", tmp_path / "wandb" / "run-id" / "files")
    t = trainer(tmp_path / "root", loggers=[logger])
    saver().setup(t, MODULE, "fit")
    assert t.broadcasts == [str(tmp_path / "logs" / "project" / "run-id")]
    assert logger.updates == [({"cli": {"lr": 0.1, "head": None, "name": "run"}}, {"allow_val_change": True})]
    assert files(tmp_path) == ["wandb", "wandb/run-id", "wandb/run-id/files", "wandb/run-id/files/config.yaml"]
    assert (tmp_path / "wandb" / "run-id" / "files" / "config.yaml").read_text() == TEXT


def test_every_wandb_run_gets_the_run_config(tmp_path):
    loggers = [WandbLogger(tmp_path, tmp_path / "a"), WandbLogger(tmp_path, tmp_path / "b")]
    saver().setup(trainer(tmp_path, loggers=loggers), MODULE, "fit")
    assert [len(lg.updates) for lg in loggers] == [1, 1]
    assert files(tmp_path / "b") == ["config.yaml"]  # the file goes to the last run's files dir
