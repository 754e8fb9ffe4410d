"""COLMAP through pycolmap 4.x: SIFT extraction, matching restricted to a pairs file,
incremental mapping, and the statistics of the supplement's SfM table.

pycolmap is an optional dependency (``pip install covis_lightning[sfm]``) imported lazily.

Statistics (one :class:`SfMStats` per scene and method):
- ``registered_images`` / ``points3d`` / ``mean_reproj_error``: of the LARGEST model
  (most registered images) that incremental mapping returns; 0 / 0 / nan when none
  (reprojection error is nan too for a model without 3D points).
- ``verification_ratio`` = verified pairs / pairs tried. A pair is verified when COLMAP's
  ``two_view_geometries`` row for it has a valid configuration (not UNDEFINED, DEGENERATE
  or WATERMARK) and at least ``min_num_inliers`` (15) inlier matches. COLMAP writes an
  empty row for a pair that failed, and a pair without a row counts as failed too.
- ``time_s`` = extraction + matching + mapping wall time. Extraction is the same for all
  methods of a scene, so it is run once and its time is added to every method.

Camera mode (``ColmapOptions.camera_mode``): ``auto`` (the default) looks at the images
before extraction: ONE stored image size and at most one EXIF camera (make, model, focal
length) -> ``single`` (one shared camera, right for Co-VisiON renders and for a burst from
one phone); otherwise -> ``per_image`` (a camera per image, right for a folder of photos of
mixed sizes and orientations). The choice and its reason are logged. ``single``,
``per_folder`` and ``per_image`` force COLMAP's mode. COLMAP reads the STORED pixels: it
does not apply EXIF orientation, so a portrait phone photo tagged "rotate 90" is a
landscape image to COLMAP (SIFT does not care; the camera's width and height are the
stored ones). An image COLMAP fails to import is an error naming it, raised right after
extraction.

What extraction says (docs/sfm.md): photos over PIL's decompression-bomb warning limit in one
WARNING of ours (``data.reader.large_photos_line``), progress per image (:class:`ExtractionProgress`), and
the photos with no keypoints in one WARNING. The reported model has at least ``min_model_size``
images: COLMAP's only model below it is left in ``sparse/`` and not reported as the model.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from covis_lightning.backbone.preprocess import large_photo_warning_quiet
from covis_lightning.data.reader import check_images_decode, large_photos_line
from covis_lightning.durations import format_duration
from covis_lightning.io import file_sha256
from covis_lightning.pairs.pairs_file import NamePair, check_image_name, write_pairs

log = logging.getLogger(__name__)

_INSTALL_HINT = 'pycolmap is required for SfM; install it with: pip install "covis_lightning[sfm]"'

# The configurations of a pair whose two-view geometry could NOT be estimated (every other one is valid).
_INVALID_CONFIGS = ("UNDEFINED", "DEGENERATE", "WATERMARK")


def import_pycolmap() -> Any:
    """Import pycolmap or raise ImportError with the install command."""
    # PIL must load its own zlib before pycolmap's extension module: the other order makes
    # PIL's PNG encoder free memory with the wrong allocator and abort the process
    # (pycolmap 4.2.1 wheels + pillow 13, reproduced on CPython 3.11).
    import PIL.Image  # noqa: F401

    try:
        import pycolmap
    except ImportError as err:
        raise ImportError(_INSTALL_HINT) from err
    major = int(str(pycolmap.__version__).split(".")[0])
    if major != 4:
        raise ImportError(
            f"pycolmap {pycolmap.__version__} found, but covis_lightning.sfm uses the 4.x API; {_INSTALL_HINT}"
        )
    return pycolmap


@dataclass
class ColmapOptions:
    """The knobs of one COLMAP run. Defaults are COLMAP's except where a comment says why."""

    camera_mode: str = (
        "auto"  # "auto" (single or per_image, see the module doc) | "single" | "per_folder" | "per_image"
    )
    camera_model: str = "SIMPLE_RADIAL"
    # Known horizontal field of view (degrees) -> focal-length prior (Co-VisiON: 90). None:
    # COLMAP's default guess (1.2 x the larger image side, refined by bundle adjustment).
    hfov_deg: float | None = None
    max_image_size: int = 3200
    max_num_features: int = 8192
    min_num_inliers: int = 15
    # COLMAP's default (10) would throw away every model of a typical 8-view Co-VisiON graph.
    min_model_size: int = 3
    num_threads: int = -1
    seed: int = 0  # RANSAC and mapper seeds, so reruns give the same models


