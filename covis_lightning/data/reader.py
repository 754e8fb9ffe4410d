"""Reader for the Co-VisiON on-disk layout, with a cached index.

Layout (see docs/architecture.md, data section)::

    gvgg[-K]/temp/More_vis/{Scene}-{v}/{floor}/saved_obs/          Gibson
    hvgg/part{a..l}/temp/More_vis/{id}.basis/{floor}/saved_obs/    HM3D

A root is any folder holding ``temp/More_vis``, ``More_vis`` or parts ``*/temp/More_vis``
(or a ``More_vis`` folder itself); a root may be a glob. One graph = one
(scene_version, floor) whose ``saved_obs`` has ``GroundTruth.csv``.

Bad-input policy (each message names the file):
- ``saved_obs`` without GroundTruth.csv: graph skipped, warning.
- CSV rows with a non-numeric label (a stray second header): row skipped, warning.
- label outside {0, 1}, a row naming a missing image, an incomplete upper triangle,
  conflicting duplicate rows, views not numbered 0..N-1, views of different sizes,
  an unreadable image header: `DataFormatError` (stop), or, with ``skip_bad_graphs``,
  a warning and the graph skipped.
- malformed optional files (rel_mat.npy, saved_dep.npy, saved_pose.npy), NaN or inf in
  them included: warning, the file is ignored (strength falls back to the label, overlap is
  unknown, never 0.0).
- the index cache keeps the warnings of the indexing run; a run that loads the cache logs
  one line with their count and the first of them, so a bad file is never hidden by the cache.
- a root that does not exist or holds no graph: `DataFormatError`.

The index of a root is cached as JSON (``index-<hash of root path>.json`` in the cache
dir), keyed by a fingerprint of the stat (mtime, size) of every ``saved_obs`` folder (its
mtime changes when files are added or removed), GroundTruth.csv and the optional .npy
files, plus the reader version and the overlap settings. A changed dataset re-indexes;
an image rewritten in place under the same name is not detected.
"""

from __future__ import annotations

import csv
import glob
import hashlib
import json
import logging
import os
import re
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np
from PIL import Image

from ..backbone.preprocess import image_problem, is_over_warning_limit, large_photo_warning_quiet
from ..errors import DataFormatError
from ..io import atomic_write_json
from ..pairs.pairs_file import image_name_problem
from . import overlap as ov
from .splits import base_scene_of

logger = logging.getLogger(__name__)

INDEX_VERSION = 2  # 2: NaN/inf depth or pose -> unknown overlap (was 0.0); cached warnings
CSV_NAME = "GroundTruth.csv"
OPTIONAL_FILES = ("rel_mat.npy", "saved_dep.npy", "saved_pose.npy")
VIEW_PATTERN = re.compile(r"^best_color_(\d+)\.png$")
EXPECTED_HEADER = ["image_1", "image_2", "label"]


def natural_key(name: str) -> list:
    """Sort key that orders embedded numbers numerically: view_10 after view_9."""
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r"(\d+)", name)]


def default_cache_dir() -> Path:
    return Path(os.environ.get("COVIS_CACHE_DIR", Path.home() / ".cache" / "covis_lightning")) / "index"


@dataclass
class GraphRecord:
    """One (scene_version, floor) graph.

    pairs: [(i, j)] with i < j in row-major order (the full upper triangle, N(N-1)/2);
    labels [P] in {0, 1}; strength [P] rel_mat[i, j] or None; fractions [P] of
    (f_ij, f_ji) co-visible fractions from depth + pose, or None.
    """

    name: str
    dataset: str
    scene_version: str
    base_scene: str
    floor: str
    obs_dir: str
    views: list[str]
    size: tuple[int, int]  # (width, height) of every view
    pairs: list[tuple[int, int]]
    labels: list[int]
    strength: list[float] | None = None
    fractions: list[tuple[float, float]] | None = None

    @property
    def num_views(self) -> int:
        return len(self.views)

    def view_path(self, k: int) -> str:
        return os.path.join(self.obs_dir, self.views[k])

    def to_json(self, root: str) -> dict:
        d = asdict(self)
        d["obs_dir"] = os.path.relpath(self.obs_dir, root)
        return d

    @classmethod
    def from_json(cls, d: dict, root: str) -> GraphRecord:
        d = dict(d)
        d["obs_dir"] = os.path.join(root, d["obs_dir"])
        d["size"] = tuple(d["size"])
        d["pairs"] = [tuple(p) for p in d["pairs"]]
        if d.get("fractions") is not None:
            d["fractions"] = [tuple(f) for f in d["fractions"]]
        return cls(**d)


