import json
import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from data_helpers import csv_row, write_graph
from PIL import Image

from covis_lightning.data import reader
from covis_lightning.data.reader import OverlapSettings, load_index
from covis_lightning.errors import DataFormatError

NO_OVERLAP = OverlapSettings(compute=False)


def _load(root, cache_dir, **kw):
    return load_index([str(root)], cache_dir=cache_dir, settings=kw.pop("settings", NO_OVERLAP), **kw)


def test_views_are_in_numeric_order(tmp_path, cache_dir):
    labels = {(i, j): int(j == 10) for i in range(12) for j in range(i + 1, 12)}
    write_graph(tmp_path / "gvgg", views=12, labels=labels)
    g = _load(tmp_path / "gvgg", cache_dir)["Adrian-1/0"]
    assert g.views[9:12] == ["best_color_9.png", "best_color_10.png", "best_color_11.png"]
    # label of (i, j) must follow the file names, not a lexicographic position
    assert all(lab == int(j == 10) for (i, j), lab in zip(g.pairs, g.labels))
    assert g.base_scene == "Adrian" and g.floor == "0" and g.dataset == "gibson" and g.size == (8, 6)


def test_hm3d_parts_and_globs(tmp_path, cache_dir):
    write_graph(tmp_path / "hvgg" / "parta", scene="00001-abc.basis")
    write_graph(tmp_path / "hvgg" / "partb", scene="00002-def.basis", floor="1")
    idx = load_index([str(tmp_path / "hvgg" / "part*")], cache_dir=cache_dir, settings=NO_OVERLAP)
    assert sorted(idx) == ["00001-abc/0", "00002-def/1"]
    assert idx["00001-abc/0"].dataset == "hm3d" and idx["00001-abc/0"].base_scene == "00001-abc"
    # a root holding parts directly works too
    assert sorted(load_index([str(tmp_path / "hvgg")], cache_dir=cache_dir, settings=NO_OVERLAP)) == sorted(idx)


def test_index_is_cached_and_a_change_reindexes(tmp_path, cache_dir, monkeypatch):
    root = tmp_path / "gvgg"
    obs = write_graph(root, views=3, labels={(0, 1): 0, (0, 2): 0, (1, 2): 1})
    first = _load(root, cache_dir)
    calls = []
    original = reader.read_graph
    monkeypatch.setattr(reader, "read_graph", lambda *a, **k: calls.append(a) or original(*a, **k))
    assert _load(root, cache_dir)["Adrian-1/0"].labels == first["Adrian-1/0"].labels
    assert calls == []  # served from the cache, nothing parsed
    # flip one label: the CSV's size/mtime change, so the root is re-indexed
    text = (obs / "GroundTruth.csv").read_text().replace("best_color_1.png,0", "best_color_1.png,1")
    time.sleep(0.01)
    (obs / "GroundTruth.csv").write_text(text)
    again = _load(root, cache_dir)
    assert len(calls) == 1
    assert first["Adrian-1/0"].labels == [0, 0, 1] and again["Adrian-1/0"].labels == [1, 0, 1]
    # a new graph folder is found too
    write_graph(root, scene="Adrian-2")
    assert sorted(_load(root, cache_dir)) == ["Adrian-1/0", "Adrian-2/0"]


def test_missing_ground_truth_skips_graph_with_warning(tmp_path, cache_dir, caplog):
    root = tmp_path / "gvgg"
    write_graph(root, scene="Adrian-1")
    obs = write_graph(root, scene="Adrian-2")
    (obs / "GroundTruth.csv").unlink()
    with caplog.at_level(logging.WARNING):
        idx = _load(root, cache_dir)
    assert list(idx) == ["Adrian-1/0"]
    assert str(obs) in caplog.text and "GroundTruth.csv" in caplog.text


def test_non_numeric_label_rows_are_skipped_with_warning(tmp_path, cache_dir, caplog):
    rows = [
        csv_row("Adrian-1", "0", 0, 1, "1"),
        ["image_1", "image_2", "label"],
        csv_row("Adrian-1", "0", 0, 2, "0"),
        csv_row("Adrian-1", "0", 1, 2, "1"),
    ]
    obs = write_graph(tmp_path / "gvgg", rows=rows)
    with caplog.at_level(logging.WARNING):
        g = _load(tmp_path / "gvgg", cache_dir)["Adrian-1/0"]
    assert g.labels == [1, 0, 1]
    assert "non-numeric" in caplog.text and str(obs / "GroundTruth.csv") in caplog.text and "line 3" in caplog.text


@pytest.mark.parametrize("bad", ["2", "0.5", "-1"])
def test_label_outside_01_stops(tmp_path, cache_dir, bad):
    rows = [
        csv_row("Adrian-1", "0", 0, 1, bad),
        csv_row("Adrian-1", "0", 0, 2, "0"),
        csv_row("Adrian-1", "0", 1, 2, "1"),
    ]
    obs = write_graph(tmp_path / "gvgg", rows=rows)
    with pytest.raises(DataFormatError, match=f"{obs / 'GroundTruth.csv'} line 2: label '{bad}' is not 0 or 1"):
        _load(tmp_path / "gvgg", cache_dir)


