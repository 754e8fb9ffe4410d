"""``python -m covis_lightning.sfm reconstruct``: a folder of photos + a pair list -> one model.

    python -m covis_lightning.sfm reconstruct --images PHOTOS --pairs PRED/PHOTOS/pairs.txt --out OUT

Steps (pycolmap, CPU): SIFT features of every image of the folder (the folder listing of
:func:`covis_lightning.data.reader.list_images`, the same images and names predict scored),
matching + geometric verification of EXACTLY the pairs in ``--pairs`` (all pairs when none
is given), incremental mapping, and the largest model exported to ``OUT/model/`` (COLMAP's
binary ``cameras.bin``, ``images.bin``, ``points3D.bin``). ``OUT/summary.json`` holds the
figures of the printed summary. Every stage is reused by ``--resume`` only when its inputs
are unchanged (:mod:`covis_lightning.sfm.stages`).

Output layout: ``OUT/features.db`` (+ ``features.json``), ``OUT/work`` (the pairs file
COLMAP got, the matched database, every model under ``sparse/``, ``stats.json``),
``OUT/model/`` (+ its ``MANIFEST.json``, which carries the summary), ``OUT/summary.json``.
``OUT/model/`` and ``OUT/summary.json`` are replaced so that a kill at any point leaves the
previous pair or the new one (:func:`publish`, :func:`settle_interrupted_publish`).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path

from covis_lightning.data.reader import list_images
from covis_lightning.errors import IncompleteOutputError
from covis_lightning.io import (
    MANIFEST_NAME,
    atomic_write_json,
    check_manifest,
    remove_stale_staging,
    staged_dir,
)
from covis_lightning.pairs.pairs_file import read_pairs
from covis_lightning.pairs.selection import all_pairs
from covis_lightning.sfm.colmap import (
    ColmapOptions,
    extract_features,
    feature_inputs,
    image_facts,
    match_and_map,
    resolve_camera_mode,
)
from covis_lightning.sfm.stages import digest, forget, reusable, save_record

log = logging.getLogger(__name__)


def _pairs_for(images: Path, names: list[str], pairs_path: Path | None) -> list[tuple[str, str]]:
    """The name pairs to match; every name must be an image of the folder listing."""
    if pairs_path is None:
        log.info("no --pairs: matching all %d pairs of %d images", len(all_pairs(len(names))), len(names))
        return [(names[i], names[j]) for i, j in all_pairs(len(names))]
    if not pairs_path.is_file():
        raise FileNotFoundError(f"pairs file not found: {pairs_path}")
    pairs = read_pairs(pairs_path)
    if not pairs:
        raise ValueError(f"pairs file {pairs_path} lists no pairs")
    # checked here, before any feature extraction, and named after the user's file (not the
    # copy under OUT/work that COLMAP is given)
    selfs = sorted({a for a, b in pairs if a == b})
    if selfs:
        raise ValueError(f"pairs file {pairs_path} pairs {len(selfs)} image(s) with itself: {', '.join(selfs[:10])}")
    first: dict[frozenset[str], tuple[str, str]] = {}
    for pair in pairs:
        first.setdefault(frozenset(pair), pair)  # the first of (a, b) / (b, a) is kept, in file order
    unique = list(first.values())
    if len(unique) < len(pairs):
        log.warning(
            "pairs file %s: %d duplicate pair(s) ((a, b) twice or (b, a) after (a, b)) dropped, %d left",
            pairs_path,
            len(pairs) - len(unique),
            len(unique),
        )
        pairs = unique
    known = set(names)
    unknown = sorted({n for pair in pairs for n in pair if n not in known})
    if unknown:
        raise ValueError(
            f"pairs file {pairs_path} names {len(unknown)} image(s) that are not in {images} "
            f"(top-level {', '.join(names[:3])}, ...): {', '.join(unknown[:10])}"
        )
    unpaired = sorted(known - {n for pair in pairs for n in pair})
    if unpaired:
        log.warning(
            "%d image(s) of %s are in no pair of %s and cannot be registered: %s",
            len(unpaired),
            images,
            pairs_path,
            ", ".join(unpaired[:10]),
        )
    return pairs


# Files only a reconstruct writes: an --out holding one of them is an earlier run's output.
OUTPUT_MARKERS = ("features.db", "features.json", "summary.json")


def check_out_dir(out: Path) -> None:
    """Refuse an --out that holds files no reconstruct wrote: the run replaces OUT/model/ and
    OUT/work whole, so ``--out .`` in a project with its own ``model/`` would delete it."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not any((out / m).exists() for m in OUTPUT_MARKERS):
        raise ValueError(
            f"--out {out} holds files that no reconstruct wrote (none of {', '.join(OUTPUT_MARKERS)}); "
            "reconstruct replaces its model/ and work/ folders, so give a new or empty folder "
            "(or an earlier reconstruct's output)"
        )


