"""Checkpoints a fit can trust: atomic saves, a last.ckpt that is always the latest state, honest "best" files.

- ``atomic_save_checkpoint``: ``trainer.save_checkpoint`` through ``io.atomic_save`` (a temporary
  name IN THE CHECKPOINT'S OWN FOLDER, fsync, then a rename). (Lightning's fsspec transaction
  stages the file under $TMPDIR and moves it; across filesystems the move is a copy, and a kill
  during it leaves a truncated or 0-byte last.ckpt.) A full disk is one error naming the path.
- ``CovisCheckpoint``: Lightning's ``ModelCheckpoint`` with three rules changed:
  1. ``last.ckpt`` is rewritten at every validation, every step save (``every_n_train_steps``),
     the end of training and (through ``SaveOnSignal``) a signal, whatever top-k does (Lightning
     2.6 refreshes it only when a top-k file is saved in the same step);
  2. with a monitored metric, "best" (top-k) files are saved only right after the validation
     that computed the score, so a best file holds the weights its score belongs to (a step
     save would otherwise store later weights under an older score);
  3. a fit stopped by ``max_steps`` in the middle of an epoch writes last.ckpt at that step, in
     the loop state of a mid-epoch checkpoint, so a resume continues the epoch (Lightning's own
     end-of-training save marks the epoch as finished).

See docs/reliability.md.
"""

from __future__ import annotations

import logging
import os
import warnings
from typing import Any

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.trainer.states import TrainerFn

from covis_lightning.errors import check_number
from covis_lightning.io import atomic_save

log = logging.getLogger(__name__)


def atomic_save_checkpoint(trainer: Trainer, path: str | os.PathLike, weights_only: bool = False) -> None:
    """Save the trainer's checkpoint to ``path`` atomically on ``path``'s own filesystem
    (``io.atomic_save``, the project's one atomic checkpoint writer; a full disk names ``path``).

    Collective like ``trainer.save_checkpoint`` (every rank calls it; rank 0 writes and renames).
    The temporary name is the same on every rank and lives beside ``path``; a sharded checkpoint
    (a folder, FSDP) is swapped in whole.
    """
    atomic_save(path, lambda temporary: trainer.save_checkpoint(temporary, weights_only), swap=trainer.is_global_zero)
    trainer.strategy.barrier("atomic_save_checkpoint")


