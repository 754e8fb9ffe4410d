"""The one answer to "where does this run write?": ``run_dir(trainer)``.

Every file a run produces (eval predictions, reports, bank summaries, per-head folders, predict's
default output, the saved config) goes under this folder, and it is the folder Lightning's
``ModelCheckpoint`` puts ``checkpoints/`` in, so a run's files sit together:

- CSVLogger / TensorBoardLogger: ``<save_dir>/<name>/version_N`` (their ``log_dir``);
- WandbLogger (and any other logger): ``<save_dir>/<project or name>/<version>``, the version being
  the W&B run id. ``trainer.log_dir`` is only ``save_dir`` for these loggers, so two W&B runs (two
  sweep agents on one machine) would write, and replace, the same files;
- no logger: ``trainer.default_root_dir``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger


def run_dir(trainer: Any) -> Path:
    """The run's own folder (see the module doc). Collective: every rank must call it (rank 0's
    answer is broadcast; a W&B run id exists on rank 0 only)."""
    if not trainer.loggers:
        folder = str(trainer.default_root_dir)
    else:
        logger = trainer.loggers[0]
        if isinstance(logger, (CSVLogger, TensorBoardLogger)):
            folder = str(logger.log_dir)
        else:
            if trainer.is_global_zero:
                # A W&B run gets its id when the run starts: start it now, so the folder is never version_None.
                getattr(logger, "experiment", None)
            version = logger.version
            version = version if isinstance(version, str) else f"version_{version}"
            # The same rule as ModelCheckpoint's default dirpath (<save_dir>/<name>/<version>/checkpoints).
            folder = os.path.join(logger.save_dir or trainer.default_root_dir, str(logger.name), version)
    return Path(trainer.strategy.broadcast(folder))


def is_fast_dev_run(trainer: Any) -> bool:
    """Lightning's smoke run, which writes no outputs (``fast_dev_run`` is set by Trainer.__init__,
    not declared on the class)."""
    return bool(getattr(trainer, "fast_dev_run", False))


__all__ = ["is_fast_dev_run", "run_dir"]