def reconstruct(
    images: str | Path,
    out: str | Path,
    pairs: str | Path | None = None,
    options: ColmapOptions | None = None,
    resume: bool = False,
) -> dict:
    """Features, matching of the listed pairs, mapping; returns the summary (also OUT/summary.json)."""
    start = time.perf_counter()
    images, out = Path(images), Path(out)
    options = options or ColmapOptions()
    check_out_dir(out)
    settle_interrupted_publish(out)
    names = list_images(images)
    name_pairs = _pairs_for(images, names, Path(pairs) if pairs is not None else None)
    facts = image_facts(images, names)
    mode, why = resolve_camera_mode(options.camera_mode, facts)

    database, features_record = out / "features.db", out / "features.json"
    inputs = feature_inputs(facts, options)
    record = reusable(features_record, inputs, "features") if resume and database.is_file() else None
    reused = []  # the stages this run took from an earlier one (the summary's time line says so)
    if record is not None:
        time_extract = float(record["time_extract_s"])
        reused.append("features")
    else:
        log.info("extracting SIFT features of %d images in %s", len(names), images)
        forget(features_record)
        time_extract = extract_features(images, names, database, options, facts=facts)
        save_record(features_record, inputs, {"time_extract_s": time_extract, "n_images": len(names)})

    work = out / "work"
    stage_inputs = {
        "features": digest(inputs),
        "pairs": digest(name_pairs),
        "n_pairs": len(name_pairs),
        "matching": {
            "min_num_inliers": options.min_num_inliers,
            "min_model_size": options.min_model_size,
            "seed": options.seed,
        },
    }
    record = reusable(work / "stats.json", stage_inputs, "matching + mapping") if resume else None
    if record is not None:
        stats = record["stats"]
        reused.append("matching + mapping")
    else:
        log.info("matching %d pairs and mapping", len(name_pairs))
        forget(work / "stats.json")
        stats = match_and_map(database, images, names, name_pairs, work, options, time_extract).to_dict()
        save_record(work / "stats.json", stage_inputs, {"stats": stats})

    model = out / "model"
    summary = {
        "images": str(images),
        "pairs_file": str(pairs) if pairs is not None else None,
        "n_images": len(names),
        "camera_mode": mode,
        "camera_mode_reason": why,
        "n_pairs": stats["n_pairs"],
        "verified_pairs": stats["verified_pairs"],
        "registered_images": stats["registered_images"],
        "n_models": stats["n_models"],
        "points3d": stats["points3d"],
        "mean_reproj_error": stats["mean_reproj_error"],
        "time_extract_s": stats["time_extract_s"],
        "time_match_s": stats["time_match_s"],
        "time_map_s": stats["time_map_s"],
        "time_s": time.perf_counter() - start,
        "reused": reused,
        "model": str(model) if stats["model_dir"] else None,
        "model_note": _model_note(stats, options),
    }
    publish(out, stats["model_dir"], summary)
    return summary


