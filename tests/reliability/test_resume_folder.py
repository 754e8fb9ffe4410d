"""A resumed fit continues in its checkpoint's run folder (``training.run_continuation``).

The bug this guards: with an auto-versioned CSVLogger (no ``version``, as experiments/demo.yaml), a fit
stopped after its best epoch and resumed with ``--ckpt_path last`` wrote into a NEW ``version_N+1``;
Lightning's ModelCheckpoint saw another dirpath and dropped the best score, so the next, worse epoch
was saved as "best" (the demo: epoch 7, val AUC 0.5953, over epoch 6's 0.5992), and metrics.csv was
split over two folders.
"""

from __future__ import annotations

import signal
from types import SimpleNamespace

import pytest
import torch
from run_helpers import HELPERS, cli_subprocess, read_metrics, run_dirs, tiny_config, write_yaml

from covis_lightning.cli import main
from covis_lightning.metrics.collection import MONITOR
from covis_lightning.training import CovisCheckpoint
from covis_lightning.training.pending_validation import PENDING_KEY
from covis_lightning.training.run_continuation import continue_logger_version, rows_to_keep


def checkpoint_state(ckpt: dict) -> dict:
    [state] = [v for k, v in ckpt["callbacks"].items() if k.startswith("CovisCheckpoint")]
    return state


def val_auc_by_epoch(run) -> dict[int, float]:
    return {int(r["epoch"]): float(r[MONITOR]) for r in read_metrics(run) if r.get(MONITOR)}


def test_stopped_after_its_best_epoch_resumes_in_its_folder_and_keeps_the_best(synthetic_root, tmp_path):
    # 4 epochs of 3 steps; on this fixture epoch 2 is the best and epoch 3 worse (checked below), so a
    # resume that forgets the best score saves epoch 3 as best. Killed when step 9 (epoch 3's first) starts:
    # last.ckpt holds epoch 2, saved after its validation.
    model = {"scheduler": "plateau", "plateau_patience": 0}
    config = tiny_config(
        synthetic_root, tmp_path, name="auto", model=model, trainer={"max_epochs": 4, "limit_train_batches": 3}
    )
    assert "version" not in config["trainer"]["logger"]["init_args"]  # auto-versioned, as the demo
    cfg = write_yaml(tmp_path / "cfg.yaml", config)
    main(["fit", "-c", str(cfg), "--trainer.logger.init_args.name=straight"])
    [straight] = run_dirs(tmp_path / "runs", "straight")
    auc = val_auc_by_epoch(straight)
    assert max(auc, key=auc.get) == 2 and auc[3] < auc[2], auc  # the case the bug needs

    kill = write_yaml(
        tmp_path / "kill.yaml",
        {"trainer": {"callbacks": [{"class_path": "run_helpers.KillAtStep", "init_args": {"step": 9}}]}},
    )
    killed = cli_subprocess(["fit", "-c", str(cfg), "-c", str(kill)], cwd=tmp_path, timeout=600, pythonpath=(HELPERS,))
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    main(["fit", "-c", str(cfg), "--ckpt_path", "last"])

    runs = run_dirs(tmp_path / "runs", "auto")
    assert [p.name for p in runs] == ["version_0"]  # ONE version folder: the resume went on in version_0
    resumed = runs[0]
    names = sorted(p.name for p in (resumed / "checkpoints").glob("*.ckpt"))
    assert (
        names
        == sorted(p.name for p in (straight / "checkpoints").glob("*.ckpt"))
        == [
            "best-epoch002.ckpt",
            "last.ckpt",
        ]
    )
    got = torch.load(resumed / "checkpoints" / "last.ckpt", weights_only=True)
    want = torch.load(straight / "checkpoints" / "last.ckpt", weights_only=True)
    ours, theirs = checkpoint_state(got), checkpoint_state(want)
    assert float(ours["best_model_score"]) == float(theirs["best_model_score"]) == auc[2]
    assert ours["best_model_path"] == str(resumed / "checkpoints" / "best-epoch002.ckpt")
    best = torch.load(resumed / "checkpoints" / "best-epoch002.ckpt", weights_only=True)
    straight_best = torch.load(straight / "checkpoints" / "best-epoch002.ckpt", weights_only=True)
    assert (best["epoch"], best["global_step"]) == (straight_best["epoch"], straight_best["global_step"])
    for key, tensor in straight_best["state_dict"].items():
        assert torch.equal(best["state_dict"][key], tensor), key
    assert {h: v["plateau"] for h, v in got["covis_heads"].items()} == {
        h: v["plateau"] for h, v in want["covis_heads"].items()
    }
    # metrics.csv: the killed run's rows and the resumed run's, as one uninterrupted run wrote them
    assert (resumed / "metrics.csv").read_text() == (straight / "metrics.csv").read_text()


# ----------------------------------------------------------------------------- the rules, fast
def logger_config(tmp_path, **init_args) -> dict:
    args = {"save_dir": str(tmp_path / "runs"), "name": "x", **init_args}
    return {"trainer": {"logger": {"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": args}}}


