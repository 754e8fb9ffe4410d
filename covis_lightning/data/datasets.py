"""Datasets and the collate that makes the batch contract (:class:`covis_lightning.data.batch.Batch`).

A sample is one graph-shaped dict (its N views; the same keys as a Batch, per graph:
``images`` [N, 3, H, W], ``pairs`` [P, 2] (i, j), ``label``/``strength``/``overlap`` [P],
``view_index`` [N], ``graph_id``, ``graph_name``, ``view_names``, optional ``view_paths``);
`collate_graphs` pads and stacks B samples into one :class:`Batch`.

Randomness (swap, flip, jitter, pair subsampling) comes only from the per-sample seed
that `SeededSampler` hands over with the index, so it is reproducible and independent of
worker count; asked for with a plain int index, a sample has no augmentation.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch.utils.data import Dataset

from ..backbone.preprocess import load_image, preprocess_image
from .batch import Batch
from .overlap import OverlapReduce, reduce_fractions
from .reader import GraphRecord


@dataclass(frozen=True)
class Augment:
    """Training-time options, all off by default."""

    swap_pairs: bool = False  # pairwise: present (j, i) instead of (i, j) half the time
    hflip: bool = False  # flip all views of a sample together (co-visibility is unchanged)
    color_jitter: float = 0.0  # max relative brightness/contrast/saturation change per view

    @property
    def any(self) -> bool:
        return self.swap_pairs or self.hflip or self.color_jitter > 0


def color_jitter(image: torch.Tensor, strength: float, gen: torch.Generator) -> torch.Tensor:
    """Random brightness, contrast and saturation in [1 - s, 1 + s]; image [3, H, W] in [0, 1]."""
    b, c, s = (1.0 + strength * (2 * torch.rand(3, generator=gen) - 1)).tolist()
    image = image * b
    mean = image.mean()
    image = (image - mean) * c + mean
    gray = (0.299 * image[0] + 0.587 * image[1] + 0.114 * image[2]).unsqueeze(0)
    image = (image - gray) * s + gray
    return image.clamp_(0.0, 1.0)


class ImageLoader:
    """Path -> preprocessed [3, H, W]; errors from `load_image` name the file."""

    def __init__(self, size: int = 518, mode: str = "square", patch_size: int = 14):
        self.size, self.mode, self.patch_size = size, mode, patch_size

    def __call__(self, path: str | os.PathLike) -> torch.Tensor:
        return preprocess_image(load_image(path), mode=self.mode, size=self.size, patch_size=self.patch_size)


RegressionTarget = Literal["paper", "authors_code"]
REGRESSION_TARGETS: tuple[str, ...] = ("paper", "authors_code")


def strength_target(
    rel_values: Sequence[float], labels: Sequence[float], target: RegressionTarget = "paper"
) -> torch.Tensor:
    """The regression target of each pair from its rel_mat entry and label (docs/metrics.md).

    ``target="paper"`` (the default, ``data.regression_target``): 0 for a non-co-visible pair
    (label 0: the supplement's "Strength Degree Prediction" says non-co-visible pairs are
    "automatically" assigned "a regression target of 0"), the entry clipped to [0, 1] for the
    others. ``"authors_code"``: the clipped entry for every pair, as the authors' research code
    trains it (a label-0 pair keeps its selection score). rel_mat.npy is a view-selection score,
    not an overlap ratio, and real files hold values above 1; the strength branch predicts a
    sigmoid in [0, 1], so an unclipped target would put a floor under the MSE that no prediction
    can reach. Clipping (not dividing by the graph's max) keeps every in-range value as the
    research code used it. nan stays nan; an unlabelled pair (nan label) keeps its clipped entry
    (the loss skips it anyway).
    """
    if target not in REGRESSION_TARGETS:
        raise ValueError(f"data.regression_target must be one of {REGRESSION_TARGETS}, got {target!r}")
    values = torch.tensor(list(rel_values), dtype=torch.float32).clamp(0.0, 1.0)
    if target == "authors_code":
        return values
    label = torch.tensor(list(labels), dtype=torch.float32)
    if label.shape != values.shape:
        raise ValueError(f"strength_target: {len(values)} rel_mat values but {len(label)} labels")
    return torch.where(label == 0, torch.zeros_like(values), values)


def _split_index(item) -> tuple[int, int | None]:
    if isinstance(item, (tuple, list)):
        return int(item[0]), int(item[1])
    return int(item), None


class _GraphDataset(Dataset):
    def __init__(
        self,
        graphs: Sequence[GraphRecord],
        loader: ImageLoader,
        augment: Augment = Augment(),
        overlap_reduce: OverlapReduce = "mean",
        regression_target: RegressionTarget = "paper",
    ):
        if regression_target not in REGRESSION_TARGETS:
            raise ValueError(f"data.regression_target must be one of {REGRESSION_TARGETS}, got {regression_target!r}")
        self.regression_target = regression_target
        self.graphs = list(graphs)
        self.loader = loader
        self.augment = augment
        self.overlap_reduce = overlap_reduce
        self._overlap = [
            reduce_fractions(np.asarray(g.fractions), overlap_reduce) if g.fractions is not None else None
            for g in self.graphs
        ]

    def _pair_values(self, g: int, pair_ids: Sequence[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        graph = self.graphs[g]
        label = torch.tensor([graph.labels[p] for p in pair_ids], dtype=torch.float32)
        if graph.strength is not None:
            strength = strength_target([graph.strength[p] for p in pair_ids], label.tolist(), self.regression_target)
        else:
            strength = label.clone()
        ov = self._overlap[g]
        overlap = (
            torch.tensor(ov[list(pair_ids)], dtype=torch.float32)
            if ov is not None
            else torch.full((len(pair_ids),), math.nan)
        )
        return label, strength, overlap

    def _images(self, graph: GraphRecord, views: Sequence[int], gen: torch.Generator | None) -> torch.Tensor:
        images = torch.stack([self.loader(graph.view_path(k)) for k in views])
        if gen is not None:
            if self.augment.hflip and torch.rand(1, generator=gen).item() < 0.5:
                images = images.flip(-1)
            if self.augment.color_jitter > 0:
                images = torch.stack([color_jitter(im, self.augment.color_jitter, gen) for im in images])
        return images

    def label_counts(self) -> tuple[int, int]:
        """(positives, pairs) over the pairs this dataset serves."""
        raise NotImplementedError


class PairwiseDataset(_GraphDataset):
    """One labelled pair per sample (S = 2): every pair of every graph."""

    def __init__(self, graphs, loader, augment=Augment(), overlap_reduce="mean", regression_target="paper"):
        super().__init__(graphs, loader, augment, overlap_reduce, regression_target)
        self.items = [(g, p) for g, graph in enumerate(self.graphs) for p in range(len(graph.pairs))]

    def __len__(self) -> int:
        return len(self.items)

    def label_counts(self) -> tuple[int, int]:
        return sum(self.graphs[g].labels[p] for g, p in self.items), len(self.items)

    def __getitem__(self, item) -> dict:
        index, seed = _split_index(item)
        g, p = self.items[index]
        graph = self.graphs[g]
        gen = torch.Generator().manual_seed(seed) if (seed is not None and self.augment.any) else None
        i, j = graph.pairs[p]
        views = [i, j]
        if gen is not None and self.augment.swap_pairs and torch.rand(1, generator=gen).item() < 0.5:
            views = [j, i]
        label, strength, overlap = self._pair_values(g, [p])
        return {
            "images": self._images(graph, views, gen),
            "pairs": torch.tensor([[0, 1]], dtype=torch.int64),
            "label": label,
            "strength": strength,
            "overlap": overlap,
            "graph_id": g,
            "view_index": torch.tensor(views, dtype=torch.int64),
            "graph_name": graph.name,
            "view_names": [graph.views[k] for k in views],
            "view_paths": [graph.view_path(k) for k in views],
        }


class MultiviewDataset(_GraphDataset):
    """One graph per sample: all N views and all (or at most max_pairs_per_graph) pairs."""

    def __init__(
        self,
        graphs,
        loader,
        augment=Augment(),
        overlap_reduce="mean",
        max_pairs_per_graph: int | None = None,
        regression_target="paper",
    ):
        super().__init__(graphs, loader, augment, overlap_reduce, regression_target)
        if max_pairs_per_graph is not None and max_pairs_per_graph < 1:
            raise ValueError(f"max_pairs_per_graph must be >= 1 or None, got {max_pairs_per_graph}")
        self.max_pairs_per_graph = max_pairs_per_graph

    def __len__(self) -> int:
        return len(self.graphs)

    def label_counts(self) -> tuple[int, int]:
        return sum(sum(g.labels) for g in self.graphs), sum(len(g.labels) for g in self.graphs)

    def __getitem__(self, item) -> dict:
        index, seed = _split_index(item)
        graph = self.graphs[index]
        gen = torch.Generator().manual_seed(seed) if seed is not None else None
        pair_ids = list(range(len(graph.pairs)))
        cap = self.max_pairs_per_graph
        if cap is not None and len(pair_ids) > cap:
            # a different subset each epoch when seeded; the first `cap` pairs otherwise
            chosen = torch.randperm(len(pair_ids), generator=gen)[:cap] if gen is not None else torch.arange(cap)
            pair_ids = sorted(chosen.tolist())
        label, strength, overlap = self._pair_values(index, pair_ids)
        views = list(range(graph.num_views))
        return {
            "images": self._images(graph, views, gen if self.augment.any else None),
            "pairs": torch.tensor([graph.pairs[p] for p in pair_ids], dtype=torch.int64).reshape(-1, 2),
            "label": label,
            "strength": strength,
            "overlap": overlap,
            "graph_id": index,
            "view_index": torch.arange(graph.num_views, dtype=torch.int64),
            "graph_name": graph.name,
            "view_names": list(graph.views),
            "view_paths": [graph.view_path(k) for k in views],
        }


class FolderDataset(Dataset):
    """A plain folder of images, unlabelled: all pairs (pairwise) or one graph of all views
    (multiview; ``set_windows`` splits it into windows, one sample each)."""

    def __init__(
        self, files: Sequence[str | os.PathLike], loader: ImageLoader, mode: str = "pairwise", name: str = "folder"
    ):
        self.files = [str(f) for f in files]
        self.loader, self.mode, self.name = loader, mode, name
        n = len(self.files)
        self.pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        self.windows = [list(range(n))]  # multiview: the views of each sample
        self.replay_only = False  # set_pairs' doc

    def set_windows(self, windows: Sequence[Sequence[int]]) -> None:
        """Multiview: one sample per window, every pair inside it (model/predict_windows.py)."""
        n = len(self.files)
        chosen = [sorted(int(v) for v in w) for w in windows]
        if not chosen or any(len(w) < 2 or len(set(w)) != len(w) or not 0 <= w[0] <= w[-1] < n for w in chosen):
            raise ValueError(f"FolderDataset windows must be sets of >= 2 photo indices in [0, {n}), got {windows!r}")
        self.windows = chosen

    def set_pairs(self, pairs: Sequence[tuple[int, int]], replay_only: bool = False) -> None:
        """Score only these pairs (pairwise mode; predict's candidate stage or a resumed run):
        ``(i, j)`` with ``0 <= i < j < N``, each once. ``replay_only``: every pair is scored already
        (planning stage or journal), the loop runs these again only to keep the writer running, and
        the progress line says so (model/predict_progress.py); any other narrowing resets it."""
        n = len(self.files)
        chosen = [(int(i), int(j)) for i, j in pairs]
        bad = [p for p in chosen if not 0 <= p[0] < p[1] < n]
        if bad or len(set(chosen)) != len(chosen):
            raise ValueError(f"FolderDataset pairs must be distinct (i, j) with 0 <= i < j < {n}, got e.g. {bad[:3]}")
        self.pairs = chosen
        self.replay_only = replay_only

    def __len__(self) -> int:
        return len(self.pairs) if self.mode == "pairwise" else len(self.windows)

    def __getitem__(self, item) -> dict:
        index, _ = _split_index(item)
        if self.mode == "pairwise":
            views = list(self.pairs[index])
            pairs = torch.tensor([[0, 1]], dtype=torch.int64)
        else:  # every pair of the window, in window positions
            views = self.windows[index]
            pairs = torch.tensor(
                [(a, b) for a in range(len(views)) for b in range(a + 1, len(views))], dtype=torch.int64
            ).reshape(-1, 2)
        nan = torch.full((len(pairs),), math.nan)
        return {
            "images": torch.stack([self.loader(self.files[k]) for k in views]),
            "pairs": pairs,
            "label": nan.clone(),
            "strength": nan.clone(),
            "overlap": nan.clone(),
            "graph_id": 0,
            "view_index": torch.tensor(views, dtype=torch.int64),
            "graph_name": self.name,
            "view_names": [os.path.basename(self.files[k]) for k in views],
            "view_paths": [self.files[k] for k in views],
        }


def collate_graphs(samples: Sequence[dict]) -> Batch:
    """Stack samples of different view counts into one padded :class:`Batch` (S = most views)."""
    if not samples:
        raise ValueError("collate_graphs got an empty batch")
    shapes = {tuple(s["images"].shape[1:]) for s in samples}
    if len(shapes) > 1:
        raise ValueError(
            f"views of one batch have different preprocessed shapes {sorted(shapes)} "
            f"(graphs {[s['graph_name'] for s in samples]}); use preprocess_mode='square' or 'pad'"
        )
    max_views = max(s["images"].shape[0] for s in samples)
    c, h, w = shapes.pop()
    batch = len(samples)
    images = torch.zeros(batch, max_views, c, h, w, dtype=samples[0]["images"].dtype)
    view_index = torch.full((batch, max_views), -1, dtype=torch.int64)
    view_valid = torch.zeros(batch, max_views, dtype=torch.bool)
    pairs, graph = [], []
    for b, s in enumerate(samples):
        n = s["images"].shape[0]
        images[b, :n] = s["images"]
        view_index[b, :n] = s["view_index"]
        view_valid[b, :n] = True
        p = s["pairs"]
        pairs.append(torch.cat([torch.full((len(p), 1), b, dtype=torch.int64), p], dim=1))
        graph.append(torch.full((len(p),), int(s["graph_id"]), dtype=torch.int64))
    return Batch(
        images=images,
        pairs=torch.cat(pairs),
        label=torch.cat([s["label"] for s in samples]),
        strength=torch.cat([s["strength"] for s in samples]),
        overlap=torch.cat([s["overlap"] for s in samples]),
        graph=torch.cat(graph),
        view_index=view_index,
        view_valid=view_valid,
        graph_name=[s["graph_name"] for s in samples],
        view_names=[list(s["view_names"]) for s in samples],
        # optional in a sample (hand-made samples): an empty list then
        view_paths=[list(s.get("view_paths", ())) for s in samples],
    )
