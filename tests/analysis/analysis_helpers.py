"""Tiny synthetic prediction arrays shared by the analysis tests."""

import numpy as np


def tiny_arrays(seed: int = 0, graphs: int = 3, views: int = 4, layers=(15, 16, 17)):
    rng = np.random.default_rng(seed)
    rows = [(g, i, j) for g in range(graphs) for i in range(views) for j in range(i + 1, views)]
    graph, view_i, view_j = (np.array(col, dtype=np.int64) for col in zip(*rows))
    labels = (rng.random(len(rows)) < 0.5).astype(np.float32)
    probs = np.clip(0.6 * labels + 0.4 * rng.random(len(rows)), 0, 1).astype(np.float32)
    gate = rng.random((len(rows), len(layers))).astype(np.float32)
    gate /= gate.sum(1, keepdims=True)
    overlap = np.where(labels > 0, rng.uniform(0.05, 0.9, len(rows)), 0.0).astype(np.float32)
    return dict(
        probs=probs,
        labels=labels,
        graph=graph,
        view_i=view_i,
        view_j=view_j,
        gate=gate,
        layers=list(layers),
        overlap=overlap,
        graph_names=[f"Scene{g}-1/0" for g in range(graphs)],
    )