def test_the_logger_version_follows_the_checkpoints_run_folder(tmp_path):
    config = logger_config(tmp_path)
    ckpt = tmp_path / "runs" / "x" / "version_3" / "checkpoints" / "last.ckpt"
    assert continue_logger_version(config, ckpt) == ckpt.parent.parent
    assert config["trainer"]["logger"]["init_args"]["version"] == 3
    named = logger_config(tmp_path)
    assert continue_logger_version(named, tmp_path / "runs" / "x" / "mine" / "checkpoints" / "a.ckpt") is not None
    assert named["trainer"]["logger"]["init_args"]["version"] == "mine"


@pytest.mark.parametrize(
    "config, where",
    [
        ({"version": 5}, "runs/x/version_3/checkpoints"),  # a version set in the config wins
        ({}, "runs/other/version_3/checkpoints"),  # another logger folder
        ({}, "elsewhere"),  # not a run folder's checkpoints/
    ],
)
def test_the_logger_version_is_left_alone_otherwise(tmp_path, config, where):
    cfg = logger_config(tmp_path, **config)
    assert continue_logger_version(cfg, tmp_path / where / "last.ckpt") is None
    assert cfg["trainer"]["logger"]["init_args"].get("version") == config.get("version")


def test_metrics_rows_after_the_checkpoint_are_dropped():
    rows = [
        {"epoch": "0", "step": "2", "train/loss_step": "0.7", "val/auc_per_graph": ""},
        {"epoch": "0", "step": "2", "train/loss_step": "", "val/auc_per_graph": "0.4"},
        {"epoch": "1", "step": "3", "train/loss_step": "0.6", "val/auc_per_graph": ""},
    ]
    assert rows_to_keep(rows, {"global_step": 3, "epoch": 0, PENDING_KEY: False}) == rows[:2]
    # saved before epoch 0's validation completed: the resume logs that validation again
    assert rows_to_keep(rows, {"global_step": 3, "epoch": 0, PENDING_KEY: True}) == rows[:1]


def test_a_resume_into_another_folder_carries_the_best_score(tmp_path, caplog):
    saved = CovisCheckpoint(dirpath=str(tmp_path / "old"), monitor=MONITOR, mode="max")
    saved.best_model_score = torch.tensor(0.6)
    saved.best_model_path = saved.kth_best_model_path = str(tmp_path / "old" / "best-epoch006.ckpt")
    saved.best_k_models = {saved.best_model_path: torch.tensor(0.6)}
    saved.kth_value = torch.tensor(0.6)
    moved = CovisCheckpoint(dirpath=str(tmp_path / "new"), monitor=MONITOR, mode="max", save_top_k=1)
    with caplog.at_level("WARNING"):
        moved.load_state_dict(saved.state_dict())
    assert float(moved.best_model_score) == pytest.approx(0.6)
    one_process = SimpleNamespace(strategy=SimpleNamespace(reduce_boolean_decision=lambda decision, **_: decision))
    assert not moved.check_monitor_top_k(one_process, torch.tensor(0.59))  # a worse epoch is not "best"
    assert moved.check_monitor_top_k(one_process, torch.tensor(0.61))
    assert any("is carried over" in r.getMessage() for r in caplog.records)


def test_a_resume_killed_while_the_csv_writer_starts_loses_no_metrics_row(tmp_path, monkeypatch):
    """Lightning's CSV writer deletes metrics.csv when it starts and writes the kept rows back only
    in its save(): a kill in between used to lose the whole file. The rows wait in
    metrics.csv.before-resume until they are written back, and the next resume reads them there."""
    from lightning.pytorch.loggers import CSVLogger
    from lightning.pytorch.loggers.csv_logs import ExperimentWriter

    from covis_lightning.training.run_continuation import continue_metrics_csv

    folder = tmp_path / "runs" / "x" / "version_0"
    (folder / "checkpoints").mkdir(parents=True)
    lines = ["epoch,step,train/loss_step,val/auc_per_graph", "0,2,0.7,", "0,2,,0.4", "1,3,0.6,"]
    (folder / "metrics.csv").write_text("\n".join(lines) + "\n")
    ckpt = folder / "checkpoints" / "last.ckpt"
    torch.save({"global_step": 3, "epoch": 0, PENDING_KEY: False}, ckpt)

    def trainer():  # a fresh logger each time, as each resumed process has
        return SimpleNamespace(is_global_zero=True, loggers=[CSVLogger(str(tmp_path / "runs"), name="x", version=0)])

    def killed(self):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(ExperimentWriter, "save", killed)
        with pytest.raises(KeyboardInterrupt):
            continue_metrics_csv(trainer(), ckpt)
    held = folder / "metrics.csv.before-resume"
    assert not (folder / "metrics.csv").exists() and held.read_text().splitlines() == lines
    continue_metrics_csv(trainer(), ckpt)  # the next resume
    assert (folder / "metrics.csv").read_text().splitlines() == lines[:3] and not held.exists()
