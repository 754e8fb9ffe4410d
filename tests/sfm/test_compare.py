"""The comparison experiment: every method under the same policy, rows labelled with it,
predict's own pairs.txt used when it matches, --resume keyed on the inputs, and a --scores
folder that matches no scene refused before any COLMAP work."""

from __future__ import annotations

import csv
import json
import logging
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from room_helpers import make_room  # noqa: E402

from covis_lightning.pairs.pairs_file import read_pairs, write_pairs  # noqa: E402
from covis_lightning.pairs.selection import is_connected  # noqa: E402
from covis_lightning.sfm.__main__ import main  # noqa: E402

ROOM = dict(n_views=6, width=160, height=120, step_m=0.5, yaw_step_deg=20)


@pytest.fixture()
def scene(tmp_path):
    _, covis = make_room(tmp_path / "data", "Alpha", **ROOM)
    scores = tmp_path / "scores"
    (scores / "Alpha-1" / "0").mkdir(parents=True)
    np.save(scores / "Alpha-1" / "0" / "scores.npy", covis)
    return tmp_path, covis


def _run(tmp, *extra):
    args = ["compare", "--scenes", str(tmp / "data"), "--scores", str(tmp / "scores"), "--out", str(tmp / "out")]
    return main([*args, "--hfov-deg", "90", "--num-threads", "2", *extra])


def _rows(tmp):
    return list(csv.DictReader((tmp / "out" / "results.csv").open()))


def test_every_method_gets_each_policy_and_rows_say_which(scene):
    tmp, _ = scene
    assert _run(tmp, "--methods", "random", "covggt", "--policy", "topk_percent", "mst_budget", "--budget", "0.2") == 0
    rows = _rows(tmp)
    assert [(r["method"], r["policy"]) for r in rows] == [
        ("random", "topk_percent"),
        ("random", "mst_budget"),
        ("covggt", "topk_percent"),
        ("covggt", "mst_budget"),
    ]
    for r in rows:
        pairs = read_pairs(tmp / "out" / "work" / "Alpha-1_0" / f"{r['method']}-{r['policy']}" / "pairs.txt")
        index = {f"best_color_{k}.png": k for k in range(6)}
        connected = is_connected(6, [(index[a], index[b]) for a, b in pairs])
        assert connected == (r["pairs_connected"] == "True")
        if r["policy"] == "mst_budget":  # the spanning tree: 5 pairs > ceil(0.2 * 15) = 3
            assert connected and len(pairs) == 5
        else:
            assert len(pairs) == 3
    markdown = (tmp / "out" / "results.md").read_text()
    for label in (
        "Random (top-k)",
        "Random (spanning tree + top-k)",
        "Co-VGGT (top-k)",
        "Co-VGGT (spanning tree + top-k)",
    ):
        assert f"| {label} | 20% |" in markdown


def test_changed_budget_or_policy_under_resume_changes_the_rows(scene, caplog):
    caplog.set_level(logging.INFO)
    tmp, _ = scene
    assert _run(tmp, "--methods", "covggt", "--budget", "0.2") == 0
    assert [r["n_pairs"] for r in _rows(tmp)] == ["3"]
    assert _run(tmp, "--methods", "covggt", "--budget", "0.2", "--resume") == 0
    assert "covggt-topk_percent: reused" in caplog.text
    assert _run(tmp, "--methods", "covggt", "--budget", "0.5", "--resume") == 0
    assert "recomputing, changed since" in caplog.text and "budget" in caplog.text
    rows = _rows(tmp)
    assert [(r["n_pairs"], r["budget"]) for r in rows] == [("8", "0.5")]  # ceil(0.5 * 15)
    assert _run(tmp, "--methods", "covggt", "--budget", "0.5", "--policy", "mst_budget", "--resume") == 0
    assert [(r["policy"], r["n_pairs"]) for r in _rows(tmp)] == [("mst_budget", "8")]


def test_new_scores_under_resume_recompute_the_row(scene, caplog):
    """Same policy and budget, but predict was run again (another head): the row must follow the
    new scores, not reuse the pairs matched for the old ones."""
    caplog.set_level(logging.INFO)
    tmp, covis = scene
    assert _run(tmp, "--methods", "covggt", "--budget", "0.2") == 0
    pairs_file = tmp / "out" / "work" / "Alpha-1_0" / "covggt-topk_percent" / "pairs.txt"
    before = read_pairs(pairs_file)
    np.save(tmp / "scores" / "Alpha-1" / "0" / "scores.npy", 1.0 - covis)  # the opposite choice
    assert _run(tmp, "--methods", "covggt", "--budget", "0.2", "--resume") == 0
    assert "covggt-topk_percent: recomputing, changed since" in caplog.text
    after = read_pairs(pairs_file)
    assert len(after) == len(before) == 3 and set(after) != set(before)


