"""Cross-domain protocol: train and select on the source split, test on the target's own val split."""

from __future__ import annotations

import pytest

from covis_lightning.data import CoVisionDataModule
from covis_lightning.data.splits import load_split


def _dm(synthetic_root, tmp_path, **kw):
    args = dict(image_size=28, cache_dir=str(tmp_path / "cache"), batch_size=4)
    args.update(kw)
    return CoVisionDataModule(**args)


def test_gibson_to_hm3d_validates_on_gibson_and_tests_hm3d_val(synthetic_root, tmp_path):
    hm3d = f"{synthetic_root.hm3d_root}/part*"
    cross = _dm(
        synthetic_root,
        tmp_path,
        train_roots=[str(synthetic_root.gibson_root)],
        split_file=str(synthetic_root.gibson_split),
        test_roots=[hm3d],
        test_subset="val",
    )
    cross.setup("fit")
    split = load_split(synthetic_root.gibson_split)
    # selection happens on the SOURCE's own val split, never on the target
    assert [g.name for g in cross.graphs["val"]] == split.sets["val"]
    assert {g.dataset for g in cross.graphs["train"] + cross.graphs["val"]} == {"gibson"}
    # the target's val split is exactly what an in-domain HM3D run validates on (seeded 90/10)
    in_domain = _dm(synthetic_root, tmp_path, train_roots=[hm3d], train_ratio=0.9)
    in_domain.setup("fit")
    target = [g.name for g in cross.graphs["test"]]
    assert target == [g.name for g in in_domain.graphs["val"]]
    everything = _dm(synthetic_root, tmp_path, train_roots=[hm3d])
    assert 0 < len(target) < len(everything._index([hm3d]))


def test_hm3d_to_gibson_trains_on_the_90_percent_and_tests_gibson_val_from_its_split_file(synthetic_root, tmp_path):
    hm3d = f"{synthetic_root.hm3d_root}/part*"
    cross = _dm(
        synthetic_root,
        tmp_path,
        train_roots=[hm3d],
        train_ratio=0.9,
        test_roots=[str(synthetic_root.gibson_root)],
        test_subset="val",
        test_split_file=str(synthetic_root.gibson_split),
    )
    cross.setup("fit")
    train = {g.name for g in cross.graphs["train"]}
    val = {g.name for g in cross.graphs["val"]}
    assert train and val and not train & val  # HM3D's own 90 / 10, not all of HM3D
    assert {g.base_scene for g in cross.graphs["train"]}.isdisjoint({g.base_scene for g in cross.graphs["val"]})
    assert [g.name for g in cross.graphs["test"]] == load_split(synthetic_root.gibson_split).sets["val"]


def test_test_subset_needs_test_roots_and_the_research_protocol(synthetic_root, tmp_path):
    gibson = [str(synthetic_root.gibson_root)]
    with pytest.raises(ValueError, match="test_roots"):
        _dm(synthetic_root, tmp_path, train_roots=gibson, test_subset="val")
    with pytest.raises(ValueError, match="benchmark"):
        _dm(synthetic_root, tmp_path, train_roots=gibson, test_roots=gibson, test_subset="val", protocol="benchmark")
    with pytest.raises(ValueError, match="test_subset='val'"):
        _dm(synthetic_root, tmp_path, train_roots=gibson, test_roots=gibson, test_split_file="x.json")
    with pytest.raises(ValueError, match="'all' or 'val'"):
        _dm(synthetic_root, tmp_path, train_roots=gibson, test_roots=gibson, test_subset="train")