def test_row_naming_missing_image_stops(tmp_path, cache_dir):
    rows = [csv_row("Adrian-1", "0", 0, 1, "1"), csv_row("Adrian-1", "0", 0, 5, "0")]
    write_graph(tmp_path / "gvgg", rows=rows)
    with pytest.raises(DataFormatError, match=r"line 3: names image .*best_color_5\.png"):
        _load(tmp_path / "gvgg", cache_dir)


def test_incomplete_upper_triangle_stops(tmp_path, cache_dir):
    obs = write_graph(tmp_path / "gvgg", views=4, labels={(0, 1): 1, (0, 2): 0, (1, 2): 1})
    with pytest.raises(DataFormatError, match=r"3 of 6 pairs of the upper triangle have no label.*best_color_3"):
        _load(tmp_path / "gvgg", cache_dir)
    assert obs.exists()


def test_bad_graph_can_be_skipped_by_policy(tmp_path, cache_dir, caplog):
    write_graph(tmp_path / "gvgg", scene="Adrian-1")
    write_graph(tmp_path / "gvgg", scene="Adrian-2", views=4, labels={(0, 1): 1})
    with caplog.at_level(logging.WARNING):
        idx = _load(tmp_path / "gvgg", cache_dir, skip_bad_graphs=True)
    assert list(idx) == ["Adrian-1/0"] and "skipping bad graph" in caplog.text and "Adrian-2" in caplog.text


def test_views_of_different_sizes_stop(tmp_path, cache_dir):
    obs = write_graph(tmp_path / "gvgg", views=3)
    Image.new("RGB", (10, 6)).save(obs / "best_color_2.png")
    with pytest.raises(DataFormatError, match=r"different sizes: best_color_0.png is 8x6, best_color_2.png is 10x6"):
        _load(tmp_path / "gvgg", cache_dir)


def test_corrupt_png_header_stops_at_index_time(tmp_path, cache_dir):
    obs = write_graph(tmp_path / "gvgg", views=3)
    (obs / "best_color_1.png").write_bytes(b"not a png at all")
    with pytest.raises(DataFormatError, match=r"cannot read image header of .*best_color_1\.png"):
        _load(tmp_path / "gvgg", cache_dir)


def test_empty_or_missing_root_stops(tmp_path, cache_dir):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFormatError, match=r"holds no graph"):
        _load(tmp_path / "empty", cache_dir)
    with pytest.raises(DataFormatError, match=r"dataset root not found: .*nowhere"):
        _load(tmp_path / "nowhere", cache_dir)
    with pytest.raises(DataFormatError, match=r"matches no folder"):
        load_index([str(tmp_path / "nowhere" / "part*")], cache_dir=cache_dir)


def test_optional_files_strength_and_overlap(synthetic_root, cache_dir, tmp_path):
    idx = load_index([str(synthetic_root.gibson_root)], cache_dir=cache_dir, settings=OverlapSettings(stride=1))
    g = next(iter(idx.values()))
    rel = np.load(os.path.join(g.obs_dir, "rel_mat.npy"))
    assert g.strength == [float(rel[i, j]) for i, j in g.pairs]
    assert g.fractions is not None and len(g.fractions) == len(g.pairs)
    # a malformed optional file is ignored with a warning, not a crash
    copy = tmp_path / "copy"
    shutil.copytree(synthetic_root.gibson_root, copy)
    obs = os.path.join(copy, os.path.relpath(g.obs_dir, synthetic_root.gibson_root))
    np.save(os.path.join(obs, "rel_mat.npy"), np.zeros((2, 2)))
    g2 = load_index([str(copy)], cache_dir=cache_dir, settings=NO_OVERLAP)[g.name]
    assert g2.strength is None and g2.labels == g.labels


def test_rows_with_the_images_in_reverse_order_land_in_their_cell(tmp_path, cache_dir):
    """Annotators write a pair either way round: (j, i) is the cell (i, j) of the upper triangle."""
    labels = {(0, 1): 1, (0, 2): 0, (0, 3): 1, (1, 2): 1, (1, 3): 0, (2, 3): 0}
    # every row but one written image_1 > image_2, in a shuffled order
    rows = [csv_row("Adrian-1", "0", j, i, str(labels[(i, j)])) for i, j in [(2, 3), (0, 2), (1, 3), (0, 3), (1, 2)]]
    rows.append(csv_row("Adrian-1", "0", 0, 1, str(labels[(0, 1)])))
    write_graph(tmp_path / "gvgg", views=4, rows=rows)
    g = _load(tmp_path / "gvgg", cache_dir)["Adrian-1/0"]
    assert g.pairs == list(labels) and g.labels == list(labels.values())


