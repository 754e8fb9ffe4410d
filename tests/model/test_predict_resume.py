"""Resumable predict (model/predict_journal.py): a predict killed by SIGKILL resumes without
scoring any pair twice and ends with the very bytes of an uninterrupted run; a changed photo or
model is scored again, and the log says what changed and how many pairs were reused."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
from model_helpers import Interrupted, random_photos, sigkilled_predict
from model_helpers import resumable_predict as predict
from PIL import Image

from covis_lightning.model.predict_journal import PredictJournal, journal_dir

GRAPH_FILES = ("scores.npy", "edges.csv", "pairs.txt")


def _graph_bytes(out: Path) -> dict[str, bytes]:
    return {name: (out / "photos" / name).read_bytes() for name in GRAPH_FILES}


def test_sigkill_mid_predict_then_resume_is_byte_identical_and_scores_no_pair_twice(tmp_path, caplog):
    photos = random_photos(tmp_path / "photos")
    out = tmp_path / "pred"
    killed = sigkilled_predict(photos, out, stop_after=3)
    assert not out.exists()  # complete or nothing: no output of the killed run
    assert len(killed) == 6  # three batches of 2 pairs finished before the kill
    with caplog.at_level(logging.INFO, logger="covis_lightning.model.predict_plan"):
        resumed, model = predict(str(photos), str(out))
    assert "reusing 6 scored pair(s) of an unfinished predict" in caplog.text
    plan = model.predict_plans["photos"].pairs
    assert sorted(killed + resumed) == plan  # every candidate scored exactly once over the two runs
    assert not set(killed) & set(resumed)
    assert not journal_dir(out).exists()  # removed once the outputs are complete
    assert json.loads((out / "predict.json").read_text())["reused_pairs"] == 6
    uninterrupted, _ = predict(str(photos), str(tmp_path / "pred_once"))
    assert sorted(uninterrupted) == plan
    assert _graph_bytes(out) == _graph_bytes(tmp_path / "pred_once")


def test_a_changed_photo_is_scored_again_and_the_log_names_it(tmp_path, caplog):
    photos = random_photos(tmp_path / "photos")
    out = tmp_path / "pred"
    with pytest.raises(Interrupted):
        predict(str(photos), str(out), stop_after=3)
    journaled = json.loads((journal_dir(out) / "key.json").read_text())
    assert len((journal_dir(out) / "scored.jsonl").read_text().splitlines()) == 6 and journaled["photos"]
    Image.fromarray(np.full((32, 32, 3), 200, np.uint8)).save(photos / "img0.png")  # rewritten in place
    with caplog.at_level(logging.INFO):
        resumed, model = predict(str(photos), str(out))
    assert "photo(s) changed, added or removed since it was written: img0.png" in caplog.text
    plan = model.predict_plans["photos"].pairs
    assert {p for p in plan if 0 in p} <= set(resumed)  # every pair of the changed photo scored anew
    reused = len(plan) - len(resumed)
    assert reused > 0 and f"reusing {reused} scored pair(s)" in caplog.text
    fresh, _ = predict(str(photos), str(tmp_path / "fresh"))
    assert _graph_bytes(out) == _graph_bytes(tmp_path / "fresh")


def test_a_changed_model_discards_the_journal_and_names_the_field(tmp_path, caplog):
    folder = tmp_path / "pred.journal"
    key, photos = {"head": "moe", "checkpoint_sha256": "aa"}, {"a.jpg": "1", "b.jpg": "2"}
    journal = PredictJournal.open(folder, key, photos, "g", ["a.jpg", "b.jpg"], [(0, 1)])
    journal.append(journal.as_columns([]) | _one_row(), uniform_top=False)
    assert PredictJournal.open(folder, key, photos, "g", ["a.jpg", "b.jpg"], [(0, 1)]).done("g") == {(0, 1)}
    with caplog.at_level(logging.WARNING):
        again = PredictJournal.open(
            folder, {**key, "checkpoint_sha256": "bb"}, photos, "g", ["a.jpg", "b.jpg"], [(0, 1)]
        )
    assert again.done("g") == set()
    assert "1 scored pair(s) discarded, the input changed: checkpoint_sha256" in caplog.text


def _one_row() -> dict[str, np.ndarray]:
    return {
        "graph_name": np.asarray(["g"]),
        "i": np.asarray([0]),
        "j": np.asarray([1]),
        "name_i": np.asarray(["a.jpg"]),
        "name_j": np.asarray(["b.jpg"]),
        "prob": np.asarray([0.7], np.float32),
        "top_layer": np.asarray([3]),
    }


def test_a_predict_killed_after_its_last_pair_writes_without_scoring_again(tmp_path, monkeypatch, caplog):
    from covis_lightning.model.predict_writer import PredictScoreWriter

    photos = random_photos(tmp_path / "photos")
    out = tmp_path / "pred"
    write = PredictScoreWriter.on_predict_epoch_end

    def killed_before_writing(self, trainer, pl_module):
        raise Interrupted

    monkeypatch.setattr(PredictScoreWriter, "on_predict_epoch_end", killed_before_writing)
    with pytest.raises(Interrupted):
        predict(str(photos), str(out))
    assert not out.exists()
    monkeypatch.setattr(PredictScoreWriter, "on_predict_epoch_end", write)
    with caplog.at_level(logging.INFO):
        again, model = predict(str(photos), str(out))
    planned = len(model.predict_plans["photos"].pairs)
    assert again == [] and f"reusing {planned} scored pair(s) of an unfinished predict; 0 left" in caplog.text
    fresh, _ = predict(str(photos), str(tmp_path / "fresh"))
    assert _graph_bytes(out) == _graph_bytes(tmp_path / "fresh")
