"""W&B runs a sweep user can trust (offline mode, no network): each run writes into its own folder
``<save_dir>/<project>/<run id>/``, even when two run at once on one machine."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from run_helpers import subprocess_env, tiny_config, write_yaml
from wandb_helpers import exit_code, history, run_records, summary

from covis_lightning.io import check_manifest
from covis_lightning.training.resume import WANDB_ID_FILE

PROJECT = "p"


def wandb_logger(runs: Path) -> dict:
    return {
        "class_path": "lightning.pytorch.loggers.WandbLogger",
        "init_args": {"project": PROJECT, "save_dir": str(runs)},
    }


def offline_env(**extra: str) -> dict[str, str]:
    return subprocess_env(WANDB_MODE="offline", WANDB_SILENT="true", **extra)


def offline_run_folder(runs: Path, run_id: str) -> Path:
    (folder,) = (runs / "wandb").glob(f"offline-run-*-{run_id}")
    return folder


def test_two_concurrent_wandb_fits_each_keep_their_own_files(synthetic_root, tmp_path):
    runs = tmp_path / "runs"
    trainer = {"max_epochs": 1, "limit_train_batches": 2, "limit_val_batches": 1, "logger": wandb_logger(runs)}
    cfg = write_yaml(tmp_path / "cfg.yaml", tiny_config(synthetic_root, tmp_path, trainer=trainer))
    # The two agents of a sweep on one machine: same config, same save_dir, running at the same time.
    started = [
        subprocess.Popen(
            [sys.executable, "-m", "covis_lightning", "fit", "-c", str(cfg), f"--seed_everything={seed}"],
            cwd=tmp_path,
            env=offline_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for seed in (1, 2)
    ]
    deadline = time.monotonic() + 600  # a loaded 2-core machine: two whole runs at once
    outputs = [p.communicate(timeout=max(1.0, deadline - time.monotonic())) for p in started]
    for process, (_, err) in zip(started, outputs):
        assert process.returncode == 0, err[-3000:]

    folders = sorted(p for p in (runs / PROJECT).iterdir() if p.is_dir())
    assert len(folders) == 2, folders
    digests = set()
    for folder in folders:
        run_id = folder.name
        manifest = check_manifest(folder / "val")  # complete, every file as listed (sha256 checked)
        assert "predictions.npz" in manifest["files"]
        digests.add(manifest["files"]["predictions.npz"]["sha256"])
        checkpoints = folder / "checkpoints"
        assert (checkpoints / WANDB_ID_FILE).read_text().strip() == run_id
        assert torch.load(checkpoints / "last.ckpt", weights_only=True, map_location="cpu")["global_step"] == 2
        # the folder is named after a real W&B run that finished cleanly
        assert exit_code(run_records(offline_run_folder(runs, run_id))) == 0
    assert len(digests) == 2  # two seeds, two different prediction files: neither replaced the other
    # nothing of a run was written beside the run folders (the shared save_dir) any more
    assert not (runs / "val").exists() and not (runs / "checkpoints").exists()


def test_run_dir_is_the_run_folder_for_every_logger(tmp_path, monkeypatch):
    """One rule: W&B -> <save_dir>/<project>/<run id>, CSV -> its version_N, no logger -> default_root_dir;
    and for each it is the folder Lightning's ModelCheckpoint puts checkpoints/ in."""
    from lightning.pytorch import Trainer
    from lightning.pytorch.loggers import CSVLogger, WandbLogger

    from covis_lightning.run_folder import run_dir

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    wandb = WandbLogger(project=PROJECT, save_dir=str(tmp_path / "w"))
    csv = CSVLogger(str(tmp_path / "c"), name="n")
    try:
        for logger, expected in (
            (wandb, lambda: tmp_path / "w" / PROJECT / wandb.experiment.id),
            (csv, lambda: tmp_path / "c" / "n" / "version_0"),
            (False, lambda: tmp_path / "root"),
        ):
            trainer = Trainer(logger=logger, default_root_dir=str(tmp_path / "root"), accelerator="cpu", devices=1)
            assert run_dir(trainer) == expected()
            # (Lightning's private rule for its default dirpath: the run folder must be the one it uses)
            resolve = trainer.checkpoint_callback._ModelCheckpoint__resolve_ckpt_dir
            assert Path(resolve(trainer)) == expected() / "checkpoints"
    finally:
        wandb.experiment.finish()