@dataclass
class SfMStats:
    """Outcome of matching + mapping one pair list on one scene."""

    n_images: int
    n_pairs: int
    verified_pairs: int
    verification_ratio: float
    registered_images: int
    points3d: int
    mean_reproj_error: float
    n_models: int
    time_extract_s: float
    time_match_s: float
    time_map_s: float
    time_s: float
    model_dir: str = ""
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def _camera_params(model: str, hfov_deg: float, width: int, height: int) -> str:
    """COLMAP camera parameter string for a pinhole with horizontal FOV ``hfov_deg``."""
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
    cx, cy = width / 2.0, height / 2.0
    by_model = {
        "SIMPLE_PINHOLE": [f, cx, cy],
        "PINHOLE": [f, f, cx, cy],
        "SIMPLE_RADIAL": [f, cx, cy, 0.0],
        "RADIAL": [f, cx, cy, 0.0, 0.0],
        "OPENCV": [f, f, cx, cy, 0.0, 0.0, 0.0, 0.0],
    }
    if model not in by_model:
        raise ValueError(f"hfov_deg needs camera_model in {sorted(by_model)}, got {model!r}")
    return ",".join(f"{v:.6g}" for v in by_model[model])


CAMERA_MODES = ("auto", "single", "per_folder", "per_image")
_EXIF_MAKE, _EXIF_MODEL, _EXIF_FOCAL, _EXIF_IFD = 0x010F, 0x0110, 0x920A, 0x8769


def image_facts(image_root: Path, image_names: Sequence[str]) -> list[dict]:
    """Per image: name, stored size (what COLMAP sees; EXIF orientation NOT applied), file
    size and content hash (so a changed file is a changed input, even one rewritten in place
    with the same size and mtime, while a ``touch`` or a copy that resets the mtime is not)
    and the EXIF camera, if any.

    Raises FileNotFoundError / ValueError naming an image that is missing or unreadable.
    """
    from PIL import Image

    facts = []
    for name in image_names:
        check_image_name(name, image_root / name)
        path = image_root / name
        if not path.is_file():
            raise FileNotFoundError(f"image {path} does not exist")
        try:
            with large_photo_warning_quiet(), Image.open(path) as image:
                width, height = image.size
                exif = image.getexif()
                focal = exif.get_ifd(_EXIF_IFD).get(_EXIF_FOCAL)
                camera = "/".join(str(v).strip() for v in (exif.get(_EXIF_MAKE), exif.get(_EXIF_MODEL), focal) if v)
        except Exception as exc:  # PIL raises several types for a bad header (and DecompressionBombError)
            raise ValueError(f"cannot read image {path}: {exc}") from None
        facts.append(
            {
                "name": name,
                "width": width,
                "height": height,
                "bytes": path.stat().st_size,
                "sha256": file_sha256(path),  # ~1 s per GB: small beside feature extraction
                "exif_camera": camera,
            }
        )
    large = large_photos_line(image_root, [(f["name"], f["width"], f["height"]) for f in facts])
    if large:
        log.warning(large)
    return facts


def resolve_camera_mode(requested: str, facts: Sequence[dict]) -> tuple[str, str]:
    """(COLMAP camera mode, why): ``auto`` -> single or per_image from sizes and EXIF cameras."""
    if requested not in CAMERA_MODES:
        raise ValueError(f"camera_mode must be one of {'/'.join(CAMERA_MODES)}, got {requested!r}")
    sizes = sorted({(f["width"], f["height"]) for f in facts})
    cameras = sorted({f["exif_camera"] for f in facts if f["exif_camera"]})
    if requested != "auto":
        return requested, "as requested"
    if len(sizes) == 1 and len(cameras) <= 1:
        w, h = sizes[0]
        return "single", f"auto: every image is {w}x{h}" + (f" from one camera ({cameras[0]})" if cameras else "")
    sizes_text = ", ".join(f"{w}x{h}" for w, h in sizes[:4]) + (", ..." if len(sizes) > 4 else "")
    return "per_image", f"auto: {len(sizes)} image size(s) ({sizes_text}) and {len(cameras)} EXIF camera(s)"


def feature_inputs(facts: Sequence[dict], options: ColmapOptions) -> dict:
    """Everything the feature database depends on (the key of its reuse under --resume)."""
    return {
        "images": [dict(f) for f in facts],
        "camera_mode": options.camera_mode,
        "camera_model": options.camera_model,
        "hfov_deg": options.hfov_deg,
        "max_image_size": options.max_image_size,
        "max_num_features": options.max_num_features,
        "pycolmap": str(import_pycolmap().__version__),
    }


