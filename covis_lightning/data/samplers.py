"""Samplers of the data loaders: seeded train order, a train loader that resumes mid-epoch, and an
un-padded split of evaluation data over DDP ranks."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import torch
from torch.utils.data import DataLoader, Sampler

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


log = logging.getLogger(__name__)


class SkipFirst:
    """A sampler that drops its first ``skip`` items once, then behaves like ``inner``.

    ``len`` stays the inner length so the loop's batch count (and progress bookkeeping) is unchanged;
    the shortened iteration simply ends the resumed epoch where the original one ended.
    """

    def __init__(self, inner, skip: int) -> None:
        self.inner, self.skip = inner, int(skip)

    def __len__(self) -> int:
        return len(self.inner)

    def __iter__(self):
        skip, self.skip = self.skip, 0
        iterator = iter(self.inner)
        for _ in range(skip):
            next(iterator, None)
        yield from iterator

    def __getattr__(self, name: str):  # set_epoch etc. reach the wrapped sampler
        if name == "inner":  # not set yet (e.g. while unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)


class _DeferredIterator:
    """The DataLoader iterator, created at the first ``next()`` rather than at ``iter()``."""

    def __init__(self, start: Callable[[], Any]) -> None:
        self._start = start
        self._iterator: Iterator[Any] | None = None

    def __iter__(self) -> _DeferredIterator:
        return self

    def __next__(self) -> Any:
        if self._iterator is None:
            self._iterator = iter(self._start())
        return next(self._iterator)


class ResumableLoader(DataLoader):
    """The train DataLoader, resumable in the middle of an epoch with any ``num_workers``.

    Two things make that exact. (1) Lightning saves ``state_dict()`` in every checkpoint and, on
    resume, calls ``load_state_dict`` right after building the loader, before any iteration: the
    skip of the batches the saved run had trained in this epoch is in place before any index is
    drawn. (2) Lightning calls ``iter()`` on the train loader while setting up, BEFORE it calls
    ``set_epoch`` and the callbacks' on_train_start; with workers, creating the iterator already
    fetches the first indices, from the sampler as it is then (epoch 0, nothing skipped), so a
    resumed run trained the wrong batches. Here ``iter()`` returns an iterator that creates the
    real one (and starts the workers) at its first ``next()``. Being resumable also makes
    Lightning's "dataloader is not resumable" warning go away, correctly.

    ``position`` returns (batches of the current epoch whose step finished, batches per epoch);
    the DataModule reads it from the trainer's loop. The skip is in indices (the batch sampler's
    sampler, per rank under DDP), so skipped images are never loaded. Pass ``generator`` (a
    seeded torch.Generator) so that creating an iterator draws its worker seeds from it, not from
    the global RNG that dropout uses: the uninterrupted and the resumed run create their iterators
    at different moments.
    """

    def __init__(self, *args: Any, position: Callable[[], tuple[int, int]] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.position = position
        self.resumed_at: int | None = None  # batches skipped by the last load_state_dict

    def __iter__(self) -> Any:
        return _DeferredIterator(lambda: DataLoader.__iter__(self))

    def state_dict(self) -> dict[str, int]:
        done, per_epoch = self.position() if self.position is not None else (0, 0)
        return {"batches_done": int(done), "batches_per_epoch": int(per_epoch)}

    def load_state_dict(self, state: dict[str, int]) -> None:
        done, per_epoch = int(state.get("batches_done", 0)), int(state.get("batches_per_epoch", 0))
        self.resumed_at = 0
        if not 0 < done < per_epoch:  # saved at an epoch boundary: the next epoch starts at batch 0
            return
        batch_sampler: Any = self.batch_sampler  # a BatchSampler (its sampler is replaceable) or a custom one
        if batch_sampler is None or not getattr(batch_sampler, "batch_size", None):
            log.warning("mid-epoch resume: the train loader has no batch sampler; its epoch restarts at batch 0")
            return
        batch_sampler.sampler = SkipFirst(batch_sampler.sampler, done * batch_sampler.batch_size)
        self.resumed_at = done
        log.info("mid-epoch resume: skipping the %d batch(es) already trained in this epoch", done)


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


def predict_sampler(dataset, trainer: Trainer | None):
    """The sampler of the predict loader: None on one process; under DDP Lightning's padded
    ``DistributedSampler`` (in order, not shuffled).

    Predict pads on purpose, unlike validate / test: every rank gets ceil(n / ranks) samples, so
    every rank runs the same number of batches (at least one, even for fewer pairs than ranks)
    and ``PredictScoreWriter`` can gather each finished batch on rank 0, which journals it and
    keeps it. The padding repeats the first samples; the writer keys rows by (graph, i, j) and
    keeps the first copy, so a repeated pair is written once.
    """
    if trainer is None or getattr(trainer, "world_size", 1) <= 1:
        return None
    from torch.utils.data import DistributedSampler

    return DistributedSampler(
        dataset, num_replicas=trainer.world_size, rank=trainer.global_rank, shuffle=False, drop_last=False
    )


__all__ = ["ResumableLoader", "SeededSampler", "SkipFirst", "eval_sampler", "predict_sampler"]