@dataclass(frozen=True)
class OverlapSettings:
    """Whether and how per-pair co-visible fractions are computed while indexing."""

    compute: bool = True
    stride: int = 2  # source-pixel subsampling (targets are read at full resolution)
    convention: ov.PoseConvention = field(default_factory=ov.PoseConvention)

    def key(self) -> str:
        return f"{self.compute}|{self.stride}|{self.convention.key()}"


# ----------------------------------------------------------------------------- discovery
def expand_roots(roots: Sequence[str | os.PathLike] | str) -> list[Path]:
    """Roots or glob patterns -> existing folders (sorted per pattern, duplicates removed)."""
    if isinstance(roots, (str, os.PathLike)):
        roots = [roots]
    out: list[Path] = []
    for root in roots:
        text = os.path.expanduser(os.fspath(root))
        where = "" if os.path.isabs(text) else f" (relative to {os.getcwd()})"
        if glob.has_magic(text):
            matches = sorted(Path(p) for p in glob.glob(text) if os.path.isdir(p))
            if not matches:
                raise DataFormatError(f"dataset root pattern {text!r} matches no folder{where}")
            out.extend(matches)
        elif os.path.isdir(text):
            out.append(Path(text))
        else:
            raise DataFormatError(f"dataset root not found: {text}{where}")
    seen, unique = set(), []
    for p in out:
        key = os.path.realpath(p)
        if key not in seen:
            seen.add(key)
            unique.append(p.resolve())
    return unique


def more_vis_dirs(root: Path) -> list[Path]:
    """The More_vis folders of a root (itself, temp/More_vis, More_vis, or parts */temp/More_vis)."""
    if root.name == "More_vis":
        return [root]
    for candidate in (root / "temp" / "More_vis", root / "More_vis"):
        if candidate.is_dir():
            return [candidate]
    return sorted((p for p in root.glob("*/temp/More_vis") if p.is_dir()), key=lambda p: natural_key(str(p)))


def graph_dirs(root: Path) -> list[tuple[str, str, Path]]:
    """(scene_dir_name, floor, saved_obs path) of every candidate graph under a root."""
    found = []
    try:
        for mv in more_vis_dirs(root):
            for scene in sorted(os.scandir(mv), key=lambda e: natural_key(e.name)):
                if not scene.is_dir():
                    continue
                for floor in sorted(os.scandir(scene.path), key=lambda e: natural_key(e.name)):
                    obs = Path(floor.path) / "saved_obs"
                    if floor.is_dir() and obs.is_dir():
                        found.append((scene.name, floor.name, obs))
    except OSError as err:  # e.g. ELOOP from a symbolic-link loop: name the path, not a deep traceback
        raise DataFormatError(
            f"dataset root {root}: cannot read {err.filename}: {err.strerror} (a symbolic-link loop or a broken link?)"
        ) from None
    return found


def fingerprint(root: Path, settings: OverlapSettings) -> str:
    """Cheap change detector: stats of saved_obs folders, CSVs and optional .npy files."""
    h = hashlib.sha256(f"v{INDEX_VERSION}|{settings.key()}".encode())
    for _scene, _floor, obs in graph_dirs(root):
        for path in (obs, obs / CSV_NAME, *(obs / f for f in OPTIONAL_FILES)):
            try:
                st = path.stat()
                h.update(f"{path.relative_to(root)}|{st.st_mtime_ns}|{st.st_size}\n".encode())
            except FileNotFoundError:
                h.update(f"{path.relative_to(root)}|-\n".encode())
    return h.hexdigest()


