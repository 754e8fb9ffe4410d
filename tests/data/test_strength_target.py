"""The regression target: rel_mat values outside [0, 1] are clipped before they reach the loss."""

from __future__ import annotations

import math
import os
import shutil

import numpy as np
import torch

from covis_lightning.data.datasets import ImageLoader, MultiviewDataset, PairwiseDataset, strength_target
from covis_lightning.data.reader import OverlapSettings, load_index


def test_strength_target_clips_and_keeps_nan():
    out = strength_target([1.7, 0.4, -0.2, 1.0, float("nan")])
    assert out.dtype == torch.float32
    assert out[:4].tolist() == [1.0, 0.4000000059604645, 0.0, 1.0]
    assert math.isnan(float(out[4]))


def test_served_strength_is_in_unit_range_for_a_rel_mat_above_one(synthetic_root, tmp_path):
    root = tmp_path / "gvgg"
    shutil.copytree(synthetic_root.gibson_root, root)
    index = load_index([str(root)], cache_dir=str(tmp_path / "cache"), settings=OverlapSettings(compute=False))
    name, graph = next(iter(index.items()))
    n = graph.num_views
    rel = np.full((n, n), 0.25)
    rel[0, :] = rel[:, 0] = 2.5  # the real files' selection scores can exceed 1
    np.save(os.path.join(graph.obs_dir, "rel_mat.npy"), rel)
    graph = load_index([str(root)], cache_dir=str(tmp_path / "cache2"), settings=OverlapSettings(compute=False))[name]
    assert max(graph.strength) == 2.5  # the reader keeps the file's value; the dataset clips it
    loader = ImageLoader(size=28)
    sample = MultiviewDataset([graph], loader)[0]
    expected = torch.tensor([1.0 if 0 in (i, j) else 0.25 for i, j in graph.pairs])
    torch.testing.assert_close(sample["strength"], expected)
    pair = PairwiseDataset([graph], loader)[0]
    assert float(pair["strength"][0]) == 1.0 and graph.pairs[0][0] == 0
