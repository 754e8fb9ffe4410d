"""Predict's candidate stage (model/predict_candidates.py): a retrieval shortlist that never drops
a photo, a head that scores only the shortlist, and outputs where unscored pairs are absent."""

from __future__ import annotations

import csv
import json
import logging

import numpy as np
import pytest
from model_helpers import counted_predict, random_photos

from covis_lightning.model.predict_candidates import AUTO_RETRIEVAL_ABOVE, FolderPlan, resolve_candidates
from covis_lightning.model.predict_writer import GraphScoreCollector
from covis_lightning.pairs import candidate_shortlist, is_connected, read_pairs, select_scored_pairs


def _clustered_similarity(seed: int = 0) -> np.ndarray:
    """Two far-apart groups of 6 photos plus one odd photo that is nobody's near neighbour."""
    rng = np.random.default_rng(seed)
    centres = np.eye(8)[:2] * 10
    desc = np.concatenate([centres[0] + rng.normal(size=(6, 8)), centres[1] + rng.normal(size=(6, 8))])
    desc = np.concatenate([desc, np.full((1, 8), -3.0)])
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    return desc @ desc.T


def test_shortlist_never_drops_a_photo_and_keeps_the_graph_connected():
    sim = _clustered_similarity()
    pairs = candidate_shortlist(sim, per_image=2)
    assert {v for pair in pairs for v in pair} == set(range(13))
    assert is_connected(13, pairs)  # each group's nearest stay inside it: the spanning tree joins them
    assert pairs == sorted(set(pairs)) and all(i < j for i, j in pairs)
    assert len(pairs) < 13 * 12 // 2


def test_auto_scores_every_pair_up_to_the_documented_size_and_a_shortlist_above():
    assert AUTO_RETRIEVAL_ABOVE == 32
    assert resolve_candidates("auto", 32)[0] == "all"
    assert resolve_candidates("auto", 33)[0] == "retrieval"
    assert resolve_candidates("all", 500)[0] == "all"


def test_selection_among_scored_pairs_never_returns_an_unscored_pair():
    scores = np.full((5, 5), np.nan)
    np.fill_diagonal(scores, 1.0)
    scored = {(0, 1): 0.9, (1, 2): 0.8, (2, 3): 0.3, (3, 4): 0.2, (0, 4): 0.1}
    for (i, j), p in scored.items():
        scores[i, j] = scores[j, i] = p
    for policy, value in (("mst_budget", 1.0), ("topk_percent", 1.0), ("topk_per_image", 3), ("threshold", 0.0)):
        chosen = select_scored_pairs(scores, policy, value)
        assert set(chosen) <= set(scored) and chosen, policy
    assert set(select_scored_pairs(scores, "mst_budget", 0.1)) == {(0, 1), (1, 2), (2, 3), (3, 4)}


def test_unscored_pairs_are_absent_from_the_outputs(tmp_path):
    names = [f"p{k}.jpg" for k in range(5)]
    candidates = [(0, 1), (1, 2), (2, 3), (3, 4)]
    plan = FolderPlan("photos", names, names, "retrieval", "test", 1, pairs=candidates)
    collector = GraphScoreCollector()
    collector.graphs["photos"] = {
        "names": dict(enumerate(names)),
        "edges": {pair: (0.5 + 0.1 * k, 3) for k, pair in enumerate(candidates)},
    }
    written = collector.write(tmp_path, "mst_budget", 1.0, {"photos": plan})  # the photos are not on disk
    assert not (tmp_path / "photos" / "graph.png").exists() and (tmp_path / "photos" / "graph.json").is_file()
    scores = np.load(tmp_path / "photos" / "scores.npy")
    assert np.isnan(scores[0, 2]) and np.isnan(scores[4, 0])  # absent, not 0
    assert np.isfinite(scores[[i for i, _ in candidates], [j for _, j in candidates]]).all()
    rows = list(csv.DictReader((tmp_path / "photos" / "edges.csv").open()))
    assert [(int(r["i"]), int(r["j"])) for r in rows] == candidates
    assert read_pairs(tmp_path / "photos" / "pairs.txt") == [(names[i], names[j]) for i, j in reversed(candidates)]
    assert written["photos"]["candidates"]["candidate_pairs"] == 4 and written["photos"]["pairs_selected"] == 4


def test_retrieval_predict_scores_only_the_candidates_once_each(tmp_path, caplog):
    photos = random_photos(tmp_path / "photos")
    with caplog.at_level(logging.INFO, logger="covis_lightning.model.predict_candidates"):
        model, scored, patch_views = counted_predict(tmp_path, photos, "retrieval", "pred")
    plan = model.predict_plans["photos"]
    assert sorted(scored) == plan.pairs and len(plan.pairs) < 36  # the head saw the shortlist, each pair once
    assert patch_views == 9  # one patch stage per photo: the descriptor pass's tokens are reused by the pairs
    assert caplog.text.count("predict candidates: retrieval") == 1
    summary = json.loads((tmp_path / "pred" / "predict.json").read_text())
    assert summary["graphs"]["photos"]["pairs_scored"] == len(plan.pairs)
    scores = np.load(tmp_path / "pred" / "photos" / "scores.npy")
    assert int(np.isfinite(scores).sum()) == 9 + 2 * len(plan.pairs)
    graph = json.loads((tmp_path / "pred" / "photos" / "graph.json").read_text())  # the picture's data
    assert [v["name"] for v in graph["views"]] == [f"img{k}.png" for k in range(9)]
    assert sorted((e["i"], e["j"]) for e in graph["edges"]) == plan.pairs  # scored candidates only
    assert (tmp_path / "pred" / "photos" / "graph.png").is_file()
    # the shortlisted pairs get the scores every-pair predict gives them
    _, all_scored, _ = counted_predict(tmp_path, photos, "all", "pred_all")
    assert len(all_scored) == 36
    full = np.load(tmp_path / "pred_all" / "photos" / "scores.npy")
    i, j = np.asarray(plan.pairs).T
    assert scores[i, j] == pytest.approx(full[i, j], abs=1e-5)
