"""A resumed fit continues in the run folder its checkpoint came from, with that run's metrics.csv.

With an auto-versioned logger (CSVLogger / TensorBoardLogger without ``version``) Lightning gives
every fit the next ``version_N``, a resumed one included. The resumed run then wrote into a new
folder: ``ModelCheckpoint`` saw another ``dirpath``, dropped the best score so far (the next epoch,
however bad, became "best"), and metrics.csv was split across two folders.

- ``continue_logger_version``: ``fit --ckpt_path`` with a checkpoint at
  ``<save_dir>/<name>/<version>/checkpoints/*.ckpt`` of the configured logger's folder sets that
  logger's ``version`` to the checkpoint's, so the resumed fit writes into the same folder (and
  saves that version in its config.yaml). A ``version`` set in the config wins; a W&B run
  continues by its stored id (``training.resume.continue_wandb_run``), which names the same folder.
- ``continue_metrics_csv``: Lightning's CSV writer deletes an existing metrics.csv when it starts;
  the rows the checkpoint covers are read first and written back, and the rows the killed run
  logged after that checkpoint (which the resumed run logs again) are dropped, so the file equals
  an uninterrupted run's. The rows are moved aside to ``metrics.csv.before-resume`` first and that
  file is removed only once they are written back: a resume killed in between keeps them there,
  and the next resume reads them from it.
"""

from __future__ import annotations

import csv
import logging
import os
import re
import warnings
from pathlib import Path
from typing import Any

from covis_lightning.config_files import config_get

log = logging.getLogger(__name__)

VERSIONED_LOGGERS = ("CSVLogger", "TensorBoardLogger")  # <save_dir>/<name>/version_N (their log_dir)
METRICS_FILE = "metrics.csv"
HELD_SUFFIX = ".before-resume"  # metrics.csv's rows while a resumed fit's CSV writer starts


def _logger_items(config: Any) -> list[Any]:
    logger = config_get(config_get(config, "trainer"), "logger")
    return logger if isinstance(logger, list) else [logger]


def _same_folder(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


def continue_logger_version(config: Any, ckpt_path: str | os.PathLike) -> Path | None:
    """Point the config's auto-versioned CSV / TensorBoard logger at the run folder ``ckpt_path``
    sits in (see the module doc); return that folder, or None when it is left alone."""
    checkpoints = Path(ckpt_path).parent
    if checkpoints.name != "checkpoints" or config_get(config_get(config, "checkpoint"), "dirpath"):
        return None  # not a logger's run folder (checkpoint.dirpath puts checkpoints elsewhere)
    folder = checkpoints.parent
    trainer = config_get(config, "trainer")
    for item in _logger_items(config)[:1]:  # the first logger decides the run folder (run_folder.run_dir)
        args = config_get(item, "init_args")
        if args is None or str(config_get(item, "class_path", "")).rsplit(".", 1)[-1] not in VERSIONED_LOGGERS:
            continue
        save_dir = config_get(args, "save_dir") or config_get(trainer, "default_root_dir") or "."
        name = config_get(args, "name")
        root = Path(save_dir) / name if name else Path(save_dir)
        if not _same_folder(root, folder.parent):
            return None  # another logger folder: a new run there (CovisCheckpoint carries the best score)
        version = config_get(args, "version")
        wanted: int | str = (
            int(m.group(1)) if (m := re.fullmatch(r"version_(0|[1-9]\d*)", folder.name)) else folder.name
        )
        if version is not None:
            if (version if isinstance(version, str) else f"version_{version}") != folder.name:  # (the loggers' rule)
                log.warning(
                    "fit --ckpt_path %s: the config's logger version %r writes into another folder than the "
                    "checkpoint's %s (the best score so far is carried over)",
                    ckpt_path,
                    version,
                    folder,
                )
            return None
        args["version"] = wanted
        log.info("resuming in the checkpoint's run folder %s", folder)
        return folder
    return None


# --------------------------------------------------------------------------- metrics.csv
def rows_to_keep(rows: list[dict[str, str]], checkpoint: dict) -> list[dict[str, str]]:
    """The metrics.csv rows a resume from ``checkpoint`` keeps: those logged at a step before the
    checkpoint's, except the validation rows of an epoch whose validation the resume re-runs."""
    from covis_lightning.training.pending_validation import PENDING_KEY

    step = int(checkpoint.get("global_step", 0))
    pending_epoch = str(checkpoint.get("epoch")) if checkpoint.get(PENDING_KEY) else None

    def kept(row: dict[str, str]) -> bool:
        try:
            logged_at = int(float(row.get("step") or 0))
        except ValueError:
            return True  # not a row Lightning wrote: leave it
        if logged_at >= step:
            return False
        validation = any(key.startswith("val") and value for key, value in row.items())
        return not (validation and row.get("epoch") == pending_epoch)

    return [row for row in rows if kept(row)]


def continue_metrics_csv(trainer: Any, ckpt_path: str | os.PathLike | None) -> None:
    """Before a resumed fit starts: keep the rows of the run folder's metrics.csv that ``ckpt_path``
    covers (see the module doc). Rank 0 only; a no-op outside the checkpoint's own CSV folder."""
    from lightning.pytorch.loggers import CSVLogger

    from covis_lightning.checkpoints import safe_torch_load

    if not ckpt_path or not trainer.is_global_zero:
        return
    for logger in trainer.loggers:
        if not isinstance(logger, CSVLogger):
            continue
        path = Path(logger.log_dir) / METRICS_FILE
        # Lightning's writer deletes metrics.csv and writes it back later: the rows wait in this file
        # meanwhile, so a kill in between loses none (the next resume reads them from here).
        held = path.with_name(METRICS_FILE + HELD_SUFFIX)
        if not _same_folder(Path(ckpt_path).parent.parent, logger.log_dir):
            continue
        if not held.is_file():
            if not path.is_file():
                continue
            os.replace(path, held)
        with open(held, newline="", encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
        kept = rows_to_keep(rows, safe_torch_load(ckpt_path, what="--ckpt_path", mmap=True))
        with warnings.catch_warnings():  # "previous log files ... will be deleted": there are none now
            warnings.filterwarnings("ignore", message=".*Previous log files in this directory will be deleted")
            writer = logger.experiment
        writer.metrics = [dict(row) for row in kept]
        writer.save()
        held.unlink()
        if len(kept) != len(rows):
            log.info(
                "%s: kept the %d rows the checkpoint covers, dropped %d logged after it",
                path,
                len(kept),
                len(rows) - len(kept),
            )


__all__ = ["continue_logger_version", "continue_metrics_csv", "rows_to_keep"]