def test_a_pair_written_both_ways_with_two_labels_is_a_conflict(tmp_path, cache_dir):
    rows = [
        csv_row("Adrian-1", "0", 0, 1, "1"),
        csv_row("Adrian-1", "0", 0, 2, "0"),
        csv_row("Adrian-1", "0", 1, 2, "1"),
        csv_row("Adrian-1", "0", 1, 0, "1"),  # the same pair, the same label: fine
    ]
    write_graph(tmp_path / "gvgg", rows=rows)
    assert _load(tmp_path / "gvgg", cache_dir)["Adrian-1/0"].labels == [1, 0, 1]
    write_graph(tmp_path / "gvgg", rows=[*rows, csv_row("Adrian-1", "0", 2, 0, "1")])
    with pytest.raises(DataFormatError, match=r"line 6: pair \(best_color_0\.png, best_color_2\.png\) has conflicting"):
        _load(tmp_path / "gvgg", cache_dir)


# ----------------------------------------------------------------------------- exact behaviour
# (each found by mutation testing: a one-line change of reader.py that no test above told apart)
VIEWS3 = ["best_color_0.png", "best_color_1.png", "best_color_2.png"]
OWN = "./temp/More_vis/Adrian-1/0/saved_obs"


def _csv(tmp_path, text: str, views: int = 3):
    """A graph Adrian-1/0 whose GroundTruth.csv is ``text`` verbatim; returns its path."""
    obs = write_graph(tmp_path / "gvgg", views=views)
    (obs / "GroundTruth.csv").write_bytes(text.encode())
    return obs / "GroundTruth.csv"


def _rows(*rows) -> str:
    return "image_1,image_2,label\n" + "".join(",".join(r) + "\n" for r in rows)


def _full(prefix: str = OWN, sep: str = "/") -> list[list[str]]:
    return [
        [f"{prefix}{sep}best_color_{i}.png", f"{prefix}{sep}best_color_{j}.png", str((i + j) % 2)]
        for i, j in [(0, 1), (0, 2), (1, 2)]
    ]


def test_natural_key_compares_numbers_as_numbers():
    assert reader.natural_key("view10b2") == ["view", 10, "b", 2, ""]
    assert sorted(["view_10", "view_9", "a"], key=reader.natural_key) == ["a", "view_9", "view_10"]


def test_default_cache_dir_is_covis_cache_dir_or_home_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("COVIS_CACHE_DIR", str(tmp_path / "mine"))
    assert reader.default_cache_dir() == tmp_path / "mine" / "index"
    monkeypatch.delenv("COVIS_CACHE_DIR")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert reader.default_cache_dir() == tmp_path / "home" / ".cache" / "covis_lightning" / "index"


@pytest.mark.parametrize("fractions", [[(0.25, 0.75)], None])
def test_graph_record_json_round_trip_is_exact_and_relative(tmp_path, fractions):
    root = tmp_path / "gvgg"
    record = reader.GraphRecord(
        name="Adrian-1/0",
        dataset="gibson",
        scene_version="Adrian-1",
        base_scene="Adrian",
        floor="0",
        obs_dir=str(root / "temp" / "More_vis" / "Adrian-1" / "0" / "saved_obs"),
        views=VIEWS3[:2],
        size=(8, 6),
        pairs=[(0, 1)],
        labels=[1],
        strength=[0.5],
        fractions=fractions,
    )
    stored = json.loads(json.dumps(record.to_json(str(root))))  # the cache holds JSON: tuples become lists
    assert stored["obs_dir"] == os.path.join("temp", "More_vis", "Adrian-1", "0", "saved_obs")
    assert reader.GraphRecord.from_json(stored, str(root)) == record


def test_a_cached_graph_equals_the_indexed_one(tmp_path, cache_dir):
    write_graph(tmp_path / "gvgg", views=3)
    first = _load(tmp_path / "gvgg", cache_dir)
    assert _load(tmp_path / "gvgg", cache_dir) == first  # the second from the cache
    assert first["Adrian-1/0"].scene_version == "Adrian-1"


@pytest.mark.parametrize(
    ("cell", "named", "own"),
    [
        ("./temp/More_vis/Other-1/0/saved_obs/best_color_0.png", "Other-1/0", "Adrian-1/0"),
        (".\\temp\\More_vis\\Other-1\\0\\saved_obs\\best_color_0.png", "Other-1/0", "Adrian-1/0"),  # Windows
        ("Other-1/0/saved_obs/best_color_0.png", "Other-1/0", "Adrian-1/0"),  # no temp/More_vis
        ("1/saved_obs/best_color_0.png", "1", "0"),  # the floor only
    ],
)
def test_a_row_naming_another_graphs_image_is_an_error_naming_both(tmp_path, cell, named, own):
    rows = _full()
    rows[1][0] = cell
    csv = _csv(tmp_path, _rows(*rows))
    with pytest.raises(DataFormatError) as err:
        reader.read_ground_truth(csv, VIEWS3)
    assert str(err.value) == (
        f"{csv} line 3: names image {cell!r} of graph {named}, not of this graph {own}; "
        "a GroundTruth.csv labels its own graph's images (copied from another graph?)"
    )


@pytest.mark.parametrize(
    ("prefix", "sep"),
    [
        ("", ""),  # bare file names
        (OWN.replace("/", "\\"), "\\"),  # a Windows export
        (f"{OWN}/sub", "/"),  # a folder below saved_obs
        ("/data/saved_obs/gvgg/temp/More_vis/Adrian-1/0/saved_obs", "/"),  # an upper folder named saved_obs
    ],
)
def test_rows_naming_this_graphs_images_are_read_whatever_the_path(tmp_path, prefix, sep):
    csv = _csv(tmp_path, _rows(*_full(prefix, sep)))
    assert reader.read_ground_truth(csv, VIEWS3) == ([(0, 1), (0, 2), (1, 2)], [1, 0, 1])


