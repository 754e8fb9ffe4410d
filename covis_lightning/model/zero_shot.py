"""Parameter-free zero-shot scorer (paper Sec. 3.1): pooled cosine per layer, averaged."""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

from covis_lightning.backbone.pooling import pool_tokens

ZeroShotPooling = Literal["mean", "mean_max"]

__all__ = ["ZeroShotPooling", "pair_cosine", "pool_tokens", "zero_shot_probability"]


def pair_cosine(embeddings: torch.Tensor, pairs: torch.Tensor) -> torch.Tensor:
    """embeddings [B, S, D], pairs [P, 3] (b, i, j) -> cosine similarity [P] in [-1, 1]."""
    b, i, j = pairs.unbind(-1)
    return F.cosine_similarity(embeddings[b, i].float(), embeddings[b, j].float(), dim=-1, eps=1e-8)


def zero_shot_probability(layer_cosines: torch.Tensor) -> torch.Tensor:
    """layer_cosines [L, P] -> p = (mean_l c_l + 1) / 2, in [0, 1]."""
    return ((layer_cosines.mean(0) + 1.0) / 2.0).clamp(0.0, 1.0)
