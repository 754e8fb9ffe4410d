"""Split files (the real Co-VisiON JSON schema), the benchmark test list, split generation.

Schema::

    {"info": {"dataset_type", "emb_mode", "seed", "source", "split_mode", "train_ratio"},
     "train": [{"scene_version": "Adrian-1", "split_id": "0"}, ...],
     "val":   [...]}            # optionally "test" too

An entry names one graph, ``"{scene_version}/{split_id}"`` (split_id = floor). Splits are
scene-disjoint by BASE scene: every version of a Gibson scene lands on one side.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..io import atomic_write_json
from .errors import DataFormatError

logger = logging.getLogger(__name__)

# The Co-VisiON benchmark's own Gibson test list (20 base scenes x versions 1-5).
BENCHMARK_GIBSON_TEST_SCENES: tuple[str, ...] = (
    "Sumas",
    "Roxboro",
    "Eudora",
    "Arkansaw",
    "Convoy",
    "Ribera",
    "Sanctuary",
    "Silas",
    "Bowlus",
    "Cooperstown",
    "Delton",
    "Rancocas",
    "Mesic",
    "Eagerville",
    "Goffs",
    "Bolton",
    "Mosinee",
    "Avonia",
    "Anaheim",
    "Azusa",
)
DEFAULT_TRAIN_RATIO = {"gibson": 0.8, "hm3d": 0.9}
SPLIT_NAMES = ("train", "val", "test")
_VERSION_SUFFIX = re.compile(r"^(.+)-(\d+)$")


def base_scene_of(scene_version: str, dataset_type: str = "gibson") -> str:
    """'Adrian-3' -> 'Adrian' for Gibson; HM3D ids have no version suffix and are their own base."""
    if dataset_type == "hm3d":
        return scene_version
    match = _VERSION_SUFFIX.match(scene_version)
    return match.group(1) if match else scene_version


def graph_name(scene_version: str, split_id: str | int) -> str:
    return f"{scene_version}/{split_id}"


@dataclass
class SplitFile:
    """A parsed split file: ``sets["train"]`` etc. are lists of graph names 'Adrian-1/0'."""

    path: str
    info: dict
    sets: dict[str, list[str]] = field(default_factory=dict)


def load_split(path: str | os.PathLike) -> SplitFile:
    """Read and validate a split JSON; errors name the file and the offending entry."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as handle:
            raw = json.load(handle)
    except FileNotFoundError:
        raise DataFormatError(f"split file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"split file {path} is not valid JSON: {exc}") from None
    if not isinstance(raw, dict) or "train" not in raw:
        raise DataFormatError(f"split file {path} has no 'train' list (expected keys info/train/val)")
    split = SplitFile(path=path, info=dict(raw.get("info") or {}))
    for name in SPLIT_NAMES:
        if name not in raw:
            continue
        entries = raw[name]
        if not isinstance(entries, list):
            raise DataFormatError(f"split file {path}: '{name}' must be a list, got {type(entries).__name__}")
        names = []
        for k, entry in enumerate(entries):
            if not isinstance(entry, Mapping) or "scene_version" not in entry or "split_id" not in entry:
                raise DataFormatError(f"split file {path}: {name}[{k}] = {entry!r} lacks scene_version/split_id")
            names.append(graph_name(str(entry["scene_version"]), str(entry["split_id"])))
        split.sets[name] = names
    overlap = set(split.sets.get("train", [])) & (set(split.sets.get("val", [])) | set(split.sets.get("test", [])))
    if overlap:
        raise DataFormatError(
            f"split file {path}: {len(overlap)} graph(s) are in train and in val/test, e.g. {sorted(overlap)[:3]}"
        )
    return split


def make_split(
    entries: Iterable[Mapping],
    train_ratio: float,
    seed: int,
    dataset_type: str,
    source: str = "covis_lightning.data.splits",
) -> dict:
    """Scene-disjoint split of graph entries by base scene, in the real schema.

    entries: dicts with scene_version, split_id and optionally base_scene. The base scenes
    are sorted, permuted with ``numpy.random.default_rng(seed)``, and the first
    ``round(train_ratio * n)`` go to train (at least one scene on each side when n >= 2).
    """
    if not 0.0 < train_ratio < 1.0:
        raise ValueError(f"train_ratio must be in (0, 1), got {train_ratio}")
    by_base: dict[str, list[dict]] = {}
    for entry in entries:
        sv = str(entry["scene_version"])
        base = str(entry.get("base_scene") or base_scene_of(sv, dataset_type))
        by_base.setdefault(base, []).append({"scene_version": sv, "split_id": str(entry["split_id"])})
    bases = sorted(by_base)
    order = [bases[k] for k in np.random.default_rng(seed).permutation(len(bases))]
    n_train = int(round(train_ratio * len(bases)))
    if len(bases) >= 2:
        n_train = min(max(n_train, 1), len(bases) - 1)
    key = lambda e: (e["scene_version"], e["split_id"])  # noqa: E731
    train = sorted((e for b in order[:n_train] for e in by_base[b]), key=key)
    val = sorted((e for b in order[n_train:] for e in by_base[b]), key=key)
    return {
        "info": {
            "dataset_type": dataset_type,
            "emb_mode": "none",
            "seed": seed,
            "source": source,
            "split_mode": "scene_disjoint",
            "train_ratio": train_ratio,
        },
        "train": train,
        "val": val,
    }


def write_split(path: str | os.PathLike, split: dict) -> None:
    atomic_write_json(path, split)


def names_of(split: dict, name: str) -> list[str]:
    """Graph names of one set of a split dict made by `make_split`."""
    return [graph_name(e["scene_version"], e["split_id"]) for e in split.get(name, [])]


def resolve(
    names: Sequence[str],
    available: Mapping[str, object],
    source: str,
    missing: Literal["error", "warn"] = "error",
) -> list[str]:
    """Keep the graph names that the dataset has; absent ones stop (or warn, by policy).

    source names the split file (or list) in the message.
    """
    present = [n for n in names if n in available]
    absent = [n for n in names if n not in available]
    if absent:
        msg = (
            f"{source} names {len(absent)} graph(s) that the dataset does not have, e.g. "
            f"{absent[:5]} ({len(present)} of {len(names)} found)"
        )
        if missing == "error":
            raise DataFormatError(msg + "; check the roots, or pass split_missing='warn' to skip them")
        logger.warning("%s; skipping them", msg)
    return present


def benchmark_test_names(
    available: Mapping[str, object],
    base_of: Mapping[str, str],
    missing: Literal["error", "warn"] = "error",
) -> list[str]:
    """Graphs of the official Gibson test scenes; a test scene with no graph stops (or warns)."""
    wanted = set(BENCHMARK_GIBSON_TEST_SCENES)
    names = sorted(n for n in available if base_of[n] in wanted)
    found = {base_of[n] for n in names}
    absent = sorted(wanted - found)
    if absent:
        msg = (
            f"benchmark Gibson test list: {len(absent)} of 20 test scenes have no graph in the dataset, "
            f"e.g. {absent[:5]}"
        )
        if missing == "error" or not names:
            raise DataFormatError(msg + ("" if names else " (none found: is this a Gibson root?)"))
        logger.warning(msg)
    return names
