"""`CoVisionDataModule`: Co-VisiON (or synthetic) graphs -> train/val/test/predict loaders.

Which graphs go where:

- protocol "research" (default): train/val from ``split_file`` (the real JSON schema), or,
  without one, a seeded scene-disjoint split of the train roots (``train_ratio``, default
  0.8 Gibson / 0.9 HM3D). test = the split's "test" list if it has one, else val.
- protocol "benchmark": test = the official Gibson test list (20 base scenes, all
  versions); train/val = the other graphs (split_file minus the test scenes, or a seeded
  split of them).
- cross-domain: ``val_roots`` given -> val = every graph of those roots and train = the
  split file's train set (or every graph of the train roots); ``test_roots`` given -> test
  = every graph of those roots (benchmark: their official test scenes), or with
  ``test_subset="val"`` only the val side of the test roots' own split: ``test_split_file``
  when given, else the seeded scene-disjoint split at the dataset's default ratio (HM3D 0.9,
  Gibson 0.8) -- the same graphs an in-domain run on those roots validates on. The paper's
  cross-domain rows train and select on the source split and `test` on the target's val.
- predict: ``predict_folder`` (plain images, unlabelled: all pairs, or one graph of all
  views in multiview mode; every photo is decoded in ``setup``, before any inference, and one
  error lists each unreadable one: ``reader.check_images_decode``); otherwise the test set.

Batch size counts pairs in pairwise mode and graphs in multiview mode.
"""

from __future__ import annotations

import glob
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, cast

import lightning as L
import torch
from lightning.fabric.utilities.data import AttributeDict
from torch.utils.data import DataLoader

from ..errors import DataFormatError
from . import splits as sp
from .datasets import (
    REGRESSION_TARGETS,
    Augment,
    FolderDataset,
    ImageLoader,
    MultiviewDataset,
    PairwiseDataset,
    RegressionTarget,
    collate_graphs,
)
from .overlap import OverlapReduce, PoseConvention
from .reader import (
    GraphRecord,
    OverlapSettings,
    check_images_decode,
    folder_graph_name,
    list_images,
    load_index,
)
from .samplers import ResumableLoader, SeededSampler, eval_sampler, predict_sampler

logger = logging.getLogger(__name__)


def synthetic_kind(root: str) -> str:
    """'hm3d' for roots that look like hvgg / hm3d / part* globs, else 'gibson'."""
    parts = Path(root).parts
    lowered = [p.lower() for p in parts]
    if any(p in ("hvgg",) or "hm3d" in p or p.startswith("part") for p in lowered):
        return "hm3d"
    return "gibson"


def _static_prefix(root: str) -> Path:
    """The folder part of a root before its first glob component."""
    out = []
    for part in Path(root).parts:
        if glob.has_magic(part):
            break
        out.append(part)
    return Path(*out)


