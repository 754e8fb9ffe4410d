"""DDP on CPU (gloo, 2 ranks) through Lightning's own strategy: validation metrics equal one rank,
and every validation pair is scored exactly once although 15 pairs do not split evenly; a photo
folder's predict on 2 ranks writes the very bytes of one device, resuming a journal too."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from run_helpers import (
    REPO,
    VAL_PAIRS,
    Interrupted,
    cli_subprocess,
    final_val_metrics,
    photo_predict_args,
    run_dirs,
    tiny_config,
    write_yaml,
)

from covis_lightning.analysis.predictions import load_predictions
from covis_lightning.cli import main
from covis_lightning.model.module import CoVisModel
from covis_lightning.model.predict_journal import journal_dir


def _pairs(run):
    predictions = load_predictions(run / "val" / "predictions.npz")
    return predictions, [
        (int(g), int(i), int(j)) for g, i, j in zip(predictions.graph, predictions.view_i, predictions.view_j)
    ]


def test_two_rank_validation_equals_one_rank_and_scores_each_pair_once(trained_run, tmp_path):
    cfg = write_yaml(
        tmp_path / "cfg.yaml",
        tiny_config(
            None,
            tmp_path,
            name="ddp",
            split=trained_run.tmp / "split.json",
            data={"train_roots": [str(trained_run.root)], "eval_batch_size": 4},
        ),
    )
    ckpt = ["--ckpt_path", str(trained_run.ckpt)]
    main(["validate", "-c", str(cfg), *ckpt])
    one = run_dirs(tmp_path / "runs", "ddp")[-1]

    ddp = REPO / "experiments" / "scale" / "ddp.yaml"  # the shipped config, on CPU (gloo)
    done = cli_subprocess(
        ["validate", "-c", str(cfg), "-c", str(ddp), *ckpt, "--trainer.accelerator=cpu", "--trainer.devices=2"],
        cwd=tmp_path,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    # the logged metrics are synced already (torchmetrics states, reduced gate sums): no warning per key
    assert "sync_dist" not in done.stderr, [line for line in done.stderr.splitlines() if "sync_dist" in line][:3]
    two = run_dirs(tmp_path / "runs", "ddp")[-1]
    assert two != one

    preds_one, pairs_one = _pairs(one)
    preds_two, pairs_two = _pairs(two)
    assert len(pairs_one) == VAL_PAIRS
    assert len(pairs_two) == VAL_PAIRS and len(set(pairs_two)) == VAL_PAIRS  # none duplicated or dropped
    assert sorted(pairs_two) == sorted(pairs_one)
    order_one, order_two = np.lexsort(np.array(pairs_one).T), np.lexsort(np.array(pairs_two).T)
    np.testing.assert_allclose(preds_two.probs[order_two], preds_one.probs[order_one], rtol=0, atol=1e-6)

    metrics_one, metrics_two = final_val_metrics(one), final_val_metrics(two)
    graph_keys = [k for k in metrics_one if k.endswith(("_per_graph", "_pooled", "ece", "brier", "accuracy", "f1"))]
    assert graph_keys
    for key in graph_keys:
        assert abs(metrics_two[key] - metrics_one[key]) < 1e-6, key


def test_two_rank_predict_resumes_a_journal_and_writes_the_bytes_of_one_device(tmp_path, monkeypatch):
    """One device scores the folder once (reference) and once more until its 4th batch (a journal
    of 6 pairs is left); 2 gloo ranks resume that journal: rank 0 reads it and both ranks get the
    same pairs left, an odd count, so the padded sampler repeats one; the outputs are byte-identical."""
    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(1)
    for k in range(9):
        Image.fromarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)).save(photos / f"img{k}.png")
    main(photo_predict_args(photos, tmp_path / "one", devices=1))
    reference = json.loads((tmp_path / "one" / "predict.json").read_text())["graphs"]["photos"]

    scored = []
    forward_batch = CoVisModel.forward_batch

    def stop_at_fourth_batch(self, batch, **kwargs):
        if len(scored) == 3:
            raise Interrupted
        scored.append(batch.num_pairs)
        return forward_batch(self, batch, **kwargs)

    monkeypatch.setattr(CoVisModel, "forward_batch", stop_at_fourth_batch)
    with pytest.raises(Interrupted):
        main(photo_predict_args(photos, tmp_path / "two", devices=1))
    monkeypatch.undo()
    assert len((journal_dir(tmp_path / "two") / "scored.jsonl").read_text().splitlines()) == 6
    left = reference["candidates"]["candidate_pairs"] - 6
    assert left % 2 == 1, "the pairs left must not split evenly over 2 ranks (padding is what is tested)"

    done = cli_subprocess(photo_predict_args(photos, tmp_path / "two", devices=2), cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"reusing 6 scored pair(s) of an unfinished predict; {left} left to score" in done.stderr
    assert done.stderr.count("predict: wrote 1 graph(s)") == 1  # rank 0 alone writes
    assert done.stderr.count(f"predict: {(left + 1) // 2} pairs on each of 2 ranks") == 1  # rank 0's progress
    summary = json.loads((tmp_path / "two" / "predict.json").read_text())
    assert summary["reused_pairs"] == 6 and summary["graphs"]["photos"]["pairs_scored"] == reference["pairs_scored"]
    assert not journal_dir(tmp_path / "two").exists()
    for name in ("scores.npy", "edges.csv", "pairs.txt", "graph.json"):
        assert (tmp_path / "two" / "photos" / name).read_bytes() == (tmp_path / "one" / "photos" / name).read_bytes()


def test_two_rank_predict_with_the_score_guided_expansion_writes_the_bytes_of_one_device(tmp_path):
    """The expansion rounds run in the planning stage: each rank scores its share of a round, every
    rank gets all of its scores (the next round is computed alike on each), rank 0 journals them.
    9 photos, 2 nearest + 1 expanded pair per photo: rounds of 3 pairs, odd on 2 ranks (padding)."""
    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(1)
    for k in range(9):
        Image.fromarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)).save(photos / f"img{k}.png")
    main(photo_predict_args(photos, tmp_path / "one", devices=1, expand=1))
    one = json.loads((tmp_path / "one" / "predict.json").read_text())["graphs"]["photos"]
    assert one["candidates"]["expanded_pairs"] == 9

    done = cli_subprocess(photo_predict_args(photos, tmp_path / "two", devices=2, expand=1), cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stderr.count("predict: wrote 1 graph(s)") == 1
    two = json.loads((tmp_path / "two" / "predict.json").read_text())["graphs"]["photos"]
    assert two["candidates"] | {"descriptor_s": 0, "expand_s": 0} == one["candidates"] | {
        "descriptor_s": 0,
        "expand_s": 0,
    }
    assert not journal_dir(tmp_path / "two").exists()
    for name in ("scores.npy", "edges.csv", "pairs.txt", "graph.json"):
        assert (tmp_path / "two" / "photos" / name).read_bytes() == (tmp_path / "one" / "photos" / name).read_bytes()
