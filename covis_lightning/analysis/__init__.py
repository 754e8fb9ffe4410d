"""Plots and reports from saved predictions (docs/metrics.md describes the predictions file)."""

from covis_lightning.analysis.callback import AnalysisReport
from covis_lightning.analysis.predictions import (
    PREDICTIONS_FILENAME,
    PREDICTIONS_VERSION,
    Predictions,
    PredictionsFormatError,
    find_predictions,
    load_predictions,
    predictions_path,
    save_predictions,
)
from covis_lightning.analysis.report import Report, analyze_run

__all__ = [
    "PREDICTIONS_FILENAME",
    "PREDICTIONS_VERSION",
    "AnalysisReport",
    "Predictions",
    "PredictionsFormatError",
    "Report",
    "analyze_run",
    "find_predictions",
    "load_predictions",
    "predictions_path",
    "save_predictions",
]