@pytest.mark.parametrize(
    ("text", "got"),
    [
        ("a,b,c\n", "['a', 'b', 'c']"),
        ("", "an empty file"),
        ("\n \n,,\n", "an empty file"),  # blank lines only (a spreadsheet's empty export)
        ("\nimage_1,image_2,label\n", "a blank first line"),
    ],
)
def test_a_wrong_header_or_empty_csv_is_an_error_naming_the_file(tmp_path, text, got):
    csv = _csv(tmp_path, text)
    with pytest.raises(DataFormatError) as err:
        reader.read_ground_truth(csv, VIEWS3)
    assert str(err.value) == f"{csv}: header must be image_1,image_2,label, got {got}"


def test_blank_lines_and_blank_rows_are_passed_over_silently(tmp_path, caplog):
    rows = _full()
    text = _rows(rows[0]) + "\n" + ",,\n" + " , , \n" + "".join(",".join(r) + "\n" for r in rows[1:])
    csv = _csv(tmp_path, text)
    with caplog.at_level(logging.WARNING):
        assert reader.read_ground_truth(csv, VIEWS3) == ([(0, 1), (0, 2), (1, 2)], [1, 0, 1])
    assert caplog.records == []


def test_row_errors_name_the_file_line_and_row(tmp_path):
    rows = _full()
    csv = _csv(tmp_path, _rows(rows[0], [*rows[1], "extra"], rows[2]))
    with pytest.raises(DataFormatError) as err:
        reader.read_ground_truth(csv, VIEWS3)
    assert str(err.value) == f"{csv} line 3: expected 3 columns image_1,image_2,label, got {[*rows[1], 'extra']}"
    # a self-pair written two ways: the message quotes the row's first cell as written
    csv = _csv(tmp_path, _rows(["best_color_1.png", f"{OWN}/best_color_1.png", "1"]))
    with pytest.raises(DataFormatError) as err:
        reader.read_ground_truth(csv, VIEWS3)
    assert str(err.value) == f"{csv} line 2: pairs an image with itself (best_color_1.png)"
    # a quoted cell keeps its carriage return (newline="": the csv module reads the cell as written)
    csv = _csv(tmp_path, _rows(rows[0], [rows[1][0], rows[1][1], '"2\r"'], rows[2]))
    with pytest.raises(DataFormatError) as err:
        reader.read_ground_truth(csv, VIEWS3)
    assert str(err.value) == f"{csv} line 3: label '2\\r' is not 0 or 1"


def test_the_non_numeric_label_warning_is_one_exact_line(tmp_path, caplog):
    rows = _full()
    csv = _csv(
        tmp_path, _rows(rows[0], ["image_1", "image_2", "label"], rows[1], [rows[2][0], rows[2][1], "n/a"], rows[2])
    )
    with caplog.at_level(logging.WARNING):
        reader.read_ground_truth(csv, VIEWS3)
    assert [r.getMessage() for r in caplog.records] == [
        f"{csv}: skipped 2 row(s) with a non-numeric label, e.g. line 3: 'label'"
    ]


def test_an_incomplete_triangle_names_three_missing_pairs(tmp_path):
    csv = _csv(tmp_path, _rows([f"{OWN}/best_color_0.png", f"{OWN}/best_color_1.png", "1"]), views=4)
    with pytest.raises(DataFormatError) as err:
        reader.read_ground_truth(csv, [f"best_color_{k}.png" for k in range(4)])
    assert str(err.value) == (
        f"{csv}: 5 of 6 pairs of the upper triangle have no label, e.g. (best_color_0.png, best_color_2.png), "
        "(best_color_0.png, best_color_3.png), (best_color_1.png, best_color_2.png)"
    )


@pytest.mark.parametrize(("numbers", "missing"), [([0, 1, 3, 5], [2, 4]), ([0, 7], [1, 2, 3, 4, 5]), ([1], [0])])
def test_views_not_numbered_from_0_name_the_missing_numbers(tmp_path, numbers, missing):
    obs = tmp_path / "saved_obs"
    obs.mkdir()
    for k in numbers:
        (obs / f"best_color_{k}.png").write_bytes(b"")
    (obs / "best_depth_3.png").write_bytes(b"")  # not a view
    with pytest.raises(DataFormatError) as err:
        reader.list_views(obs)
    assert (
        str(err.value)
        == f"{obs}: views must be best_color_0..N-1 (per-view arrays are indexed by k); missing {missing}"
    )


def test_a_second_view_of_another_size_is_named_against_the_first(tmp_path, cache_dir):
    obs = write_graph(tmp_path / "gvgg", views=3)
    Image.new("RGB", (10, 6)).save(obs / "best_color_1.png")
    with pytest.raises(DataFormatError) as err:
        _load(tmp_path / "gvgg", cache_dir)
    assert str(err.value) == f"{obs}: views have different sizes: best_color_0.png is 8x6, best_color_1.png is 10x6"


