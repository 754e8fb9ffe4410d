"""Resuming a fit: exactly where the saved run stood (``ExactResume``), in the same W&B run (``WandbResume``).

- ``ExactResume``: a resumed fit restores the RNG states (the train loader itself skips the
  batches already trained) and first re-runs a validation the saved run had not completed
  (``pending_validation``), so it ends with exactly the metrics of an uninterrupted run.
- ``WandbResume``: stores the W&B run id in ``<checkpoint dir>/wandb_run_id``; when a fit is
  resumed from a checkpoint in that folder, ``continue_wandb_run`` makes the WandbLogger
  continue that run (``resume="allow"``).

See docs/reliability.md.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.trainer.states import TrainerFn

from covis_lightning.config_files import config_get
from covis_lightning.io import atomic_write_text
from covis_lightning.training.pending_validation import PENDING_KEY, rerun_validation_first, validation_pending

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- exact mid-epoch resume
class ExactResume(Callback):
    """Make a resumed fit continue exactly where the saved one stood, with any ``num_workers``.

    Lightning restores weights, optimizer, loop counters and the epoch (so ``SeededSampler`` gives
    the same order). The train loader (``covis_lightning.data.samplers.ResumableLoader``) skips
    the batches the saved run had trained in that epoch; Lightning hands it its saved position
    before the first iterator exists. What is left is the global RNG (dropout), which Lightning
    does not restore: this callback stores the torch / numpy / python RNG states in the
    checkpoint and restores them right before the first training step of the resumed run. (The
    loader draws its worker seeds from a generator of its own, so creating iterators at other
    moments than the uninterrupted run did leaves the global RNG alone.)

    A checkpoint saved after an epoch's training and before its validation completed (a step save
    at the last batch, a signal during the validation) is resumed INTO that validation, which runs
    again from its first batch (``training.pending_validation``).
    """

    def __init__(self) -> None:
        self._pending_rng: dict | None = None
        self._validating = False  # a fit validation has started and not ended

    def on_validation_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._validating = trainer.state.fn == TrainerFn.FITTING and not trainer.sanity_checking

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        # (runs before any checkpoint callback's on_validation_end: Lightning calls those last)
        self._validating = False

    def on_save_checkpoint(self, trainer: Trainer, pl_module: LightningModule, checkpoint: dict) -> None:
        checkpoint[PENDING_KEY] = validation_pending(trainer, self._validating)

    def on_load_checkpoint(self, trainer: Trainer, pl_module: LightningModule, checkpoint: dict) -> None:
        # (called before Lightning restores the loops from checkpoint["loops"])
        if trainer.state.fn != TrainerFn.FITTING or not checkpoint.get(PENDING_KEY):
            return
        epoch = checkpoint.get("epoch")
        if rerun_validation_first(checkpoint.get("loops") or {}):
            log.info("the checkpoint was saved before epoch %s's validation completed: it runs first", epoch)
        else:
            log.warning(
                "the checkpoint was saved before epoch %s's validation completed, but its loop state is not laid "
                "out as this Lightning version's: that validation is skipped",
                epoch,
            )

    def state_dict(self) -> dict:
        import random

        import numpy as np

        # Plain tensors / ints only, so the checkpoint still loads with weights_only=True.
        state = np.random.get_state(legacy=True)
        assert isinstance(state, tuple)  # legacy=True: (name, keys, pos, has_gauss, cached)
        name, keys, pos, has_gauss, cached = state
        return {
            "torch": torch.get_rng_state(),
            "python": random.getstate(),
            "numpy": {
                "name": str(name),
                "keys": torch.from_numpy(keys.astype(np.int64)),
                "pos": int(pos),
                "has_gauss": int(has_gauss),
                "cached": float(cached),
            },
        }

    def load_state_dict(self, state_dict: dict) -> None:
        self._pending_rng = dict(state_dict)

    def _restore_rng(self) -> None:
        import random

        import numpy as np

        state, self._pending_rng = self._pending_rng, None
        if not state:
            return
        torch.set_rng_state(state["torch"])
        n = state["numpy"]
        np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
        random.setstate(state["python"])

    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self._pending_rng is None or not trainer.fit_loop.restarted_mid_epoch:
            return
        # (Lightning declares ``current`` as the base tracker; a batch loop's is a _ProcessedTracker)
        done = int(trainer.fit_loop.epoch_loop.batch_progress.current.processed)  # type: ignore[attr-defined]
        loader = trainer.train_dataloader
        if done > 0 and getattr(loader, "resumed_at", None) is None:  # not a ResumableLoader, or an old checkpoint
            log.warning(
                "mid-epoch resume at batch %d: the train loader did not restore its position (not resumable, or "
                "a checkpoint without one); epoch %d restarts at batch 0",
                done,
                trainer.current_epoch,
            )

    def on_train_batch_start(self, trainer: Trainer, pl_module: LightningModule, batch, batch_idx: int) -> None:
        if self._pending_rng is not None:
            self._restore_rng()


WANDB_ID_FILE = "wandb_run_id"


def wandb_id_file(checkpoint_dir: str | os.PathLike) -> Path:
    return Path(checkpoint_dir) / WANDB_ID_FILE


def read_wandb_id(ckpt_path: str | os.PathLike | None) -> str | None:
    """The W&B run id stored beside ``ckpt_path`` (a file), or None."""
    if not ckpt_path:
        return None
    path = wandb_id_file(Path(ckpt_path).parent)
    if not path.is_file():
        return None
    text = path.read_text(encoding="utf-8").strip()
    return text or None


class WandbResume(Callback):
    """Write the W&B run id into the checkpoint folder so a resumed fit continues the same run."""

    def on_fit_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if not trainer.is_global_zero:
            return
        for logger in trainer.loggers:
            if type(logger).__name__ != "WandbLogger":
                continue
            run_id = getattr(logger, "version", None)
            callback = trainer.checkpoint_callback
            folder = getattr(callback, "dirpath", None)
            if run_id and folder:
                atomic_write_text(wandb_id_file(folder), f"{run_id}\n")


def continue_wandb_run(config: Any, ckpt_path: str | os.PathLike) -> str | None:
    """Point a WandbLogger of ``config`` at the run stored beside ``ckpt_path`` (id, resume="allow")."""
    run_id = read_wandb_id(ckpt_path)
    logger = config_get(config_get(config, "trainer"), "logger")
    loggers = logger if isinstance(logger, list) else [logger]
    for item in loggers:
        args = config_get(item, "init_args")
        if (
            run_id
            and args is not None
            and "wandb" in str(config_get(item, "class_path", "")).lower()
            and not config_get(args, "id")
        ):
            args["id"] = run_id
            args["resume"] = "allow"  # forwarded to wandb.init
            log.info("resuming W&B run %s", run_id)
            return run_id
    return None


__all__ = ["ExactResume", "WandbResume", "WANDB_ID_FILE", "continue_wandb_run", "read_wandb_id", "wandb_id_file"]