def remove_database(path: str | os.PathLike) -> None:
    """Delete a COLMAP (SQLite) database with its -wal / -shm / -journal side files. A run killed
    mid-write leaves them; beside a NEW database of the same name SQLite would treat a stale
    -wal as the new file's unfinished transactions and replay the killed run's pages into it."""
    for suffix in ("", "-wal", "-shm", "-journal"):
        Path(f"{os.fspath(path)}{suffix}").unlink(missing_ok=True)


def extract_features(
    image_root: str | os.PathLike,
    image_names: Sequence[str],
    database_path: str | os.PathLike,
    options: ColmapOptions,
    facts: Sequence[dict] | None = None,
) -> float:
    """SIFT features of ``image_names`` (relative to ``image_root``) into a new database.

    Returns the wall time in seconds. Raises FileNotFoundError naming a missing image and
    ValueError naming every image COLMAP did not import (the database is then removed).
    ``facts``: :func:`image_facts` of the images when the caller has them already.
    """
    pycolmap = import_pycolmap()
    image_root, database_path = Path(image_root), Path(database_path)
    facts = list(facts) if facts is not None else image_facts(image_root, image_names)
    mode, why = resolve_camera_mode(options.camera_mode, facts)
    log.info("camera mode %s (%s)", mode, why)
    # the check predict runs (what predict refuses, so does this); image_facts named the large photos
    check_images_decode(image_root, image_names, say_large=False)
    remove_database(database_path)  # a stale database would mix in an earlier run's features
    database_path.parent.mkdir(parents=True, exist_ok=True)

    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.camera_model
    sizes = sorted({(f["width"], f["height"]) for f in facts})
    if options.hfov_deg is not None:
        if mode != "single" or len(sizes) != 1:
            raise ValueError(
                f"hfov_deg needs camera_mode 'single' and one image size in "
                f"{image_root}, got mode {mode!r} and sizes {sizes}"
            )
        width, height = sizes[0]
        reader.camera_params = _camera_params(options.camera_model, options.hfov_deg, width, height)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.use_gpu = False
    extraction.num_threads = options.num_threads
    extraction.max_image_size = options.max_image_size
    extraction.sift.max_num_features = options.max_num_features
    start = time.perf_counter()
    with ExtractionProgress(database_path, len(image_names)):
        pycolmap.extract_features(
            database_path,
            image_root,
            image_names=list(image_names),
            camera_mode=pycolmap.CameraMode.__members__[mode.upper()],
            reader_options=reader,
            extraction_options=extraction,
            device=pycolmap.Device.cpu,
        )
    seconds = time.perf_counter() - start
    # read through pycolmap (a read-write connection) once the progress reader has stopped: its
    # close, the last, folds into features.db any journal pages the reader kept COLMAP's close
    # from folding in, before features.db is copied as a plain file
    keypoints = database_keypoint_counts(database_path)
    log.info("SIFT features: %d/%d images in %s", len(keypoints), len(image_names), format_duration(seconds))
    blank = [name for name in image_names if keypoints.get(name) == 0]
    if blank:
        log.warning(
            "%d photo(s) of %s have no SIFT keypoints (blank, blurred or too small?) and cannot be registered: %s",
            len(blank),
            image_root,
            ", ".join(blank[:10]) + (f" and {len(blank) - 10} more" if len(blank) > 10 else ""),
        )
    missing = [f for f in facts if f["name"] not in keypoints]
    if missing:
        remove_database(database_path)
        listed = ", ".join(f"{f['name']} ({f['width']}x{f['height']})" for f in missing[:10])
        more = f" and {len(missing) - 10} more" if len(missing) > 10 else ""
        hint = (
            "camera mode 'single' needs one image size: use camera mode auto or per_image"
            if mode == "single" and len(sizes) > 1
            else "run with -v to see COLMAP's reason"
        )
        raise ValueError(
            f"COLMAP imported {len(facts) - len(missing)} of {len(facts)} images of {image_root}; "
            f"not imported: {listed}{more} ({hint})"
        )
    return seconds


# How often the extraction progress looks at the database (seconds).
PROGRESS_POLL_S = 0.5

# The reader of the progress, run as its own process: a second SQLite library in THIS process
# (Python's, beside pycolmap's own) would not see COLMAP's locks (POSIX locks never conflict
# within one process) and could rebuild the WAL index under the writer, which COLMAP answers
# with a fatal "database is locked" (seen: SIGABRT in ImageReader::Next). Another process is an
# ordinary concurrent reader: in WAL mode readers never block the writer. It connects only once
# the -wal file exists (COLMAP has switched to WAL), and stops when its parent is gone.
_PROGRESS_READER = """
import os, sqlite3, sys, time
uri, wal, interval, parent, last = sys.argv[1], sys.argv[2], float(sys.argv[3]), os.getppid(), -1
while os.getppid() == parent:
    if os.path.exists(wal):
        try:
            connection = sqlite3.connect(uri, uri=True, timeout=0)
            try:
                count = connection.execute("SELECT COUNT(*) FROM keypoints").fetchone()[0]
            finally:
                connection.close()
            if count != last:
                print(count, flush=True)
                last = count
        except sqlite3.Error:
            pass
    time.sleep(interval)
"""


