"""The samplers on their own (data/samplers.py): the seeded train order, the skip of a mid-epoch
resume, the resumable train loader's state, and the un-padded DDP split of evaluation data. The
end-to-end resume (a fit stopped and resumed equals an uninterrupted one) is
tests/reliability/test_resume_workers.py; these are the fast unit tests of the same parts."""

from __future__ import annotations

import logging
import pickle
from types import SimpleNamespace

import pytest
import torch
from torch.utils.data import DataLoader, Sampler

from covis_lightning.data.samplers import ResumableLoader, SeededSampler, SkipFirst, eval_sampler, predict_sampler


def _order(sampler) -> list[int]:
    return [index for index, _ in sampler]


# --------------------------------------------------------------------------- SeededSampler
def test_seeded_order_and_sample_seeds_are_those_of_seed_and_epoch():
    """The order and each sample's seed come from one generator seeded seed * 1_000_003 + epoch (a
    resumed run, or a run with other workers, draws the same): restated here literally."""
    sampler = SeededSampler(10, seed=7)
    sampler.set_epoch(3)
    gen = torch.Generator().manual_seed(7 * 1_000_003 + 3)
    order = torch.randperm(10, generator=gen).tolist()
    seeds = torch.randint(0, 2**62, (10,), generator=gen)
    assert list(sampler) == [(k, int(seeds[k])) for k in order]
    assert len(sampler) == 10
    assert sorted(order) == list(range(10)) and order != list(range(10))


def test_seeded_order_is_reproducible_and_changes_with_the_epoch_and_the_seed():
    first, again, other_seed = SeededSampler(12, seed=1), SeededSampler(12, seed=1), SeededSampler(12, seed=2)
    assert list(first) == list(again)
    assert _order(first) != _order(other_seed)
    epoch0 = list(first)
    first.set_epoch(1)
    assert first.epoch == 1 and _order(first) != [k for k, _ in epoch0]
    first.set_epoch(0)
    assert list(first) == epoch0
    assert SeededSampler(4).seed == 2026 and SeededSampler(4).shuffle is True  # the defaults


def test_unshuffled_order_is_the_identity_with_seeds_of_the_same_generator():
    sampler = SeededSampler(6, seed=5, shuffle=False)
    gen = torch.Generator().manual_seed(5 * 1_000_003)
    seeds = torch.randint(0, 2**62, (6,), generator=gen)
    assert list(sampler) == [(k, int(seeds[k])) for k in range(6)]
    assert all(isinstance(k, int) and isinstance(s, int) for k, s in sampler)


# --------------------------------------------------------------------------- SkipFirst
def test_skip_first_drops_its_first_items_once_then_is_the_inner_sampler():
    inner = SeededSampler(8, seed=3)
    full = list(inner)
    skipping = SkipFirst(inner, skip=3)
    assert len(skipping) == 8  # the epoch's batch count is unchanged
    assert list(skipping) == full[3:]
    assert list(skipping) == full  # the next epoch is whole again
    skipping.set_epoch(2)  # reaches the wrapped sampler
    assert inner.epoch == 2 and skipping.epoch == 2
    assert list(SkipFirst([1, 2], skip=5)) == []  # more to skip than there is: an empty epoch, no error


def test_skip_first_survives_pickling_as_dataloader_workers_receive_it():
    skipping = pickle.loads(pickle.dumps(SkipFirst(SeededSampler(5, seed=1), skip=2)))
    assert list(skipping) == list(SeededSampler(5, seed=1))[2:]
    with pytest.raises(AttributeError, match="^inner$"):
        _ = SkipFirst.__new__(SkipFirst).inner  # not set yet: an AttributeError, not endless recursion


# --------------------------------------------------------------------------- ResumableLoader
class _Recording(Sampler):
    """0..n-1, recording when an iteration starts."""

    def __init__(self, n: int):
        self.n, self.started = n, 0

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        self.started += 1
        yield from range(self.n)


def _batches(loader) -> list[list[int]]:
    return [batch.tolist() for batch in loader]


def test_iter_creates_the_real_iterator_at_the_first_next():
    """With a worker, creating the DataLoader iterator already draws the first indices; Lightning
    calls iter() before the resume's skip and set_epoch are in place, so that must wait for next()."""
    sampler = _Recording(6)
    loader = ResumableLoader(list(range(6)), batch_size=2, sampler=sampler, num_workers=1)
    iterator = iter(loader)
    assert iter(iterator) is iterator and sampler.started == 0
    assert next(iterator).tolist() == [0, 1] and sampler.started == 1
    assert [b.tolist() for b in iterator] == [[2, 3], [4, 5]]


def test_state_dict_is_the_position_as_ints_or_zeros_without_one():
    loader = ResumableLoader(list(range(6)), batch_size=2, position=lambda: (torch.tensor(2), 3.0))
    state = loader.state_dict()
    assert state == {"batches_done": 2, "batches_per_epoch": 3}
    assert all(type(v) is int for v in state.values())
    assert ResumableLoader(list(range(6)), batch_size=2).state_dict() == {"batches_done": 0, "batches_per_epoch": 0}
    assert ResumableLoader(list(range(6)), batch_size=2).resumed_at is None  # no load_state_dict yet


