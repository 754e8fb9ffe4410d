"""Scenes for the SfM experiment: Co-VisiON graphs or plain photo folders, and their scores.

A *scene* is one image root plus an ordered list of image names relative to it:
- Co-VisiON: every ``.../{scene_version}/{floor}/saved_obs/`` holding ``GroundTruth.csv``
  (the benchmark's rule for a graph); views ``best_color_{k}.png`` in NUMERIC order of k;
  scene name ``"{scene_version}/{floor}"`` (the data package's ``graph_name``).
- A plain folder (the user's photos): every .jpg/.jpeg/.png below it, in natural order
  (``img2`` before ``img10``); scene name = the folder's name.

Score matrices from ``python -m covis_lightning predict``: for scene ``name`` the file
``{scores_dir}/{name}/scores.npy`` (N x N, rows in the scene's view order; a DDP predict's
single ``rank{r}/`` subfolder is accepted too). The ``edges.csv`` beside it (columns
``i, j, name_i, name_j, ...``), when present, is checked against the scene's image names so
a matrix in another view order is caught instead of silently mis-assigned. A matrix with
unscored (non-finite) pairs is skipped with a warning, like predict's own pairs.txt.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
_VIEW = re.compile(r"^best_color_(\d+)\.png$")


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


def _natural_key(text: str) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", text)]


def _covision_scene(saved_obs: Path) -> Scene:
    views = sorted(
        ((int(m.group(1)), p.name) for p in saved_obs.iterdir() if (m := _VIEW.match(p.name))), key=lambda kv: kv[0]
    )
    if not views:
        raise ValueError(f"{saved_obs} has GroundTruth.csv but no best_color_{{k}}.png views")
    name = f"{saved_obs.parent.parent.name}/{saved_obs.parent.name}"
    return Scene(name, saved_obs, tuple(n for _, n in views))


def _folder_scene(folder: Path) -> Scene:
    from covis_lightning.sfm.pairs_io import colmap_image_name

    images = [p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    names = sorted((colmap_image_name(p, folder) for p in images), key=_natural_key)
    return Scene(folder.name, folder, tuple(names))


def discover_scenes(paths: list[str | Path]) -> list[Scene]:
    """Scenes under ``paths``: Co-VisiON roots (any depth) or plain image folders.

    Raises FileNotFoundError for a missing path and ValueError for a path with no scene.
    """
    scenes: list[Scene] = []
    for raw in paths:
        path = Path(raw)
        if not path.is_dir():
            raise FileNotFoundError(f"scene path {path} is not a directory")
        graphs = sorted(
            (gt.parent for gt in path.rglob("saved_obs/GroundTruth.csv")), key=lambda p: _natural_key(str(p))
        )
        if path.name == "saved_obs" and (path / "GroundTruth.csv").is_file():
            graphs = [path]
        if graphs:
            scenes.extend(_covision_scene(g) for g in graphs)
            continue
        scene = _folder_scene(path)
        if scene.n_images == 0:
            raise ValueError(
                f"scene path {path} holds neither Co-VisiON graphs "
                f"(saved_obs/GroundTruth.csv) nor images {IMAGE_SUFFIXES}"
            )
        scenes.append(scene)
    names = [s.name for s in scenes]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"several scenes share the names {dupes}; pass them in separate runs")
    return scenes


def _edge_names(edges_csv: Path) -> dict[int, str]:
    """View index -> image name, from predict's edges.csv."""
    import csv

    names: dict[int, str] = {}
    with edges_csv.open(newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            names[int(row["i"])] = row["name_i"]
            names[int(row["j"])] = row["name_j"]
    return names


def load_scene_scores(scores_dir: str | Path, scene: Scene) -> np.ndarray | None:
    """The predict score matrix [N, N] of ``scene``, or None (with a warning) when absent
    or incomplete. Raises ValueError when the file exists but does not fit the scene.
    """
    folder = Path(scores_dir) / scene.name
    if not (folder / "scores.npy").is_file():
        ranks = sorted(folder.glob("rank*/scores.npy"))
        if len(ranks) == 1:
            folder = ranks[0].parent
    path = folder / "scores.npy"
    if not path.is_file():
        log.warning("no score matrix %s for scene %s; Co-VGGT rows skipped", path, scene.name)
        return None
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
    if not np.isfinite(scores[off_diagonal]).all():
        log.warning(
            "%s: %d pairs are not scored; Co-VGGT rows skipped for scene %s",
            path,
            int((~np.isfinite(scores[off_diagonal])).sum() // 2),
            scene.name,
        )
        return None
    return scores
