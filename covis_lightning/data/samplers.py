"""Samplers of the data loaders: seeded train order, and an un-padded split of evaluation data over DDP ranks."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch.utils.data import Sampler

if TYPE_CHECKING:
    from lightning.pytorch import Trainer


class SeededSampler(Sampler):
    """Yields (index, sample_seed): a permutation (or identity) and per-sample seeds.

    Both depend only on (seed, epoch); Lightning calls `set_epoch` each epoch (and restores
    the epoch on resume), so order and augmentation are reproducible with any worker count.
    """

    def __init__(self, length: int, seed: int = 2026, shuffle: bool = True):
        self.length, self.seed, self.shuffle = length, seed, shuffle
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.length

    def __iter__(self):
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        order = torch.randperm(self.length, generator=gen) if self.shuffle else torch.arange(self.length)
        seeds = torch.randint(0, 2**62, (self.length,), generator=gen)
        for k in order.tolist():
            yield (k, int(seeds[k]))


def eval_sampler(dataset, trainer: Trainer | None):
    """The sampler of a validation / test loader: None on one process; under DDP a split that
    gives every sample to exactly ONE rank.

    Lightning's default ``DistributedSampler`` pads the last round by repeating samples so every
    rank gets the same count; a repeated pair would be counted twice in graph IoU / AUC (and land
    twice in predictions.npz). Ranks may therefore run one batch fewer; evaluation only syncs at
    epoch end (torchmetrics states, all_gather of rows), so uneven counts are safe.
    """
    if trainer is None or getattr(trainer, "world_size", 1) <= 1:
        return None
    from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler

    return UnrepeatedDistributedSampler(
        dataset, num_replicas=trainer.world_size, rank=trainer.global_rank, shuffle=False
    )


__all__ = ["SeededSampler", "eval_sampler"]
