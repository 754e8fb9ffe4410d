"""The supplement's SfM experiment: per scene, COLMAP with several pair-selection methods.

Methods (all but exhaustive match the same number of pairs, ``budget_count(N, budget)``):
- ``exhaustive``: all N(N-1)/2 pairs, through the same imported-pairs matcher as the
  others, so the pair list is the only thing that differs between methods.
- ``random``: a seeded random subset (seed = ``seed`` + CRC32 of the scene name, so each
  scene gets its own reproducible draw).
- ``covggt``: Co-VGGT's score matrix from ``predict`` with ``policy`` (``topk_percent`` by
  default, as in the paper; ``mst_budget`` keeps the pair graph connected).
- ``retrieval``: global-descriptor cosine (see :mod:`covis_lightning.sfm.retrieval`),
  top-k% at the same budget.

Outputs under ``out``: ``results.csv`` (one row per scene and method), ``results.md``
(mean +- std table and per-scene table), and ``work/{scene}/{method}/`` with the pairs
file, the COLMAP database and models, and ``stats.json`` (reused with ``resume``).
"""

from __future__ import annotations

import json
import logging
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from covis_lightning.io import atomic_write_json
from covis_lightning.sfm.colmap import ColmapOptions, SfMStats, extract_features, match_and_map
from covis_lightning.sfm.retrieval import RetrievalConfig, describe, retrieval_scores
from covis_lightning.sfm.scenes import Scene, discover_scenes, load_scene_scores
from covis_lightning.sfm.selection import all_pairs, is_connected, random_pairs, select_pairs

log = logging.getLogger(__name__)

METHODS = ("exhaustive", "random", "covggt", "retrieval")


@dataclass
class ExperimentConfig:
    scenes: list[str]
    out: str
    scores: str | None = None  # predict output dir (per scene {name}/scores.npy)
    budget: float = 0.3
    policy: str = "topk_percent"  # Co-VGGT selection policy
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    seed: int = 0
    max_scenes: int | None = None
    scene_filter: list[str] | None = None  # keep scenes whose base name (before '-') is listed
    resume: bool = False
    colmap: ColmapOptions = field(default_factory=ColmapOptions)
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)


def _base_scene(name: str) -> str:
    return name.split("/")[0].rsplit("-", 1)[0]


def select_scenes(config: ExperimentConfig) -> list[Scene]:
    scenes = discover_scenes(config.scenes)
    if config.scene_filter:
        wanted = set(config.scene_filter)
        scenes = [s for s in scenes if _base_scene(s.name) in wanted or s.name in wanted]
        matched = {s.name for s in scenes} | {_base_scene(s.name) for s in scenes}
        missing = sorted(wanted - matched)
        if missing:
            log.warning("scene_filter entries with no scene under %s: %s", config.scenes, missing)
    if config.max_scenes is not None:
        scenes = scenes[: config.max_scenes]
    if not scenes:
        raise ValueError(
            f"no scenes left in {config.scenes} after filter {config.scene_filter} and max_scenes {config.max_scenes}"
        )
    return scenes


def method_pairs(
    method: str, scene: Scene, config: ExperimentConfig, scores: np.ndarray | None
) -> tuple[list[tuple[int, int]], str]:
    """Index pairs of ``method`` on ``scene`` and a short description of the selection."""
    n = scene.n_images
    if method == "exhaustive":
        return all_pairs(n), "all pairs"
    if method == "random":
        seed = config.seed + zlib.crc32(scene.name.encode("utf-8"))
        return random_pairs(n, config.budget, seed), f"random seed {config.seed}"
    if method == "covggt":
        assert scores is not None
        return select_pairs(scores, config.policy, config.budget), f"predict scores, {config.policy}"
    if method == "retrieval":
        paths = [scene.image_root / name for name in scene.image_names]
        sims = retrieval_scores(paths, config.retrieval)
        return select_pairs(sims, "topk_percent", config.budget), describe(config.retrieval)
    raise ValueError(f"unknown method {method!r}; choose from {METHODS}")


def _scene_features(scene: Scene, work: Path, config: ExperimentConfig) -> tuple[Path, float]:
    """Extract once per scene; cached with its wall time in features.json when resuming."""
    database, meta = work / "features.db", work / "features.json"
    if config.resume and database.is_file() and meta.is_file():
        return database, float(json.loads(meta.read_text())["time_extract_s"])
    seconds = extract_features(scene.image_root, scene.image_names, database, config.colmap)
    atomic_write_json(meta, {"time_extract_s": seconds, "n_images": scene.n_images})
    return database, seconds


def run_experiment(config: ExperimentConfig) -> list[dict]:
    """Run every method on every scene; returns the result rows (also written to disk)."""
    from covis_lightning.sfm.report import write_reports

    unknown = sorted(set(config.methods) - set(METHODS))
    if unknown:
        raise ValueError(f"unknown methods {unknown}; choose from {METHODS}")
    methods = list(config.methods)
    if "covggt" in methods and not config.scores:
        log.warning("no --scores given: the Co-VGGT method is skipped")
        methods.remove("covggt")
    scenes = select_scenes(config)
    out = Path(config.out)
    log.info(
        "SfM experiment: %d scenes x methods %s, budget %.0f%%, retrieval descriptor %s",
        len(scenes),
        methods,
        100 * config.budget,
        describe(config.retrieval),
    )
    rows: list[dict] = []
    for s_idx, scene in enumerate(scenes, start=1):
        if scene.n_images < 2:
            log.warning("[%d/%d] %s has %d image(s); skipped", s_idx, len(scenes), scene.name, scene.n_images)
            continue
        work = out / "work" / scene.slug
        scores = load_scene_scores(config.scores, scene) if "covggt" in methods else None
        log.info(
            "[%d/%d] %s: %d images, %d pairs",
            s_idx,
            len(scenes),
            scene.name,
            scene.n_images,
            scene.n_images * (scene.n_images - 1) // 2,
        )
        features_db, time_extract = _scene_features(scene, work, config)
        for method in methods:
            if method == "covggt" and scores is None:
                continue
            method_dir = work / method
            stats_file = method_dir / "stats.json"
            if config.resume and stats_file.is_file():
                row = json.loads(stats_file.read_text())
                log.info("  %s: reused %s", method, stats_file)
            else:
                index_pairs, selection = method_pairs(method, scene, config, scores)
                log.info("  %s (%s): %d pairs", method, selection, len(index_pairs))
                name_pairs = [(scene.image_names[i], scene.image_names[j]) for i, j in index_pairs]
                stats: SfMStats = match_and_map(
                    features_db,
                    scene.image_root,
                    scene.image_names,
                    name_pairs,
                    method_dir,
                    config.colmap,
                    time_extract,
                )
                row = {
                    "scene": scene.name,
                    "method": method,
                    "budget": 1.0 if method == "exhaustive" else config.budget,
                    "selection": selection,
                    "pairs_connected": is_connected(scene.n_images, index_pairs),
                    **{k: v for k, v in stats.to_dict().items() if k != "extra"},
                }
                atomic_write_json(stats_file, row)
            rows.append(row)
        # after every scene, so an interrupted run still leaves its tables
        write_reports(rows, out, config_summary(config))
    return rows


def config_summary(config: ExperimentConfig) -> dict:
    """The settings printed at the top of the markdown report."""
    from covis_lightning.sfm.colmap import import_pycolmap

    version = import_pycolmap().__version__
    return {
        "budget": config.budget,
        "policy": config.policy,
        "seed": config.seed,
        "scores": config.scores,
        "retrieval": describe(config.retrieval),
        "pycolmap": version,
        "colmap": asdict(config.colmap),
    }
