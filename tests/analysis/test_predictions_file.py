"""Predictions file: round trip, id remapping, validation errors naming the file."""

import json

import numpy as np
import pytest
import torch
from analysis_helpers import tiny_arrays

from covis_lightning.analysis import PredictionsFormatError, load_predictions, save_predictions


def test_round_trip_with_optional_keys(tmp_path):
    arrays = tiny_arrays()
    arrays["probs"] = torch.from_numpy(arrays["probs"])  # tensors are accepted too
    layer_probs = np.random.default_rng(0).random((18, 3)).astype(np.float32)
    path = tmp_path / "test" / "predictions.npz"
    save_predictions(
        path,
        **arrays,
        layer_probs=layer_probs,
        view_paths=[["a.png", "b.png"], ["c.png"], []],
        meta={"mode": "multiview"},
    )
    loaded = load_predictions(path)
    assert loaded.num_pairs == 18 and loaded.num_graphs == 3 and loaded.has_gate
    assert loaded.probs.dtype == np.float32 and loaded.graph.dtype == np.int64
    assert np.array_equal(loaded.layer_probs, layer_probs)
    assert loaded.view_paths_of("Scene1-1/0") == ["c.png", ""]
    assert loaded.meta == {"mode": "multiview"}
    truth, probs = loaded.graph_matrices(0)
    assert truth.shape == (4, 4) and np.isnan(truth[0, 0]) and truth[0, 1] == truth[1, 0]
    assert [p.name for p in path.parent.iterdir()] == ["predictions.npz"]  # no temp file left
    with np.load(path, allow_pickle=False) as raw:  # stored without pickles
        assert json.loads(str(raw["meta"])) == {"mode": "multiview"}


def test_no_gate_and_mapping_graph_names(tmp_path):
    path = tmp_path / "p.npz"
    saved = save_predictions(
        path,
        probs=[0.2, 0.9],
        labels=[0.0, float("nan")],
        graph=[70, 12],
        view_i=[0, 1],
        view_j=[1, 2],
        graph_names={70: "B/0", 12: "A/0"},
    )
    loaded = load_predictions(path)
    assert loaded.gate.shape == (2, 0) and not loaded.has_gate
    assert list(loaded.graph_names) == ["A/0", "B/0"] and list(loaded.graph) == [1, 0]
    assert np.isnan(loaded.overlap).all() and np.isnan(loaded.labels[1])
    assert saved.source == str(path)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.update(version=np.asarray(7)), "unsupported version 7"),
        (lambda a: a.pop("overlap"), "missing keys \\['overlap'\\]"),
        (lambda a: a.update(labels=a["labels"][:-1]), "labels has 17 entries"),
        (lambda a: a.update(gate=a["gate"][:, :2]), "gate must be"),
        (lambda a: a.update(graph=a["graph"] + 5), "graph ids must index graph_names"),
        (lambda a: a.update(view_i=a["view_j"]), "view_i must satisfy"),
        (lambda a: a.update(labels=a["labels"] * 2), "labels must be 0, 1 or nan"),
    ],
)
def test_reader_errors_name_the_file(tmp_path, change, message):
    good = tmp_path / "good.npz"
    save_predictions(good, **tiny_arrays())
    with np.load(good) as raw:
        arrays = {key: raw[key] for key in raw.files}
    change(arrays)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(PredictionsFormatError, match=message) as info:
        load_predictions(bad)
    assert str(bad) in str(info.value)


def test_writer_rejects_bad_arrays_and_missing_file(tmp_path):
    arrays = tiny_arrays()
    arrays["probs"] = arrays["probs"][:, None]
    with pytest.raises(PredictionsFormatError, match="probs must be 1-D"):
        save_predictions(tmp_path / "x.npz", **arrays)
    assert not (tmp_path / "x.npz").exists()
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_predictions(tmp_path / "nope.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(PredictionsFormatError, match="junk.npz"):
        load_predictions(tmp_path / "junk.npz")
