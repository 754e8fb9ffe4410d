"""The Batch contract: collate makes it, every field is required and checked, it moves to a device
the way Lightning moves batches."""

from __future__ import annotations

import dataclasses

import lightning as L
import pytest
import torch
from lightning.pytorch.utilities import move_data_to_device

from covis_lightning.data import collate_graphs
from covis_lightning.data.batch import TENSORS, Batch


def _sample(n: int, graph_id: int, size: int = 8) -> dict:
    pairs = torch.tensor([(i, j) for i in range(n) for j in range(i + 1, n)], dtype=torch.int64)
    p = len(pairs)
    return {
        "images": torch.rand(n, 3, size, size),
        "pairs": pairs,
        "label": (torch.arange(p) % 2).float(),
        "strength": torch.linspace(0, 1, p),
        "overlap": torch.full((p,), 0.25),
        "graph_id": graph_id,
        "view_index": torch.arange(n),
        "graph_name": f"g{graph_id}",
        "view_names": [f"v{k}.png" for k in range(n)],
        "view_paths": [f"/data/g{graph_id}/v{k}.png" for k in range(n)],
    }


def test_collate_makes_a_batch_with_every_field():
    batch = collate_graphs([_sample(2, 7), _sample(3, 9)])
    assert isinstance(batch, Batch)
    assert (batch.batch_size, batch.num_views, batch.num_pairs) == (2, 3, 1 + 3)
    assert batch.pairs.tolist() == [[0, 0, 1], [1, 0, 1], [1, 0, 2], [1, 1, 2]]
    assert batch.graph.tolist() == [7, 9, 9, 9]
    assert batch.view_valid.tolist() == [[True, True, False], [True, True, True]]
    assert batch.view_index.tolist() == [[0, 1, -1], [0, 1, 2]]
    assert batch.graph_name == ["g7", "g9"] and batch.view_names[0] == ["v0.png", "v1.png"]
    assert batch.view_paths[1][2] == "/data/g9/v2.png"
    assert torch.equal(batch.strength[1:], torch.linspace(0, 1, 3))


def test_every_field_is_required():
    batch = collate_graphs([_sample(2, 0)])
    values = {f.name: getattr(batch, f.name) for f in dataclasses.fields(Batch)}
    for name in values:
        with pytest.raises(TypeError, match=name):
            Batch(**{k: v for k, v in values.items() if k != name})


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("images", torch.rand(2, 3, 8, 8), r"images must be \[B, S, 3, H, W\]"),
        ("pairs", torch.zeros(1, 2, dtype=torch.int64), r"pairs must be \[P, 3\]"),
        ("pairs", torch.zeros(1, 3, dtype=torch.int32), "pairs must be torch.int64"),
        ("label", torch.zeros(2), r"label must be \[P\] = \[1\]"),
        # every per-pair / per-view field is checked, not only the first of its group
        ("strength", torch.zeros(2), r"strength must be \[P\] = \[1\]"),
        ("overlap", torch.zeros(2), r"overlap must be \[P\] = \[1\]"),
        ("graph", torch.zeros(2, dtype=torch.int64), r"graph must be \[P\] = \[1\]"),
        ("view_index", torch.zeros(1, 3, dtype=torch.int64), r"view_index must be \[B, S\] = \[1, 2\]"),
        ("overlap", torch.zeros(1, dtype=torch.float64), "overlap must be torch.float32"),
        ("view_valid", torch.ones(1, 3, dtype=torch.bool), r"view_valid must be \[B, S\] = \[1, 2\]"),
        ("view_index", [0, 1], "view_index must be a tensor"),
        ("graph_name", [], "graph_name must hold B = 1 entries"),
        ("view_paths", [[], []], "view_paths must hold B = 1 entries"),
    ],
)
def test_a_malformed_field_is_one_error_naming_it(field, value, message):
    batch = collate_graphs([_sample(2, 0)])
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(batch, **{field: value})


def test_to_moves_every_tensor_and_keeps_the_names():
    batch = collate_graphs([_sample(2, 0), _sample(3, 1)])
    moved = batch.to("meta")
    assert all(getattr(moved, name).device.type == "meta" for name in TENSORS)
    assert all(getattr(batch, name).device.type == "cpu" for name in TENSORS)  # the original is untouched
    assert moved.graph_name == batch.graph_name and moved.view_names == batch.view_names


def test_lightning_moves_a_batch_to_the_module_device():
    batch = collate_graphs([_sample(3, 0)])
    for moved in (
        move_data_to_device(batch, torch.device("meta")),
        L.LightningModule().transfer_batch_to_device(batch, torch.device("meta"), 0),
    ):
        assert isinstance(moved, Batch)
        assert all(getattr(moved, name).device.type == "meta" for name in TENSORS)


def test_pin_memory_reaches_every_tensor(monkeypatch):
    """DataLoader(pin_memory=True) calls Batch.pin_memory; each tensor is pinned (CPU-only torch
    cannot pin, so the tensor method is replaced by a marker here)."""
    from torch.utils.data._utils.pin_memory import pin_memory

    pinned = []
    monkeypatch.setattr(torch.Tensor, "pin_memory", lambda self, *a, **k: pinned.append(self) or self.clone())
    batch = collate_graphs([_sample(2, 0)])
    out = pin_memory(batch)
    assert isinstance(out, Batch) and len(pinned) == len(TENSORS)


def test_from_tensors_fills_an_unlabelled_batch():
    images = torch.rand(2, 2, 3, 8, 8)
    batch = Batch.from_tensors(images, torch.tensor([[0, 0, 1], [1, 0, 1]]))
    assert torch.isnan(batch.label).all() and torch.isnan(batch.strength).all() and torch.isnan(batch.overlap).all()
    assert batch.graph.tolist() == [0, 1] and batch.view_valid.all() and batch.view_index.tolist() == [[0, 1]] * 2
    assert batch.graph_name == ["0", "1"] and batch.view_paths == [[], []]
    labelled = Batch.from_tensors(images, torch.tensor([[0, 0, 1]]), label=torch.tensor([1.0]))
    assert labelled.label.tolist() == [1.0] and labelled.strength.tolist() == [1.0]
