"""PredictScoreWriter: predict's output folder written complete-or-nothing, with no stale
file of an earlier predict, a summary (predict.json) and a refusal to replace a user folder."""

from __future__ import annotations

import json
import logging
from types import SimpleNamespace

import numpy as np
import pytest
from lightning.fabric.utilities.data import AttributeDict

from covis_lightning.errors import ConfigError
from covis_lightning.io import MANIFEST_NAME, check_manifest
from covis_lightning.model import predict_writer as pw
from covis_lightning.pairs import read_pairs


def _rows(graph: str, names: list[str], probs: dict[tuple[int, int], float]) -> dict[str, np.ndarray]:
    pairs = sorted(probs)
    return {
        "graph_name": np.asarray([graph] * len(pairs)),
        "i": np.asarray([i for i, _ in pairs]),
        "j": np.asarray([j for _, j in pairs]),
        "name_i": np.asarray([names[i] for i, _ in pairs]),
        "name_j": np.asarray([names[j] for _, j in pairs]),
        "prob": np.asarray([probs[p] for p in pairs], np.float32),
        "top_layer": np.asarray([4] * len(pairs)),
    }


def _run(root, graphs: dict[str, dict], policy="topk_percent", budget=0.5):
    """One predict epoch through the callback's hooks, with a stand-in trainer and module."""
    trainer = SimpleNamespace(world_size=1, is_global_zero=True, fast_dev_run=False, ckpt_path="head.ckpt")
    hparams = AttributeDict(
        predict_dir=str(root), predict_policy=policy, predict_budget=budget, backbone="tiny", weights=None
    )
    module = SimpleNamespace(hparams=hparams, trainer=trainer, predict_step=lambda batch, batch_idx: None)
    writer = pw.PredictScoreWriter()
    writer.setup(trainer, module, "predict")
    writer.on_predict_epoch_start(trainer, module)
    for name, (names, probs) in graphs.items():
        prediction = {"rows": _rows(name, names, probs), "uniform_top": False}
        writer.write_on_batch_end(trainer, module, prediction, None, None, 0, 0)
    writer.on_predict_epoch_end(trainer, module)


THREE = (["a.jpg", "B.jpg", "c.jpg"], {(0, 1): 0.9, (0, 2): 0.2, (1, 2): 0.6})


def test_outputs_summary_and_manifest(tmp_path):
    root = tmp_path / "pred"
    _run(root, {"photos": THREE, "Adrian-1/0": THREE})
    summary = json.loads((root / "predict.json").read_text())
    assert summary["policy"] == "topk_percent" and summary["budget"] == 0.5 and summary["time_s"] >= 0
    assert summary["graphs"]["Adrian-1/0"] == {
        "folder": "Adrian-1/0",
        "views": 3,
        "pairs_scored": 3,
        "pairs_selected": 2,
    }
    assert summary["model"]["checkpoint"] == "head.ckpt" and summary["model"]["backbone"] == "tiny"
    assert read_pairs(root / "photos" / "pairs.txt") == [("a.jpg", "B.jpg"), ("B.jpg", "c.jpg")]
    manifest = check_manifest(root)
    assert set(manifest["files"]) == {
        "predict.json",
        # graph.json / graph.md beside pairs.txt (issue 25); no graph.png: these rows carry no photo paths
        *(
            f"{g}/{f}"
            for g in ("photos", "Adrian-1/0")
            for f in ("scores.npy", "edges.csv", "pairs.txt", "graph.json", "graph.md")
        ),
    }


def test_no_file_of_an_earlier_predict_survives(tmp_path, caplog):
    root = tmp_path / "pred"
    _run(root, {"old_folder": THREE, "photos": THREE})
    with caplog.at_level(logging.WARNING, logger=pw.__name__):
        _run(root, {"photos": THREE}, policy="mst_budget", budget=0.3)
    assert not (root / "old_folder").exists()
    # a user who predicts folder B into the folder that held A is told that A's scores are gone
    assert "1 graph(s) it held are not in this run" in caplog.text and "old_folder" in caplog.text
    assert json.loads((root / "predict.json").read_text())["policy"] == "mst_budget"
    check_manifest(root)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=pw.__name__):
        _run(root, {"photos": THREE})  # the same graphs again: nothing lost, nothing to say
    assert "not in this run" not in caplog.text


