"""Predict's planning stage, run by ``CoVisModel.plan_predict`` when the predict loader is built.

``CoVisionDataModule.predict_dataloader`` calls it, after Lightning restored ``--ckpt_path`` (which
happens after ``setup``): the candidate expansion scores pairs with the checkpoint's heads and the
journal is keyed on the checkpoint file.

For a ``data.predict_folder`` it decides what the head scores and restricts the folder dataset to it:

- pairwise: the candidate pairs (model/predict_candidates.py; with retrieval, the shortlist grown
  by its own scores, model/predict_expansion.py, which scores them here), less the pairs an
  unfinished predict of the same folder and model already scored (its journal, model/predict_journal.py);
- multiview: the windows of at most ``model.predict_window`` photos (model/predict_windows.py).

A Co-VisiON test set (not a ``FolderDataset``) has no planning stage. The planner reads only what
``PredictModel`` and ``PredictSettings`` hand it, never the LightningModule itself.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import lightning as L

from covis_lightning.data.datasets import FolderDataset
from covis_lightning.errors import ConfigError
from covis_lightning.identity import ARCHITECTURE_FIELDS
from covis_lightning.io import file_sha256
from covis_lightning.model.predict_candidates import DescriptorSource, FolderPlan, plan_folder
from covis_lightning.model.predict_expansion import expand_candidates
from covis_lightning.model.predict_journal import PredictJournal, journal_dir
from covis_lightning.model.predict_windows import plan_windows
from covis_lightning.model.predict_writer import output_root
from covis_lightning.run_folder import is_fast_dev_run

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PredictSettings:
    """The ``model.predict_*`` keys the planning stage reads (their meaning: ``CoVisModel``'s docstring)."""

    candidates: str = "auto"
    per_photo: int = 10
    expand: int = 4
    window: int | None = None
    predict_dir: str | None = None

    @classmethod
    def from_hparams(cls, hp: Mapping[str, Any]) -> PredictSettings:
        """The settings as a model's hyper-parameters hold them (an older checkpoint may lack a key)."""
        return cls(
            candidates=hp.get("predict_candidates", "auto"),
            per_photo=int(hp.get("predict_candidates_per_photo", 10)),
            expand=int(hp.get("predict_candidates_expand", 0)),  # a checkpoint from before the expansion: none
            window=hp.get("predict_window"),
            predict_dir=hp.get("predict_dir"),
        )


@dataclass(frozen=True)
class PredictModel:
    """What the planning stage reads of the model: the descriptor pass's inputs, what the
    journal's scores depend on besides the checkpoint file (the backbone weights' fingerprint
    and the ``identity.ARCHITECTURE_FIELDS`` hyper-parameters), and the head passes of the
    candidate expansion (``score_rows``: given the dataset and pairs, this rank's batches' rows)."""

    descriptors: DescriptorSource
    weights_fingerprint: str | None
    architecture: dict[str, Any]
    score_rows: Callable[[FolderDataset, list[tuple[int, int]]], Iterator[dict]] | None = None

    @classmethod
    def of(
        cls,
        descriptors: DescriptorSource,
        weights_fingerprint: str | None,
        hp: Mapping[str, Any],
        score_rows: Callable[[FolderDataset, list[tuple[int, int]]], Iterator[dict]] | None = None,
    ) -> PredictModel:
        return cls(descriptors, weights_fingerprint, {name: hp.get(name) for name in ARCHITECTURE_FIELDS}, score_rows)


@dataclass
class PredictPlan:
    """The planning stage's outcome: the folder's candidate plan (by graph name; empty for a
    multiview folder or a test set), its open journal (rank 0 of a pairwise folder that writes),
    and whether a multiview folder runs in more than one window."""

    folders: dict[str, FolderPlan] = field(default_factory=dict)
    journal: PredictJournal | None = None
    windowed: bool = False


def plan_predict(trainer: L.Trainer, dataset: object, settings: PredictSettings, model: PredictModel) -> PredictPlan:
    """Plan predict of ``dataset`` (the datamodule's predict dataset) and restrict it to what is scored."""
    if not isinstance(dataset, FolderDataset):
        return PredictPlan()
    if dataset.mode != "pairwise":
        if settings.candidates == "retrieval":
            raise ConfigError(
                "model.predict_candidates=retrieval needs data.mode=pairwise (a multiview folder is scored "
                "in windows: model.predict_window)"
            )
        plan_windows(dataset, settings.window)
        return PredictPlan(windowed=len(dataset.windows) > 1)
    if settings.window is not None:
        raise ConfigError(
            f"model.predict_window={settings.window} needs a multiview checkpoint and data.mode=multiview "
            "(pairwise predict scores pairs: model.predict_candidates)"
        )
    return _plan_pairs(trainer, dataset, settings, model)


def _plan_pairs(
    trainer: L.Trainer, dataset: FolderDataset, settings: PredictSettings, model: PredictModel
) -> PredictPlan:
    strategy = trainer.strategy
    plan = plan_folder(model.descriptors, dataset, settings.candidates, settings.per_photo, strategy.root_device)
    # Under DDP every rank ran the descriptor pass (filling its own patch cache); rank 0's
    # shortlist is the one, so every rank's dataset holds the same pairs (a no-op on one device).
    plan.pairs = strategy.broadcast(plan.pairs, src=0)
    expanding = plan.candidates == "retrieval" and settings.expand > 0 and model.score_rows is not None
    journal = _open_journal(trainer, plan, dataset, settings, model, any_pair=expanding)  # rank 0 only
    if expanding:
        plan.expand = settings.expand
        assert model.score_rows is not None
        expand_candidates(plan, settings.expand, partial(model.score_rows, dataset), strategy, journal)
        if journal is not None:
            journal.keep_only(plan.graph, plan.pairs)
    todo = plan.pairs
    if journal is not None:
        done = journal.done(plan.graph)
        todo = [pair for pair in plan.pairs if pair not in done]
        if journal.resumed:
            log.info(
                "predict journal %s: reusing %d scored pair(s) of an unfinished predict; %d left to score",
                journal.folder,
                len(journal.resumed),
                len(plan.pairs) - len(journal.resumed),
            )
    todo = strategy.broadcast(todo, src=0)
    # Every pair journaled (killed while writing): one replayed pair keeps the loop, and so the writer, running.
    dataset.set_pairs(todo or plan.pairs[:1], replay_only=not todo)
    return PredictPlan(folders={plan.graph: plan}, journal=journal)


def _open_journal(
    trainer: L.Trainer,
    plan: FolderPlan,
    dataset: FolderDataset,
    settings: PredictSettings,
    model: PredictModel,
    any_pair: bool = False,
) -> PredictJournal | None:
    """The folder's predict journal (model/predict_journal.py), keyed on everything its scores
    depend on; None where predict writes nothing and on every rank but 0 (under DDP the writer
    gathers each batch on rank 0, which journals it)."""
    if not trainer.is_global_zero or (is_fast_dev_run(trainer) and not settings.predict_dir):
        return None
    checkpoint = trainer.ckpt_path
    model_key = {
        "checkpoint_sha256": file_sha256(checkpoint) if checkpoint and Path(checkpoint).is_file() else None,
        "backbone_weights": model.weights_fingerprint,
        **model.architecture,
        "backbone_precision": model.descriptors.backbone.precision,
        "images": {"size": dataset.loader.size, "mode": dataset.loader.mode, "patch": dataset.loader.patch_size},
        "candidates": plan.candidates,
        "candidates_per_photo": plan.per_photo if plan.candidates == "retrieval" else None,
        "candidates_expand": settings.expand if plan.candidates == "retrieval" else None,
    }
    photos = {name: file_sha256(path) for name, path in zip(plan.names, plan.files)}
    folder = journal_dir(output_root(settings.predict_dir, trainer))
    return PredictJournal.open(folder, model_key, photos, plan.graph, plan.names, None if any_pair else plan.pairs)


__all__ = ["PredictModel", "PredictPlan", "PredictSettings", "plan_predict"]
