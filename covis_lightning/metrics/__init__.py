"""Co-visibility metrics as torchmetrics: graph IoU curve / IoU* / AUC, calibration, difficulty.

Definitions and defaults: docs/metrics.md. Logged key names: docs/architecture.md.
"""

from covis_lightning.metrics import functional
from covis_lightning.metrics.calibration import (
    DEFAULT_CALIBRATION_BINS,
    BrierScore,
    CalibrationMetrics,
    ReliabilityDiagram,
    ThresholdStats,
)
from covis_lightning.metrics.collection import EvalMetrics, build_eval_metrics, scalar_keys
from covis_lightning.metrics.difficulty import BIN_NAMES, EDGE_BOUNDS, GRAPH_BOUNDS, DifficultyIoU, difficulty_bin
from covis_lightning.metrics.graph_iou import DEFAULT_THRESHOLDS, PRESETS, GraphIoU, summarise_histograms

__all__ = [
    "BIN_NAMES",
    "DEFAULT_CALIBRATION_BINS",
    "DEFAULT_THRESHOLDS",
    "EDGE_BOUNDS",
    "GRAPH_BOUNDS",
    "PRESETS",
    "BrierScore",
    "CalibrationMetrics",
    "DifficultyIoU",
    "EvalMetrics",
    "GraphIoU",
    "ReliabilityDiagram",
    "ThresholdStats",
    "build_eval_metrics",
    "difficulty_bin",
    "functional",
    "scalar_keys",
    "summarise_histograms",
]
