"""Lightning callback: run the analysis when testing ends, and log the figures to W&B."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import lightning.pytorch as pl

from covis_lightning.analysis.predictions import find_predictions
from covis_lightning.analysis.report import Report, analyze_run

logger = logging.getLogger(__name__)


class AnalysisReport(pl.Callback):
    """At the end of ``trainer.test`` analyse the predictions under the run folder.

    The LightningModule must have written ``RUN_DIR/test/predictions.npz`` before
    ``on_test_end`` (e.g. in ``on_test_epoch_end``). RUN_DIR is ``run_dir`` when given, else
    ``trainer.log_dir``, else ``trainer.default_root_dir``. Runs on global rank 0 only. When a
    WandbLogger is attached every figure is logged as ``analysis/<figure name>``.
    """

    def __init__(
        self, run_dir: str | os.PathLike | None = None, data_root: str | None = None, num_graphs: int = 2
    ) -> None:
        self.run_dir = run_dir
        self.data_root = data_root
        self.num_graphs = num_graphs
        self.last_report: Report | None = None

    def resolve_run_dir(self, trainer: pl.Trainer) -> Path:
        return Path(self.run_dir or trainer.log_dir or trainer.default_root_dir)

    def on_test_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not trainer.is_global_zero:
            return
        run_dir = self.resolve_run_dir(trainer)
        if not find_predictions(run_dir):
            logger.warning("AnalysisReport: no predictions.npz under %s; skipping the analysis", run_dir)
            return
        self.last_report = analyze_run(run_dir, data_root=self.data_root, num_graphs=self.num_graphs)
        self._log_images(trainer, self.last_report)

    @staticmethod
    def _log_images(trainer: pl.Trainer, report: Report) -> None:
        try:
            from lightning.pytorch.loggers import WandbLogger
        except ImportError:  # pragma: no cover - lightning always ships it
            return
        for log in trainer.loggers:
            if isinstance(log, WandbLogger):
                for name, path in report.figures.items():
                    log.log_image(key=f"analysis/{name}", images=[str(path)])
