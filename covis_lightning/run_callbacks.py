"""The callbacks of every CLI run, in one place: their option groups, the instances, and the
ModelCheckpoint settings that depend on the built model.

- ``checkpoint.*``: ``training.CovisCheckpoint`` on ``val/auc_per_graph`` (max, save_last);
- ``early_stopping.patience`` / ``min_delta``: Lightning's EarlyStopping on the same key (off by default);
- ``analysis.report`` / ``num_graphs``: ``AnalysisReport`` after ``test`` with ``model.save_predictions``;
- always: the run folder's lock (first), Rich progress bar (unless disabled), predict progress,
  save on signal, exact and W&B resume, W&B best-value summaries (``covis_lightning.training``).
"""

from __future__ import annotations

from typing import Any

from lightning.pytorch.callbacks import Callback, EarlyStopping, ModelCheckpoint, RichProgressBar
from lightning.pytorch.callbacks.progress import ProgressBar
from lightning.pytorch.cli import LightningArgumentParser

from covis_lightning.analysis.callback import AnalysisReport
from covis_lightning.metrics.collection import MONITOR
from covis_lightning.model.bank import check_bank_limits
from covis_lightning.model.predict_progress import PredictProgress
from covis_lightning.training import (
    CovisCheckpoint,
    ExactResume,
    RunFolderLock,
    SaveOnSignal,
    WandbBestSummary,
    WandbResume,
)

# Option groups only a fit reads, and only a test (cli.py hides them from the other subcommands' help).
FIT_ONLY_OPTIONS = ("checkpoint", "early_stopping")
TEST_ONLY_OPTIONS = ("analysis",)


def add_callback_options(parser: LightningArgumentParser) -> None:
    """The ``checkpoint``, ``early_stopping`` and ``analysis`` option groups."""
    parser.add_lightning_class_args(CovisCheckpoint, "checkpoint")
    parser.set_defaults(
        {
            "checkpoint.monitor": MONITOR,
            "checkpoint.mode": "max",
            "checkpoint.save_last": True,
            "checkpoint.filename": "best-epoch{epoch:03d}",
            "checkpoint.auto_insert_metric_name": False,
        }
    )
    parser.add_argument(
        "--early_stopping.patience",
        type=int | None,
        default=None,
        help=f"Stop after this many validations without a better {MONITOR} (None = off).",
    )
    parser.add_argument("--early_stopping.min_delta", type=float, default=0.0)
    parser.add_argument(
        "--analysis.report",
        type=bool,
        default=True,
        help="test: write RUN_DIR/analysis/ (figures + report.md) from the saved predictions "
        "(covis_lightning.analysis.AnalysisReport; needs model.save_predictions).",
    )
    parser.add_argument(
        "--analysis.num_graphs",
        type=int,
        default=2,
        help="test: how many graphs (the largest) get an adjacency figure with their images.",
    )


def run_callbacks(
    subcommand: str | None, trainer_cfg: Any, model: Any, early_stopping: Any, analysis: Any
) -> list[Callback]:
    """The trainer's callbacks: the config's ``trainer.callbacks`` and those every run gets
    (ModelCheckpoint is the ``checkpoint`` option group, added by LightningCLI)."""
    # first: the run folder's lock is taken before any other callback writes there (the saved config)
    callbacks = [RunFolderLock(), *(trainer_cfg.get("callbacks") or [])]
    if trainer_cfg.get("enable_progress_bar") is not False and not any(isinstance(c, ProgressBar) for c in callbacks):
        callbacks.append(RichProgressBar())
    banked = getattr(model, "is_bank", False)
    patience = early_stopping.get("patience") if early_stopping is not None else None
    if banked:
        check_bank_limits(early_stopping_patience=patience)
    if patience is not None:
        callbacks.append(
            EarlyStopping(
                monitor=MONITOR, mode="max", patience=patience, min_delta=early_stopping.get("min_delta", 0.0)
            )
        )
    saves_predictions = bool(getattr(model, "hparams", {}).get("save_predictions", False))
    if (
        subcommand == "test"
        and analysis.get("report", True)
        and saves_predictions
        and not trainer_cfg.get("fast_dev_run")
        and not banked  # a bank writes RUN_DIR/<head>/test/: analyse one head with the analysis command
        and not any(isinstance(c, AnalysisReport) for c in callbacks)
    ):
        callbacks.append(AnalysisReport(num_graphs=analysis.get("num_graphs", 2)))
    if not any(isinstance(c, PredictProgress) for c in callbacks):
        callbacks.append(PredictProgress())  # CPU eval batch size, predict time estimate and ETA
    # preemption (SIGTERM -> last.ckpt), exact mid-epoch resume, W&B run id and best-value summaries
    # (covis_lightning.training)
    return callbacks + [SaveOnSignal(), ExactResume(), WandbResume(), WandbBestSummary()]


def adjust_checkpoints(trainer: Any, banked: bool) -> None:
    """The ModelCheckpoint settings that depend on the built model and trainer."""
    for checkpoint in trainer.checkpoint_callbacks:
        if not isinstance(checkpoint, ModelCheckpoint):
            continue
        if banked and checkpoint.monitor == MONITOR:
            # Each head keeps its own best / last (checkpoints/heads/<name>/); the bank's own
            # checkpoint is last.ckpt only (for resume): there is no one val/auc_per_graph to rank by.
            checkpoint.monitor, checkpoint.save_top_k = None, 0
        if getattr(trainer, "fast_dev_run", False):  # set by Trainer.__init__, not declared on the class
            # Lightning 2.6's ModelCheckpoint.on_train_end saves last.ckpt even under
            # fast_dev_run, into <cwd>/checkpoints (the dummy logger has no run folder).
            checkpoint.save_last = False


__all__ = ["add_callback_options", "run_callbacks", "adjust_checkpoints", "FIT_ONLY_OPTIONS", "TEST_ONLY_OPTIONS"]