def _check_options(options: Mapping[str, Any]) -> None:
    """Settings that cannot work fail at construction, naming the option (not deep in a loader)."""
    mode, protocol, test_subset = options["mode"], options["protocol"], options["test_subset"]
    if mode not in ("pairwise", "multiview"):
        raise ValueError(f"mode must be 'pairwise' or 'multiview', got {mode!r}")
    if protocol not in ("research", "benchmark"):
        raise ValueError(f"protocol must be 'research' or 'benchmark', got {protocol!r}")
    if test_subset not in ("all", "val"):
        raise ValueError(f"test_subset must be 'all' or 'val', got {test_subset!r}")
    if test_subset == "val" and not options["test_roots"]:
        raise ValueError("data.test_subset='val' selects the val split of data.test_roots: set test_roots")
    if test_subset == "val" and protocol == "benchmark":
        raise ValueError("data.test_subset='val' is a research-protocol option; benchmark tests its official scenes")
    if options["test_split_file"] and test_subset != "val":
        raise ValueError("data.test_split_file is read only with data.test_subset='val'")
    if not options["train_roots"] and not options["predict_folder"]:
        raise ValueError("CoVisionDataModule needs train_roots (or predict_folder for predict only)")
    minimum = {
        "batch_size": 1,
        "eval_batch_size": 1,
        "num_workers": 0,
        "image_size": 1,
        "patch_size": 1,
        "overlap_stride": 1,
        "max_pairs_per_graph": 1,
        "synthetic_size": 1,
    }
    for name, low in minimum.items():
        value = options[name]
        if value is None and name in ("eval_batch_size", "max_pairs_per_graph"):
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"data.{name} must be an integer >= {low}, got {value!r}")
    if options["image_size"] % options["patch_size"]:
        size, patch = options["image_size"], options["patch_size"]
        lower = max(size // patch, 1) * patch
        raise ValueError(
            f"data.image_size={size} is not a multiple of the patch size {patch} (try {lower} or {lower + patch})"
        )
    ratio = options["train_ratio"]
    if ratio is not None and not 0.0 < ratio < 1.0:
        raise ValueError(f"data.train_ratio must be in (0, 1), got {ratio!r}")
    if options["color_jitter"] < 0:
        raise ValueError(f"data.color_jitter must be >= 0, got {options['color_jitter']!r}")
    target = options["regression_target"]
    if target not in REGRESSION_TARGETS:
        raise ValueError(f"data.regression_target must be one of {REGRESSION_TARGETS}, got {target!r}")


def _expanded_path(key: str) -> property:
    """The data module's path setting ``key`` (its hparams value) with "~" expanded, read-only."""

    def read(self: L.LightningDataModule) -> str | None:
        path = self.hparams[key]
        return os.path.expanduser(path) if path else path

    return property(read)


class CoVisionDataModule(L.LightningDataModule):
    """Co-VisiON data as :class:`~covis_lightning.data.batch.Batch` loaders (see module docstring)."""

    def __init__(
        self,
        mode: Literal["pairwise", "multiview"] = "pairwise",
        train_roots: list[str] | None = None,
        val_roots: list[str] | None = None,
        test_roots: list[str] | None = None,
        split_file: str | None = None,
        test_split_file: str | None = None,
        test_subset: Literal["all", "val"] = "all",
        protocol: Literal["research", "benchmark"] = "research",
        train_ratio: float | None = None,
        split_missing: Literal["error", "warn"] = "error",
        allow_scene_overlap: bool = False,
        image_size: int = 518,
        preprocess_mode: Literal["square", "crop", "pad"] = "square",
        patch_size: int = 14,
        batch_size: int = 32,
        eval_batch_size: int | None = None,
        num_workers: int = 0,
        persistent_workers: bool = False,
        pin_memory: bool = False,
        max_pairs_per_graph: int | None = None,
        swap_pairs: bool = False,
        hflip: bool = False,
        color_jitter: float = 0.0,
        seed: int = 2026,
        cache_dir: str | None = None,
        predict_folder: str | None = None,
        synthetic_if_missing: bool = False,
        synthetic_size: int = 64,
        synthetic_options: dict[str, Any] | None = None,
        skip_bad_graphs: bool = False,
        compute_overlap: bool = True,
        overlap_stride: int = 2,
        overlap_reduce: OverlapReduce = "mean",
        pose_convention: PoseConvention = PoseConvention(),
        regression_target: RegressionTarget = "paper",
    ):
        super().__init__()
        # The arguments are the settings: self.hparams (also saved into checkpoints) is their one copy.
        self.save_hyperparameters(logger=False)
        _check_options(self.hparams)
        if self.hparams.synthetic_options:
            self._synthetic_config()  # a misspelt option fails now, not after indexing
        # The eval batch size in use: data.eval_batch_size, else batch_size; PredictProgress may pick
        # one for a CPU when data.eval_batch_size is unset.
        self.eval_batch_size: int = eval_batch_size or batch_size
        self.augment = Augment(swap_pairs=swap_pairs, hflip=hflip, color_jitter=color_jitter)
        self.loader = ImageLoader(size=image_size, mode=preprocess_mode, patch_size=patch_size)
        self.overlap_settings = OverlapSettings(
            compute=compute_overlap, stride=overlap_stride, convention=pose_convention
        )
        self.graphs: dict[str, list[GraphRecord]] = {}
        self.datasets: dict[str, PairwiseDataset | MultiviewDataset | FolderDataset] = {}

    # ------------------------------------------------------------------ settings
    @property
    def hparams(self) -> AttributeDict:
        """The settings (``save_hyperparameters`` stores an AttributeDict: ``hparams.batch_size``)."""
        return cast(AttributeDict, super().hparams)

    @property
    def batch_size(self) -> int:
        """The train batch size (pairs in pairwise mode, graphs in multiview mode)."""
        return self.hparams.batch_size

    @property
    def _train_roots(self) -> list[str]:
        return self.hparams.train_roots or []

    @property
    def _synthetic_options(self) -> dict[str, Any]:
        return dict(self.hparams.synthetic_options or {})

    # The path settings with "~" expanded: a YAML config is not expanded by any shell, so a split
    # file, cache or photo folder under the home folder is found (roots: reader.expand_roots).
    split_file = _expanded_path("split_file")
    test_split_file = _expanded_path("test_split_file")
    cache_dir = _expanded_path("cache_dir")
    predict_folder = _expanded_path("predict_folder")

    # ------------------------------------------------------------------ preparation
    def prepare_data(self) -> None:
        if self.hparams.synthetic_if_missing:
            self._make_missing_synthetic_roots()

    def _make_missing_synthetic_roots(self) -> None:
        for root in [*self._train_roots, *(self.hparams.val_roots or []), *(self.hparams.test_roots or [])]:
            text = os.path.expanduser(root)
            if glob.glob(text) if glob.has_magic(text) else os.path.isdir(text):
                continue
            from .synthetic import generate_gibson_root, generate_hm3d_root

            kind = synthetic_kind(text)
            target = _static_prefix(text)
            logger.info("dataset root %s is missing: generating a synthetic %s root at %s", root, kind, target)
            config = self._synthetic_config()
            make = generate_hm3d_root if kind == "hm3d" else generate_gibson_root
            entries = make(target, config, {}, {})
            split_file = self.split_file
            if split_file and not os.path.exists(split_file) and root in self._train_roots:
                ratio = self.hparams.train_ratio or sp.DEFAULT_TRAIN_RATIO[kind]
                sp.write_split(
                    split_file,
                    sp.make_split(entries, ratio, self.hparams.seed, kind, source="covis_lightning.data.synthetic"),
                )

    def _synthetic_config(self):
        """SyntheticConfig for generated roots: seed and synthetic_size, then synthetic_options.

        ``synthetic_options`` are SyntheticConfig fields (e.g. gibson_scenes, max_views); a
        field it names wins over synthetic_size / seed.
        """
        from dataclasses import fields

        from .synthetic import SyntheticConfig

        known = {f.name for f in fields(SyntheticConfig)}
        unknown = sorted(set(self._synthetic_options) - known)
        if unknown:
            raise ValueError(f"data.synthetic_options: unknown field(s) {unknown}; SyntheticConfig has {sorted(known)}")
        base = {"seed": self.hparams.seed, "width": self.hparams.synthetic_size, "height": self.hparams.synthetic_size}
        return SyntheticConfig(**{**base, **self._synthetic_options})

    def _index(self, roots: list[str]) -> dict[str, GraphRecord]:
        return load_index(roots, self.cache_dir, self.overlap_settings, self.hparams.skip_bad_graphs)

    # ------------------------------------------------------------------ splits
    def _generated_split(
        self, pool: dict[str, GraphRecord], train_ratio: float | None = None
    ) -> tuple[list[str], list[str]]:
        types = [g.dataset for g in pool.values()]
        dataset_type = max(set(types), key=types.count)
        ratio = train_ratio or sp.DEFAULT_TRAIN_RATIO[dataset_type]
        entries = [
            {"scene_version": g.scene_version, "split_id": g.floor, "base_scene": g.base_scene} for g in pool.values()
        ]
        split = sp.make_split(entries, ratio, self.hparams.seed, dataset_type)
        return sp.names_of(split, "train"), sp.names_of(split, "val")

    def resolve_splits(self) -> dict[str, list[GraphRecord]]:
        """Graph lists for train / val / test under the configured protocol (see module doc)."""
        if not self._train_roots:
            return {}
        train_index = self._index(self._train_roots)
        val_index = self._index(self.hparams.val_roots) if self.hparams.val_roots else None
        test_index = self._index(self.hparams.test_roots) if self.hparams.test_roots else None
        split_file = self.split_file
        split = sp.load_split(split_file, self.hparams.allow_scene_overlap) if split_file else None
        source = f"split file {split_file}"
        out: dict[str, list[str]] = {}

        if self.hparams.protocol == "benchmark":
            bases = {n: g.base_scene for n, g in (test_index or train_index).items()}
            test_names = sp.benchmark_test_names(test_index or train_index, bases, self.hparams.split_missing)
            test_bases = set(sp.BENCHMARK_GIBSON_TEST_SCENES)
            pool = {n: g for n, g in train_index.items() if g.base_scene not in test_bases}
            if split is not None:
                train = sp.resolve(split.sets["train"], train_index, source, self.hparams.split_missing)
                val = sp.resolve(split.sets.get("val", []), train_index, source, self.hparams.split_missing)
                dropped = [n for n in train + val if n not in pool]
                if dropped:
                    logger.warning(
                        "%s: dropping %d graph(s) of benchmark test scenes from train/val", source, len(dropped)
                    )
                train, val = [n for n in train if n in pool], [n for n in val if n in pool]
            else:
                train, val = self._generated_split(pool, self.hparams.train_ratio) if pool else ([], [])
            out = {"train": train, "val": val, "test": test_names}
        else:
            if split is not None:
                train = sp.resolve(split.sets["train"], train_index, source, self.hparams.split_missing)
                val = (
                    sp.resolve(split.sets.get("val", []), train_index, source, self.hparams.split_missing)
                    if val_index is None
                    else []
                )
                test = (
                    sp.resolve(split.sets["test"], train_index, source, self.hparams.split_missing)
                    if "test" in split.sets
                    else val
                )
            elif val_index is not None:
                train, val, test = list(train_index), [], []
            else:
                train, val = self._generated_split(train_index, self.hparams.train_ratio)
                test = val
            out = {"train": train, "val": val, "test": test}

        indexes = {"train": train_index, "val": train_index, "test": train_index}
        if val_index is not None:
            out["val"], indexes["val"] = list(val_index), val_index
            if test_index is None and self.hparams.protocol == "research":
                out["test"], indexes["test"] = list(val_index), val_index
        if test_index is not None:
            indexes["test"] = test_index
            if self.hparams.protocol == "research":
                out["test"] = self._target_val(test_index) if self.hparams.test_subset == "val" else list(test_index)
        graphs = {k: [indexes[k][n] for n in names] for k, names in out.items()}
        self._check_disjoint(graphs)
        return graphs

    def _check_disjoint(self, graphs: dict[str, list[GraphRecord]]) -> None:
        """train shares no base scene with val or test, wherever they came from (split file,
        generated split, val_roots / test_roots); val and test may be one and the same set."""
        base = {g.name: g.base_scene for gs in graphs.values() for g in gs}
        for other in ("val", "test"):
            sets = {name: [g.name for g in graphs.get(name, [])] for name in ("train", other)}
            source = f"data (split_file {self.split_file}, train_roots {self._train_roots})"
            sp.check_disjoint(sets, base.__getitem__, source, self.hparams.allow_scene_overlap)

    def _target_val(self, index: dict[str, GraphRecord]) -> list[str]:
        """The val side of the test roots' own split (test_subset='val'): the target's val split."""
        test_split_file = self.test_split_file
        if test_split_file:
            split = sp.load_split(test_split_file)
            source = f"test split file {test_split_file}"
            return sp.resolve(split.sets.get("val", []), index, source, self.hparams.split_missing)
        # the dataset's own default ratio (not data.train_ratio, which belongs to the train roots)
        return self._generated_split(index)[1]

    # ------------------------------------------------------------------ datasets
    def _dataset(self, graphs: list[GraphRecord], train: bool):
        augment = self.augment if train else Augment()
        hp = self.hparams
        if hp.mode == "pairwise":
            return PairwiseDataset(graphs, self.loader, augment, hp.overlap_reduce, hp.regression_target)
        cap = hp.max_pairs_per_graph if train else None
        return MultiviewDataset(graphs, self.loader, augment, hp.overlap_reduce, cap, hp.regression_target)

    def setup(self, stage: str | None = None) -> None:
        if self.hparams.synthetic_if_missing:
            self._make_missing_synthetic_roots()  # no-op when prepare_data already ran
        folder = self.predict_folder
        if stage == "predict" and folder:
            names = list_images(folder)
            check_images_decode(folder, names)  # every photo, before any inference
            files = [Path(folder) / name for name in names]
            name = folder_graph_name(folder)  # "." is named after the real folder
            self.datasets["predict"] = FolderDataset(files, self.loader, self.hparams.mode, name=name)
            return
        if not self.graphs:
            self.graphs = self.resolve_splits()
        for name in ("train", "val", "test"):
            if name in self.graphs:
                self.datasets[name] = self._dataset(self.graphs[name], train=(name == "train"))
        if stage == "predict":
            self.datasets["predict"] = self.datasets["test"]
        needed = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("predict",)}.get(
            stage or "fit", ()
        )
        for name in needed:
            if len(self.datasets.get(name, ())) == 0:
                raise DataFormatError(
                    f"the {name} set is empty "
                    f"(roots {self._train_roots}, split {self.split_file}, protocol {self.hparams.protocol})"
                )

    # ------------------------------------------------------------------ loaders
    def _loader(self, dataset, batch_size: int, shuffle: bool, sampler: Any = None) -> DataLoader:
        common: dict[str, Any] = dict(
            batch_size=batch_size,
            shuffle=False,
            collate_fn=collate_graphs,
            num_workers=self.hparams.num_workers,
            persistent_workers=self.hparams.persistent_workers and self.hparams.num_workers > 0,
            pin_memory=self.hparams.pin_memory,
        )
        if sampler is not None:
            return DataLoader(dataset, sampler=sampler, **common)
        if not shuffle:
            # eval under DDP: each sample on exactly one rank (no padding duplicates; data/samplers.py)
            return DataLoader(dataset, sampler=eval_sampler(dataset, self.trainer), **common)
        # train: resumable mid-epoch (ResumableLoader); worker seeds from a generator of its own
        return ResumableLoader(
            dataset,
            sampler=SeededSampler(len(dataset), self.hparams.seed, shuffle=True),
            generator=torch.Generator().manual_seed(self.hparams.seed),
            position=self._train_position,
            **common,
        )

    def _train_position(self) -> tuple[int, int]:
        """(batches of this epoch whose step finished, batches per epoch) for a checkpoint saved now."""
        trainer = self.trainer
        if trainer is None:
            return 0, 0
        progress: Any = trainer.fit_loop.epoch_loop.batch_progress.current  # a _ProcessedTracker in fit
        done = progress.processed
        per_epoch = trainer.num_training_batches
        return int(done), int(per_epoch) if per_epoch != float("inf") else 0

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.datasets["train"], self.hparams.batch_size, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.datasets["val"], self.eval_batch_size, shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.datasets["test"], self.eval_batch_size, shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        dataset = self.datasets["predict"]
        # The model's predict planning (CoVisModel.plan_predict: candidate pairs, multiview windows,
        # the journal) restricts the dataset first. It runs here, not in setup: Lightning restores
        # --ckpt_path between the two, and the plan's head passes need the checkpoint's weights.
        plan = getattr(self.trainer.lightning_module, "plan_predict", None) if self.trainer is not None else None
        if callable(plan):
            plan(dataset)
        return self.predict_loader()

    def predict_loader(self) -> DataLoader:
        """The predict loader over the predict dataset as it is now (no planning). Under DDP padded,
        so every rank runs as many batches (the writer gathers each one; data/samplers.py)."""
        dataset = self.datasets["predict"]
        sampler = predict_sampler(dataset, self.trainer)
        return self._loader(dataset, self.eval_batch_size, shuffle=False, sampler=sampler)
