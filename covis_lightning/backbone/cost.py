"""Matmul FLOPs of the aggregator: the one cost model (benchmarks, predict's time estimate).

Counts the GEMMs (qkv, proj, MLP, patch conv) and the two attention products; element-wise
work is left out (it is what makes a forward run below the matmul rate).
"""

from __future__ import annotations

from .dinov2 import DinoV2


def block_linear_flops(tokens: int, dim: int, mlp_ratio: float = 4.0) -> float:
    """The GEMMs of one block (qkv, proj, MLP) on ``tokens`` tokens."""
    return 2 * tokens * dim * dim * (4 + 2 * mlp_ratio)


def attention_flops(tokens: int, seq: int, dim: int) -> float:
    """The two attention products (QK^T and AV) of ``tokens`` tokens in sequences of length ``seq``."""
    return 4 * tokens * seq * dim


def block_flops(tokens: int, seq: int, dim: int, mlp_ratio: float = 4.0) -> float:
    """One pre-norm block on ``tokens`` tokens split into sequences of length ``seq``."""
    return block_linear_flops(tokens, dim, mlp_ratio) + attention_flops(tokens, seq, dim)


def patch_stage_flops(model, frames: int, height: int, width: int) -> float:
    """The per-view patch stage (conv, plus the DINOv2 blocks) of ``frames`` views."""
    c, p = model.embed_dim, model.patch_size
    n_patch = (height // p) * (width // p)
    total = 2.0 * frames * n_patch * c * 3 * p * p
    if isinstance(model.patch_embed, DinoV2):
        seq = 1 + model.num_register_tokens + n_patch
        total += len(model.patch_embed.blocks) * block_flops(frames * seq, seq, c)
    return total


def aggregator_flops(model, frames: int, height: int, width: int, deepest: int, patch_stage: bool = True) -> float:
    """Matmul FLOPs of one forward of ``frames`` frames (B = 1) up to layer ``deepest``."""
    c, p = model.embed_dim, model.patch_size
    n_patch = (height // p) * (width // p)
    total = patch_stage_flops(model, frames, height, width) if patch_stage else 0.0
    seq = model.num_special_tokens + n_patch
    per_layer = block_flops(frames * seq, seq, c) + block_flops(frames * seq, frames * seq, c)
    return total + deepest * per_layer


def aggregator_attention_flops(model, frames: int, height: int, width: int, deepest: int) -> float:
    """The attention part of :func:`aggregator_flops` (DINOv2, frame and global blocks)."""
    c, p = model.embed_dim, model.patch_size
    n_patch = (height // p) * (width // p)
    total = 0.0
    if isinstance(model.patch_embed, DinoV2):
        seq = 1 + model.num_register_tokens + n_patch
        total += len(model.patch_embed.blocks) * attention_flops(frames * seq, seq, c)
    seq = model.num_special_tokens + n_patch
    return total + deepest * (attention_flops(frames * seq, seq, c) + attention_flops(frames * seq, frames * seq, c))


__all__ = [
    "aggregator_attention_flops",
    "aggregator_flops",
    "attention_flops",
    "block_flops",
    "block_linear_flops",
    "patch_stage_flops",
]
