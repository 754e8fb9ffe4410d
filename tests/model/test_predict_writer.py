"""PredictScoreWriter: predict's output folder written complete-or-nothing, with no stale
file of an earlier predict, a summary (predict.json) and a refusal to replace a user folder."""

from __future__ import annotations

import json
import logging
import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from lightning.fabric.utilities.data import AttributeDict

from covis_lightning.data.batch import Batch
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


# ---------------------------------------------------------------- per-pair rows (pair_rows, window_keys)


def _batch(pairs=((0, 0, 2), (0, 2, 1), (1, 0, 1)), view_paths=None) -> Batch:
    """Graph 0 (id 3) holds views 5, 2, 7 of its graph; graph 1 (id 8) views 0, 1 and a padding slot."""
    p = len(pairs)
    return Batch(
        images=torch.zeros(2, 3, 3, 2, 2),
        pairs=torch.tensor(list(pairs), dtype=torch.int64).reshape(p, 3),
        label=torch.tensor([1.0, 0.0, float("nan")][:p]),
        strength=torch.tensor([0.75, 0.0, float("nan")][:p]),
        overlap=torch.tensor([0.5, 0.125, float("nan")][:p]),
        graph=torch.tensor([3, 3, 8][:p], dtype=torch.int64),
        view_index=torch.tensor([[5, 2, 7], [0, 1, -1]]),
        view_valid=torch.tensor([[True, True, True], [True, True, False]]),
        graph_name=["Adrian-1/0", "photos"],
        view_names=[["a.jpg", "b.jpg", "c.jpg"], ["x.jpg", "y.jpg"]],
        view_paths=view_paths if view_paths is not None else [["dir/a.jpg", "", "/abs/c.jpg"], []],
    )


def _out(p: int, alpha: list[list[float]], strength=None) -> SimpleNamespace:
    """A head's outputs as bf16 tensors that need grad: pair_rows must detach and widen them."""
    kind = {"dtype": torch.bfloat16, "requires_grad": True}
    return SimpleNamespace(
        prob=torch.tensor([0.75, 0.25, 0.5][:p], **kind),
        logit=torch.tensor([1.5, -1.0, 0.0][:p], **kind),
        alpha=torch.tensor(alpha, **kind).reshape(len(alpha), p),
        layer_probs=torch.tensor([[0.5, 0.25, 0.125][:p], [0.875, 0.375, 0.625][:p]], **kind),
        strength=strength,
    )


def _same(got: np.ndarray, want, dtype) -> None:
    """Equal values of this dtype (``str``: any width of numpy's str dtype)."""
    assert got.dtype.kind == "U" if dtype is str else got.dtype == np.dtype(dtype), (got.dtype, dtype)
    np.testing.assert_array_equal(got, np.asarray(want, dtype=dtype))


def test_pair_rows_map_each_pair_to_its_graph_views_names_paths_and_outputs():
    alpha = [[0.25, 0.5, 0.125], [0.5, 0.25, 0.375], [0.25, 0.25, 0.5]]  # [L, P]: pair k's top layer differs
    layers = [np.int32(4), np.int32(8), np.int32(12)]  # top_layer is int64 whatever ints the layers are
    rows = pw.pair_rows(_batch(), _out(3, alpha, strength=torch.tensor([0.5, 0.25, 1.0])), layers)
    _same(rows["graph"], [3, 3, 8], np.int64)
    _same(rows["graph_name"], ["Adrian-1/0", "Adrian-1/0", "photos"], str)
    _same(rows["i"], [5, 7, 0], np.int64)  # the views' numbers inside their graph, not the batch slots
    _same(rows["j"], [7, 2, 1], np.int64)
    _same(rows["name_i"], ["a.jpg", "c.jpg", "x.jpg"], str)
    _same(rows["name_j"], ["c.jpg", "b.jpg", "y.jpg"], str)
    # a relative path made absolute; a blank path and a sample without paths stay blank
    a, c = os.path.abspath("dir/a.jpg"), "/abs/c.jpg"
    _same(rows["path_i"], [a, c, ""], str)
    _same(rows["path_j"], [c, "", ""], str)
    _same(rows["prob"], [0.75, 0.25, 0.5], np.float32)
    _same(rows["logit"], [1.5, -1.0, 0.0], np.float32)
    np.testing.assert_array_equal(rows["label"], np.asarray([1.0, 0.0, np.nan], np.float32))
    np.testing.assert_array_equal(rows["strength"], np.asarray([0.75, 0.0, np.nan], np.float32))
    np.testing.assert_array_equal(rows["overlap"], np.asarray([0.5, 0.125, np.nan], np.float32))
    _same(rows["alpha"], np.asarray(alpha).T, np.float32)  # [P, L]
    _same(rows["layer_probs"], [[0.5, 0.875], [0.25, 0.375], [0.125, 0.625]], np.float32)
    _same(rows["top_layer"], [8, 4, 12], np.int64)
    _same(rows["strength_pred"], [0.5, 0.25, 1.0], np.float32)
    assert set(rows) == {*pw.pair_rows(_batch(), _out(3, alpha), layers), "strength_pred"}
    assert "strength_pred" not in pw.pair_rows(_batch(), _out(3, alpha), layers)  # a head without regression


