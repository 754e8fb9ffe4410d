import logging
import os
import shutil
import time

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
