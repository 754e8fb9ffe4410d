"""The supplement's SfM experiment: per scene, COLMAP with several pair-selection methods.

Every method except exhaustive turns a score matrix into pairs with the SAME selection
policy and budget (``budget_count(N, budget)`` pairs), so only the scores differ:
- ``exhaustive``: all N(N-1)/2 pairs, through the same imported-pairs matcher as the
  others, so the pair list is the only thing that differs between methods.
- ``random``: seeded uniform random scores (seed = ``seed`` + CRC32 of the scene name).
- ``covggt``: Co-VGGT's scores from ``predict``. When predict's ``pairs.txt`` was made
  with the row's policy and budget (predict's ``predict.json`` says so) that file is used
  as is; otherwise the pairs are re-selected from ``scores.npy`` and the log says why,
  among the scored pairs only (NaN: a pair predict's candidate stage did not score).
- ``retrieval``: global-descriptor cosine (see :mod:`covis_lightning.sfm.retrieval`).

Policies (``policies``, any of :data:`COMPARE_POLICIES`): ``topk_percent`` (the paper's
top-k %) and ``mst_budget`` (maximum spanning tree first, then the best pairs up to the
budget). Each (method, policy) is one row, labelled with its policy.

Time is split in two: ``choose_s`` (choosing the pairs: predict's share of its wall time
for Co-VGGT, descriptors + selection for retrieval, selection for random; 0 for
exhaustive) and ``match_map_s`` (COLMAP: extraction + matching + mapping).

Outputs under ``out``: ``results.csv`` (one row per scene, method and policy),
``results.md`` (mean +- std table and per-scene table), and ``work/{scene}/`` with the
scene's ``features.db`` and per row ``{method}-{policy}/`` with the pairs file, the COLMAP
database and models, and ``stats.json``. With ``resume`` a stage is reused only when its
inputs are unchanged (:mod:`covis_lightning.sfm.stages`).
"""

from __future__ import annotations

import json
import logging
import math
import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from covis_lightning.pairs.pairs_file import read_pairs
from covis_lightning.pairs.selection import (
    all_pairs,
    is_connected,
    random_scores,
    select_pairs,
    select_scored_pairs,
)
from covis_lightning.sfm.colmap import (
    ColmapOptions,
    SfMStats,
    extract_features,
    feature_inputs,
    image_facts,
    match_and_map,
)
from covis_lightning.sfm.retrieval import RetrievalConfig, describe, retrieval_scores
from covis_lightning.sfm.scenes import (
    Scene,
    discover_scenes,
    group_scenes,
    load_scene_scores,
    scene_scores_folder,
)
from covis_lightning.sfm.stages import digest, forget, reusable, save_record

log = logging.getLogger(__name__)

METHODS = ("exhaustive", "random", "covggt", "retrieval")
COMPARE_POLICIES = ("topk_percent", "mst_budget")
PREDICT_SUMMARY = "predict.json"  # predict's summary beside the graph folders


@dataclass
class ExperimentConfig:
    scenes: list[str]
    out: str
    scores: str | None = None  # predict output dir (per scene {name}/scores.npy)
    budget: float = 0.3
    policies: list[str] = field(default_factory=lambda: ["topk_percent"])  # for every method but exhaustive
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    seed: int = 0
    max_scenes: int | None = None
    scene_filter: list[str] | None = None  # keep scenes whose base name (before '-') is listed
    scene_grouping: str = "graph"  # "floor": one scene per floor, its graphs' views merged (scenes.group_scenes)
    resume: bool = False
    colmap: ColmapOptions = field(default_factory=ColmapOptions)
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)


@dataclass
class Choice:
    """The pairs one row matches and how they were chosen."""

    pairs: list[tuple[int, int]]
    selection: str  # human-readable, for the report
    choose_s: float  # seconds spent choosing them (nan: unknown)


def _base_scene(name: str) -> str:
    return name.split("/")[0].rsplit("-", 1)[0]


def select_scenes(config: ExperimentConfig) -> list[Scene]:
    scenes = group_scenes(discover_scenes(config.scenes), config.scene_grouping)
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


def read_predict_summary(scores_dir: str | Path | None) -> dict:
    """predict's ``predict.json`` (policy, budget, wall time, per-graph pair counts), or {}."""
    if not scores_dir:
        return {}
    path = Path(scores_dir) / PREDICT_SUMMARY
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        log.warning("ignoring unreadable %s: %s", path, err)
        return {}


def _predict_share_s(summary: dict, scene: Scene) -> float:
    """This scene's share of predict's wall time (by pairs scored), nan when unknown."""
    graphs = summary.get("graphs") or {}
    total_s = summary.get("time_s")
    mine = (graphs.get(scene.name) or {}).get("pairs_scored")
    everything = sum(int(g.get("pairs_scored") or 0) for g in graphs.values())
    if total_s is None or not mine or not everything:
        return float("nan")
    return float(total_s) * int(mine) / everything


