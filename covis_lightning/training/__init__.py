"""Callbacks a fit runs with: save on signal (preemption), exact / W&B resume, W&B best-value summaries,
the run folder's lock (one fit per folder, leftovers of killed saves removed); and the per-head
plateau schedule (``Plateau``)."""

from covis_lightning.training.checkpointing import CovisCheckpoint, atomic_save_checkpoint
from covis_lightning.training.plateau import Plateau
from covis_lightning.training.resume import ExactResume, WandbResume, continue_wandb_run
from covis_lightning.training.run_lock import RunFolderLock, remove_leftovers
from covis_lightning.training.signals import SaveOnSignal
from covis_lightning.training.wandb_summary import WandbBestSummary

__all__ = [
    "CovisCheckpoint",
    "atomic_save_checkpoint",
    "ExactResume",
    "Plateau",
    "RunFolderLock",
    "remove_leftovers",
    "SaveOnSignal",
    "WandbResume",
    "WandbBestSummary",
    "continue_wandb_run",
]
