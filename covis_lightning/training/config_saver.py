"""The resolved config of a run, saved into the run's own folder (and the W&B run config)."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import yaml
from lightning.pytorch.cli import SaveConfigCallback

from covis_lightning.io import atomic_write_text
from covis_lightning.run_folder import run_dir

log = logging.getLogger(__name__)


def _unique_path(folder: Path, name: str) -> Path:
    path = folder / name
    stem, suffix = os.path.splitext(name)
    k = 1
    while path.exists():
        path = folder / f"{stem}.{k}{suffix}"
        k += 1
    return path


class RunConfigSaver(SaveConfigCallback):
    """Save the resolved config into the run's own (versioned) log dir; push it to W&B.

    Unlike the stock callback it never refuses a run because a config.yaml exists: the
    versioned dir is unique per run, and a dir without versions gets config.1.yaml etc.
    """

    def setup(self, trainer, pl_module, stage: str) -> None:
        if self.already_saved:
            return
        if stage == "predict" and pl_module.hparams.get("predict_dir"):
            self.already_saved = True  # no run folder: predict.json in predict_dir records the run
            return
        folder = run_dir(trainer)  # collective: every rank calls it
        if trainer.is_global_zero:
            text = self.parser.dump(self.config, skip_none=False)
            wandb_loggers = [lg for lg in trainer.loggers if type(lg).__name__ == "WandbLogger"]
            for logger in wandb_loggers:
                run = logger.experiment
                run.config.update({"cli": yaml.safe_load(text)}, allow_val_change=True)
                folder = Path(run.dir)  # the run's own files dir (synced by wandb)
            folder.mkdir(parents=True, exist_ok=True)
            path = _unique_path(folder, self.config_filename)
            atomic_write_text(path, text)
            log.info("config saved to %s", path)
        self.already_saved = True
