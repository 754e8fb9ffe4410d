"""A resumed fit continues the SAME W&B run: the run id is stored beside the checkpoints and
``--ckpt_path last`` finds them in that run's folder (offline mode, no network)."""

from __future__ import annotations

import wandb
from run_helpers import tiny_config, write_yaml

from covis_lightning.cli import main
from covis_lightning.training.resume import WANDB_ID_FILE


def test_resumed_fit_continues_the_wandb_run(synthetic_root, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    logger = {
        "class_path": "lightning.pytorch.loggers.WandbLogger",
        "init_args": {"project": "p", "save_dir": str(tmp_path / "runs")},
    }
    cfg = write_yaml(
        tmp_path / "cfg.yaml",
        tiny_config(
            synthetic_root,
            tmp_path,
            trainer={"max_epochs": 1, "limit_train_batches": 2, "limit_val_batches": 1, "logger": logger},
        ),
    )

    first = main(["fit", "-c", str(cfg)])
    run_id = first.trainer.logger.version
    # main() closed its run: the second command continues it by its stored id, not by reusing a
    # run still open in this process (which would also pass the assertions below)
    assert wandb.run is None
    folder = tmp_path / "runs" / "p" / run_id / "checkpoints"
    assert (folder / WANDB_ID_FILE).read_text().strip() == run_id and (folder / "last.ckpt").is_file()

    second = main(["fit", "-c", str(cfg), "--ckpt_path", "last", "--trainer.max_epochs=2"])
    assert second.trainer.logger.version == run_id
    assert second.trainer.current_epoch == 2  # continued from epoch 1, not retrained from scratch
    assert sorted(p.name for p in (tmp_path / "runs" / "p").iterdir() if p.is_dir()) == [run_id]
