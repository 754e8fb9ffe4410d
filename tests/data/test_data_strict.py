"""Strict split files and honest data: unknown keys, duplicates, base-scene leakage, NaN depth/pose,
warnings that survive the index cache, CSV encodings, out-of-range DataModule options."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
from data_helpers import write_graph

from covis_lightning.data import CoVisionDataModule, DataFormatError, load_index, load_split
from covis_lightning.data.reader import read_ground_truth


def _entries(*graphs: str) -> list[dict]:
    return [{"scene_version": g.split("/")[0], "split_id": g.split("/")[1]} for g in graphs]


def _split(tmp_path: Path, **sets) -> Path:
    path = tmp_path / "split.json"
    raw = {"info": {"dataset_type": "gibson"}}
    raw.update({k: v if k == "info" else _entries(*v) for k, v in sets.items()})
    path.write_text(json.dumps(raw))
    return path


# ----------------------------------------------------------------------------- split files
def test_unknown_key_is_an_error_with_did_you_mean(tmp_path):
    path = _split(tmp_path, train=["A-1/0"], val=["B-1/0"], Test=["C-1/0"])
    with pytest.raises(DataFormatError, match=r"unknown key 'Test' \(did you mean 'test'\?\)") as err:
        load_split(path)
    assert str(path) in str(err.value)


def test_unknown_key_far_from_any_known_has_no_suggestion(tmp_path):
    path = _split(tmp_path, train=["A-1/0"], val=["B-1/0"], extra_graphs=["C-1/0"])
    with pytest.raises(DataFormatError, match="unknown key 'extra_graphs'") as err:
        load_split(path)
    assert "did you mean" not in str(err.value)


def test_graph_listed_twice_is_an_error(tmp_path):
    path = _split(tmp_path, train=["A-1/0", "B-1/0", "A-1/0"], val=["C-1/0"])
    with pytest.raises(DataFormatError, match=r"train lists graph A-1/0 twice \(train\[0\] and train\[2\]\)"):
        load_split(path)


@pytest.mark.parametrize(
    ("train", "val", "scene"),
    [
        (["Synth000-1/0", "Synth001-1/0"], ["Synth000-2/0"], "Synth000"),  # another version
        (["Synth000-1/0", "Synth001-1/0"], ["Synth001-1/1"], "Synth001"),  # same scene, another floor
    ],
)
def test_base_scene_in_train_and_val_is_an_error_naming_it(tmp_path, train, val, scene):
    path = _split(tmp_path, train=train, val=val)
    with pytest.raises(DataFormatError, match="not disjoint by base scene") as err:
        load_split(path)
    text = str(err.value)
    assert f"{scene} (" in text and val[0] in text and "allow_scene_overlap" in text


def test_val_and_test_must_be_disjoint_too(tmp_path):
    path = _split(tmp_path, train=["A-1/0"], val=["B-1/0"], test=["B-2/0"])
    with pytest.raises(DataFormatError, match="both val and test: B "):
        load_split(path)


def test_allow_scene_overlap_warns_but_loads(tmp_path, caplog):
    path = _split(tmp_path, train=["Synth000-1/0"], val=["Synth000-1/1"])
    with caplog.at_level(logging.WARNING):
        split = load_split(path, allow_scene_overlap=True)
    assert split.sets["val"] == ["Synth000-1/1"]
    assert any("allow_scene_overlap=True" in r.getMessage() for r in caplog.records)


def test_same_graph_in_two_sets_stays_an_error_with_the_opt_out(tmp_path):
    path = _split(tmp_path, train=["A-1/0"], val=["A-1/0"])
    with pytest.raises(DataFormatError, match="are in train and in val"):
        load_split(path, allow_scene_overlap=True)


def test_hm3d_scene_ids_compare_whole(tmp_path):
    """HM3D ids have no version suffix: 00800-TEEsav23 and 00800-TEEsav24 are different scenes."""
    path = tmp_path / "split.json"
    raw = {"info": {"dataset_type": "hm3d"}, "train": _entries("00800-TEEsav23/0"), "val": _entries("00800-TEEsav24/0")}
    path.write_text(json.dumps(raw))
    assert load_split(path).sets["val"] == ["00800-TEEsav24/0"]


@pytest.mark.parametrize("info", ["gibson", ["a"], 3])
def test_info_that_is_not_an_object_is_one_error(tmp_path, info):
    path = _split(tmp_path, train=["A-1/0"], val=["B-1/0"], info=info)
    with pytest.raises(DataFormatError, match="'info' must be an object"):
        load_split(path)


def test_split_file_that_is_not_utf8(tmp_path):
    path = tmp_path / "split.json"
    path.write_bytes(b'{"train": [], "info": {"source": "\xff\xfe"}}')
    with pytest.raises(DataFormatError, match="not UTF-8") as err:
        load_split(path)
    assert str(path) in str(err.value)


def test_datamodule_checks_leakage_of_generated_and_root_sets(tmp_path, cache_dir):
    """val_roots holding a version of a train scene leak as much as a split file would."""
    write_graph(tmp_path / "a", "Adrian-1", views=3)
    write_graph(tmp_path / "a", "Bolton-1", views=3)
    write_graph(tmp_path / "b", "Adrian-2", views=3)
    kwargs = dict(train_roots=[str(tmp_path / "a")], val_roots=[str(tmp_path / "b")], cache_dir=cache_dir)
    with pytest.raises(DataFormatError, match=r"Adrian \(Adrian-1/0 in train, Adrian-2/0 in val\)"):
        CoVisionDataModule(image_size=14, **kwargs).setup("fit")
    dm = CoVisionDataModule(image_size=14, allow_scene_overlap=True, **kwargs)
    dm.setup("fit")
    assert [g.name for g in dm.graphs["val"]] == ["Adrian-2/0"]


# ----------------------------------------------------------------------------- depth / pose
def _graph_with_geometry(tmp_path: Path, bad: str | None) -> Path:
    obs = write_graph(tmp_path / "r", "Adrian-1", views=3, size=(8, 6))
    depth = np.full((3, 6, 8), 2.0, np.float32)
    pose = np.zeros((3, 6), np.float32)
    if bad == "depth":
        depth[1, 2, 3] = np.nan
    elif bad == "pose":
        pose[2, 0] = np.inf
    np.save(obs / "saved_dep.npy", depth)
    np.save(obs / "saved_pose.npy", pose)
    return obs


def test_finite_depth_and_pose_give_fractions(tmp_path, cache_dir):
    _graph_with_geometry(tmp_path, None)
    graph = load_index([tmp_path / "r"], cache_dir)["Adrian-1/0"]
    assert graph.fractions is not None and len(graph.fractions) == 3


@pytest.mark.parametrize(("bad", "file"), [("depth", "saved_dep.npy"), ("pose", "saved_pose.npy")])
def test_nan_or_inf_in_depth_or_pose_gives_unknown_overlap_and_a_warning(tmp_path, cache_dir, caplog, bad, file):
    obs = _graph_with_geometry(tmp_path, bad)
    with caplog.at_level(logging.WARNING):
        graph = load_index([tmp_path / "r"], cache_dir)["Adrian-1/0"]
    assert graph.fractions is None  # unknown, not a confident 0.0
    messages = [r.getMessage() for r in caplog.records]
    assert any(str(obs) in m and file in m and "NaN or inf" in m for m in messages), messages
    dm = CoVisionDataModule(train_roots=[str(tmp_path / "r")], image_size=14, cache_dir=cache_dir)
    item = dm._dataset([graph], train=False)[0]
    assert np.isnan(float(item["overlap"]))


def test_cached_index_repeats_its_warnings_on_every_run(tmp_path, cache_dir, caplog):
    obs = _graph_with_geometry(tmp_path, "depth")
    with caplog.at_level(logging.WARNING):
        load_index([tmp_path / "r"], cache_dir)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        load_index([tmp_path / "r"], cache_dir)  # from the cache this time
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 1, messages
    assert "had 1 warning(s) when indexed" in messages[0] and str(obs) in messages[0]
    cached = json.loads(next(Path(cache_dir).glob("index-*.json")).read_text())
    assert len(cached["warnings"]) == 1


def test_clean_cached_index_is_silent(tmp_path, cache_dir, caplog):
    _graph_with_geometry(tmp_path, None)
    load_index([tmp_path / "r"], cache_dir)
    with caplog.at_level(logging.WARNING):
        load_index([tmp_path / "r"], cache_dir)
    assert not caplog.records


# ----------------------------------------------------------------------------- CSV encodings
def test_csv_with_a_utf8_byte_order_mark_is_read(tmp_path):
    obs = write_graph(tmp_path, "Adrian-1", views=3)
    csv = obs / "GroundTruth.csv"
    csv.write_bytes(b"\xef\xbb\xbf" + csv.read_bytes())
    pairs, labels = read_ground_truth(csv, ["best_color_0.png", "best_color_1.png", "best_color_2.png"])
    assert pairs == [(0, 1), (0, 2), (1, 2)] and labels == [1, 0, 1]


def test_csv_that_is_not_utf8_names_the_file(tmp_path):
    obs = write_graph(tmp_path, "Adrian-1", views=3)
    csv = obs / "GroundTruth.csv"
    csv.write_bytes(csv.read_bytes().replace(b"image_1", b"image_\xe91"))
    with pytest.raises(DataFormatError, match="not UTF-8") as err:
        read_ground_truth(csv, ["best_color_0.png", "best_color_1.png", "best_color_2.png"])
    assert str(csv) in str(err.value)


# ----------------------------------------------------------------------------- options
@pytest.mark.parametrize(
    ("option", "value", "words"),
    [
        ("batch_size", 0, "data.batch_size must be an integer >= 1, got 0"),
        ("eval_batch_size", 0, "data.eval_batch_size must be an integer >= 1"),
        ("overlap_stride", 0, "data.overlap_stride must be an integer >= 1, got 0"),
        ("num_workers", -1, "data.num_workers must be an integer >= 0"),
        ("max_pairs_per_graph", 0, "data.max_pairs_per_graph must be an integer >= 1"),
        ("image_size", 500, "data.image_size=500 is not a multiple of the patch size 14 (try 490 or 504)"),
        ("image_size", 0, "data.image_size must be an integer >= 1"),
        ("train_ratio", 1.0, "data.train_ratio must be in (0, 1)"),
    ],
)
def test_out_of_range_options_fail_at_construction(tmp_path, option, value, words):
    with pytest.raises(ValueError) as err:
        CoVisionDataModule(train_roots=[str(tmp_path)], **{option: value})
    assert words in str(err.value)


def test_predict_folder_dot_names_the_graph_after_the_real_folder(tmp_path, monkeypatch):
    photos = tmp_path / "my_photos"
    obs = write_graph(tmp_path, "Adrian-1", views=2)
    photos.mkdir()
    for k in range(2):
        (photos / f"v{k}.png").write_bytes((obs / f"best_color_{k}.png").read_bytes())
    monkeypatch.chdir(photos)
    dm = CoVisionDataModule(predict_folder=".", image_size=14)
    dm.setup("predict")
    assert dm.datasets["predict"].name == "my_photos"
