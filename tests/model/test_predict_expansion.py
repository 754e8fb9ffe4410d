"""Predict's score-guided candidate expansion (model/predict_expansion.py, pairs.transitive_candidates):
the retrieval shortlist grown by the head's own scores in rounds, each pair scored once, on resume too."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from model_helpers import counted_predict, random_photos, sigkilled_predict
from model_helpers import resumable_predict as predict

from covis_lightning.model.predict_expansion import ROUNDS_PER_PAIR_PER_PHOTO, check_expand_setting
from covis_lightning.model.predict_journal import journal_dir
from covis_lightning.pairs import transitive_candidates


def _scores(n: int, pairs: dict[tuple[int, int], float]) -> np.ndarray:
    s = np.full((n, n), np.nan)
    for (i, j), p in pairs.items():
        s[i, j] = s[j, i] = p
    return s


@pytest.mark.parametrize("bad", [-1, 1.5, True, "4"])
def test_a_negative_or_fractional_expansion_is_refused_naming_the_key(bad):
    with pytest.raises(ValueError, match=r"model\.predict_candidates_expand must be an integer >= 0"):
        check_expand_setting(bad)


def test_expansion_adds_expand_x_n_pairs_chosen_round_by_round_from_the_scores(tmp_path):
    photos = random_photos(tmp_path / "photos")  # 9 photos, 36 pairs
    shortlist_model, _, _ = counted_predict(tmp_path, photos, "retrieval", "short", expand=0)
    shortlist = shortlist_model.predict_plans["photos"].pairs
    model, scored, patch_views = counted_predict(tmp_path, photos, "retrieval", "grown", expand=1)
    plan = model.predict_plans["photos"]
    assert len(scored) == len(set(scored)) and sorted(scored) == plan.pairs  # each candidate scored once
    assert len(plan.pairs) == len(shortlist) + 9 < 36 and set(shortlist) < set(plan.pairs)
    assert patch_views == 9  # the expansion's pairs reuse the descriptor pass's patch stage too
    # the same rounds replayed from the written scores: ceil(9 / 4) = 3 pairs a round, each round
    # ranked on the scores of the shortlist and the rounds before it (not on all of them at once)
    written = np.load(tmp_path / "grown" / "photos" / "scores.npy")
    planned = list(shortlist)
    while len(planned) < len(shortlist) + 9:
        known = _scores(9, {pair: written[pair] for pair in planned})
        planned += transitive_candidates(
            known, min(math.ceil(9 / ROUNDS_PER_PAIR_PER_PHOTO), len(shortlist) + 9 - len(planned))
        )
    assert sorted(planned) == plan.pairs
    summary = json.loads((tmp_path / "grown" / "predict.json").read_text())["graphs"]["photos"]["candidates"]
    assert summary["expand"] == 1 and summary["expanded_pairs"] == 9 and summary["candidate_pairs"] == len(plan.pairs)
    # the shortlisted pairs keep the scores the shortlist-only predict gave them
    short_scores = np.load(tmp_path / "short" / "photos" / "scores.npy")
    i, j = np.asarray(shortlist).T
    assert written[i, j] == pytest.approx(short_scores[i, j], abs=1e-6)


def test_sigkill_mid_expansion_then_resume_is_byte_identical_and_scores_no_pair_twice(tmp_path, caplog):
    """Killed in the expansion's first round (after the 13-pair shortlist and 2 of its 3 pairs);
    the resumed predict recomputes the same rounds from the journaled scores and scores only the rest."""
    photos = random_photos(tmp_path / "photos")
    out = tmp_path / "pred"
    killed = sigkilled_predict(photos, out, stop_after=7, expand=1)
    assert not out.exists()
    assert len(killed) == 15  # 7 shortlist batches (13 pairs) and the first of the round's 3 pairs
    resumed, model = predict(str(photos), str(out), expand=1)
    plan = model.predict_plans["photos"].pairs
    assert sorted(killed + resumed) == plan and not set(killed) & set(resumed)
    assert json.loads((out / "predict.json").read_text())["reused_pairs"] == 15
    assert not journal_dir(out).exists()
    uninterrupted, _ = predict(str(photos), str(tmp_path / "once"), expand=1)
    assert sorted(uninterrupted) == plan
    for name in ("scores.npy", "edges.csv", "pairs.txt"):
        assert (out / "photos" / name).read_bytes() == (tmp_path / "once" / "photos" / name).read_bytes()


def test_a_trained_heads_expansion_scores_with_the_checkpoints_weights(trained_run, tmp_path):
    """Lightning restores --ckpt_path after setup, where the planning stage scores the shortlist and
    the expansion rounds: those scores must be the checkpoint's, equal to an every-pair predict's."""
    from covis_lightning.cli import main

    photos = random_photos(tmp_path / "photos")

    def run(out: str, *extra: str) -> np.ndarray:
        common = ["predict", "-c", str(trained_run.cfg), "--ckpt_path", str(trained_run.ckpt)]
        main([*common, f"--data.predict_folder={photos}", f"--model.predict_dir={tmp_path / out}", *extra])
        return np.load(tmp_path / out / "photos" / "scores.npy")

    grown = run(
        "grown",
        "--model.predict_candidates=retrieval",
        "--model.predict_candidates_per_photo=2",
        "--model.predict_candidates_expand=1",
    )
    every = run("all", "--model.predict_candidates=all")
    scored = np.isfinite(grown) & ~np.eye(9, dtype=bool)
    assert scored.sum() // 2 > 13  # the shortlist and the expansion
    assert grown[scored] == pytest.approx(every[scored], abs=1e-5)


def test_a_journal_of_another_checkpoint_file_is_discarded_naming_it(trained_run, tmp_path, monkeypatch, caplog):
    """The journal's key holds the --ckpt_path file's sha256, known only once Lightning has taken the
    path (after setup; the planning stage runs when the predict loader is built)."""
    import logging

    from covis_lightning.cli import main
    from covis_lightning.model.predict_writer import PredictScoreWriter

    photos = random_photos(tmp_path / "photos", n=4)
    out = tmp_path / "pred"

    def run(ckpt: Path) -> None:
        main(
            [
                "predict",
                "-c",
                str(trained_run.cfg),
                "--ckpt_path",
                str(ckpt),
                f"--data.predict_folder={photos}",
                f"--model.predict_dir={out}",
            ]
        )

    def killed_before_writing(self, trainer, pl_module):
        raise KeyboardInterrupt  # Lightning's graceful stop: the journal holds every pair, no output

    with monkeypatch.context() as patch:
        patch.setattr(PredictScoreWriter, "on_predict_epoch_end", killed_before_writing)
        with pytest.raises(SystemExit):
            run(trained_run.ckpt)
    key = json.loads((journal_dir(out) / "key.json").read_text())["model"]
    assert key["checkpoint_sha256"] and len(key["checkpoint_sha256"]) == 64
    other = trained_run.ckpt.with_name("best-epoch000.ckpt")
    with caplog.at_level(logging.WARNING, logger="covis_lightning.model.predict_journal"):
        run(other)
    assert "6 scored pair(s) discarded, the input changed: checkpoint_sha256" in caplog.text
    assert json.loads((out / "predict.json").read_text())["reused_pairs"] == 0


def test_the_planning_stages_head_passes_log_their_progress(tmp_path, monkeypatch, caplog):
    import logging

    from covis_lightning.model import predict_expansion

    monkeypatch.setattr(predict_expansion, "PROGRESS_EVERY_S", 0.0)  # a line after every batch
    photos = random_photos(tmp_path / "photos")
    with caplog.at_level(logging.INFO, logger="covis_lightning.model.predict_expansion"):
        model, scored, _ = counted_predict(tmp_path, photos, "retrieval", "grown", expand=1)
    total = len(model.predict_plans["photos"].pairs)
    lines = [r.getMessage() for r in caplog.records if "pairs scored (" in r.getMessage()]
    counts = [int(line.split()[2]) for line in lines]
    assert counts == sorted(counts) and counts[-1] == total == len(scored)  # batches of 4 pairs, in order
    assert all(f"of ~{total} pairs scored" in line for line in lines) and len(lines) >= total // 4


def test_the_expansion_rounds_load_their_photos_in_loader_workers_too(tmp_path):
    """Each round builds the predict loader again over the dataset restricted to that round's
    pairs: worker processes must see the restriction (they copy the dataset when they start)."""
    photos = random_photos(tmp_path / "photos")
    in_process, scored, _ = counted_predict(tmp_path, photos, "retrieval", "main", expand=1)
    workers, scored_w, _ = counted_predict(tmp_path, photos, "retrieval", "workers", expand=1, num_workers=1)
    assert workers.predict_plans["photos"].pairs == in_process.predict_plans["photos"].pairs
    assert sorted(scored_w) == sorted(scored) and len(scored_w) == len(set(scored_w))
    for name in ("scores.npy", "pairs.txt"):
        assert (tmp_path / "workers" / "photos" / name).read_bytes() == (
            tmp_path / "main" / "photos" / name
        ).read_bytes()


def test_after_the_expansion_the_predict_loop_says_every_pair_is_scored_not_1_pairs(tmp_path, caplog):
    """The planning stage scores every selected pair; the loop then replays one journaled pair to run
    the writer. Its progress line says so, instead of an estimate for "1 pairs" and an ETA."""
    import logging

    from covis_lightning.model.predict_progress import PredictProgress

    photos = random_photos(tmp_path / "photos")
    with caplog.at_level(logging.INFO, logger="covis_lightning.model.predict_progress"):
        counted_predict(tmp_path, photos, "retrieval", "grown", expand=1, callbacks=[PredictProgress()])
    lines = [r.getMessage() for r in caplog.records if r.name == "covis_lightning.model.predict_progress"]
    said = [line for line in lines if line.startswith("predict:")]
    assert said == ["predict: every pair is scored already (planning stage or journal); writing the outputs"]
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="covis_lightning.model.predict_progress"):
        counted_predict(tmp_path, photos, "retrieval", "shortlist", callbacks=[PredictProgress()])
    lines = [r.getMessage() for r in caplog.records if r.name == "covis_lightning.model.predict_progress"]
    assert lines[0].startswith("predict: ") and " pairs, estimated " in lines[0]  # no expansion: the loop scores


def test_narrowing_a_folder_dataset_again_clears_its_replay_mark(tmp_path):
    from covis_lightning.data.datasets import FolderDataset

    dataset = FolderDataset([str(p) for p in sorted(random_photos(tmp_path / "photos").iterdir())], loader=None)
    dataset.set_pairs([(0, 1)], replay_only=True)
    assert dataset.replay_only and dataset.pairs == [(0, 1)]
    dataset.set_pairs([(0, 2), (1, 2)])  # e.g. the next expansion round of a later predict
    assert not dataset.replay_only
