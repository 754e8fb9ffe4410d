"""Split files (the real Co-VisiON JSON schema), the benchmark test list, split generation.

Schema::

    {"info": {"dataset_type", "emb_mode", "seed", "source", "split_mode", "train_ratio"},
     "train": [{"scene_version": "Adrian-1", "split_id": "0"}, ...],
     "val":   [...]}            # optionally "test" too

An entry names one graph, ``"{scene_version}/{split_id}"`` (split_id = floor). Splits are
disjoint by BASE scene: every version (Synth000-1, Synth000-2) and every floor of a scene lands
in one set; `load_split` and the DataModule check it (``allow_scene_overlap`` to opt out).
"""

from __future__ import annotations

import difflib
import json
import logging
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..errors import DataFormatError
from ..io import atomic_write_json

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


SPLIT_KEYS = ("info", *SPLIT_NAMES)


def _did_you_mean(key: str, known: Sequence[str]) -> str:
    """' (did you mean 'test'?)' for a near miss such as 'Test' or 'tset', else ''."""
    lowered = {k.lower(): k for k in known}
    close = [lowered[key.lower()]] if key.lower() in lowered else difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def scene_overlap(sets: Mapping[str, Sequence[str]], base_of: Callable[[str], str]) -> list[str]:
    """Why the sets are not disjoint by base scene: one text per pair of sets sharing scenes.

    ``sets`` maps a set name to graph names 'Scene-1/0'; ``base_of`` maps a graph name to its
    base scene (Synth000-1/0 and Synth000-2/1 are both 'Synth000').
    """
    bases = {name: {base_of(g): g for g in graphs} for name, graphs in sets.items()}
    problems = []
    names = list(sets)
    for a_pos, a in enumerate(names):
        for b in names[a_pos + 1 :]:
            shared = sorted(set(bases[a]) & set(bases[b]))
            if shared:
                examples = ", ".join(f"{s} ({bases[a][s]} in {a}, {bases[b][s]} in {b})" for s in shared[:3])
                problems.append(f"{len(shared)} base scene(s) in both {a} and {b}: {examples}")
    return problems


def load_split(path: str | os.PathLike, allow_scene_overlap: bool = False) -> SplitFile:
    """Read and validate a split JSON; errors name the file and the offending entry.

    Strict: keys other than info/train/val/test, a graph listed twice, a graph in two sets, and
    a base scene in two sets (any version or floor of it: Synth000-1/0 in train and Synth000-2/1
    in val) are errors. ``allow_scene_overlap`` turns the base-scene check into a warning (for
    deliberate floor- or version-level splits); a graph in two sets stays an error.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as handle:
            raw = json.load(handle)
    except FileNotFoundError:
        raise DataFormatError(f"split file not found: {path}") from None
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"split file {path} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"split file {path} is not valid JSON: {exc}") from None
    if not isinstance(raw, dict) or "train" not in raw:
        raise DataFormatError(f"split file {path} has no 'train' list (expected keys info/train/val)")
    unknown = [k for k in raw if k not in SPLIT_KEYS]
    if unknown:
        raise DataFormatError(
            f"split file {path}: unknown key {unknown[0]!r}{_did_you_mean(str(unknown[0]), SPLIT_KEYS)}; "
            f"a split file has only {', '.join(SPLIT_KEYS)}"
        )
    info = raw.get("info") or {}
    if not isinstance(info, dict):
        raise DataFormatError(f"split file {path}: 'info' must be an object, got {type(info).__name__}")
    split = SplitFile(path=path, info=dict(info))
    for name in SPLIT_NAMES:
        if name not in raw:
            continue
        entries = raw[name]
        if not isinstance(entries, list):
            raise DataFormatError(f"split file {path}: '{name}' must be a list, got {type(entries).__name__}")
        names: list[str] = []
        seen: dict[str, int] = {}
        for k, entry in enumerate(entries):
            if not isinstance(entry, Mapping) or "scene_version" not in entry or "split_id" not in entry:
                raise DataFormatError(f"split file {path}: {name}[{k}] = {entry!r} lacks scene_version/split_id")
            graph = graph_name(str(entry["scene_version"]), str(entry["split_id"]))
            if graph in seen:
                raise DataFormatError(
                    f"split file {path}: {name} lists graph {graph} twice ({name}[{seen[graph]}] and {name}[{k}])"
                )
            seen[graph] = k
            names.append(graph)
        split.sets[name] = names
    for a_pos, a in enumerate(SPLIT_NAMES):
        for b in SPLIT_NAMES[a_pos + 1 :]:
            both = sorted(set(split.sets.get(a, [])) & set(split.sets.get(b, [])))
            if both:
                raise DataFormatError(f"split file {path}: {len(both)} graph(s) are in {a} and in {b}, e.g. {both[:3]}")
    dataset_type = str(split.info.get("dataset_type", "gibson"))
    check_disjoint(
        split.sets,
        lambda g: base_scene_of(g.split("/")[0], dataset_type),
        f"split file {path}",
        allow_scene_overlap,
    )
    return split


def check_disjoint(
    sets: Mapping[str, Sequence[str]], base_of: Callable[[str], str], source: str, allow_scene_overlap: bool
) -> None:
    """Stop (or, with ``allow_scene_overlap``, warn) when sets share a base scene."""
    problems = scene_overlap(sets, base_of)
    if not problems:
        return
    text = f"{source} is not disjoint by base scene: " + "; ".join(problems)
    if allow_scene_overlap:
        logger.warning("%s (allowed by allow_scene_overlap=True)", text)
        return
    raise DataFormatError(
        text + "; put every version and floor of a scene on one side, or pass allow_scene_overlap=True"
    )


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
