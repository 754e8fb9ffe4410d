"""Callbacks a fit runs with: save on signal (preemption) and exact / W&B resume."""

from covis_lightning.training.checkpointing import CovisCheckpoint, atomic_save_checkpoint
from covis_lightning.training.resume import ExactResume, WandbResume, continue_wandb_run
from covis_lightning.training.signals import SaveOnSignal

__all__ = [
    "CovisCheckpoint",
    "atomic_save_checkpoint",
    "ExactResume",
    "SaveOnSignal",
    "WandbResume",
    "continue_wandb_run",
]