def _same_json(a: object, b: object) -> bool:
    """Equal as JSON text (NaN equals NaN, as it reads back)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _read_json(path: Path) -> object:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def publish(out: Path, model_dir: str, summary: dict) -> None:
    """Replace ``OUT/model/`` and ``OUT/summary.json`` so that a kill at any point leaves the
    previous model and summary or the new ones (see :func:`settle_interrupted_publish`).

    With a model: it is copied into a staging folder beside ``OUT/model`` whose MANIFEST.json
    (written last, ``io.staged_dir``) lists its files and carries ``summary``; the staging
    folder is swapped in whole by one rename, and summary.json is written after it. Without
    one: summary.json (``model: null``) is written first, then the previous model is renamed
    aside and deleted, so no half-deleted model ever sits at ``OUT/model``.
    """
    model, summary_path = out / "model", out / "summary.json"
    if model_dir:
        with staged_dir(model, metadata={"summary": summary}) as staging:
            for file in sorted(Path(model_dir).iterdir()):
                shutil.copy2(file, staging / file.name)
        atomic_write_json(summary_path, summary)
        return
    atomic_write_json(summary_path, summary)
    if model.exists():
        # the prefix io.remove_stale_staging clears, so a kill mid-delete leaves nothing behind
        aside = Path(tempfile.mkdtemp(prefix=f".{model.name}.old-", dir=out))
        os.rename(model, aside)
        shutil.rmtree(aside)


def settle_interrupted_publish(out: Path) -> None:
    """Finish what a killed :func:`publish` left: staging copies beside ``OUT/model`` are
    removed, and a summary.json that does not describe the model beside it (a kill between the
    swap and the summary write, or between the summary write and the old model's removal) is
    rewritten from the summary that model's MANIFEST.json carries. Run first by every reconstruct."""
    model, summary_path = out / "model", out / "summary.json"
    if not model.exists():  # killed between the two renames of io.staged_dir's fallback swap
        for old in sorted(out.glob(f".{model.name}.old-*")):
            try:
                check_manifest(old, hashes=False)
            except IncompleteOutputError:
                continue  # a model half deleted: never put back
            os.rename(old, model)
            break
    remove_stale_staging(model)
    manifest = _read_json(model / MANIFEST_NAME)
    if not isinstance(manifest, dict) or not isinstance(manifest.get("summary"), dict):
        return  # no model, or one an earlier version wrote
    if _same_json(manifest["summary"], _read_json(summary_path)):
        return
    atomic_write_json(summary_path, manifest["summary"])
    log.warning(
        "%s did not describe the model in %s (a reconstruct was killed while replacing them); rewritten from %s",
        summary_path,
        model,
        model / MANIFEST_NAME,
    )


def _model_note(stats: dict, options: ColmapOptions) -> str | None:
    """Why there is no model to export, or None when there is one."""
    if stats["model_dir"]:
        return None
    small = (stats.get("extra") or {}).get("small_model_dir")
    if small:  # COLMAP keeps its only model even below min_model_size
        return (
            f"the largest model registers {stats['registered_images']} images, fewer than "
            f"min_model_size {options.min_model_size}; not exported (COLMAP's model is in {small})"
        )
    return f"no model of at least min_model_size {options.min_model_size} images"


def _time_line(summary: dict) -> str:
    """Wall time of this run, then each stage's: measured, or reused with the time it saved."""
    reused = summary.get("reused") or []
    if "features" in reused:
        features = f"features reused ({summary['time_extract_s']:.1f} s saved)"
    else:
        features = f"features {summary['time_extract_s']:.1f} s"
    if "matching + mapping" in reused:
        matching = f"matching + mapping reused ({summary['time_match_s'] + summary['time_map_s']:.1f} s saved)"
    else:
        matching = f"matching {summary['time_match_s']:.1f} s, mapping {summary['time_map_s']:.1f} s"
    return f"{summary['time_s']:.1f} s ({features}, {matching})"


def format_summary(summary: dict) -> str:
    """The one-screen summary printed by the command."""
    model = summary["model"] or f"none ({summary.get('model_note') or 'no model of at least min_model_size images'})"
    ratio = summary["verified_pairs"] / summary["n_pairs"] if summary["n_pairs"] else float("nan")
    return "\n".join(
        [
            f"reconstruction of {summary['images']}",
            f"  registered images  {summary['registered_images']} of {summary['n_images']}"
            f" (largest of {summary['n_models']} model(s))",
            f"  3D points          {summary['points3d']}",
            f"  reprojection error {summary['mean_reproj_error']:.3f} px (mean)",
            f"  pairs              {summary['n_pairs']} matched, {summary['verified_pairs']} verified ({ratio:.0%})",
            f"  camera mode        {summary['camera_mode']} ({summary['camera_mode_reason']})",
            f"  time               {_time_line(summary)}",
            f"  model              {model}",
        ]
    )