def graph_identity(scene_dir: str, floor: str) -> tuple[str, str, str]:
    """(dataset, scene_version, graph name) of the graph in ``{scene_dir}/{floor}/saved_obs``.

    The one place a graph gets its name: HM3D folders ``{id}.basis`` drop the suffix, so
    ``00000-BZGmYkAFNTi.basis/0`` is graph ``00000-BZGmYkAFNTi/0`` in predict's output folders,
    the split files and the SfM tool alike.
    """
    dataset = "hm3d" if scene_dir.endswith(".basis") else "gibson"
    scene_version = scene_dir[: -len(".basis")] if dataset == "hm3d" else scene_dir
    return dataset, scene_version, f"{scene_version}/{floor}"


# ----------------------------------------------------------------------------- parsing
def _parse_label(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _check_own_graph(csv_path: Path, line: int, cell: str) -> None:
    """A row's path names the graph the file sits in: ``./temp/More_vis/<scene>/<floor>/saved_obs/x.png``.

    Rows are matched to views by basename, and every graph has best_color_0.png, so a row that
    names another scene's images (a file copied from another graph) would be read silently as
    this graph's labels. The policy is an error naming the file and the line. Only the folders
    the path gives are compared (scene and floor, the two before ``saved_obs``); a bare file name
    is matched by basename alone.
    """
    parts = [p for p in PurePosixPath(cell.strip().replace("\\", "/")).parts[:-1] if p not in ("", ".")]
    if "saved_obs" not in parts:
        return
    at = len(parts) - 1 - parts[::-1].index("saved_obs")
    named = parts[max(at - 2, 0) : at]
    own = [csv_path.parent.parent.parent.name, csv_path.parent.parent.name][2 - len(named) :]
    if named != own:
        raise DataFormatError(
            f"{csv_path} line {line}: names image {cell.strip()!r} of graph {'/'.join(named)}, not of this graph "
            f"{'/'.join(own)}; a GroundTruth.csv labels its own graph's images (copied from another graph?)"
        )


def read_ground_truth(csv_path: Path, views: list[str]) -> tuple[list[tuple[int, int]], list[int]]:
    """Parse GroundTruth.csv against the view list; returns row-major (pairs, labels)."""
    index = {name: k for k, name in enumerate(views)}
    n = len(views)
    labels: dict[tuple[int, int], int] = {}
    skipped = []
    try:
        # utf-8-sig: a spreadsheet export starts with a byte-order mark, which is not part of the header
        with open(csv_path, newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.reader(handle))
    except UnicodeDecodeError as exc:
        raise DataFormatError(
            f"{csv_path}: not UTF-8 text ({exc.reason} at byte {exc.start}); save it as UTF-8 CSV"
        ) from None
    if not rows or [c.strip() for c in rows[0]] != EXPECTED_HEADER:
        filled = [row for row in rows if any(c.strip() for c in row)]
        if not filled:
            got: object = "an empty file"  # also blank lines only, as a spreadsheet's empty export
        elif filled[0] is not rows[0]:
            got = "a blank first line"
        else:
            got = rows[0]
        raise DataFormatError(f"{csv_path}: header must be {','.join(EXPECTED_HEADER)}, got {got}")
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != 3:
            raise DataFormatError(f"{csv_path} line {line}: expected 3 columns image_1,image_2,label, got {row}")
        value = _parse_label(row[2].strip())
        if value is None:
            skipped.append((line, row[2]))
            continue
        if value not in (0.0, 1.0):
            raise DataFormatError(f"{csv_path} line {line}: label {row[2]!r} is not 0 or 1")
        ends = []
        for cell in row[:2]:
            _check_own_graph(csv_path, line, cell)
            base = os.path.basename(cell.strip().replace("\\", "/"))
            if base not in index:
                raise DataFormatError(
                    f"{csv_path} line {line}: names image {cell.strip()!r}, which is not in {csv_path.parent}"
                )
            ends.append(index[base])
        i, j = min(ends), max(ends)
        if i == j:
            raise DataFormatError(f"{csv_path} line {line}: pairs an image with itself ({row[0]})")
        if (i, j) in labels and labels[(i, j)] != int(value):
            raise DataFormatError(f"{csv_path} line {line}: pair ({views[i]}, {views[j]}) has conflicting labels")
        labels[(i, j)] = int(value)
    if skipped:
        logger.warning(
            "%s: skipped %d row(s) with a non-numeric label, e.g. line %d: %r",
            csv_path,
            len(skipped),
            skipped[0][0],
            skipped[0][1],
        )
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    missing = [p for p in pairs if p not in labels]
    if missing:
        examples = ", ".join(f"({views[i]}, {views[j]})" for i, j in missing[:3])
        raise DataFormatError(
            f"{csv_path}: {len(missing)} of {len(pairs)} pairs of the upper triangle have no label, e.g. {examples}"
        )
    return pairs, [labels[p] for p in pairs]


def list_views(obs: Path) -> list[str]:
    """best_color_k.png names in numeric order; they must be numbered 0..N-1."""
    numbered = []
    for entry in os.scandir(obs):
        m = VIEW_PATTERN.match(entry.name)
        if m:
            numbered.append((int(m.group(1)), entry.name))
    numbered.sort()
    numbers = [k for k, _ in numbered]
    if numbers != list(range(len(numbers))):
        gaps = sorted(set(range(max(numbers, default=-1) + 1)) - set(numbers))
        raise DataFormatError(
            f"{obs}: views must be best_color_0..N-1 (per-view arrays are indexed by k); missing {gaps[:5]}"
        )
    return [name for _, name in numbered]


def read_view_sizes(obs: Path, views: list[str]) -> tuple[int, int]:
    """Read image headers; all views of a graph must have one size. Returns (W, H)."""
    sizes = []
    for name in views:
        path = obs / name
        try:
            with Image.open(path) as img:
                sizes.append(img.size)
        except Exception as exc:  # PIL raises several types for bad headers
            raise DataFormatError(f"cannot read image header of {path}: {exc}") from None
    first = sizes[0]
    for name, size in zip(views, sizes):
        if size != first:
            raise DataFormatError(
                f"{obs}: views have different sizes: {views[0]} is {first[0]}x{first[1]}, {name} is {size[0]}x{size[1]}"
            )
    return first


def _load_optional(path: Path) -> np.ndarray | None:
    if not path.is_file():
        return None
    try:
        return np.load(path, allow_pickle=False)
    except Exception as exc:
        logger.warning("ignoring unreadable %s: %s", path, exc)
        return None


def read_graph(scene_dir: str, floor: str, obs: Path, settings: OverlapSettings) -> GraphRecord | None:
    """Parse one saved_obs folder; None (with a warning) when it has no GroundTruth.csv."""
    csv_path = obs / CSV_NAME
    if not csv_path.is_file():
        logger.warning("skipping graph %s: no %s", obs, CSV_NAME)
        return None
    dataset, scene_version, name = graph_identity(scene_dir, floor)
    views = list_views(obs)
    if len(views) < 2:
        raise DataFormatError(f"{obs}: a graph needs at least 2 views (best_color_k.png), found {len(views)}")
    pairs, labels = read_ground_truth(csv_path, views)
    size = read_view_sizes(obs, views)
    n = len(views)

    strength = None
    rel = _load_optional(obs / "rel_mat.npy")
    if rel is not None:
        if rel.shape == (n, n) and np.isfinite(rel).all():
            strength = [float(rel[i, j]) for i, j in pairs]
        else:
            logger.warning("ignoring %s: shape %s or values do not fit %d views", obs / "rel_mat.npy", rel.shape, n)

    fractions = None
    if settings.compute:
        depth = _load_optional(obs / "saved_dep.npy")
        pose = _load_optional(obs / "saved_pose.npy")
        if depth is not None and pose is not None:
            if depth.ndim == 4 and depth.shape[-1] == 1:
                depth = depth[..., 0]
            need = max(settings.convention.yaw_index, *settings.convention.position_indices) + 1
            if depth.ndim != 3 or depth.shape[0] != n or pose.ndim != 2 or pose.shape[0] != n or pose.shape[1] < need:
                logger.warning(
                    "ignoring depth/pose of %s: shapes %s and %s do not fit %d views (pose needs >= %d columns)",
                    obs,
                    depth.shape,
                    pose.shape,
                    n,
                    need,
                )
            elif not (np.isfinite(depth).all() and np.isfinite(pose).all()):
                # NaN / inf reprojects to nowhere: every fraction would read 0.0, a confident
                # "no overlap". Unknown is the honest value (labels still come from the CSV).
                bad = [f for f, a in (("saved_dep.npy", depth), ("saved_pose.npy", pose)) if not np.isfinite(a).all()]
                logger.warning(
                    "ignoring depth/pose of %s: %s hold(s) NaN or inf; overlap of its pairs is unknown",
                    obs,
                    " and ".join(bad),
                )
            else:
                fr = ov.pair_fractions(depth, pose, pairs, settings.convention, settings.stride)
                fractions = [(float(a), float(b)) for a, b in fr]

    return GraphRecord(
        name=name,
        dataset=dataset,
        scene_version=scene_version,
        base_scene=base_scene_of(scene_version, dataset),
        floor=floor,
        obs_dir=str(obs),
        views=views,
        size=size,
        pairs=pairs,
        labels=labels,
        strength=strength,
        fractions=fractions,
    )


class _WarningLog(logging.Handler):
    """Collects the WARNING messages logged while a root is indexed (kept in the index cache)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def build_root_index_with_warnings(
    root: Path, settings: OverlapSettings, skip_bad_graphs: bool = False
) -> tuple[list[GraphRecord], list[str]]:
    """Index a root; also returns the warnings logged meanwhile (so a cached index can repeat them)."""
    collector = _WarningLog()
    package_logger = logging.getLogger(__package__)  # reader and overlap warnings alike
    package_logger.addHandler(collector)
    try:
        return _build_root_index(root, settings, skip_bad_graphs), collector.messages
    finally:
        package_logger.removeHandler(collector)


def _build_root_index(root: Path, settings: OverlapSettings, skip_bad_graphs: bool) -> list[GraphRecord]:
    graphs = []
    for scene_dir, floor, obs in graph_dirs(root):
        try:
            record = read_graph(scene_dir, floor, obs, settings)
        except DataFormatError as exc:
            if not skip_bad_graphs:
                raise
            logger.warning("skipping bad graph (skip_bad_graphs=True): %s", exc)
            continue
        if record is not None:
            graphs.append(record)
    return graphs


# ----------------------------------------------------------------------------- cache
def cache_file(cache_dir: Path, root: Path) -> Path:
    return cache_dir / f"index-{hashlib.sha1(str(root).encode()).hexdigest()[:16]}.json"


def load_root(
    root: Path,
    cache_dir: str | os.PathLike | None = None,
    settings: OverlapSettings = OverlapSettings(),
    skip_bad_graphs: bool = False,
    use_cache: bool = True,
) -> list[GraphRecord]:
    """Graphs of one root, from the cache when its fingerprint still matches."""
    root = Path(root).resolve()
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    key = fingerprint(root, settings)
    path = cache_file(cache_dir, root)
    if use_cache and path.is_file():
        try:
            cached = json.loads(path.read_text(encoding="utf-8"))
            if cached.get("fingerprint") == key and cached.get("skip_bad_graphs") == skip_bad_graphs:
                logger.debug("index of %s loaded from %s", root, path)
                graphs = [GraphRecord.from_json(g, str(root)) for g in cached["graphs"]]
                _replay_warnings(root, path, list(cached.get("warnings") or []))
                return graphs
            logger.info("dataset %s changed since it was indexed; re-indexing", root)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            logger.warning("ignoring unreadable index cache %s: %s", path, exc)
    graphs, warnings = build_root_index_with_warnings(root, settings, skip_bad_graphs)
    if not graphs:
        raise DataFormatError(
            f"dataset root {root} holds no graph: expected [part*/]temp/More_vis/<scene>/<floor>/saved_obs/{CSV_NAME}"
        )
    if use_cache:
        atomic_write_json(
            path,
            {
                "version": INDEX_VERSION,
                "root": str(root),
                "fingerprint": key,
                "skip_bad_graphs": skip_bad_graphs,
                "graphs": [g.to_json(str(root)) for g in graphs],
                "warnings": warnings,
            },
        )
    return graphs


def _replay_warnings(root: Path, cache: Path, warnings: list[str]) -> None:
    """A cached index still says that its data had problems: one line per run, with the first one."""
    if warnings:
        logger.warning(
            "dataset %s (index cached in %s) had %d warning(s) when indexed, e.g.: %s",
            root,
            cache,
            len(warnings),
            warnings[0],
        )


def load_index(
    roots: Sequence[str | os.PathLike] | str,
    cache_dir: str | os.PathLike | None = None,
    settings: OverlapSettings = OverlapSettings(),
    skip_bad_graphs: bool = False,
    use_cache: bool = True,
) -> dict[str, GraphRecord]:
    """All graphs of several roots (or globs), keyed by name 'Adrian-1/0', in root order.

    A graph name found in two roots keeps the first and logs a warning.
    """
    graphs: dict[str, GraphRecord] = {}
    for root in expand_roots(roots):
        for g in load_root(root, cache_dir, settings, skip_bad_graphs, use_cache):
            if g.name in graphs:
                logger.warning(
                    "graph %s appears in %s and %s; keeping the first", g.name, graphs[g.name].obs_dir, g.obs_dir
                )
                continue
            graphs[g.name] = g
    return graphs


# ----------------------------------------------------------------------------- photo folders
# What COLMAP (pycolmap 4.2) and the model both read. WebP, GIF, HEIC... are readable by PIL
# but not by COLMAP's image reader, so they are left out (with a warning naming them) rather
# than scored by predict and then missing from the reconstruction.
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
UNSUPPORTED_IMAGE_EXTENSIONS = (".webp", ".gif", ".heic", ".heif", ".avif", ".jxl", ".jp2")


def image_sort_key(name: str) -> tuple[list, str]:
    """The one image order of a photo folder: natural (img2 before img10), case-insensitive
    (a.jpg before B.jpg), then the exact name so the order is total."""
    return [int(tok) if tok.isdigit() else tok.casefold() for tok in re.split(r"(\d+)", name)], name


def folder_graph_name(folder: str | os.PathLike) -> str:
    """The graph name of a photo folder, for predict's output folder and the SfM tool alike:
    the real folder's name ("." or "photos/" have none of their own)."""
    return Path(folder).expanduser().resolve().name or "root"


def check_image_folder(folder: str | os.PathLike) -> Path:
    """``folder`` as a Path if it is a folder; else a DataFormatError that says what it is."""
    folder = Path(folder)
    if folder.is_dir():
        return folder
    if folder.exists():  # e.g. data.predict_folder=photo.jpg: "not found" would send the user hunting
        raise DataFormatError(f"image folder {folder} is a file, not a folder of images")
    raise DataFormatError(f"image folder not found: {folder}")


def list_images(folder: str | os.PathLike, min_images: int = 2) -> list[str]:
    """Names of the images of a photo folder, in the one order predict and sfm both use.

    Policy (docs/sfm.md):
    - top level only: subfolders are not searched (a log line says how many were passed over);
    - extensions :data:`IMAGE_EXTENSIONS`, any case; other files are ignored, known image
      formats COLMAP cannot read get a warning naming them;
    - hidden files (``.name``, including macOS AppleDouble ``._IMG_1.jpg``) are ignored;
    - a symbolic link to an image file is listed under the link's name; a broken link is an error;
    - order :func:`image_sort_key`;
    - names that pairs.txt or COLMAP cannot hold (:func:`image_name_problem`) are refused with
      ONE DataFormatError listing every such file, before anything is computed.
    """
    folder = check_image_folder(folder)
    names, unsupported, bad, subfolders = [], [], [], 0
    for entry in os.scandir(folder):
        if entry.name.startswith("."):
            continue
        if entry.is_dir():  # follows links; a link to a folder is a subfolder
            subfolders += 1
            continue
        suffix = os.path.splitext(entry.name)[1].lower()
        if suffix in UNSUPPORTED_IMAGE_EXTENSIONS:
            unsupported.append(entry.name)
            continue
        if suffix not in IMAGE_EXTENSIONS:
            continue
        if not entry.is_file():  # a broken symbolic link (or a fifo named like an image)
            bad.append(f"{entry.name!r} (a broken link or not a regular file)")
            continue
        problem = image_name_problem(entry.name)
        if problem:
            bad.append(f"{entry.name!r} ({problem})")
            continue
        names.append(entry.name)
    if bad:
        raise DataFormatError(
            f"image folder {folder}: {len(bad)} file(s) cannot be used, rename or remove them "
            f"(e.g. spaces to '_'): {', '.join(sorted(bad))}"
        )
    if unsupported:
        logger.warning(
            "image folder %s: ignoring %d file(s) COLMAP cannot read (use %s): %s",
            folder,
            len(unsupported),
            "/".join(IMAGE_EXTENSIONS),
            ", ".join(sorted(unsupported)),
        )
    if subfolders:
        logger.info("image folder %s: %d subfolder(s) not searched (top level only)", folder, subfolders)
    names.sort(key=image_sort_key)
    if len(names) < min_images:
        raise DataFormatError(
            f"image folder {folder} needs at least {min_images} images "
            f"({', '.join(IMAGE_EXTENSIONS)}), found {len(names)}"
        )
    return names


# Files this process has decoded, keyed by (path, size, mtime_ns): the CLI checks a predict
# folder before building the model and the data module checks it again in setup; the second
# check decodes only what changed since.
_DECODED: set[tuple[str, int, int]] = set()


def _decode_key(path: Path) -> tuple[str, int, int] | None:
    try:
        stat = path.stat()
    except OSError:
        return None
    return (os.fspath(path.resolve()), stat.st_size, stat.st_mtime_ns)


def check_images_decode(folder: str | os.PathLike, names: Sequence[str], say_large: bool = True) -> None:
    """Decode every image of ``folder`` named in ``names``; ONE DataFormatError listing each one
    that cannot be read, with its problem, else one log line (how many, how long).

    Predict runs it before any inference (a bad photo must not surface after hours of backbone
    work) and the SfM tool before feature extraction (COLMAP alone imports a truncated JPEG's
    grey remainder). A JPEG is decoded at 1/8 scale: about a tenth of a full decode, and the
    whole stream is still read (:func:`~covis_lightning.backbone.preprocess.image_problem`).
    Photos over PIL's decompression-bomb warning limit are read, and named in one WARNING
    (:func:`large_photos_line`) unless ``say_large`` is False (the SfM tool has said it already).
    """
    folder = Path(folder)
    start = time.perf_counter()
    bad, decoded, sizes = [], 0, []
    for name in names:
        key = _decode_key(folder / name)
        if key is not None and key in _DECODED:
            continue
        problem = image_problem(folder / name)
        decoded += 1
        if problem:
            bad.append(f"{name} ({problem})")
            continue
        if key is not None:
            _DECODED.add(key)
        if say_large:
            with large_photo_warning_quiet(), Image.open(folder / name) as image:  # the header only
                sizes.append((name, *image.size))
    if bad:
        raise DataFormatError(
            f"image folder {folder}: {len(bad)} image(s) of {len(names)} cannot be read, "
            f"fix or remove them: {'; '.join(bad)}"
        )
    if decoded:
        logger.info(
            "image folder %s: %d image(s) decode (checked in %.1f s)", folder, len(names), time.perf_counter() - start
        )
    large = large_photos_line(folder, sizes)
    if large:
        logger.warning(large)


def large_photos_line(folder: str | os.PathLike, sizes: Sequence[tuple[str, int, int]]) -> str | None:
    """The one line naming the photos (name, width, height) over PIL's decompression-bomb warning
    limit, or None. They are read anyway, as PIL reads them: a 108 MP phone photo is a photo, not
    a bomb (docs/sfm.md); PIL's own warning is silenced where photos are opened."""
    if Image.MAX_IMAGE_PIXELS is None:
        return None  # the user switched PIL's check off
    limit = Image.MAX_IMAGE_PIXELS
    named = [f"{n} ({w}x{h}, {w * h / 1e6:.3g} MP)" for n, w, h in sizes if is_over_warning_limit(w, h)]
    if not named:
        return None
    return (
        f"{len(named)} photo(s) of {folder} have more pixels than PIL's decompression-bomb warning limit "
        f"({limit / 1e6:.3g} MP, PIL.Image.MAX_IMAGE_PIXELS) and are read anyway: {', '.join(named)}; "
        f"a photo over {2 * limit / 1e6:.3g} MP is refused"
    )
