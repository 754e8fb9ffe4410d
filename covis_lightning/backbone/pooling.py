"""Global per-view descriptors from backbone tokens: the zero-shot scorer and SfM retrieval share this."""

from __future__ import annotations

import torch


def pool_tokens(tokens: torch.Tensor, pooling: str = "mean") -> torch.Tensor:
    """tokens [B, S, P_tok, C] -> per-view embedding [B, S, C] ("mean") or [B, S, 2C] ("mean_max").

    Pools over the TOKEN axis (dim -2), never over channels.
    """
    if pooling == "mean":
        return tokens.mean(dim=-2)
    if pooling == "mean_max":
        return torch.cat([tokens.mean(dim=-2), tokens.amax(dim=-2)], dim=-1)
    raise ValueError(f"zero_shot_pooling must be 'mean' or 'mean_max', got {pooling!r}")