def test_resume_after_a_kill_mid_extraction_recomputes_the_features(scene, monkeypatch, caplog):
    import covis_lightning.sfm.experiment as experiment

    caplog.set_level(logging.INFO)
    tmp, _ = scene
    assert _run(tmp, "--methods", "covggt", "--budget", "0.5") == 0
    real = experiment.extract_features

    def killed(image_root, names, database, options, facts=None):
        Path(database).write_bytes(b"")  # the new database COLMAP had just begun
        raise KeyboardInterrupt  # stands in for SIGKILL: nothing after this point runs

    monkeypatch.setattr(experiment, "extract_features", killed)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp, "--methods", "covggt", "--budget", "0.5", "--max-num-features", "1024", "--resume")
    monkeypatch.setattr(experiment, "extract_features", real)
    caplog.clear()
    assert _run(tmp, "--methods", "covggt", "--budget", "0.8", "--resume") == 0  # new pairs: matches again
    assert "features: reused" not in caplog.text
    assert int(_rows(tmp)[0]["registered_images"]) >= 3


def test_predict_pairs_file_is_used_when_it_matches_the_row(scene, caplog):
    caplog.set_level(logging.INFO)
    tmp, _ = scene
    folder = tmp / "scores" / "Alpha-1" / "0"
    chosen = [
        ("best_color_0.png", "best_color_5.png"),
        ("best_color_1.png", "best_color_4.png"),
        ("best_color_2.png", "best_color_3.png"),
    ]
    write_pairs(folder / "pairs.txt", chosen)  # not what the scores would pick: proves the file is read
    summary = {"policy": "topk_percent", "budget": 0.2, "time_s": 6.0, "graphs": {"Alpha-1/0": {"pairs_scored": 15}}}
    (tmp / "scores" / "predict.json").write_text(json.dumps(summary))
    assert _run(tmp, "--methods", "covggt", "--budget", "0.2", "--policy", "topk_percent", "mst_budget") == 0
    rows = {r["policy"]: r for r in _rows(tmp)}
    work = tmp / "out" / "work" / "Alpha-1_0"
    assert read_pairs(work / "covggt-topk_percent" / "pairs.txt") == chosen
    assert rows["topk_percent"]["selection"] == "predict's pairs.txt (topk_percent, budget 0.2)"
    assert float(rows["topk_percent"]["choose_s"]) == pytest.approx(6.0)  # the only graph: all of predict's time
    assert rows["mst_budget"]["selection"] == "predict scores.npy, mst_budget"
    assert "re-selects from scores.npy" in caplog.text


def test_predict_pairs_file_of_another_budget_is_not_used(scene, caplog):
    """predict chose its pairs.txt at budget 0.5: a 0.2 row using it would get more pairs than
    the other methods, so the row re-selects from scores.npy."""
    caplog.set_level(logging.INFO)
    tmp, _ = scene
    folder = tmp / "scores" / "Alpha-1" / "0"
    write_pairs(folder / "pairs.txt", [(f"best_color_{i}.png", f"best_color_{j}.png") for i, j in ((0, 5), (1, 4))])
    summary = {"policy": "topk_percent", "budget": 0.5, "time_s": 6.0, "graphs": {"Alpha-1/0": {"pairs_scored": 15}}}
    (tmp / "scores" / "predict.json").write_text(json.dumps(summary))
    assert _run(tmp, "--methods", "covggt", "--budget", "0.2", "--policy", "topk_percent") == 0
    (row,) = _rows(tmp)
    assert row["selection"] == "predict scores.npy, topk_percent" and row["n_pairs"] == "3"
    assert "made with policy topk_percent, budget 0.5" in caplog.text


def test_scores_folder_matching_no_scene_is_an_error_before_colmap(scene, capsys):
    tmp, _ = scene
    deeper = tmp / "scores_parent"
    deeper.mkdir()
    (tmp / "scores").rename(deeper / "scores")
    code = main(["compare", "--scenes", str(tmp / "data"), "--scores", str(deeper), "--out", str(tmp / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "no score matrix for any of the 1 scene(s)" in err and "one level off" in err
    assert "scores/Alpha-1/0" in err and not (tmp / "out" / "work").exists()


def test_nan_scores_of_predicts_candidate_stage_are_pairs_not_scored(scene, caplog):
    """predict's retrieval candidate mode writes NaN for the pairs it did not score: compare
    chooses among the scored pairs instead of dropping the Co-VGGT rows."""
    caplog.set_level(logging.INFO)
    tmp, covis = scene
    scores = covis.copy()
    unscored = [(0, 1), (1, 2), (2, 3)]  # among the best pairs by the scores: top-k would pick them
    for i, j in unscored:
        scores[i, j] = scores[j, i] = np.nan
    np.save(tmp / "scores" / "Alpha-1" / "0" / "scores.npy", scores)
    assert _run(tmp, "--methods", "covggt", "--budget", "0.2") == 0
    (row,) = _rows(tmp)
    assert row["method"] == "covggt" and row["n_pairs"] == "3"
    pairs = read_pairs(tmp / "out" / "work" / "Alpha-1_0" / "covggt-topk_percent" / "pairs.txt")
    index = {f"best_color_{k}.png": k for k in range(6)}
    chosen = {tuple(sorted((index[a], index[b]))) for a, b in pairs}
    assert len(chosen) == 3 and not chosen & set(unscored)
    assert "12 of 15 pairs scored (NaN: not scored" in caplog.text
