"""Tiny synthetic runs for the analysis tests."""

import numpy as np
import pytest
from analysis_helpers import tiny_arrays
from PIL import Image

from covis_lightning.analysis import predictions_path, save_predictions


@pytest.fixture
def tiny_run(tmp_path):
    """RUN_DIR with val/ and test/ predictions; test/ has view images stored as relative paths."""
    run = tmp_path / "run"
    images = tmp_path / "data"
    images.mkdir()
    view_paths = []
    for g in range(3):
        row = []
        for v in range(4):
            name = f"g{g}_v{v}.png"
            Image.fromarray(np.full((12, 20, 3), 40 * v + 10 * g, np.uint8)).save(images / name)
            row.append(name)
        view_paths.append(row)
    save_predictions(
        predictions_path(run, "val"), **tiny_arrays(1), meta={"dataset": "gibson", "mode": "pairwise", "stage": "val"}
    )
    save_predictions(predictions_path(run, "test"), **tiny_arrays(2), view_paths=view_paths, meta={"stage": "test"})
    return run, images