def _covggt_choice(scene: Scene, policy: str, config: ExperimentConfig, scores: np.ndarray, summary: dict) -> Choice:
    """Predict's pairs.txt when it was made with this policy and budget, else re-selected."""
    predict_s = _predict_share_s(summary, scene)
    folder = scene_scores_folder(config.scores, scene)
    pairs_file = folder / "pairs.txt" if folder is not None else None
    if pairs_file is not None and pairs_file.is_file():
        made_with = (summary.get("policy"), summary.get("budget"))
        if made_with == (policy, config.budget):
            index = {name: k for k, name in enumerate(scene.image_names)}
            named = read_pairs(pairs_file)
            unknown = sorted({n for pair in named for n in pair if n not in index})
            if unknown:
                raise ValueError(f"{pairs_file} names images that scene {scene.name} does not have: {unknown[:5]}")
            pairs = [(min(index[a], index[b]), max(index[a], index[b])) for a, b in named]
            return Choice(pairs, f"predict's pairs.txt ({policy}, budget {config.budget:g})", predict_s)
        log.info(
            "%s: predict's %s was made with %s; the %s row at budget %g re-selects from scores.npy",
            scene.name,
            pairs_file,
            f"policy {made_with[0]}, budget {made_with[1]}" if summary else f"unknown settings (no {PREDICT_SUMMARY})",
            policy,
            config.budget,
        )
    start = time.perf_counter()
    pairs = select_scored_pairs(scores, policy, config.budget)  # NaN: not scored, never chosen
    return Choice(pairs, f"predict scores.npy, {policy}", predict_s + (time.perf_counter() - start))


def choose_pairs(
    method: str,
    policy: str,
    scene: Scene,
    config: ExperimentConfig,
    scores: np.ndarray | None,
    summary: dict,
    retrieval_cache: dict,
) -> Choice:
    """The pairs of one row (method x policy) on ``scene``."""
    n = scene.n_images
    if method == "exhaustive":
        return Choice(all_pairs(n), "all pairs", 0.0)
    if method == "random":
        start = time.perf_counter()
        seed = config.seed + zlib.crc32(scene.name.encode("utf-8"))
        pairs = select_pairs(random_scores(n, seed), policy, config.budget)
        return Choice(pairs, f"random scores (seed {config.seed}), {policy}", time.perf_counter() - start)
    if method == "covggt":
        assert scores is not None
        return _covggt_choice(scene, policy, config, scores, summary)
    if method == "retrieval":
        if "sims" not in retrieval_cache:  # descriptors once per scene, shared by every policy
            start = time.perf_counter()
            paths = [scene.image_root / name for name in scene.image_names]
            retrieval_cache["sims"] = retrieval_scores(paths, config.retrieval)  # load_image keeps PIL's warning quiet
            retrieval_cache["seconds"] = time.perf_counter() - start
        start = time.perf_counter()
        pairs = select_pairs(retrieval_cache["sims"], policy, config.budget)
        seconds = retrieval_cache["seconds"] + time.perf_counter() - start
        return Choice(pairs, f"{describe(config.retrieval)}, {policy}", seconds)
    raise ValueError(f"unknown method {method!r}; choose from {METHODS}")


def scene_features(scene: Scene, work: Path, config: ExperimentConfig) -> tuple[Path, float, str]:
    """Extract once per scene -> (database, seconds, key of the features' inputs)."""
    database, record_path = work / "features.db", work / "features.json"
    facts = image_facts(scene.image_root, scene.image_names)
    inputs = feature_inputs(facts, config.colmap)
    if config.resume and database.is_file():
        record = reusable(record_path, inputs, f"{scene.name} features")
        if record is not None:
            return database, float(record["time_extract_s"]), digest(inputs)
    forget(record_path)  # before the database is rewritten: a kill mid-way leaves no stale record
    seconds = extract_features(scene.image_root, scene.image_names, database, config.colmap, facts=facts)
    save_record(record_path, inputs, {"time_extract_s": seconds, "n_images": scene.n_images})
    return database, seconds, digest(inputs)


def _check_scores_found(scenes: list[Scene], root: Path, found: dict) -> None:
    """--scores that matches no scene is a mistake (often one folder level off), not a warning."""
    if any(v is not None for v in found.values()):
        return
    elsewhere = sorted(str(p.parent.relative_to(root)) for p in root.rglob("scores.npy")) if root.is_dir() else []
    raise ValueError(
        f"--scores {root}: no score matrix for any of the {len(scenes)} scene(s); expected "
        f"{root}/{scenes[0].name}/scores.npy"
        + (f"; scores.npy found under {elsewhere[:3]} (is --scores one level off?)" if elsewhere else "")
    )


def row_label(method: str, policy: str) -> str:
    return method if method == "exhaustive" else f"{method}-{policy}"


