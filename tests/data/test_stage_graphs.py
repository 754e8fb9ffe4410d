"""Which graphs each stage sees: fit trains on train and validates on val, validate runs val, test
runs test. Val and test are made DIFFERENT here (in most set-ups test defaults to val, where a swap
of the two would go unnoticed), and the graphs are recorded where the model receives them."""

from __future__ import annotations

import json

import lightning as L
import torch

from covis_lightning.data import CoVisionDataModule


class Recorder(L.LightningModule):
    """Records the graph names each step receives, by stage."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.seen: dict[str, set[str]] = {"train": set(), "val": set(), "test": set()}

    def _record(self, stage: str, batch) -> torch.Tensor:
        self.seen[stage] |= set(batch.graph_name)
        return (self.w * batch.images.mean()).sum()

    def training_step(self, batch, _):
        return self._record("train", batch)

    def validation_step(self, batch, _):
        self._record("val", batch)

    def test_step(self, batch, _):
        self._record("test", batch)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.0)


def _split(synthetic_root, path):
    """Base scenes 0-2 -> train, 3-4 -> val, 5 -> test (every version and floor of a scene together)."""
    sets: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for name in sorted(synthetic_root.labels):
        if not name.startswith("Synth"):
            continue
        scene = int(name[len("Synth") : len("Synth") + 3])
        sets["train" if scene <= 2 else "val" if scene <= 4 else "test"].append(name)
    rows = {k: [{"scene_version": n.split("/")[0], "split_id": n.split("/")[1]} for n in v] for k, v in sets.items()}
    path.write_text(json.dumps({"info": {"dataset_type": "gibson"}, **rows}))
    assert all(sets.values()) and not set(sets["val"]) & set(sets["test"])
    return {k: set(v) for k, v in sets.items()}


def test_each_stage_sees_its_own_graphs(synthetic_root, tmp_path):
    expected = _split(synthetic_root, tmp_path / "split.json")
    dm = CoVisionDataModule(
        train_roots=[str(synthetic_root.gibson_root)],
        split_file=str(tmp_path / "split.json"),
        mode="multiview",
        image_size=28,
        batch_size=2,
        cache_dir=str(tmp_path / "cache"),
    )
    dm.setup("fit")
    assert {k: {g.name for g in dm.graphs[k]} for k in expected} == expected
    model = Recorder()
    trainer = L.Trainer(
        max_epochs=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        default_root_dir=str(tmp_path),
    )
    trainer.fit(model, datamodule=dm)
    assert model.seen["train"] == expected["train"] and model.seen["val"] == expected["val"]
    model.seen = {"train": set(), "val": set(), "test": set()}
    trainer.validate(model, datamodule=dm, verbose=False)
    assert model.seen["val"] == expected["val"] and not model.seen["test"]
    trainer.test(model, datamodule=dm, verbose=False)
    assert model.seen["test"] == expected["test"]