def test_pair_rows_of_an_ungated_head_and_of_an_empty_batch():
    rows = pw.pair_rows(_batch(pairs=((0, 0, 1), (1, 0, 1))), _out(2, []), [4])  # alpha [0, P]: no gate
    _same(rows["top_layer"], [0, 0], np.int64)
    assert rows["alpha"].shape == (2, 0)
    empty = pw.pair_rows(_batch(pairs=()), _out(0, [[]]), [4])
    assert {k: v.shape for k, v in empty.items()} == {
        **{k: (0,) for k in ("graph", "graph_name", "i", "j", "name_i", "name_j", "path_i", "path_j")},
        **{k: (0,) for k in ("prob", "logit", "label", "strength", "overlap", "top_layer")},
        "alpha": (0, 1),
        "layer_probs": (0, 2),
    }
    assert [empty[k].dtype.kind for k in ("graph_name", "name_i", "name_j", "path_i", "path_j")] == ["U"] * 5
    assert empty["top_layer"].dtype == np.int64


def test_window_keys_name_each_pairs_window_by_its_sorted_real_views():
    batch = _batch(pairs=((1, 0, 1), (0, 0, 2), (0, 1, 2)))
    _same(pw.window_keys(batch), ["0,1", "2,5,7", "2,5,7"], str)  # view 0 kept, padding (-1) left out
    assert pw.window_keys(_batch(pairs=())).dtype.kind == "U"


def test_prediction_collector_add_keeps_each_batch_rows():
    collector = pw.PredictionCollector()
    collector.add(_batch(), _out(3, [[1.0, 0.0, 0.0]]), [6])
    collector.add(_batch(pairs=((1, 0, 1),)), _out(1, [[1.0]]), [6])
    assert [list(chunk["i"]) for chunk in collector.chunks] == [[5, 7, 0], [0]]
    assert [list(chunk["top_layer"]) for chunk in collector.chunks] == [[6, 6, 6], [6]]


def _eval_rows(paths_i: list[str], paths_j: list[str]) -> dict[str, np.ndarray]:
    """pair_rows-like columns of 3 pairs over graphs 8 (views 0-2) and 3 (views 1, 4)."""
    return {
        "graph": np.asarray([8, 3, 8], np.int64),
        "graph_name": np.asarray(["g8", "g3", "g8"]),
        "i": np.asarray([0, 1, 1], np.int64),
        "j": np.asarray([2, 4, 2], np.int64),
        "path_i": np.asarray(paths_i),
        "path_j": np.asarray(paths_j),
        "prob": np.asarray([0.75, 0.25, 0.5], np.float32),
        "label": np.asarray([1.0, 0.0, np.nan], np.float32),
        "overlap": np.asarray([0.5, 0.0, np.nan], np.float32),
        "alpha": np.asarray([[0.25, 0.75], [1.0, 0.0], [0.5, 0.5]], np.float32),
        "layer_probs": np.asarray([[0.5, 0.875], [0.25, 0.375], [0.125, 0.625]], np.float32),
    }


def test_view_path_table_rows_per_graph_in_id_order_with_blanks_where_unknown():
    rows = _eval_rows(["/p/a", "", "/p/b"], ["/p/c", "", "/p/c"])
    # graph 3 has no path at all: an empty row; graph 8: views 0..2 (view 1 from pair 3's i)
    assert pw._view_path_table(rows, [3, 8]) == [[], ["/p/a", "/p/b", "/p/c"]]
    gap = _eval_rows(["/p/a", "/q/x", ""], ["", "/q/y", ""])  # graph 3 knows views 1 and 4 only
    assert pw._view_path_table(gap, [3, 8]) == [["", "/q/x", "", "", "/q/y"], ["/p/a"]]
    assert pw._view_path_table(_eval_rows(["", "", ""], ["/p/c", "", ""]), [3, 8]) is None  # judged by path_i
    assert pw._view_path_table(_eval_rows(["/", "", ""], ["", "", ""]), [3, 8]) == [[], ["/"]]  # a 1-char path
    assert pw._view_path_table({k: v for k, v in rows.items() if k not in ("path_i", "path_j")}, [3, 8]) is None