def test_an_unreadable_optional_file_is_ignored_with_one_exact_warning(tmp_path, caplog):
    pickled = tmp_path / "rel_mat.npy"
    np.save(pickled, np.array([{"a": 1}] * 9, dtype=object).reshape(3, 3), allow_pickle=True)
    junk = tmp_path / "saved_dep.npy"
    junk.write_bytes(b"not numpy")
    good = tmp_path / "saved_pose.npy"
    np.save(good, np.eye(3))
    with caplog.at_level(logging.WARNING):
        assert reader._load_optional(pickled) is None  # never unpickled
        assert reader._load_optional(junk) is None
        assert reader._load_optional(tmp_path / "absent.npy") is None
        np.testing.assert_array_equal(reader._load_optional(good), np.eye(3))
    assert [r.getMessage() for r in caplog.records] == [
        f"ignoring unreadable {pickled}: Object arrays cannot be loaded when allow_pickle=False",
        f"ignoring unreadable {junk}: This file contains pickled (object) data. If you trust the file you can load "
        "it unsafely using the `allow_pickle=` keyword argument or `pickle.load()`.",
    ]


def test_graph_level_messages_are_exact(tmp_path, cache_dir, caplog):
    root = tmp_path / "gvgg"
    two = write_graph(root, scene="Adrian-1", views=2, labels={(0, 1): 1})  # two views are enough
    no_csv = write_graph(root, scene="Adrian-2")
    (no_csv / "GroundTruth.csv").unlink()
    rel = write_graph(root, scene="Adrian-3")
    np.save(rel / "rel_mat.npy", np.zeros((2, 2)))
    with caplog.at_level(logging.WARNING):
        idx = _load(root, cache_dir)
    assert sorted(idx) == ["Adrian-1/0", "Adrian-3/0"] and idx["Adrian-1/0"].labels == [1] and two.is_dir()
    assert [r.getMessage() for r in caplog.records] == [
        f"skipping graph {no_csv}: no GroundTruth.csv",
        f"ignoring {rel / 'rel_mat.npy'}: shape (2, 2) or values do not fit 3 views",
    ]
    one = write_graph(tmp_path / "one", views=1, rows=[])
    with pytest.raises(DataFormatError) as err:
        _load(tmp_path / "one", cache_dir)
    assert str(err.value) == f"{one}: a graph needs at least 2 views (best_color_k.png), found 1"


def test_a_bad_graph_before_good_ones_is_skipped_by_policy_with_its_error(tmp_path, cache_dir, caplog):
    bad = write_graph(tmp_path / "gvgg", scene="Adrian-1", views=4, labels={(0, 1): 1})
    write_graph(tmp_path / "gvgg", scene="Adrian-2")
    write_graph(tmp_path / "gvgg", scene="Adrian-3")
    with caplog.at_level(logging.WARNING):
        idx = _load(tmp_path / "gvgg", cache_dir, skip_bad_graphs=True)
    assert list(idx) == ["Adrian-2/0", "Adrian-3/0"]
    assert caplog.records[0].getMessage() == (
        f"skipping bad graph (skip_bad_graphs=True): {bad / 'GroundTruth.csv'}: 5 of 6 pairs of the upper "
        "triangle have no label, e.g. (best_color_0.png, best_color_2.png), (best_color_0.png, best_color_3.png), "
        "(best_color_1.png, best_color_2.png)"
    )
    with pytest.raises(DataFormatError):  # the default stops
        reader.build_root_index_with_warnings((tmp_path / "gvgg").resolve(), NO_OVERLAP)


def test_indexing_collects_the_data_packages_warnings_only_and_detaches(tmp_path, monkeypatch):
    obs = write_graph(tmp_path / "gvgg", scene="Adrian-1")
    np.save(obs / "rel_mat.npy", np.zeros((2, 2)))
    original = reader.read_graph

    def read_and_log_elsewhere(*args, **kwargs):
        logging.getLogger("elsewhere").warning("not the data's problem")
        return original(*args, **kwargs)

    monkeypatch.setattr(reader, "read_graph", read_and_log_elsewhere)
    package_logger = logging.getLogger("covis_lightning.data")
    handlers = list(package_logger.handlers)
    graphs, warnings = reader.build_root_index_with_warnings((tmp_path / "gvgg").resolve(), NO_OVERLAP)
    assert [g.name for g in graphs] == ["Adrian-1/0"]
    assert warnings == [f"ignoring {obs / 'rel_mat.npy'}: shape (2, 2) or values do not fit 3 views"]
    assert package_logger.handlers == handlers


def test_a_cached_index_repeats_its_first_warning_in_one_exact_line(tmp_path, cache_dir, caplog):
    obs = write_graph(tmp_path / "gvgg")
    np.save(obs / "rel_mat.npy", np.zeros((2, 2)))
    _load(tmp_path / "gvgg", cache_dir)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        _load(tmp_path / "gvgg", cache_dir)  # from the cache
    root = (tmp_path / "gvgg").resolve()
    cache = reader.cache_file(Path(cache_dir), root)
    assert [r.getMessage() for r in caplog.records] == [
        f"dataset {root} (index cached in {cache}) had 1 warning(s) when indexed, e.g.: "
        f"ignoring {obs / 'rel_mat.npy'}: shape (2, 2) or values do not fit 3 views"
    ]