def run_experiment(config: ExperimentConfig) -> list[dict]:
    """Run every method x policy on every scene; returns the result rows (also written to disk)."""
    from covis_lightning.sfm.report import write_reports

    unknown = sorted(set(config.methods) - set(METHODS))
    if unknown:
        raise ValueError(f"unknown methods {unknown}; choose from {METHODS}")
    bad = sorted(set(config.policies) - set(COMPARE_POLICIES))
    if bad or not config.policies:
        raise ValueError(f"policies must be among {COMPARE_POLICIES} (budgeted), got {config.policies}")
    methods = list(config.methods)
    if "covggt" in methods and not config.scores:
        log.warning("no --scores given: the Co-VGGT method is skipped")
        methods.remove("covggt")
    scenes = []
    for scene in select_scenes(config):
        if scene.n_images < 2:
            log.warning("%s has %d image(s); skipped", scene.name, scene.n_images)
        else:
            scenes.append(scene)
    summary: dict = {}
    scores_of: dict[str, np.ndarray | None] = {}
    if "covggt" in methods and config.scores:  # (methods has no covggt without --scores, see above)
        summary = read_predict_summary(config.scores)
        scores_of = {s.name: load_scene_scores(config.scores, s) for s in scenes}
        _check_scores_found(scenes, Path(config.scores), scores_of)
    out = Path(config.out)
    log.info(
        "SfM experiment: %d scenes x methods %s x policies %s, budget %.0f%%, retrieval descriptor %s",
        len(scenes),
        methods,
        config.policies,
        100 * config.budget,
        describe(config.retrieval),
    )
    rows: list[dict] = []
    for s_idx, scene in enumerate(scenes, start=1):
        work = out / "work" / scene.slug
        scores = scores_of.get(scene.name)
        log.info(
            "[%d/%d] %s: %d images, %d pairs",
            s_idx,
            len(scenes),
            scene.name,
            scene.n_images,
            len(all_pairs(scene.n_images)),
        )
        features_db, time_extract, features_key = scene_features(scene, work, config)
        retrieval_cache: dict = {}
        for method in methods:
            if method == "covggt" and scores is None:
                continue
            for policy in ["all"] if method == "exhaustive" else config.policies:
                rows.append(
                    _run_row(
                        scene,
                        method,
                        policy,
                        config,
                        scores,
                        summary,
                        retrieval_cache,
                        work,
                        features_db,
                        time_extract,
                        features_key,
                    )
                )
        # after every scene, so an interrupted run still leaves its tables
        write_reports(rows, out, config_summary(config))
    return rows


def _run_row(
    scene: Scene,
    method: str,
    policy: str,
    config: ExperimentConfig,
    scores: np.ndarray | None,
    summary: dict,
    retrieval_cache: dict,
    work: Path,
    features_db: Path,
    time_extract: float,
    features_key: str,
) -> dict:
    label = row_label(method, policy)
    choice = choose_pairs(method, policy, scene, config, scores, summary, retrieval_cache)
    name_pairs = [(scene.image_names[i], scene.image_names[j]) for i, j in choice.pairs]
    budget = 1.0 if method == "exhaustive" else config.budget
    inputs = {
        "features": features_key,
        "pairs": digest(name_pairs),
        "n_pairs": len(name_pairs),
        "method": method,
        "policy": policy,
        "budget": budget,
        "selection": choice.selection,
        "matching": {
            "min_num_inliers": config.colmap.min_num_inliers,
            "min_model_size": config.colmap.min_model_size,
            "seed": config.colmap.seed,
        },
    }
    method_dir = work / label
    if config.resume:
        record = reusable(method_dir / "stats.json", inputs, f"{scene.name} {label}")
        if record is not None:
            return record["row"]
    log.info("  %s (%s): %d pairs", label, choice.selection, len(choice.pairs))
    forget(method_dir / "stats.json")
    stats: SfMStats = match_and_map(
        features_db, scene.image_root, scene.image_names, name_pairs, method_dir, config.colmap, time_extract
    )
    match_map = stats.time_s
    row = {
        "scene": scene.name,
        "method": method,
        "policy": policy,
        "budget": budget,
        "selection": choice.selection,
        "pairs_connected": is_connected(scene.n_images, choice.pairs),
        **{k: v for k, v in stats.to_dict().items() if k not in ("extra", "time_s")},
        "choose_s": choice.choose_s,
        "match_map_s": match_map,
        "time_s": choice.choose_s + match_map if math.isfinite(choice.choose_s) else float("nan"),
    }
    save_record(method_dir / "stats.json", inputs, {"row": row})
    return row


def config_summary(config: ExperimentConfig) -> dict:
    """The settings printed at the top of the markdown report."""
    from covis_lightning.sfm.colmap import import_pycolmap

    version = import_pycolmap().__version__
    return {
        "budget": config.budget,
        "policies": config.policies,
        "seed": config.seed,
        "scores": config.scores,
        "retrieval": describe(config.retrieval),
        "pycolmap": version,
        "colmap": asdict(config.colmap),
    }