def test_a_mid_epoch_state_skips_the_batches_already_trained_once():
    loader = ResumableLoader(list(range(10)), batch_size=2, sampler=_Recording(10))
    loader.load_state_dict({"batches_done": 2, "batches_per_epoch": 5})
    assert loader.resumed_at == 2
    assert _batches(loader) == [[4, 5], [6, 7], [8, 9]]
    assert _batches(loader) == [[0, 1], [2, 3], [4, 5], [6, 7], [8, 9]]  # the next epoch is whole


@pytest.mark.parametrize(
    "state",
    [
        {"batches_done": 5, "batches_per_epoch": 5},
        {"batches_done": 0, "batches_per_epoch": 5},
        {"batches_per_epoch": 5},  # no batches_done: none done
        {},
    ],
)
def test_a_state_at_an_epoch_boundary_skips_nothing(state, caplog):
    # batch_size=None: a loader with no batch sampler, which would be warned about if a skip were tried
    unbatched = ResumableLoader(list(range(4)), batch_size=None)
    with caplog.at_level(logging.WARNING, logger="covis_lightning.data.samplers"):
        unbatched.load_state_dict(state)
    assert unbatched.resumed_at == 0 and not caplog.records
    loader = ResumableLoader(list(range(10)), batch_size=2, sampler=_Recording(10))
    loader.load_state_dict(state)
    assert loader.resumed_at == 0 and len(_batches(loader)) == 5


def test_a_mid_epoch_state_without_a_batch_sampler_restarts_the_epoch_with_a_warning(caplog):
    loader = ResumableLoader(list(range(4)), batch_size=None)
    with caplog.at_level(logging.WARNING, logger="covis_lightning.data.samplers"):
        loader.load_state_dict({"batches_done": 1, "batches_per_epoch": 4})
    assert loader.resumed_at == 0
    assert [r.getMessage() for r in caplog.records] == [
        "mid-epoch resume: the train loader has no batch sampler; its epoch restarts at batch 0"
    ]
    assert [int(x) for x in loader] == [0, 1, 2, 3]


def test_a_mid_epoch_state_with_a_custom_batch_sampler_restarts_the_epoch_with_a_warning(caplog):
    """A batch sampler without batch_size (here a list of index batches) cannot be skipped into."""
    loader = ResumableLoader(list(range(4)), batch_sampler=[[0, 1], [2, 3]])
    with caplog.at_level(logging.WARNING, logger="covis_lightning.data.samplers"):
        loader.load_state_dict({"batches_done": 1, "batches_per_epoch": 2})
    assert loader.resumed_at == 0 and len(caplog.records) == 1
    assert _batches(loader) == [[0, 1], [2, 3]]


# --------------------------------------------------------------------------- eval_sampler
def test_eval_sampler_is_none_on_one_process():
    dataset = list(range(5))
    assert eval_sampler(dataset, None) is None
    assert eval_sampler(dataset, SimpleNamespace(world_size=1, global_rank=0)) is None
    assert eval_sampler(dataset, SimpleNamespace(global_rank=0)) is None  # no world_size: one process


def test_eval_sampler_gives_every_sample_to_exactly_one_rank_without_padding():
    dataset = list(range(5))
    shards = [list(eval_sampler(dataset, SimpleNamespace(world_size=2, global_rank=r))) for r in (0, 1)]
    assert shards == [[0, 2, 4], [1, 3]]  # in order, no sample repeated to even the ranks out
    assert eval_sampler(dataset, SimpleNamespace(world_size=2, global_rank=0)).shuffle is False
    loader = DataLoader(
        dataset, batch_size=2, sampler=eval_sampler(dataset, SimpleNamespace(world_size=2, global_rank=1))
    )
    assert [b.tolist() for b in loader] == [[1, 3]]


# --------------------------------------------------------------------------- predict_sampler
def test_predict_sampler_is_none_on_one_process():
    dataset = list(range(5))
    assert predict_sampler(dataset, None) is None
    assert predict_sampler(dataset, SimpleNamespace(world_size=1, global_rank=0)) is None
    assert predict_sampler(dataset, SimpleNamespace(global_rank=0)) is None


def test_predict_sampler_pads_so_every_rank_runs_the_same_batches_in_order():
    """Unlike evaluation, predict pads (the writer gathers every batch on rank 0 and keeps a repeated
    pair once): 5 samples over 2 ranks is 3 each, the first sample repeated; 1 over 2 still gives both one."""
    shards = [list(predict_sampler(list(range(5)), SimpleNamespace(world_size=2, global_rank=r))) for r in (0, 1)]
    assert shards == [[0, 2, 4], [1, 3, 0]]
    sampler = predict_sampler(list(range(5)), SimpleNamespace(world_size=2, global_rank=0))
    assert sampler.shuffle is False and sampler.drop_last is False
    assert [list(predict_sampler([7], SimpleNamespace(world_size=2, global_rank=r))) for r in (0, 1)] == [[0], [0]]
