"""Patch-stage reuse: the ONE way to run the per-view patch stage once per view.

The patch stage (conv or DINOv2) sees each image alone, so its output depends only on the
view. When many sequences share views (all pairs of a scene), :class:`PatchTokenCache`
runs :meth:`Aggregator.embed_patches` once per view key and stacks the cached tokens for
each sequence; ``Aggregator.iter_layers(None, ..., patch_tokens=...)`` then runs the
frame/global blocks. ``Aggregator.iter_pair_layers`` (tests, benchmarks) and
``CoVisModel.predict_step`` both go through this class.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import torch


class PatchTokenCache:
    """Per-view patch tokens [h, w, C] keyed by a hashable view key (e.g. (graph, view)).

    ``tokens(images [B, S, 3, H, W], keys [B][S])`` returns [B, S, h, w, C]: one patch-stage
    call for all views whose key is new, cached tensors for the rest. A key of None marks a
    padding view: it gets zeros and is never computed (no pair refers to it). The cache
    never evicts; ``clear()`` it between folders / epochs.
    """

    def __init__(self, backbone) -> None:
        self.backbone = backbone
        self._tokens: dict[Hashable, torch.Tensor] = {}

    def __len__(self) -> int:
        return len(self._tokens)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._tokens

    def clear(self) -> None:
        self._tokens = {}

    def tokens(self, images: torch.Tensor, keys: Sequence[Sequence[Hashable | None]]) -> torch.Tensor:
        if images.dim() != 5:
            raise ValueError(f"images must be [B, S, 3, H, W], got {tuple(images.shape)}")
        b, s = images.shape[:2]
        if len(keys) != b or any(len(row) != s for row in keys):
            raise ValueError(f"keys must be {b} rows of {s} view keys, got {[len(row) for row in keys]}")
        todo: dict[Hashable, tuple[int, int]] = {}
        for bi, row in enumerate(keys):
            for si, key in enumerate(row):
                if key is not None and key not in self._tokens and key not in todo:
                    todo[key] = (bi, si)
        if todo:  # one patch-stage call for every view not seen before
            fresh = self.backbone.embed_patches(torch.stack([images[bi, si] for bi, si in todo.values()])[None])[0]
            self._tokens.update(zip(todo, fresh))
        known = [self._tokens[key] for row in keys for key in row if key is not None]
        if not known:
            raise ValueError("every view of the batch is padding (key None): nothing to embed")
        zeros = torch.zeros_like(known[0])
        return torch.stack([torch.stack([zeros if key is None else self._tokens[key] for key in row]) for row in keys])


__all__ = ["PatchTokenCache"]
