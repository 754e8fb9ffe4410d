"""Multiview windows (model/predict_windows.py): windows cover every pair, a window of all photos
is the one-pass multiview result, and a pair in several windows gets the mean of their
probabilities (a window repeated by DDP padding counted once)."""

from __future__ import annotations

import itertools
import math

import lightning as L
import numpy as np
import pytest
import torch
from model_helpers import random_photos

from covis_lightning.data.datamodule import CoVisionDataModule
from covis_lightning.data.datasets import collate_graphs
from covis_lightning.model import predict_writer as pw
from covis_lightning.model.module import CoVisModel
from covis_lightning.model.predict_windows import covering_windows, window_passes


@pytest.mark.parametrize("window", [2, 3, 4, 5, 8])
def test_windows_cover_every_pair_and_hold_at_most_w_photos(window):
    for n in range(2, 15):
        windows = covering_windows(n, window)
        assert len(windows) == window_passes(n, window)
        assert all(len(w) <= window and w == sorted(set(w)) for w in windows)
        covered = {pair for w in windows for pair in itertools.combinations(w, 2)}
        assert covered == set(itertools.combinations(range(n), 2)), (n, window)
        if n <= window:
            assert windows == [list(range(n))]


def test_bad_window_settings_are_one_line_naming_the_key(tmp_path):
    with pytest.raises(ValueError, match="model.predict_window must be an integer >= 2"):
        CoVisModel(backbone="tiny", head="zero_shot", layers="all", predict_window=1)
    with pytest.raises(ValueError, match=r"model.predict_window=4 needs a multiview checkpoint"):
        _predict(random_photos(tmp_path / "p", 4, seed=3), tmp_path / "out", window=4, mode="pairwise")


def _model(out, window, mode="multiview"):
    torch.manual_seed(0)  # the head's random init: the same head in every run
    return CoVisModel(
        mode=mode,
        backbone="tiny",
        layers="all",
        image_size=28,
        proj_dim=16,
        num_queries=2,
        summary_heads=2,
        predict_dir=str(out),
        predict_window=window,
    )


def _predict(photos, out, window, mode="multiview"):
    model = _model(out, window, mode)
    data = CoVisionDataModule(mode=mode, predict_folder=str(photos), image_size=28, eval_batch_size=2)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False)
    trainer.predict(model, datamodule=data, return_predictions=False)
    return model, data


def test_a_window_of_all_photos_is_the_one_pass_result_and_smaller_windows_average(tmp_path):
    photos = random_photos(tmp_path / "photos", 6, seed=3)
    _predict(photos, tmp_path / "one_pass", window=None)
    _predict(photos, tmp_path / "all_in_one", window=6)
    for name in ("scores.npy", "edges.csv", "pairs.txt"):
        assert (tmp_path / "all_in_one" / "photos" / name).read_bytes() == (
            tmp_path / "one_pass" / "photos" / name
        ).read_bytes()

    model, data = _predict(photos, tmp_path / "windows", window=4)
    scores = np.load(tmp_path / "windows" / "photos" / "scores.npy")
    assert np.isfinite(scores).all() and (tmp_path / "windows" / "photos" / "pairs.txt").is_file()
    # each window scored on its own, by hand: the written score is the mean over the windows holding the pair
    dataset = data.datasets["predict"]
    per_window: dict[tuple[int, int], list[float]] = {}
    model.eval()
    with torch.no_grad():
        for k, views in enumerate(covering_windows(6, 4)):
            batch = collate_graphs([dataset[k]])
            out = model(batch.images, batch.pairs)
            for (_, a, b), p in zip(batch.pairs.tolist(), out.prob.tolist()):
                per_window.setdefault((views[a], views[b]), []).append(p)
    assert max(len(v) for v in per_window.values()) == 2  # pairs inside a block sit in two windows
    for (i, j), probs in per_window.items():
        assert scores[i, j] == np.float32(math.fsum(probs) / len(probs)), (i, j, probs)
    one_pass = np.load(tmp_path / "one_pass" / "photos" / "scores.npy")
    assert not np.array_equal(scores, one_pass)  # other context views: other scores


def test_a_pair_in_two_windows_gets_their_mean_and_a_repeated_window_counts_once():
    names = [f"v{k}" for k in range(4)]

    def rows(window: str, prob: float) -> dict[str, np.ndarray]:
        return {
            "graph_name": np.asarray(["g"]),
            "i": np.asarray([0]),
            "j": np.asarray([1]),
            "name_i": np.asarray([names[0]]),
            "name_j": np.asarray([names[1]]),
            "prob": np.asarray([prob], np.float32),
            "top_layer": np.asarray([2]),
            "window": np.asarray([window]),
        }

    collector = pw.GraphScoreCollector()
    collector.add_rows(rows("0,1,2,3", 0.25), uniform_top=False)
    collector.add_rows(rows("0,1,2,3", 0.25), uniform_top=False)  # the same window again (DDP padding)
    collector.add_rows(rows("0,1,4,5", 0.75), uniform_top=False)
    assert collector.graphs["g"]["edges"] == {(0, 1): (0.5, 2)}