class ExtractionProgress:
    """Per-image progress of ``pycolmap.extract_features``, which says nothing until it returns
    (11 12-MP photos on 2 cores: 10 silent minutes). COLMAP commits each image's keypoints as it
    finishes; a reader process (:data:`_PROGRESS_READER`) counts them every
    :data:`PROGRESS_POLL_S` s, and a line is logged each time the count grew:
    ``SIFT features: 3/11 images in 61 s (20.3 s/image), ETA 2.7 min``. The last line, with the
    whole time, is said by :func:`extract_features`."""

    def __init__(self, database_path: str | os.PathLike, total: int) -> None:
        self.database_path, self.total = Path(database_path).resolve(), total
        self._start = time.perf_counter()
        self._reader: subprocess.Popen[str] | None = None
        self._thread: threading.Thread | None = None

    def __enter__(self) -> ExtractionProgress:
        self._start = time.perf_counter()
        uri = f"{self.database_path.as_uri()}?mode=ro"  # read-only: never creates or writes a file
        self._reader = subprocess.Popen(
            [sys.executable, "-I", "-c", _PROGRESS_READER, uri, f"{self.database_path}-wal", str(PROGRESS_POLL_S)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        self._thread = threading.Thread(target=self._report, name="sift-progress", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        # stopped before anyone in this process opens the database again (extract_features)
        assert self._reader is not None and self._thread is not None
        self._reader.terminate()
        self._reader.wait()
        self._thread.join()

    def _report(self) -> None:
        assert self._reader is not None and self._reader.stdout is not None
        reported = 0
        for line in self._reader.stdout:
            done = int(line)
            if done <= reported or done >= self.total:
                continue  # the last image is said by extract_features, with the whole time
            reported = done
            seconds = time.perf_counter() - self._start
            log.info(
                "SIFT features: %d/%d images in %s (%.1f s/image), ETA %s",
                done,
                self.total,
                format_duration(seconds),
                seconds / done,
                format_duration(seconds / done * (self.total - done)),
            )


def database_keypoint_counts(database_path: str | os.PathLike) -> dict[str, int]:
    """Image name -> number of SIFT keypoints, for every image the database holds."""
    pycolmap = import_pycolmap()
    database = pycolmap.Database.open(str(database_path))
    try:
        images = database.read_all_images()
        return {image.name: int(database.num_keypoints_for_image(image.image_id)) for image in images}
    finally:
        database.close()


def database_image_names(database_path: str | os.PathLike) -> dict[str, int]:
    """Image name -> image id, as stored in the database."""
    pycolmap = import_pycolmap()
    database = pycolmap.Database.open(str(database_path))
    try:
        return {image.name: int(image.image_id) for image in database.read_all_images()}
    finally:
        database.close()


def match_pairs(database_path: str | os.PathLike, pairs_path: str | os.PathLike, options: ColmapOptions) -> float:
    """Match and geometrically verify exactly the pairs in ``pairs_path``; returns seconds.

    Every name in the file must be in the database (COLMAP would only log and skip it,
    which silently shrinks the pair budget), otherwise ValueError names file and image.
    """
    from covis_lightning.pairs.pairs_file import read_pairs

    pycolmap = import_pycolmap()
    known = database_image_names(database_path)
    for a, b in read_pairs(pairs_path):
        for name in (a, b):
            if name not in known:
                raise ValueError(
                    f"pairs file {pairs_path} names image {name!r}, which is not in the COLMAP database {database_path}"
                )
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    matching.num_threads = options.num_threads
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = str(pairs_path)
    verification = pycolmap.TwoViewGeometryOptions()
    verification.min_num_inliers = options.min_num_inliers
    verification.ransac.random_seed = options.seed
    start = time.perf_counter()
    pycolmap.match_image_pairs(
        database_path,
        matching_options=matching,
        pairing_options=pairing,
        verification_options=verification,
        device=pycolmap.Device.cpu,
    )
    return time.perf_counter() - start


def verified_pairs(
    database_path: str | os.PathLike, pairs: Sequence[NamePair], min_num_inliers: int = 15
) -> list[bool]:
    """For each pair tried, whether COLMAP verified it (valid geometry, >= min inliers)."""
    pycolmap = import_pycolmap()
    ids = database_image_names(database_path)
    database = pycolmap.Database.open(str(database_path))
    try:
        pair_ids, geometries = database.read_two_view_geometries()
    finally:
        database.close()
    # compared as numbers: a geometry read back from the database holds its config as a plain int
    # (pycolmap 4.2), whose str() is "1", never a name (DEGENERATE pairs were counted as verified)
    configurations = pycolmap.TwoViewGeometryConfiguration
    invalid = {int(getattr(configurations, name)) for name in _INVALID_CONFIGS}
    good = set()
    for pair_id, geometry in zip(pair_ids, geometries):
        if int(geometry.config) not in invalid and len(geometry.inlier_matches) >= min_num_inliers:
            good.add(int(pair_id))
    return [int(pycolmap.image_pair_to_pair_id(ids[a], ids[b])) in good for a, b in pairs]


def map_incremental(
    database_path: str | os.PathLike,
    image_root: str | os.PathLike,
    output_dir: str | os.PathLike,
    options: ColmapOptions,
) -> tuple[dict, float]:
    """Incremental mapping; returns ({model index: Reconstruction}, seconds)."""
    pycolmap = import_pycolmap()
    output_dir = Path(output_dir)
    if output_dir.exists():
        shutil.rmtree(output_dir)
    output_dir.mkdir(parents=True)
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.min_model_size = options.min_model_size
    mapping.num_threads = options.num_threads
    mapping.random_seed = options.seed
    mapping.min_num_matches = options.min_num_inliers
    start = time.perf_counter()
    models = pycolmap.incremental_mapping(database_path, image_root, output_dir, options=mapping)
    return dict(models), time.perf_counter() - start


def match_and_map(
    features_database: str | os.PathLike,
    image_root: str | os.PathLike,
    image_names: Sequence[str],
    pairs: Sequence[NamePair],
    work_dir: str | os.PathLike,
    options: ColmapOptions,
    time_extract_s: float = 0.0,
) -> SfMStats:
    """Run one method: copy the scene's feature database, match ``pairs``, map, collect stats.

    ``work_dir`` receives ``pairs.txt``, ``database.db`` and ``sparse/{k}/`` (COLMAP models).
    """
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    database = work_dir / "database.db"
    remove_database(database)  # with a killed run's -wal beside it, SQLite would replay old matches
    shutil.copyfile(features_database, database)
    pairs_path = work_dir / "pairs.txt"
    n_pairs = write_pairs(pairs_path, pairs)
    from covis_lightning.pairs.pairs_file import read_pairs

    tried = read_pairs(pairs_path)  # deduplicated, exactly what COLMAP is given
    time_match = match_pairs(database, pairs_path, options) if n_pairs else 0.0
    verified = verified_pairs(database, tried, options.min_num_inliers) if n_pairs else []
    models, time_map = map_incremental(database, image_root, work_dir / "sparse", options)
    best_key, best = None, None
    for key, model in models.items():
        if best is None or model.num_reg_images() > best.num_reg_images():
            best_key, best = key, model
    extra = {}
    # COLMAP keeps its only model even when it is smaller than min_model_size: it is no model then
    if best is not None and best.num_reg_images() < options.min_model_size:
        extra["small_model_dir"] = str(work_dir / "sparse" / str(best_key))
    stats = SfMStats(
        n_images=len(image_names),
        n_pairs=n_pairs,
        verified_pairs=int(sum(verified)),
        verification_ratio=(sum(verified) / n_pairs) if n_pairs else float("nan"),
        registered_images=int(best.num_reg_images()) if best is not None else 0,
        points3d=int(best.num_points3D()) if best is not None else 0,
        # COLMAP reports 0.0 for a model without points; that is "undefined", not "perfect"
        mean_reproj_error=(
            float(best.compute_mean_reprojection_error())
            if best is not None and best.num_points3D() > 0
            else float("nan")
        ),
        n_models=len(models),
        time_extract_s=time_extract_s,
        time_match_s=time_match,
        time_map_s=time_map,
        time_s=time_extract_s + time_match + time_map,
        model_dir=str(work_dir / "sparse" / str(best_key)) if best is not None and not extra else "",
        extra=extra,
    )
    log.info(
        "  %d/%d pairs verified, %d/%d images registered, %d points, reproj %.3f px, %.1f s",
        stats.verified_pairs,
        n_pairs,
        stats.registered_images,
        stats.n_images,
        stats.points3d,
        stats.mean_reproj_error,
        stats.time_s,
    )
    return stats
