"""Predict's candidate stage: which pairs of a photo folder the Co-VGGT head scores.

``model.predict_candidates``:

- ``all``: every pair, N(N-1)/2 head passes (the paper's recipe for small N);
- ``retrieval``: one single-image pass of the SAME loaded backbone per photo gives a global
  descriptor (``backbone.pooling.view_descriptors``, the pooled features of the SfM retrieval
  baseline); the head then scores only the shortlist ``pairs.candidate_shortlist``: each photo's
  ``model.predict_candidates_per_photo`` nearest photos plus the spanning tree of the descriptor
  graph, so every photo keeps a candidate and the candidate graph is connected. The patch stage
  of that pass fills the model's ``PatchTokenCache``, so the pair passes do not run it again;
- ``auto`` (default): ``all`` up to :data:`AUTO_RETRIEVAL_ABOVE` photos, ``retrieval`` above.

Only a ``data.predict_folder`` in pairwise mode has a candidate stage (a Co-VisiON test set and a
multiview folder score every pair). Unscored pairs are absent from every output (NaN in
``scores.npy``, no row in ``edges.csv``), never written as 0.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from covis_lightning.backbone import Aggregator, PatchTokenCache
from covis_lightning.backbone.pooling import view_descriptors
from covis_lightning.data.datasets import FolderDataset
from covis_lightning.pairs import candidate_shortlist, num_pairs

log = logging.getLogger(__name__)

CANDIDATE_SETTINGS = ("auto", "all", "retrieval")
# `auto` scores every pair up to this many photos (496 pairs), the retrieval shortlist above it.
AUTO_RETRIEVAL_ABOVE = 32
# Mean and max of the patch tokens, concatenated: with the score-guided expansion it kept 94 % of
# every-pair predict's selection at N = 96 against 85 % for the mean alone (benchmarks/RESULTS.md).
DESCRIPTOR_POOLING = "mean_max"


@dataclass
class FolderPlan:
    """What predict scores in one folder: the candidate choice and the pairs (i < j, sorted)."""

    graph: str
    names: list[str]
    files: list[str]
    candidates: str  # "all" | "retrieval"
    reason: str
    per_photo: int
    pairs: list[tuple[int, int]] = field(default_factory=list)
    descriptor_s: float = 0.0
    expand: int = 0  # model.predict_candidates_expand (retrieval only; model/predict_expansion.py)
    expanded: int = 0  # pairs the expansion added to the shortlist
    expand_s: float = 0.0

    def summary(self) -> dict[str, Any]:
        """The plan as predict.json records it."""
        return {
            "candidates": self.candidates,
            "reason": self.reason,
            "per_photo": self.per_photo if self.candidates == "retrieval" else None,
            "expand": self.expand if self.candidates == "retrieval" else None,
            "expanded_pairs": self.expanded if self.candidates == "retrieval" else None,
            "candidate_pairs": len(self.pairs),
            "all_pairs": num_pairs(len(self.names)),
            "descriptor_s": round(self.descriptor_s, 3),
            "expand_s": round(self.expand_s, 3),
        }


@dataclass(frozen=True)
class DescriptorSource:
    """What the retrieval descriptor pass reads of the model: its loaded backbone, the deepest
    layer a head reads, and the patch cache the pair passes will look the photos up in."""

    backbone: Aggregator
    layer: int
    patch_cache: PatchTokenCache


def check_candidate_settings(setting: str, per_photo: int) -> None:
    if setting not in CANDIDATE_SETTINGS:
        raise ValueError(f"model.predict_candidates must be one of {', '.join(CANDIDATE_SETTINGS)}, got {setting!r}")
    if isinstance(per_photo, bool) or int(per_photo) != per_photo or per_photo < 1:
        raise ValueError(f"model.predict_candidates_per_photo must be an integer >= 1, got {per_photo!r}")


def resolve_candidates(setting: str, n_photos: int) -> tuple[str, str]:
    """(``all`` | ``retrieval``, the reason to log) for a folder of ``n_photos``."""
    if setting != "auto":
        return setting, f"model.predict_candidates={setting}"
    if n_photos > AUTO_RETRIEVAL_ABOVE:
        return "retrieval", f"auto: {n_photos} photos > {AUTO_RETRIEVAL_ABOVE}"
    return "all", f"auto: {n_photos} photos <= {AUTO_RETRIEVAL_ABOVE}"


def retrieval_similarity(source: DescriptorSource, dataset: FolderDataset, device: torch.device) -> np.ndarray:
    """Cosine similarity [N, N] of the photos' descriptors: one single-image backbone pass per
    photo up to the deepest layer the head reads; its patch stage goes into the model's
    PatchTokenCache under the keys ``predict_step`` looks up, (folder name, photo index)."""
    rows = []
    with torch.no_grad():
        for index, path in enumerate(dataset.files):
            image = dataset.loader(path)[None, None].to(device)
            patch = source.patch_cache.tokens(image, [[(dataset.name, index)]])
            rows.append(
                view_descriptors(source.backbone, source.layer, patch_tokens=patch, pooling=DESCRIPTOR_POOLING)[0, 0]
                .cpu()
                .double()
                .numpy()
            )
    desc = np.stack(rows)
    desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
    return desc @ desc.T


def plan_folder(
    source: DescriptorSource, dataset: FolderDataset, setting: str, per_photo: int, device: torch.device
) -> FolderPlan:
    """Choose the folder's candidate pairs (running the descriptor pass when ``retrieval``) and
    restrict ``dataset`` to them. Logs the choice once."""
    n = len(dataset.files)
    candidates, reason = resolve_candidates(setting, n)
    plan = FolderPlan(
        graph=dataset.name,
        names=[os.path.basename(path) for path in dataset.files],
        files=list(dataset.files),
        candidates=candidates,
        reason=reason,
        per_photo=int(per_photo),
    )
    if candidates == "retrieval":
        start = time.perf_counter()
        source.backbone.to(device)  # the strategy moves the whole model there next; descriptors run there now
        plan.pairs = candidate_shortlist(retrieval_similarity(source, dataset, device), per_photo)
        plan.descriptor_s = time.perf_counter() - start
        dataset.set_pairs(plan.pairs)
        log.info(
            "predict candidates: retrieval (%s): %d photo descriptor(s) in %.1f s, %d nearest per photo + spanning "
            "tree -> %d of %d pairs to score",
            reason,
            n,
            plan.descriptor_s,
            per_photo,
            len(plan.pairs),
            num_pairs(n),
        )
    else:
        plan.pairs = list(dataset.pairs)
        log.info("predict candidates: all %d pairs of %d photos (%s)", len(plan.pairs), n, reason)
    return plan


__all__ = [
    "AUTO_RETRIEVAL_ABOVE",
    "CANDIDATE_SETTINGS",
    "DescriptorSource",
    "FolderPlan",
    "check_candidate_settings",
    "plan_folder",
    "resolve_candidates",
    "retrieval_similarity",
]
