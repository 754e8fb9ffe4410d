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


def view_descriptors(
    backbone,
    layer: int,
    images: torch.Tensor | None = None,
    patch_tokens: torch.Tensor | None = None,
    pooling: str = "mean",
) -> torch.Tensor:
    """Global retrieval descriptors [B, S, 2C] (fp32): the patch tokens of 1-based ``layer``
    (camera / register tokens dropped), pooled as the zero-shot scorer pools them (``pool_tokens``;
    "mean" [B, S, 2C], "mean_max" [B, S, 4C]).

    Give each image alone (S = 1) for a descriptor that does not depend on the other images:
    SfM's retrieval baseline (``sfm.retrieval``) and predict's candidate stage both do.
    ``patch_tokens`` (``backbone.embed_patches``) skips the patch stage, as in ``iter_layers``.
    """
    tokens = None
    for got, layer_tokens in backbone.iter_layers(images, [layer], drop_special_tokens=True, patch_tokens=patch_tokens):
        if got == layer:
            tokens = layer_tokens
    if tokens is None:
        raise RuntimeError(f"backbone yielded no tokens for layer {layer}")
    return pool_tokens(tokens.float(), pooling)