def test_prediction_collector_gathers_the_columns_every_chunk_has():
    collector = pw.PredictionCollector()
    assert collector.chunks == [] and collector.gather(SimpleNamespace(world_size=1)) == {}
    first = {"prob": np.asarray([0.5]), "window": np.asarray(["0,1"]), "i": np.asarray([1])}
    second = {"i": np.asarray([2, 3]), "prob": np.asarray([0.25, 0.75])}
    collector.chunks = [first, second]
    joined = collector.gather(SimpleNamespace(world_size=1))
    assert list(joined) == ["prob", "i"]  # the first chunk's order; "window" is not in every chunk
    assert joined["i"].tolist() == [1, 2, 3] and joined["prob"].tolist() == [0.5, 0.25, 0.75]


def test_prediction_collector_gathers_every_ranks_chunks_in_rank_order(monkeypatch):
    other = [{"i": np.asarray([7])}, {"i": np.asarray([8, 9])}]

    def all_gather_object(everything, chunks):
        assert len(everything) == 2
        everything[:] = [chunks, other]

    monkeypatch.setattr(pw.torch.distributed, "is_initialized", lambda: True)
    monkeypatch.setattr(pw.torch.distributed, "get_world_size", lambda: 2)
    monkeypatch.setattr(pw.torch.distributed, "all_gather_object", all_gather_object)
    collector = pw.PredictionCollector()
    collector.chunks = [{"i": np.asarray([1, 2])}]
    assert collector.gather(SimpleNamespace(world_size=2))["i"].tolist() == [1, 2, 7, 8, 9]
    assert collector.gather(SimpleNamespace(world_size=1))["i"].tolist() == [1, 2]  # one rank: no gather
    monkeypatch.setattr(pw.torch.distributed, "is_initialized", lambda: False)
    assert collector.gather(SimpleNamespace(world_size=2))["i"].tolist() == [1, 2]  # no process group


@pytest.mark.parametrize("gated", [True, False])
def test_prediction_collector_write_saves_the_analysis_format_and_drops_an_old_analysis(tmp_path, gated):
    from covis_lightning.analysis.predictions import load_predictions

    run = tmp_path / "run"
    (run / "analysis").mkdir(parents=True)
    (run / "analysis" / "report.md").write_text("of the predictions being replaced")
    rows = _eval_rows(["/p/a", "", "/p/b"], ["/p/c", "", "/p/c"])
    final = pw.PredictionCollector.write(run, "val", rows, [4, 8], gated, {"head": "moe"})
    assert final == run / "val" / "predictions.npz" and not (run / "analysis").exists()
    manifest = check_manifest(run / "val")
    assert set(manifest["files"]) == {"predictions.npz"}
    assert (manifest["kind"], manifest["stage"], manifest["model"]) == ("eval predictions", "val", {"head": "moe"})
    saved = load_predictions(final)
    assert saved.graph_names.tolist() == ["g3", "g8"]  # ids renumbered in sorted id order
    assert (
        saved.graph.tolist() == [1, 0, 1] and saved.view_i.tolist() == [0, 1, 1] and saved.view_j.tolist() == [2, 4, 2]
    )
    np.testing.assert_array_equal(saved.probs, rows["prob"])
    np.testing.assert_array_equal(saved.labels, rows["label"])
    np.testing.assert_array_equal(saved.overlap, rows["overlap"])
    np.testing.assert_array_equal(saved.layer_probs, rows["layer_probs"])
    np.testing.assert_array_equal(saved.gate, rows["alpha"] if gated else np.zeros((3, 0), np.float32))
    assert saved.layers.tolist() == [4, 8] and saved.meta == {"head": "moe"}
    assert saved.view_paths.tolist() == [["", "", ""], ["/p/a", "/p/b", "/p/c"]]
    pw.PredictionCollector.write(run, "val", rows, [4, 8], gated, {})  # again, with no analysis folder: fine


# ---------------------------------------------------------------- graph folders, the output root, DDP


def test_graph_folder_keeps_every_name_inside_root(tmp_path):
    assert pw.graph_folder(tmp_path, "Adrian-1/0") == tmp_path / "Adrian-1" / "0"
    assert pw.graph_folder(tmp_path, "Adrian-1\\0") == tmp_path / "Adrian-1" / "0"  # a Windows name
    assert pw.graph_folder(tmp_path, "/abs/./x/") == tmp_path / "abs" / "x"  # never an absolute folder
    assert pw.graph_folder(tmp_path, "a..b") == tmp_path / "a..b"  # ".." only as a whole part
    for bad in ("", ".", "/", "../up", "a/../../up", "a\\..\\up"):
        with pytest.raises(ValueError) as err:
            pw.graph_folder(tmp_path, bad)
        assert str(err.value) == f"graph name {bad!r} cannot be used as a folder under {tmp_path}"


def test_distributed_only_with_a_process_group_of_several_ranks(monkeypatch):
    two, one = SimpleNamespace(world_size=2), SimpleNamespace(world_size=1)
    assert not pw._distributed(two)  # no process group in this test process
    monkeypatch.setattr(pw.torch.distributed, "is_initialized", lambda: True)
    assert pw._distributed(two) and not pw._distributed(one)
    assert pw._distributed(SimpleNamespace(world_size=3))
    monkeypatch.setattr(pw.torch.distributed, "is_available", lambda: False)
    assert not pw._distributed(two)


