"""Save on signal: a SIGTERM (preemption, ``kill``, Kubernetes) writes ``last.ckpt`` at the next step and stops.

SLURM's SIGUSR1 is left to Lightning's ``SLURMEnvironment(auto_requeue=True)`` (it saves
``hpc_ckpt_*.ckpt`` and requeues the job). A fit stopped by a signal exits, after saving, with
``128 + the signal number`` (143 for SIGTERM, 138 for SIGUSR1; ``exit_code``): what a shell reports
for a process that signal ended, so a job chain tells preemption from completion (Lightning's own
``SIGTERMException`` is a ``SystemExit`` without a code, i.e. exit status 0). See docs/reliability.md.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch import Callback, LightningModule, Trainer

from covis_lightning.training.checkpointing import CovisCheckpoint, atomic_save_checkpoint

log = logging.getLogger(__name__)


def exit_code(signal_name: str) -> int:
    """The exit status of a fit a signal stopped: 128 + its number (SIGTERM 143), as a shell reports it."""
    return 128 + int(getattr(signal, signal_name, signal.SIGTERM))


class SaveOnSignal(Callback):
    """On SIGTERM, save ``last.ckpt`` at the next step boundary and stop the fit.

    Lightning's own SIGTERM handler only sets ``trainer.received_sigterm`` and, on one process,
    stops at the END of the epoch (hours on HM3D) without saving. This callback reads that flag
    after every training step, writes ``<checkpoint dir>/last.ckpt`` (Lightning's local writes are
    temp-file + rename) and raises Lightning's ``SIGTERMException``, so a restart with
    ``--ckpt_path last`` loses at most one step. Extra ``signals`` (e.g. "SIGUSR1" outside SLURM)
    get a handler of their own; under SLURM with ``auto_requeue`` SIGUSR1 stays Lightning's
    (it saves ``hpc_ckpt_*.ckpt`` and requeues the job).
    """

    def __init__(self, signals: tuple[str, ...] = (), filename: str = "last.ckpt") -> None:
        self.signals = tuple(signals)
        self.filename = filename
        self.received: str | None = None
        self._saved = False
        self._previous: dict[int, Any] = {}

    def _handler(self, signum, frame) -> None:
        self.received = signal.Signals(signum).name

    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        environment = trainer._accelerator_connector.cluster_environment
        slurm_requeue = getattr(environment, "auto_requeue", False)
        for name in self.signals:
            signum = getattr(signal, name)
            if slurm_requeue and signum == getattr(environment, "requeue_signal", None):
                continue
            self._previous[signum] = signal.signal(signum, self._handler)

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._restore_handlers()

    def on_exception(self, trainer: Trainer, pl_module: LightningModule, exception: BaseException) -> None:
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        # Lightning itself raises SIGTERMException when the signal lands during validation or
        # at an epoch boundary, before any training step ends: save there too, not only after a step.
        # It raises it without a code (exit status 0, "completed"); give it a preemption's status. A code
        # is already set when a SaveOnSignal raised it after saving (on_train_batch_end): nothing to add.
        if isinstance(exception, SIGTERMException) and exception.code is None:
            if not self._saved:
                self._save(trainer, self.received or "SIGTERM")
            exception.code = exit_code(self.received or "SIGTERM")
        self._restore_handlers()

    def _restore_handlers(self) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}

    def checkpoint_path(self, trainer: Trainer) -> Path:
        callback = trainer.checkpoint_callback
        folder = getattr(callback, "dirpath", None) or os.path.join(trainer.default_root_dir, "checkpoints")
        return Path(folder) / self.filename

    def on_train_batch_end(self, trainer: Trainer, pl_module: LightningModule, outputs, batch, batch_idx: int) -> None:
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        received = self.received or ("SIGTERM" if trainer.received_sigterm else None)
        # save_checkpoint is collective under DDP: every rank must agree before anyone saves.
        flag = torch.tensor(1.0 if received else 0.0, device=pl_module.device)
        if trainer.world_size > 1:
            flag = trainer.strategy.reduce(flag, reduce_op="max")
        if float(flag) == 0.0:
            return
        self._save(trainer, received or "a signal (on another rank)")
        raise SIGTERMException(exit_code(received or "SIGTERM"))

    def _save(self, trainer: Trainer, received: str) -> None:
        path = self.checkpoint_path(trainer)
        atomic_save_checkpoint(trainer, path)
        callback = trainer.checkpoint_callback
        if isinstance(callback, CovisCheckpoint) and path.name == "last.ckpt":
            callback._last_saved_step = trainer.global_step  # on_train_end need not write it again
        self._saved = True
        log.warning(
            "received %s: saved %s at step %d; resume with --ckpt_path last", received, path, trainer.global_step
        )


__all__ = ["SaveOnSignal"]
