"""Scenes for the SfM experiment: Co-VisiON graphs or plain photo folders, and their scores.

A *scene* is one image root plus an ordered list of image names relative to it. Which
images, in which order and under which name is decided by :mod:`covis_lightning.data.reader`
alone, so predict and sfm always agree:
- Co-VisiON: every ``.../{scene_dir}/{floor}/saved_obs/`` holding ``GroundTruth.csv``, at
  any depth; views ``best_color_{k}.png`` in numeric order (``reader.list_views``); scene
  name ``reader.graph_identity`` (``Adrian-1/0``; HM3D ``00000-BZGmYkAFNTi/0``, no ``.basis``).
- A plain folder (the user's photos): ``reader.list_images`` (top level, natural
  case-insensitive order, names pairs.txt cannot hold refused); scene name = folder name.

Grouping (``group_scenes``, ``--scene-grouping``): ``graph`` (default) keeps one scene per graph
(about 8 views); ``floor`` makes one scene of ALL views of a floor: the union of the views of its
graphs over the scene's versions (``Adrian-1/0`` ... ``Adrian-5/0`` -> ``Adrian_floor0``), with
byte-identical images counted once. That is the grouping nearest the paper's SfM scenes (Table S3:
12.8 +- 6.9 registered images under exhaustive matching, more than one graph's 8 views can give).
``export_scenes`` writes each grouped scene as a plain photo folder (links to the views, named
``{scene_version}_{floor}_{view}``), so predict scores it as one folder and compare reads it back.

Score matrices from ``python -m covis_lightning predict``: for scene ``name`` the file
``{scores_dir}/{name}/scores.npy`` (N x N, rows in the scene's view order; a DDP predict's
single ``rank{r}/`` subfolder is accepted too). The ``edges.csv`` beside it (columns
``i, j, name_i, name_j, ...``), when present, is checked against the scene's image names so
a matrix in another view order is caught instead of silently mis-assigned. NaN marks a pair
predict did not score (its candidate stage, ``model.predict_candidates: retrieval``): such a
pair is absent, never selected (``pairs.select_scored_pairs``), and the log says how many were
scored; a matrix with no scored pair is skipped with a warning, and inf is an error.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from covis_lightning.data.reader import (
    CSV_NAME,
    IMAGE_EXTENSIONS,
    folder_graph_name,
    graph_identity,
    list_images,
    list_views,
)
from covis_lightning.data.splits import base_scene_of

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Scene:
    name: str  # "Adrian-1/0" or the folder name
    image_root: Path  # what COLMAP gets as image_path
    image_names: tuple[str, ...]  # relative to image_root, forward slashes, view order

    @property
    def n_images(self) -> int:
        return len(self.image_names)

    @property
    def slug(self) -> str:
        """File-system-safe form of the name, for output folders."""
        return re.sub(r"[^A-Za-z0-9._-]+", "_", self.name)


def covision_scene(saved_obs: Path) -> Scene:
    """The graph in a ``saved_obs`` folder, named and ordered as the data reader does."""
    views = list_views(saved_obs)
    if not views:
        raise ValueError(f"{saved_obs} has {CSV_NAME} but no best_color_{{k}}.png views")
    _, _, name = graph_identity(saved_obs.parent.parent.name, saved_obs.parent.name)
    return Scene(name, saved_obs, tuple(views))


def folder_scene(folder: Path, min_images: int = 2) -> Scene:
    """A folder of photos (``reader.list_images``: the same list and order predict scores)."""
    return Scene(folder_graph_name(folder), folder, tuple(list_images(folder, min_images=min_images)))


def discover_scenes(paths: Sequence[str | Path]) -> list[Scene]:
    """Scenes under ``paths``: Co-VisiON roots (any depth) or plain image folders.

    Raises FileNotFoundError for a missing path and ValueError (DataFormatError) for a path
    with no scene.
    """
    scenes: list[Scene] = []
    for raw in paths:
        path = Path(raw)
        if not path.is_dir():
            raise FileNotFoundError(f"scene path {path} is not a directory")
        if path.name == "saved_obs" and (path / CSV_NAME).is_file():
            graphs = [path]
        else:
            graphs = sorted((gt.parent for gt in path.rglob(f"saved_obs/{CSV_NAME}")), key=lambda p: str(p))
        if graphs:
            found = sorted((covision_scene(g) for g in graphs), key=lambda s: _graph_sort_key(s.name))
            scenes.extend(found)
            continue
        if not any(p.suffix.lower() in IMAGE_EXTENSIONS for p in path.iterdir()):
            raise ValueError(
                f"scene path {path} holds neither Co-VisiON graphs "
                f"(saved_obs/{CSV_NAME}) nor images {IMAGE_EXTENSIONS} at its top level"
            )
        scenes.append(folder_scene(path))
    names = [s.name for s in scenes]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"several scenes share the names {dupes}; pass them in separate runs")
    return scenes


SCENE_GROUPINGS = ("graph", "floor")


def floor_scene_name(graph_name: str) -> str:
    """'Adrian-3/0' -> 'Adrian_floor0' (HM3D ids have no version: '00000-BZGmYkAFNTi_floor0')."""
    scene_version, floor = graph_name.split("/", 1)
    return f"{base_scene_of(scene_version)}_floor{floor}"


def _content_key(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()


def group_scenes(scenes: Sequence[Scene], grouping: str = "graph") -> list[Scene]:
    """``scenes`` as ``grouping`` says (module doc): "graph" returns them as they are; "floor" merges
    the Co-VisiON graphs of one base scene and floor into one scene, views in graph then view order,
    an image whose bytes an earlier view already holds left out. Photo folders stay as they are."""
    if grouping not in SCENE_GROUPINGS:
        raise ValueError(f"scene grouping must be one of {SCENE_GROUPINGS}, got {grouping!r}")
    if grouping == "graph":
        return list(scenes)
    groups: dict[str, list[Scene]] = {}
    out: list[Scene] = []
    for scene in scenes:
        if scene.image_root.name != "saved_obs" or "/" not in scene.name:
            out.append(scene)  # a photo folder: nothing to merge
            continue
        groups.setdefault(floor_scene_name(scene.name), []).append(scene)
    for name, members in groups.items():
        # the folder holding every {scene_version}/{floor}/saved_obs of the group (More_vis)
        root = Path(os.path.commonpath([m.image_root.parent.parent.parent for m in members]))
        seen: set[str] = set()
        names: list[str] = []
        for member in sorted(members, key=lambda m: _graph_sort_key(m.name)):
            for view in member.image_names:
                path = member.image_root / view
                key = _content_key(path)
                if key in seen:
                    continue
                seen.add(key)
                names.append(path.relative_to(root).as_posix())
        out.append(Scene(name, root, tuple(names)))
    return sorted(out, key=lambda s: _graph_sort_key(s.name))


def export_scenes(scenes: Sequence[Scene], dest: str | Path) -> list[Path]:
    """Each scene as a photo folder ``dest/{slug}`` of symbolic links to its images, named
    ``{scene_version}_{floor}_{view}`` so they stay unique; returns the folders. An existing folder
    is refreshed (its links replaced), never merged with stale links."""
    folders = []
    for scene in scenes:
        folder = Path(dest) / scene.slug
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.iterdir():
            if old.is_symlink():
                old.unlink()
        for name in scene.image_names:
            parts = [p for p in Path(name).parts if p != "saved_obs"]
            (folder / "_".join(parts)).symlink_to((scene.image_root / name).resolve())
        folders.append(folder)
    return folders


def scene_table(scenes: Sequence[Scene]) -> str:
    """The scenes and their image counts, with mean +- std as the report computes it (the dry run
    prints it)."""
    from covis_lightning.sfm.report import mean_std

    lines = ["| scene | images |", "|---|---|"]
    lines += [f"| {s.name} | {s.n_images} |" for s in scenes]
    mean, std, count = mean_std([s.n_images for s in scenes])
    if count:
        lines.append(f"| {count} scenes, mean +- std | {mean:.1f} +- {std:.1f} |")
    return "\n".join(lines)


def _graph_sort_key(name: str) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def _edge_names(edges_csv: Path) -> dict[int, str]:
    """View index -> image name, from predict's edges.csv."""
    import csv

    names: dict[int, str] = {}
    with edges_csv.open(newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            names[int(row["i"])] = row["name_i"]
            names[int(row["j"])] = row["name_j"]
    return names


def scene_scores_folder(scores_dir: str | Path | None, scene: Scene) -> Path | None:
    """predict's folder for ``scene`` (``{scores_dir}/{name}``, or its single ``rank{r}/``), or None."""
    if not scores_dir:
        return None
    folder = Path(scores_dir) / scene.name
    if (folder / "scores.npy").is_file():
        return folder
    ranks = sorted(folder.glob("rank*/scores.npy"))
    return ranks[0].parent if len(ranks) == 1 else None


def load_scene_scores(scores_dir: str | Path, scene: Scene) -> np.ndarray | None:
    """The predict score matrix [N, N] of ``scene``, or None (with a warning) when absent
    or incomplete. Raises ValueError when the file exists but does not fit the scene.
    """
    folder = scene_scores_folder(scores_dir, scene)
    if folder is None:
        log.warning(
            "no score matrix %s for scene %s; Co-VGGT rows skipped",
            Path(scores_dir) / scene.name / "scores.npy",
            scene.name,
        )
        return None
    path = folder / "scores.npy"
    scores = np.load(path, allow_pickle=False)
    if scores.shape != (scene.n_images, scene.n_images):
        raise ValueError(f"{path}: shape {scores.shape}, but scene {scene.name} has {scene.n_images} images")
    edges = folder / "edges.csv"
    if edges.is_file():
        listed = _edge_names(edges)
        # predict may store paths; the last path component is unique per view
        for index, name in sorted(listed.items()):
            if index >= scene.n_images or Path(name).name != Path(scene.image_names[index]).name:
                raise ValueError(
                    f"{edges}: view {index} is {name!r}, but in scene {scene.name} it is "
                    f"{scene.image_names[index] if index < scene.n_images else 'absent'!r}"
                )
    off_diagonal = ~np.eye(scene.n_images, dtype=bool)
    values = scores[off_diagonal]
    if np.isinf(values).any():  # predict marks an unscored pair NaN; inf is no score it writes
        raise ValueError(f"{path}: {int(np.isinf(values).sum()) // 2} pair(s) hold inf; a score is finite or NaN")
    unscored = int(np.isnan(values).sum()) // 2
    if unscored == len(values) // 2:
        log.warning("%s: no pair is scored (all NaN); Co-VGGT rows skipped for scene %s", path, scene.name)
        return None
    if unscored:
        log.info(
            "%s: %d of %d pairs scored (NaN: not scored, e.g. by predict's candidate stage); "
            "the Co-VGGT rows of scene %s choose among the scored pairs",
            path,
            len(values) // 2 - unscored,
            len(values) // 2,
            scene.name,
        )
    return scores