def test_output_root_is_predict_dir_with_home_expanded_else_the_run_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    trainer = SimpleNamespace(loggers=[], default_root_dir=str(tmp_path / "runs"), strategy=SimpleNamespace())
    trainer.strategy.broadcast = lambda folder: folder
    assert pw.output_root("~/out", trainer) == tmp_path / "home" / "out"
    assert pw.output_root(None, trainer) == tmp_path / "runs" / "predictions"
    assert pw.output_root("", trainer) == tmp_path / "runs" / "predictions"
    module = SimpleNamespace(hparams=AttributeDict(predict_dir=str(tmp_path / "p")), trainer=trainer)
    assert pw.predict_root(module) == tmp_path / "p"
    module.hparams = AttributeDict(predict_dir=None)
    assert pw.predict_root(module) == tmp_path / "runs" / "predictions"


def test_earlier_graphs_read_from_predict_json_and_none_when_unreadable(tmp_path):
    assert pw._earlier_graphs(tmp_path) == []  # no predict.json
    summary = tmp_path / "predict.json"
    summary.write_text(json.dumps({"graphs": {"Café/0": {}, "b": {}}}, ensure_ascii=False), encoding="utf-8")
    assert pw._earlier_graphs(tmp_path) == ["Café/0", "b"]
    for text in ('{"policy": "mst_budget"}', "[1, 2]", "{not json"):  # no graphs / not an object / broken
        summary.write_text(text)
        assert pw._earlier_graphs(tmp_path) == []


def test_check_predict_dir_messages_and_an_empty_folder(tmp_path):
    pw.check_predict_dir(tmp_path)  # an existing empty folder is fine
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError) as err:
        pw.check_predict_dir(tmp_path / "file")
    assert str(err.value) == f"model.predict_dir {tmp_path / 'file'} is a file, not a folder"
    with pytest.raises(ConfigError) as err:
        pw.check_predict_dir(tmp_path)
    assert str(err.value) == (
        f"model.predict_dir {tmp_path} holds files that no predict wrote (no {MANIFEST_NAME}); predict replaces "
        "its whole output folder, so give a new or empty folder (or an earlier predict's output)"
    )
    (tmp_path / MANIFEST_NAME).write_text("{}")
    pw.check_predict_dir(tmp_path)  # an earlier predict's output


# ---------------------------------------------------------------- GraphScoreCollector


def _window_rows(window: str, pairs: list[tuple[int, int, float, int]], with_paths: bool = True) -> dict:
    """Rows of one multiview window: (i, j, prob, top_layer) per pair, views named v<k>."""
    rows = {
        "graph_name": np.asarray(["g"] * len(pairs)),
        "i": np.asarray([p[0] for p in pairs]),
        "j": np.asarray([p[1] for p in pairs]),
        "name_i": np.asarray([f"v{p[0]}" for p in pairs]),
        "name_j": np.asarray([f"v{p[1]}" for p in pairs]),
        "prob": np.asarray([p[2] for p in pairs], np.float32),
        "top_layer": np.asarray([p[3] for p in pairs]),
        "window": np.asarray([window] * len(pairs)),
    }
    if with_paths:
        rows["path_i"] = np.asarray([f"/p/{p[0]}.jpg" for p in pairs])
        rows["path_j"] = np.asarray([f"/p/{p[1]}.jpg" for p in pairs])
    return rows


def test_add_rows_of_windows_keeps_each_distinct_window_and_the_paths():
    collector = pw.GraphScoreCollector()
    collector.add_rows(_window_rows("0,1,4,5", [(0, 1, 0.75, 6)]), uniform_top=False)
    collector.add_rows(_window_rows("0,1,2,3", [(1, 0, 0.25, 2), (2, 0, 0.5, 3)]), uniform_top=False)
    collector.add_rows(_window_rows("0,1,2,3", [(0, 1, 0.125, 9)]), uniform_top=False)  # the same window again
    assert collector.graphs == {
        "g": {
            "names": {0: "v0", 1: "v1", 2: "v2"},
            # the mean over the windows; the top layer of the first window in sorted order
            "edges": {(0, 1): (0.5, 2), (0, 2): (0.5, 3)},
            "windows": {(0, 1): {"0,1,4,5": (0.75, 6), "0,1,2,3": (0.25, 2)}, (0, 2): {"0,1,2,3": (0.5, 3)}},
            "paths": {0: "/p/0.jpg", 1: "/p/1.jpg", 2: "/p/2.jpg"},
        }
    }
    plain = pw.GraphScoreCollector()  # no path columns: no paths kept
    plain.add_rows(_window_rows("0,1", [(0, 1, 0.5, 2)], with_paths=False), uniform_top=False)
    assert set(plain.graphs["g"]) == {"names", "edges", "windows"}