def _geometry(tmp_path, depth_shape=(3, 6, 8), pose_shape=(3, 6), nan=()):
    obs = write_graph(tmp_path / "r", views=3)
    depth = np.full(depth_shape, 2.0, np.float32)
    pose = np.zeros(pose_shape, np.float32)
    if "depth" in nan:
        depth.flat[5] = np.nan
    if "pose" in nan:
        pose.flat[0] = np.inf
    np.save(obs / "saved_dep.npy", depth)
    np.save(obs / "saved_pose.npy", pose)
    return obs


@pytest.mark.parametrize(
    ("depth_shape", "pose_shape"),
    [
        ((3, 6, 8, 2), (3, 6)),  # 4-D depth with two channels: not squeezed
        ((2, 6, 8), (3, 6)),  # depth of two views
        ((3, 6, 8), (3, 6, 1)),  # 3-D pose
        ((3, 6, 8), (2, 6)),  # pose of two views
        ((3, 6, 8), (3, 4)),  # no yaw column (index 4)
    ],
)
def test_depth_or_pose_of_the_wrong_shape_is_ignored_with_one_exact_warning(
    tmp_path, cache_dir, caplog, depth_shape, pose_shape
):
    obs = _geometry(tmp_path, depth_shape, pose_shape)
    with caplog.at_level(logging.WARNING):
        graph = load_index([tmp_path / "r"], cache_dir)["Adrian-1/0"]
    assert graph.fractions is None
    assert [r.getMessage() for r in caplog.records] == [
        f"ignoring depth/pose of {obs}: shapes {depth_shape} and {pose_shape} do not fit 3 views "
        "(pose needs >= 5 columns)"
    ]


@pytest.mark.parametrize(("depth_shape", "pose_shape"), [((3, 6, 8, 1), (3, 5)), ((3, 6, 8), (3, 5))])
def test_depth_with_a_channel_axis_and_a_pose_of_exactly_five_columns_give_fractions(
    tmp_path, cache_dir, caplog, depth_shape, pose_shape
):
    _geometry(tmp_path, depth_shape, pose_shape)
    with caplog.at_level(logging.WARNING):
        graph = load_index([tmp_path / "r"], cache_dir)["Adrian-1/0"]
    assert caplog.records == []
    assert graph.fractions is not None and len(graph.fractions) == 3


def test_depth_without_pose_gives_no_fractions_silently(tmp_path, cache_dir, caplog):
    obs = _geometry(tmp_path)
    (obs / "saved_pose.npy").unlink()
    with caplog.at_level(logging.WARNING):
        assert load_index([tmp_path / "r"], cache_dir)["Adrian-1/0"].fractions is None
    assert caplog.records == []


def test_nan_in_both_geometry_files_names_both(tmp_path, cache_dir, caplog):
    obs = _geometry(tmp_path, nan=("depth", "pose"))
    with caplog.at_level(logging.WARNING):
        load_index([tmp_path / "r"], cache_dir)
    assert [r.getMessage() for r in caplog.records] == [
        f"ignoring depth/pose of {obs}: saved_dep.npy and saved_pose.npy hold(s) NaN or inf; "
        "overlap of its pairs is unknown"
    ]


def test_fractions_are_computed_at_the_configured_stride(synthetic_root, cache_dir):
    from covis_lightning.data import overlap as ov

    settings = OverlapSettings(stride=3)
    g = next(iter(load_index([str(synthetic_root.gibson_root)], cache_dir=cache_dir, settings=settings).values()))
    depth = np.load(os.path.join(g.obs_dir, "saved_dep.npy"))
    pose = np.load(os.path.join(g.obs_dir, "saved_pose.npy"))
    depth = depth[..., 0] if depth.ndim == 4 else depth
    at = {
        s: [tuple(map(float, f)) for f in ov.pair_fractions(depth, pose, g.pairs, settings.convention, s)]
        for s in (1, 3)
    }
    assert at[1] != at[3]  # the stride matters on this data
    assert g.fractions == at[3]


def test_an_hm3d_id_that_looks_like_a_version_is_its_own_base_scene(tmp_path, cache_dir):
    write_graph(tmp_path / "hvgg" / "parta", scene="00007-12345678901.basis")
    g = _load(tmp_path / "hvgg", cache_dir)["00007-12345678901/0"]
    assert (g.dataset, g.scene_version, g.base_scene) == ("hm3d", "00007-12345678901", "00007-12345678901")


def test_expand_roots_takes_one_path_or_many_and_drops_repeats(tmp_path, monkeypatch):
    a = tmp_path / "a"
    a.mkdir()
    os.symlink(a, tmp_path / "link")
    assert reader.expand_roots(str(a)) == [a.resolve()]
    assert reader.expand_roots(a) == [a.resolve()]
    assert reader.expand_roots([a, str(a), tmp_path / "link"]) == [a.resolve()]
    monkeypatch.chdir(tmp_path)
    with pytest.raises(DataFormatError) as err:
        reader.expand_roots(["nowhere"])
    assert str(err.value) == f"dataset root not found: nowhere (relative to {tmp_path})"
    with pytest.raises(DataFormatError) as err:
        reader.expand_roots([str(tmp_path / "nowhere")])
    assert str(err.value) == f"dataset root not found: {tmp_path / 'nowhere'}"