def test_a_failed_write_keeps_the_previous_complete_folder(tmp_path, monkeypatch):
    root = tmp_path / "pred"
    _run(root, {"photos": THREE})
    before = (root / "photos" / "pairs.txt").read_text()

    def crash(*args, **kwargs):
        raise RuntimeError("killed mid-write")

    monkeypatch.setattr(pw, "write_index_pairs", crash)
    with pytest.raises(RuntimeError, match="killed"):
        _run(root, {"photos": THREE, "more": THREE}, budget=1.0)
    assert (root / "photos" / "pairs.txt").read_text() == before and not (root / "more").exists()
    check_manifest(root)
    assert [p.name for p in tmp_path.iterdir()] == ["pred"]  # no staging folder left behind


def test_a_user_folder_is_never_replaced(tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "a.jpg").write_bytes(b"jpeg")
    with pytest.raises(ConfigError, match=f"{photos} holds files that no predict wrote"):
        _run(photos, {"photos": THREE})
    assert (photos / "a.jpg").read_bytes() == b"jpeg" and not (photos / MANIFEST_NAME).exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        pw.check_predict_dir(tmp_path / "file")
    pw.check_predict_dir(tmp_path / "new")  # a new folder is fine


def test_ddp_batches_are_gathered_on_rank_0_and_a_padded_repeat_is_kept_and_journaled_once(tmp_path, monkeypatch):
    """Two ranks' batches reach rank 0 in rank order; the padded DistributedSampler repeated
    pair (0, 1) on rank 1 with another value: the first copy is the one kept and journaled."""
    from covis_lightning.model.predict_journal import PredictJournal

    names = ["a.jpg", "b.jpg", "c.jpg"]
    rank0 = {"rows": _rows("g", names, {(0, 1): 0.25, (0, 2): 0.5}), "uniform_top": False}
    rank1 = {"rows": _rows("g", names, {(1, 2): 0.75, (0, 1): 0.875}), "uniform_top": False}

    def gather_object(obj, gathered, dst):
        assert dst == 0
        if gathered is not None:
            gathered[:] = [obj, rank1]

    monkeypatch.setattr(pw, "_distributed", lambda trainer: True)
    monkeypatch.setattr(pw.torch.distributed, "gather_object", gather_object)
    journal = PredictJournal.open(tmp_path / "j", {"head": "moe"}, {}, "g", names, [(0, 1), (0, 2), (1, 2)])
    module = SimpleNamespace(predict_journal=journal)
    writer = pw.PredictScoreWriter()
    zero = SimpleNamespace(world_size=2, is_global_zero=True)
    writer.write_on_batch_end(zero, module, rank0, None, None, 0, 0)
    assert writer.collector.graphs["g"]["edges"] == {(0, 1): (0.25, 4), (0, 2): (0.5, 4), (1, 2): (0.75, 4)}
    lines = (tmp_path / "j" / "scored.jsonl").read_text().splitlines()
    assert sorted((json.loads(line)["i"], json.loads(line)["j"], json.loads(line)["prob"]) for line in lines) == [
        (0, 1, 0.25),
        (0, 2, 0.5),
        (1, 2, 0.75),
    ]
    other = pw.PredictScoreWriter()  # rank 1 sends its rows and keeps none
    other.write_on_batch_end(SimpleNamespace(world_size=2, is_global_zero=False), module, rank1, None, None, 0, 0)
    assert other.collector.graphs == {} and len((tmp_path / "j" / "scored.jsonl").read_text().splitlines()) == 3