def test_add_rows_of_a_head_without_a_meaningful_top_layer_write_minus_one():
    collector = pw.GraphScoreCollector()
    collector.add_rows(_rows("g", ["a", "b", "c"], {(0, 1): 0.5, (1, 2): 0.25}), uniform_top=True)
    collector.add_rows(_window_rows("0,1,2", [(0, 2, 0.75, 4)]), uniform_top=True)
    assert collector.graphs["g"]["edges"] == {(0, 1): (0.5, -1), (1, 2): (0.25, -1), (0, 2): (0.75, -1)}


def _photos(folder, count: int) -> list[str]:
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(count):
        Image.new("RGB", (12, 8), (40 * k, 80, 120)).save(folder / f"{k}.jpg")
        paths.append(str(folder / f"{k}.jpg"))
    return paths


def test_write_a_complete_graph_exact_files_and_summary(tmp_path, caplog):
    paths = _photos(tmp_path / "photos", 3)
    collector = pw.GraphScoreCollector()
    rows = _window_rows("0,1,2", [(0, 1, 0.9, 4), (0, 2, 0.2, 8), (1, 2, 0.6, 12)])
    rows["path_i"] = np.asarray([paths[0], paths[0], paths[1]])
    rows["path_j"] = np.asarray([paths[1], paths[2], paths[2]])
    collector.add_rows(rows, uniform_top=False)
    with caplog.at_level(logging.WARNING, logger="covis_lightning"):
        written = collector.write(tmp_path / "out", "topk_percent", 0.5)
    assert caplog.text == ""
    assert written == {"g": {"folder": "g", "views": 3, "pairs_scored": 3, "pairs_selected": 2}}
    folder = tmp_path / "out" / "g"
    scores = np.load(folder / "scores.npy")
    assert scores.dtype == np.float32
    np.testing.assert_array_equal(scores, np.asarray([[1, 0.9, 0.2], [0.9, 1, 0.6], [0.2, 0.6, 1]], np.float32))
    assert (folder / "edges.csv").read_bytes() == (
        b"i,j,name_i,name_j,probability,top_layer\n0,1,v0,v1,0.900000,4\n0,2,v0,v2,0.200000,8\n1,2,v1,v2,0.600000,12\n"
    )
    assert (folder / "pairs.txt").read_text().split() == ["v0", "v1", "v1", "v2"]
    assert (folder / "graph.png").is_file()  # every photo's path is known: the contact sheet is drawn
    graph = json.loads((folder / "graph.json").read_text())
    assert (graph["graph"], graph["policy"], graph["budget"]) == ("g", "topk_percent", 0.5)
    assert [v["name"] for v in graph["views"]] == ["v0", "v1", "v2"] and all("sheet_xy" in v for v in graph["views"])


def test_write_an_incomplete_graph_warns_and_writes_no_pairs_txt(tmp_path, caplog):
    collector = pw.GraphScoreCollector()  # views 0, 2, 3 seen; 1 never: 1 of 6 pairs scored
    collector.add_rows(_window_rows("0,2,3", [(0, 3, 0.5, 4)]), uniform_top=False)
    collector.add_rows(_window_rows("2,3", [(2, 3, 0.25, 4)], with_paths=False), uniform_top=False)
    with caplog.at_level(logging.WARNING, logger="covis_lightning"):
        written = collector.write(tmp_path, "mst_budget", 1.0)
    assert written == {"g": {"folder": "g", "views": 4, "pairs_scored": 2, "pairs_selected": None}}
    assert caplog.messages == ["graph g: 4 of 6 pairs to score were not scored; pairs.txt not written"]
    assert not (tmp_path / "g" / "pairs.txt").exists() and not (tmp_path / "g" / "graph.json").exists()
    scores = np.load(tmp_path / "g" / "scores.npy")
    assert np.isnan(scores[0, 1]) and scores[1, 1] == 1.0 and scores[0, 3] == 0.5
    rows = (tmp_path / "g" / "edges.csv").read_text().splitlines()
    assert rows == ["i,j,name_i,name_j,probability,top_layer", "0,3,v0,v3,0.500000,4", "2,3,v2,v3,0.250000,4"]


def test_write_a_graph_missing_a_photos_path_draws_no_sheet_and_says_nothing(tmp_path, caplog):
    paths = _photos(tmp_path / "photos", 2)
    collector = pw.GraphScoreCollector()
    rows = _window_rows("0,1,2", [(0, 1, 0.9, 4), (0, 2, 0.2, 4), (1, 2, 0.6, 4)])
    rows["path_i"] = np.asarray([paths[0], paths[0], paths[1]])
    rows["path_j"] = np.asarray([paths[1], "", ""])  # view 2's path unknown
    collector.add_rows(rows, uniform_top=False)
    collector.graphs["g"]["paths"].pop(2)
    with caplog.at_level(logging.WARNING, logger="covis_lightning"):
        collector.write(tmp_path / "out", "topk_percent", 1.0)
    assert caplog.text == "" and not (tmp_path / "out" / "g" / "graph.png").exists()
    assert (tmp_path / "out" / "g" / "pairs.txt").is_file()