def test_more_vis_layouts_and_the_natural_order_of_parts(tmp_path):
    root = tmp_path / "hvgg"
    parts = [f"part{k}" for k in (10, 2, 1, 12, 9, 11, 3)]
    for name in parts:
        (root / name / "temp" / "More_vis").mkdir(parents=True)
    order = [p.parent.parent.name for p in reader.more_vis_dirs(root)]
    assert order == ["part1", "part2", "part3", "part9", "part10", "part11", "part12"]
    itself = root / "part1" / "temp" / "More_vis"
    assert reader.more_vis_dirs(itself) == [itself]  # the More_vis folder given as the root
    (tmp_path / "flat" / "More_vis").mkdir(parents=True)  # <root>/More_vis without temp/
    assert reader.more_vis_dirs(tmp_path / "flat") == [tmp_path / "flat" / "More_vis"]


def test_a_stray_file_in_more_vis_is_passed_over(tmp_path, cache_dir):
    write_graph(tmp_path / "gvgg", scene="Adrian-1")
    (tmp_path / "gvgg" / "temp" / "More_vis" / "A_notes.txt").write_text("sorts before Adrian-1")
    assert list(_load(tmp_path / "gvgg", cache_dir)) == ["Adrian-1/0"]


def test_a_symbolic_link_loop_is_one_error_naming_the_path(tmp_path, cache_dir):
    write_graph(tmp_path / "gvgg", scene="Adrian-1")
    scene = tmp_path / "gvgg" / "temp" / "More_vis" / "Loop-1"
    os.symlink(scene, scene)
    root = (tmp_path / "gvgg").resolve()
    with pytest.raises(DataFormatError) as err:
        reader.graph_dirs(root)
    assert str(err.value) == (
        f"dataset root {root}: cannot read {scene}: Too many levels of symbolic links "
        "(a symbolic-link loop or a broken link?)"
    )


def test_a_floor_folder_without_saved_obs_is_no_graph(tmp_path, cache_dir, caplog):
    write_graph(tmp_path / "gvgg", scene="Adrian-1")
    (tmp_path / "gvgg" / "temp" / "More_vis" / "Adrian-1" / "1").mkdir()  # an empty floor
    with caplog.at_level(logging.WARNING):
        assert list(_load(tmp_path / "gvgg", cache_dir)) == ["Adrian-1/0"]
    assert caplog.records == []


def test_load_root_defaults_stop_on_a_bad_graph_and_write_the_cache(tmp_path, cache_dir, monkeypatch):
    import hashlib

    root = (tmp_path / "gvgg").resolve()
    write_graph(root, scene="Adrian-1")
    monkeypatch.setenv("COVIS_CACHE_DIR", str(tmp_path / "env"))
    (graph,) = reader.load_root(root, settings=NO_OVERLAP)  # cache_dir None: COVIS_CACHE_DIR/index
    name = f"index-{hashlib.sha1(str(root).encode()).hexdigest()[:16]}.json"
    assert reader.cache_file(Path(cache_dir), root) == Path(cache_dir) / name
    assert [p.name for p in (tmp_path / "env" / "index").iterdir()] == [name]
    stored = json.loads((tmp_path / "env" / "index" / name).read_text())
    assert stored["version"] == reader.INDEX_VERSION and stored["root"] == str(root)
    assert stored["skip_bad_graphs"] is False and stored["warnings"] == []
    assert stored["fingerprint"] == reader.fingerprint(root, NO_OVERLAP)
    assert stored["graphs"] == json.loads(json.dumps([graph.to_json(str(root))]))  # tuples stored as lists
    write_graph(root, scene="Adrian-2", views=4, labels={(0, 1): 1})
    with pytest.raises(DataFormatError, match="Adrian-2"):
        reader.load_root(root, cache_dir, NO_OVERLAP)


def test_use_cache_false_writes_no_cache(tmp_path, cache_dir):
    write_graph(tmp_path / "gvgg")
    assert list(_load(tmp_path / "gvgg", cache_dir, use_cache=False)) == ["Adrian-1/0"]
    assert not Path(cache_dir).exists()


def test_an_unreadable_index_cache_is_ignored_with_one_exact_warning(tmp_path, cache_dir, caplog):
    write_graph(tmp_path / "gvgg")
    first = _load(tmp_path / "gvgg", cache_dir)
    path = reader.cache_file(Path(cache_dir), (tmp_path / "gvgg").resolve())
    path.write_text("{ half a file")
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert _load(tmp_path / "gvgg", cache_dir) == first
    assert [r.getMessage() for r in caplog.records] == [
        f"ignoring unreadable index cache {path}: Expecting property name enclosed in double quotes: "
        "line 1 column 3 (char 2)"
    ]