def _same_path(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


def check_checkpoint_settings(settings: dict[str, Any]) -> None:
    """``checkpoint.*`` values Lightning would refuse with a traceback: one line naming the key."""
    for key in ("every_n_train_steps", "every_n_epochs"):
        check_number(f"checkpoint.{key}", settings.get(key), low=0, integer=True, none_ok=True, meaning=" (0 = off)")
    check_number("checkpoint.save_top_k", settings.get("save_top_k", 1), low=-1, integer=True, meaning=" (-1 = all)")


class CovisCheckpoint(ModelCheckpoint):
    """``ModelCheckpoint`` whose last.ckpt is always the latest state and whose best files are
    honest; every save is atomic (see the module docstring for the three rules)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        check_checkpoint_settings(kwargs)
        super().__init__(*args, **kwargs)
        self._last_saved_step: int | None = None
        self._resumed_from_mtime: float | None = None  # the resumed checkpoint's, when it lies in dirpath

    # ---------------------------------------------------------------- resuming
    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Lightning drops the best score so far when the checkpoint's folder is not this fit's
        (the next validation, however bad, then became "best"). A resume normally continues in the
        checkpoint's own folder (``training.run_continuation``); into another one (a ``version`` or
        ``checkpoint.dirpath`` set by hand) the ranking is carried over: a best file is written
        there only when an epoch beats the best so far, which stays where it is."""
        saved_dir = state_dict.get("dirpath")
        moved = saved_dir is not None and self.dirpath is not None and not _same_path(saved_dir, self.dirpath)
        if not moved:
            super().load_state_dict({**state_dict, "dirpath": self.dirpath})  # (same folder, relative or not)
            return
        with warnings.catch_warnings():  # "won't be reloaded": they are, below
            warnings.filterwarnings("ignore", message="The dirpath has changed")
            super().load_state_dict(state_dict)
        if state_dict.get("monitor") != self.monitor or state_dict.get("best_model_score") is None:
            return  # another metric (or none yet): nothing to carry
        for key in ("best_model_score", "best_k_models", "kth_best_model_path", "kth_value"):
            if key in state_dict:
                setattr(self, key, state_dict[key])
        log.warning(
            "resuming into %s, not the checkpoint's folder %s: the best %s so far (%.4f, %s) is carried over; a "
            "best file is written here only when an epoch beats it",
            self.dirpath,
            saved_dir,
            self.monitor,
            float(state_dict["best_model_score"]),
            self.best_model_path,
        )

    def _resumes_here(self, trainer: Trainer) -> bool:
        """The fit resumes from a checkpoint file in this callback's own folder."""
        resumed = trainer.ckpt_path
        return bool(
            resumed and self.dirpath and os.path.isfile(resumed) and _same_path(os.path.dirname(resumed), self.dirpath)
        )

    def on_fit_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self._resumes_here(trainer):
            self._resumed_from_mtime = os.path.getmtime(str(trainer.ckpt_path))

    def _get_metric_interpolated_filepath_name(
        self, monitor_candidates: dict[str, Any], trainer: Trainer, del_filepath: str | None = None
    ) -> str:
        name = self.format_checkpoint_name(monitor_candidates)
        if (
            self._resumed_from_mtime is not None
            and name not in self.best_k_models
            and os.path.isfile(name)
            and os.path.getmtime(name) >= self._resumed_from_mtime
        ):
            # written after the checkpoint this fit resumed from, by the run that was stopped, for
            # the state this fit has just recomputed: replaced (Lightning would add best-...-v1 beside it)
            log.warning("%s was written after the checkpoint this fit resumed from: replacing it", name)
            return name
        return super()._get_metric_interpolated_filepath_name(monitor_candidates, trainer, del_filepath)

    # ---------------------------------------------------------------- saving
    def _save_checkpoint(self, trainer: Trainer, filepath: str) -> None:
        atomic_save_checkpoint(trainer, filepath, self.save_weights_only)
        self._last_global_step_saved = trainer.global_step
        self._last_checkpoint_saved = filepath
        if trainer.is_global_zero:
            for logger in trainer.loggers:
                logger.after_save_checkpoint(self)

    def _save_last_checkpoint(self, trainer: Trainer, monitor_candidates: dict) -> None:
        if self.save_last and not self.last_model_path:
            # A fresh fit into a folder that already holds an earlier run's last.ckpt (a fixed logger
            # version, a W&B id, checkpoint.dirpath): Lightning would write last-v1.ckpt beside it and
            # `--ckpt_path last` would then resume the OLD state. last.ckpt is the newest state: replace it.
            name = self.format_checkpoint_name(monitor_candidates, self.CHECKPOINT_NAME_LAST)
            if self.file_exists(name, trainer):
                log.warning("%s is an earlier run's last.ckpt; this fit replaces it with its own state", name)
            self.last_model_path = name
        super()._save_last_checkpoint(trainer, monitor_candidates)
        if self.save_last:
            self._last_saved_step = trainer.global_step

    def _refresh_last(self, trainer: Trainer) -> None:
        if self.save_last and not self._off(trainer):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

    @staticmethod
    def _off(trainer: Trainer) -> bool:
        """No checkpoints in smoke runs, outside fit and in the sanity check (as Lightning)."""
        smoke = bool(getattr(trainer, "fast_dev_run", False))
        return smoke or trainer.state.fn != TrainerFn.FITTING or trainer.sanity_checking

    # ---------------------------------------------------------------- hooks
    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        if self.monitor is None:  # step-based top-k without a score: Lightning's rules are right
            super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)
        elif self._every_n_train_steps >= 1 and trainer.global_step % self._every_n_train_steps == 0:
            self._refresh_last(trainer)  # no fresh score here: last.ckpt only, top-k at the next validation
        if (
            trainer.max_steps > 0
            and trainer.global_step >= trainer.max_steps
            and self._last_saved_step != trainer.global_step
        ):
            self._refresh_last(trainer)  # the stop on max_steps, in the state of a mid-epoch checkpoint

    @staticmethod
    def _stopped_mid_epoch(trainer: Trainer) -> bool:
        """max_steps ended the epoch early: Lightning still calls the epoch-end hooks."""
        done = trainer.fit_loop.epoch_loop.batch_progress.current.completed
        return 0 < trainer.max_steps <= trainer.global_step and done < trainer.num_training_batches

    def on_train_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self._off(trainer) or not self._should_save_on_train_epoch_end(trainer) or self._stopped_mid_epoch(trainer):
            return  # (after a max_steps stop last.ckpt was written at the step, as a mid-epoch checkpoint)
        # with validation every epoch, it ran just before this hook: the score is fresh here too
        self._save_scored(trainer)

    def _save_scored(self, trainer: Trainer) -> None:
        """Top-k (by the score computed just now, on the current weights), then last.ckpt."""
        candidates = self._monitor_candidates(trainer)
        step_mode = self._every_n_train_steps >= 1 and self.monitor is not None  # top-k moved here from steps
        if step_mode or (self._every_n_epochs >= 1 and (trainer.current_epoch + 1) % self._every_n_epochs == 0):
            self._save_topk_checkpoint(trainer, candidates)
        self._defer_save_until_validation = False
        self._save_last_checkpoint(trainer, candidates)

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self._off(trainer) or self._should_save_on_train_epoch_end(trainer):
            return
        self._save_scored(trainer)  # the score was computed just now: the one moment a best file is honest

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self._last_saved_step != trainer.global_step:
            self._refresh_last(trainer)


__all__ = ["CovisCheckpoint", "atomic_save_checkpoint"]