def _plan(names, files, pairs):
    from covis_lightning.model.predict_candidates import FolderPlan

    return FolderPlan("photos", list(names), list(files), "retrieval", "test", 2, pairs=list(pairs))


def test_write_a_planned_graph_uses_the_plans_photos_and_pairs(tmp_path, caplog):
    names = [f"p{k}.jpg" for k in range(5)]  # p4 is in no scored pair: the plan still counts it
    files = _photos(tmp_path / "photos", 5)
    planned = [(0, 1), (1, 2), (2, 3)]
    collector = pw.GraphScoreCollector()
    collector.add_rows(_rows("photos", names, {(0, 1): 0.9, (1, 2): 0.6, (2, 3): 0.3}), uniform_top=False)
    collector.add_rows(_rows("other", ["a", "b"], {(0, 1): 0.5}), uniform_top=False)  # no plan: every pair
    plans = {"photos": _plan(names, files, planned)}
    with caplog.at_level(logging.WARNING, logger="covis_lightning"):
        written = collector.write(tmp_path / "out", "threshold", 0.5, plans)
    assert written["photos"] == {
        "folder": "photos",
        "views": 5,
        "pairs_scored": 3,
        "pairs_selected": 2,
        "candidates": plans["photos"].summary(),
    }
    assert written["other"] == {"folder": "other", "views": 2, "pairs_scored": 1, "pairs_selected": 1}
    folder = tmp_path / "out" / "photos"
    assert np.load(folder / "scores.npy").shape == (5, 5)
    assert sorted(read_pairs(folder / "pairs.txt")) == [("p0.jpg", "p1.jpg"), ("p1.jpg", "p2.jpg")]  # >= 0.5
    assert (folder / "graph.png").is_file()  # drawn from the plan's files
    assert [v["name"] for v in json.loads((folder / "graph.json").read_text())["views"]] == names
    # a photo in no pair is named in a warning; no other warning (every planned pair was scored)
    assert caplog.messages == [
        "graph photos: 2 photo(s) have no pair in pairs.txt and will not be matched: p3.jpg, p4.jpg"
    ]
    caplog.clear()
    del collector.graphs["photos"]["edges"][(2, 3)]  # a planned pair left unscored: no selection
    with caplog.at_level(logging.WARNING, logger="covis_lightning"):
        written = collector.write(tmp_path / "again", "threshold", 0.5, plans)
    assert written["photos"]["pairs_selected"] is None and not (tmp_path / "again" / "photos" / "pairs.txt").exists()
    assert caplog.messages == ["graph photos: 1 of 3 pairs to score were not scored; pairs.txt not written"]


# ---------------------------------------------------------------- PredictScoreWriter hooks


class _Journal:
    """A stand-in for model/predict_journal.PredictJournal: journaled rows, appends, removal."""

    def __init__(self, rows: dict[tuple[str, int, int], float]) -> None:
        self.rows = {key: {"prob": prob} for key, prob in rows.items()}
        self.resumed = list(self.rows)  # the pairs a resumed predict takes from the journal
        self.appended: list[tuple[list[int], bool]] = []
        self.removed = False

    def as_columns(self) -> dict[str, np.ndarray]:
        keys = list(self.rows)
        return {
            "graph_name": np.asarray([g for g, _, _ in keys]),
            "i": np.asarray([i for _, i, _ in keys]),
            "j": np.asarray([j for _, _, j in keys]),
            "name_i": np.asarray([f"v{i}" for _, i, _ in keys]),
            "name_j": np.asarray([f"v{j}" for _, _, j in keys]),
            "prob": np.asarray([self.rows[k]["prob"] for k in keys], np.float32),
            "top_layer": np.asarray([7] * len(keys)),
        }

    def append(self, rows, uniform_top) -> None:
        self.appended.append((rows["i"].tolist(), uniform_top))

    def remove(self) -> None:
        self.removed = True


def _hooks(root, **hparams):
    """A stand-in trainer and module for the writer's hooks (predict_dir = root unless given)."""
    trainer = SimpleNamespace(world_size=1, is_global_zero=True, fast_dev_run=False, ckpt_path=None)
    trainer.loggers, trainer.default_root_dir = [], str(root.parent / "run")
    trainer.strategy = SimpleNamespace(broadcast=lambda folder: folder)
    values = {"predict_dir": str(root), "predict_policy": "threshold", "predict_budget": 0.5, **hparams}
    module = SimpleNamespace(hparams=AttributeDict(values), trainer=trainer, predict_step=lambda batch, batch_idx: None)
    return trainer, module