def in_process_fit(synthetic_root, tmp_path, monkeypatch, *, model=None, epochs=3):
    """A fit through ``main`` under an offline WandbLogger; returns (cli, the run's records)."""
    from covis_lightning.cli import main

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    runs = tmp_path / "runs"
    trainer = {"max_epochs": epochs, "limit_train_batches": 2, "logger": wandb_logger(runs)}
    cfg = write_yaml(tmp_path / "cfg.yaml", tiny_config(synthetic_root, tmp_path, trainer=trainer, model=model))
    cli = main(["fit", "-c", str(cfg)])  # main() finishes the W&B run (run_records waits for its exit record)
    return cli, run_records(offline_run_folder(runs, cli.trainer.logger.version))


def test_wandb_summary_of_the_monitor_is_its_best_epoch(synthetic_root, tmp_path, monkeypatch):
    cli, records = in_process_fit(synthetic_root, tmp_path, monkeypatch)
    epochs = [row["val/auc_per_graph"] for row in history(records) if "val/auc_per_graph" in row]
    assert len(epochs) == 3
    # the fixture run's last epoch is not its best (else "last" and "best" could not be told apart)
    assert epochs[-1] < max(epochs), epochs
    # a plain number under the metric's own name: what a sweep's metric.name reads
    assert summary(records)["val/auc_per_graph"] == pytest.approx(max(epochs), abs=1e-7)
    kept = cli.trainer.checkpoint_callback
    assert float(kept.best_model_score) == pytest.approx(max(epochs), abs=1e-6)
    best_epoch = epochs.index(max(epochs))
    assert Path(kept.best_model_path).name == f"best-epoch{best_epoch:03d}.ckpt"


def logged_table(run_folder: Path, records, key: str) -> dict:
    """The W&B Table logged under ``key`` (its JSON file in the run's media folder)."""
    (row,) = [row for row in history(records) if f"{key}/path" in row]
    return json.loads((run_folder / "files" / row[f"{key}/path"]).read_text())


def test_bank_with_a_one_layer_head_finishes_under_wandb(synthetic_root, tmp_path, monkeypatch):
    # layers: 4 is an int in YAML (the paper's one-layer row is `layers: 24`), the other head a range
    bank = {"all": {"layers": "all"}, "l4": {"layers": 4, "head": "single"}}
    cli, records = in_process_fit(synthetic_root, tmp_path, monkeypatch, model={"bank": bank}, epochs=2)
    run_id = cli.trainer.logger.version
    folder = offline_run_folder(tmp_path / "runs", run_id)
    assert exit_code(records) == 0  # the run is marked finished, not failed

    table = logged_table(folder, records, "bank_summary/fit")
    columns = table["columns"]
    rows = [dict(zip(columns, row)) for row in table["data"]]
    assert [(r["head"], r["layers"], r["type"]) for r in rows] == [("all", "all", "moe"), ("l4", "4", "single")]
    for column in ("layers", "type", "pair_features"):
        assert {type(r[column]) for r in rows} == {str}, column  # one type per column
    assert {type(r["params"]) for r in rows} == {int} and all(r["params"] > 0 for r in rows)

    # each head's summary is its best epoch (the one its best.ckpt and the table row hold)
    best = cli.model.recorder.best
    for name in bank:
        key = f"val/{name}/auc_per_graph"
        epochs = [row[key] for row in history(records) if key in row]
        assert len(epochs) == 2
        assert summary(records)[key] == pytest.approx(max(epochs), abs=1e-7)
        assert best[name]["metrics"]["auc_per_graph"] == pytest.approx(max(epochs), abs=1e-6)
        (row,) = [r for r in rows if r["head"] == name]
        assert row["auc_per_graph"] == pytest.approx(max(epochs), abs=1e-6) and row["best_epoch"] == best[name]["epoch"]

    # one chart per metric, a line per head over the epochs
    chart = logged_table(folder, records, "bank/val_auc_per_graph_table")
    lines = {}
    for step, line, value in chart["data"]:
        lines.setdefault(line, []).append((step, value))
    assert sorted(lines) == ["all", "l4"]
    for name, points in lines.items():
        key = f"val/{name}/auc_per_graph"
        assert [v for _, v in sorted(points)] == pytest.approx([row[key] for row in history(records) if key in row])

    # the bank's files are in the run's own folder
    run = tmp_path / "runs" / PROJECT / run_id
    assert (run / "bank_summary_fit.csv").is_file() and (run / "checkpoints" / "heads" / "l4" / "best.ckpt").is_file()