def test_a_graph_in_two_roots_keeps_the_first_and_the_rest_of_the_second(tmp_path, cache_dir, caplog):
    first = write_graph(tmp_path / "a", scene="Adrian-1")
    again = write_graph(tmp_path / "b", scene="Adrian-1")
    write_graph(tmp_path / "b", scene="Bolton-1")
    with caplog.at_level(logging.WARNING):
        idx = load_index([tmp_path / "a", tmp_path / "b"], cache_dir=cache_dir, settings=NO_OVERLAP)
    assert list(idx) == ["Adrian-1/0", "Bolton-1/0"] and idx["Adrian-1/0"].obs_dir == str(first.resolve())
    assert [r.getMessage() for r in caplog.records] == [
        f"graph Adrian-1/0 appears in {first.resolve()} and {again.resolve()}; keeping the first"
    ]


def test_the_large_photos_line_rounds_megapixels_from_a_million(monkeypatch):
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1_000_000)
    assert reader.large_photos_line("f", [("a.jpg", 1135, 1000), ("b.jpg", 1000, 1000), ("c.jpg", 2000, 1000)]) == (
        "2 photo(s) of f have more pixels than PIL's decompression-bomb warning limit (1 MP, "
        "PIL.Image.MAX_IMAGE_PIXELS) and are read anyway: a.jpg (1135x1000, 1.14 MP), c.jpg (2000x1000, 2 MP); "
        "a photo over 2 MP is refused"
    )
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 567_500)  # 0.5675 and 1.135 MP: 3 digits tell 1e6 apart
    line = reader.large_photos_line("f", [("c.jpg", 2000, 1000)]) or ""
    assert "limit (0.568 MP," in line and line.endswith("a photo over 1.14 MP is refused")
    assert reader.large_photos_line("f", [("b.jpg", 500, 1000)]) is None
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", None)
    assert reader.large_photos_line("f", [("c.jpg", 2000, 1000)]) is None


# ----------------------------------------------------------------------------- photo folders, exact
def test_a_photo_folder_graph_is_named_after_the_real_folder_or_root(tmp_path):
    (tmp_path / "photos").mkdir()
    assert reader.folder_graph_name(f"{tmp_path / 'photos'}/") == "photos"
    assert reader.folder_graph_name("/") == "root"


def test_list_images_messages_count_and_name_every_file(tmp_path, caplog):
    folder = tmp_path / "photos"
    folder.mkdir()
    for name in ("a.jpg", "b.png", "my photo.jpg", "#3.jpg", "x.webp", "y.heic"):
        (folder / name).write_bytes(b"x")  # listing reads names only; decoding is check_images_decode's
    (folder / "sub1").mkdir()
    (folder / "sub2").mkdir()
    with pytest.raises(DataFormatError) as err:
        reader.list_images(folder)
    assert str(err.value) == (
        f"image folder {folder}: 2 file(s) cannot be used, rename or remove them (e.g. spaces to '_'): "
        "'#3.jpg' (starts with '#' (a comment line in pairs.txt)), 'my photo.jpg' (contains white space)"
    )
    (folder / "my photo.jpg").unlink()
    (folder / "#3.jpg").unlink()
    with caplog.at_level(logging.INFO, logger="covis_lightning.data.reader"):
        assert reader.list_images(folder) == ["a.jpg", "b.png"]
    assert [r.getMessage() for r in caplog.records] == [
        f"image folder {folder}: ignoring 2 file(s) COLMAP cannot read (use .jpg/.jpeg/.png/.bmp/.tif/.tiff): "
        "x.webp, y.heic",
        f"image folder {folder}: 2 subfolder(s) not searched (top level only)",
    ]
    (folder / "b.png").unlink()
    with pytest.raises(DataFormatError) as err:
        reader.list_images(folder)
    assert (
        str(err.value)
        == f"image folder {folder} needs at least 2 images (.jpg, .jpeg, .png, .bmp, .tif, .tiff), found 1"
    )


def test_check_images_decode_lists_every_bad_photo_and_is_quiet_when_all_were_checked(tmp_path, caplog):
    folder = tmp_path / "photos"
    folder.mkdir()
    for name in ("a.png", "b.png"):
        Image.new("RGB", (4, 4)).save(folder / name)
    (folder / "c.png").write_bytes(b"")
    (folder / "d.png").write_text("notes")
    with pytest.raises(DataFormatError) as err:
        reader.check_images_decode(folder, ["a.png", "c.png", "d.png"])
    assert str(err.value) == (
        f"image folder {folder}: 2 image(s) of 3 cannot be read, fix or remove them: c.png (empty file (0 bytes)); "
        "d.png (cannot identify image file (not an image, or a format PIL cannot read))"
    )
    with caplog.at_level(logging.INFO, logger="covis_lightning.data.reader"):
        reader.check_images_decode(folder, ["a.png", "b.png"])  # a.png decoded above, b.png now
        said = [r.getMessage() for r in caplog.records]
        caplog.clear()
        reader.check_images_decode(folder, ["a.png", "b.png"])  # both decoded before: nothing to say
    assert len(said) == 1 and said[0].startswith(f"image folder {folder}: 2 image(s) decode (checked in ")
    assert caplog.records == []