def test_setup_checks_the_output_folder_before_predict_only(tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    (user / "a.jpg").write_bytes(b"jpeg")
    trainer, module = _hooks(user)
    writer = pw.PredictScoreWriter()
    for stage in ("fit", "validate", "test"):
        writer.setup(trainer, module, stage)  # not predict: no folder of its own to check
    with pytest.raises(ConfigError, match="holds files that no predict wrote"):
        writer.setup(trainer, module, "predict")
    trainer.fast_dev_run = 1  # a smoke run writes nothing by default, but a predict_dir it was given it does
    with pytest.raises(ConfigError, match="holds files that no predict wrote"):
        writer.setup(trainer, module, "predict")
    module.hparams.predict_dir = None
    writer.setup(trainer, module, "predict")  # smoke run without predict_dir: nothing to check
    trainer.fast_dev_run = False
    (tmp_path / "run" / "predictions").mkdir(parents=True)
    (tmp_path / "run" / "predictions" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match=f"{tmp_path / 'run' / 'predictions'} holds files"):
        writer.setup(trainer, module, "predict")  # the default folder under the run is checked too


def test_epoch_start_takes_the_journaled_pairs_and_a_later_epoch_starts_afresh(tmp_path):
    trainer, module = _hooks(tmp_path / "pred")
    module.predict_journal = _Journal({("g", 0, 1): 0.25, ("g", 1, 2): 0.5})
    writer = pw.PredictScoreWriter()
    writer.on_predict_epoch_start(trainer, module)
    assert writer.reused == 2
    assert writer.collector.graphs["g"]["edges"] == {(0, 1): (0.25, 7), (1, 2): (0.5, 7)}  # top layer as journaled
    module.predict_journal = None
    writer.on_predict_epoch_start(trainer, module)
    assert writer.reused == 0 and writer.collector.graphs == {}
    module.predict_journal = _Journal({})
    writer.on_predict_epoch_start(trainer, module)
    assert writer.reused == 0 and writer.collector.graphs == {}


def test_batch_end_keeps_the_top_layer_rule_and_does_not_journal_a_replayed_batch(tmp_path, monkeypatch):
    trainer, module = _hooks(tmp_path / "pred")
    module.predict_journal = journal = _Journal({})
    monkeypatch.setattr(pw.torch.distributed, "is_initialized", lambda: True)  # a process group of one rank
    writer = pw.PredictScoreWriter()
    uniform = {"rows": _rows("g", ["a", "b", "c"], {(0, 1): 0.5}), "uniform_top": True}
    writer.write_on_batch_end(trainer, module, uniform, None, None, 0, 0)
    replayed = {"rows": _rows("g", ["a", "b", "c"], {(1, 2): 0.25}), "uniform_top": False, "reused": True}
    writer.write_on_batch_end(trainer, module, replayed, None, None, 1, 0)
    assert writer.collector.graphs["g"]["edges"] == {(0, 1): (0.5, -1), (1, 2): (0.25, 4)}
    assert journal.appended == [([0], True)]  # the replayed batch came from the journal: not written again


def test_a_rank_other_than_0_sends_its_rows_with_no_gather_list(monkeypatch):
    calls = []
    monkeypatch.setattr(pw, "_distributed", lambda trainer: True)
    monkeypatch.setattr(pw.torch.distributed, "gather_object", lambda obj, gathered, dst: calls.append(gathered))
    writer = pw.PredictScoreWriter()
    prediction = {"rows": _rows("g", ["a", "b"], {(0, 1): 0.5}), "uniform_top": False}
    writer.write_on_batch_end(SimpleNamespace(world_size=2, is_global_zero=False), None, prediction, None, None, 0, 0)
    assert calls == [None] and writer.collector.graphs == {}  # torch refuses a gather list off the destination


def _epoch(writer, trainer, module, graphs: dict) -> None:
    writer.on_predict_epoch_start(trainer, module)
    for name, (names, probs) in graphs.items():
        writer.write_on_batch_end(
            trainer, module, {"rows": _rows(name, names, probs), "uniform_top": False}, None, None, 0, 0
        )
    writer.on_predict_epoch_end(trainer, module)


def test_epoch_end_summary_manifest_log_and_journal(tmp_path, monkeypatch, caplog):
    root = tmp_path / "pred"
    trainer, module = _hooks(
        root, backbone="tiny", weights="w.pt", head="moe", layers=[4, 8], mode="pairwise", image_size=518
    )
    module.predict_journal = journal = _Journal({})
    clock = iter([100.0, 103.5])
    monkeypatch.setattr(pw.time, "perf_counter", lambda: next(clock))
    names = ["a.jpg", "b.jpg", "c.jpg"]
    with caplog.at_level(logging.INFO, logger=pw.__name__):
        _epoch(
            pw.PredictScoreWriter(),
            trainer,
            module,
            {"g": (names, {(0, 1): 0.9, (0, 2): 0.2, (1, 2): 0.6}), "h": (names, {(0, 1): 0.9})},
        )
    summary = json.loads((root / "predict.json").read_text())
    model = {
        "checkpoint": None,
        "backbone": "tiny",
        "weights": "w.pt",
        "head": "moe",
        "layers": [4, 8],
        "mode": "pairwise",
        "image_size": 518,
    }
    assert summary == {
        "policy": "threshold",
        "budget": 0.5,
        "candidates": "all",
        "time_s": 3.5,
        "reused_pairs": 0,
        "model": model,
        "graphs": {
            "g": {"folder": "g", "views": 3, "pairs_scored": 3, "pairs_selected": 2},
            "h": {"folder": "h", "views": 2, "pairs_scored": 1, "pairs_selected": 1},
        },
    }
    manifest = check_manifest(root)
    assert (manifest["kind"], manifest["model"]) == ("predict scores", model)
    assert journal.removed  # the outputs are complete: the journal goes
    assert caplog.messages[-2:] == [
        f"predict: wrote 2 graph(s) under {root} in 3.5 s: 4 pairs scored, 3 selected for pairs.txt "
        "(threshold, budget 0.5)",
        f"predict: files {root / 'g'}/{{scores.npy,edges.csv,pairs.txt,graph.png,graph.md,graph.json}} "
        f"(and 1 more graph folders), {root / 'predict.json'}, {root / MANIFEST_NAME}",
    ]


def test_epoch_end_records_the_plans_candidates_and_the_checkpoint(tmp_path, caplog):
    root = tmp_path / "pred"
    trainer, module = _hooks(root, predict_candidates="retrieval")
    trainer.ckpt_path = tmp_path / "best.ckpt"
    names = ["a.jpg", "b.jpg", "c.jpg"]
    module.predict_plans = {"g": _plan(names, ["", "", ""], [(0, 1), (1, 2)])}
    with caplog.at_level(logging.INFO, logger=pw.__name__):
        _epoch(pw.PredictScoreWriter(), trainer, module, {"g": (names, {(0, 1): 0.9})})  # (1, 2) unscored
    summary = json.loads((root / "predict.json").read_text())
    assert summary["candidates"] == "retrieval" and summary["model"]["checkpoint"] == str(tmp_path / "best.ckpt")
    assert summary["graphs"]["g"]["candidates"] == module.predict_plans["g"].summary()
    assert summary["graphs"]["g"]["pairs_selected"] is None
    assert (
        f"under {root} in" in caplog.messages[-2]
        and ": 1 pairs scored, 0 selected for pairs.txt" in caplog.messages[-2]
    )
    assert (
        caplog.messages[-1].startswith(f"predict: files {root / 'g'}/{{")
        and "more graph folders" not in caplog.messages[-1]
    )


def test_epoch_end_of_a_smoke_run_writes_only_into_a_given_predict_dir(tmp_path):
    root = tmp_path / "pred"
    trainer, module = _hooks(root)
    trainer.fast_dev_run = 1
    _epoch(pw.PredictScoreWriter(), trainer, module, {"g": (["a", "b"], {(0, 1): 0.5})})
    assert (root / "predict.json").is_file()  # given: written
    module.hparams.predict_dir = None
    _epoch(pw.PredictScoreWriter(), trainer, module, {"g": (["a", "b"], {(0, 1): 0.5})})
    assert not (tmp_path / "run").exists()  # not given: nothing written
    trainer.fast_dev_run = False
    _epoch(pw.PredictScoreWriter(), trainer, module, {"g": (["a", "b"], {(0, 1): 0.5})})
    assert (tmp_path / "run" / "predictions" / "predict.json").is_file()  # a real run: under the run folder


def test_epoch_end_with_no_graph_writes_an_empty_summary(tmp_path):
    root = tmp_path / "pred"
    trainer, module = _hooks(root)
    _epoch(pw.PredictScoreWriter(), trainer, module, {})
    assert json.loads((root / "predict.json").read_text())["graphs"] == {}


@pytest.mark.parametrize("earlier", [10, 11])
def test_the_dropped_graphs_warning_names_ten_at_most(tmp_path, caplog, earlier):
    root = tmp_path / "pred"
    root.mkdir()
    old = [f"old{k:02d}" for k in range(earlier)]
    (root / "predict.json").write_text(json.dumps({"graphs": {name: {} for name in [*old, "g"]}}))
    trainer, module = _hooks(root)
    with caplog.at_level(logging.WARNING, logger=pw.__name__):
        _epoch(pw.PredictScoreWriter(), trainer, module, {"g": (["a", "b"], {(0, 1): 0.5})})
    listed = ", ".join(old[:10]) + (", ..." if earlier > 10 else "")
    assert caplog.messages == [
        f"predict: replaced the earlier predict in {root}; {earlier} graph(s) it held are not in this run and are "
        f"gone: {listed} (give each run its own model.predict_dir to keep both)"
    ]
