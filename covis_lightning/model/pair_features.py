"""Symmetric pair features from two view embeddings (paper eq. 2 and the aggregator ablation)."""

from __future__ import annotations

from typing import Literal

import torch

PairFeatureKind = Literal["full", "simple", "product", "absolute"]

# How many copies of D each feature set concatenates.
_WIDTH = {"simple": 2, "product": 3, "absolute": 3, "full": 4}


def pair_feature_dim(kind: str, embed_dim: int) -> int:
    """Width F of the pair feature for view embeddings of width ``embed_dim``."""
    if kind not in _WIDTH:
        raise ValueError(f"pair_features must be one of {sorted(_WIDTH)}, got {kind!r}")
    return _WIDTH[kind] * embed_dim


def pair_features(e_i: torch.Tensor, e_j: torch.Tensor, kind: str = "full") -> torch.Tensor:
    """e_i, e_j [..., D] -> f [..., F].

    full: [e_i, e_j, |e_i - e_j|, e_i * e_j]; simple: [e_i, e_j];
    product: [e_i, e_j, e_i * e_j]; absolute: [e_i, e_j, |e_i - e_j|].
    """
    parts = [e_i, e_j]
    if kind in ("full", "absolute"):
        parts.append((e_i - e_j).abs())
    if kind in ("full", "product"):
        parts.append(e_i * e_j)
    if kind not in _WIDTH:
        raise ValueError(f"pair_features must be one of {sorted(_WIDTH)}, got {kind!r}")
    return torch.cat(parts, dim=-1)


def gather_pair_features(embeddings: torch.Tensor, pairs: torch.Tensor, kind: str = "full") -> torch.Tensor:
    """embeddings [B, S, D], pairs [P, 3] (b, i, j) -> pair features [P, F]."""
    b, i, j = pairs.unbind(-1)
    return pair_features(embeddings[b, i], embeddings[b, j], kind)
