"""Unit tests of sfm/colmap.py's own logic, mostly without running COLMAP: the pycolmap version
check, the focal-length prior, camera-mode resolution, what image_facts reads, the feature key,
the database clean-up, the extraction progress lines, the verification rule and what matching
and mapping are asked for (one test matches two 64x48 images; a few seconds in all, so the
module's mutation run does not wait on real scenes for them)."""

from __future__ import annotations

import logging
import math
import sqlite3
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).parent))
from room_helpers import make_room  # noqa: E402

from covis_lightning.io import file_sha256
from covis_lightning.pairs.pairs_file import read_pairs
from covis_lightning.sfm import colmap
from covis_lightning.sfm.colmap import (
    ColmapOptions,
    ExtractionProgress,
    SfMStats,
    _camera_params,
    extract_features,
    feature_inputs,
    image_facts,
    import_pycolmap,
    map_incremental,
    match_and_map,
    remove_database,
    resolve_camera_mode,
    verified_pairs,
)


def _fake_pycolmap(monkeypatch, version: str) -> types.ModuleType:
    fake = types.ModuleType("pycolmap")
    fake.__version__ = version  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "pycolmap", fake)
    return fake


def test_pycolmap_of_another_major_version_is_refused_with_the_install_command(monkeypatch):
    _fake_pycolmap(monkeypatch, "3.11.1")
    with pytest.raises(ImportError) as caught:
        import_pycolmap()
    assert str(caught.value) == (
        "pycolmap 3.11.1 found, but covis_lightning.sfm uses the 4.x API; pycolmap is required for SfM; "
        'install it with: pip install "covis_lightning[sfm]"'
    )
    fake = _fake_pycolmap(monkeypatch, "4.0.3")
    assert import_pycolmap() is fake
    _fake_pycolmap(monkeypatch, "14.0.0")  # the major number, not its first digit
    with pytest.raises(ImportError, match="pycolmap 14.0.0 found"):
        import_pycolmap()


def test_missing_pycolmap_names_the_install_command_and_keeps_the_cause(monkeypatch):
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    with pytest.raises(ImportError) as caught:
        import_pycolmap()
    assert str(caught.value) == 'pycolmap is required for SfM; install it with: pip install "covis_lightning[sfm]"'
    assert isinstance(caught.value.__cause__, ImportError)


@pytest.mark.parametrize(
    "model,params",
    [
        ("SIMPLE_PINHOLE", "f,32,24"),
        ("PINHOLE", "f,f,32,24"),
        ("SIMPLE_RADIAL", "f,32,24,0"),
        ("RADIAL", "f,32,24,0,0"),
        ("OPENCV", "f,f,32,24,0,0,0,0"),
    ],
)
def test_a_known_field_of_view_is_a_pinhole_focal_length_at_the_image_centre(model, params):
    # f = (width / 2) / tan(hfov / 2): 60 degrees on a 64-pixel-wide image -> 32 * sqrt(3)
    focal = f"{32 * math.sqrt(3):.6g}"
    assert focal == "55.4256"
    assert _camera_params(model, 60.0, 64, 48) == params.replace("f", focal)
    assert _camera_params(model, 90.0, 64, 48).split(",")[0] == "32"


def test_a_field_of_view_with_a_model_it_cannot_describe_is_refused():
    with pytest.raises(ValueError) as caught:
        _camera_params("FOV", 90.0, 64, 48)
    assert str(caught.value) == (
        "hfov_deg needs camera_model in ['OPENCV', 'PINHOLE', 'RADIAL', 'SIMPLE_PINHOLE', 'SIMPLE_RADIAL'], got 'FOV'"
    )


def _facts(*sizes: tuple[int, int], cameras: tuple[str, ...] = ()) -> list[dict]:
    cameras = cameras or ("",) * len(sizes)
    return [{"width": w, "height": h, "exif_camera": c} for (w, h), c in zip(sizes, cameras)]


def test_camera_mode_auto_and_forced():
    assert resolve_camera_mode("auto", _facts((64, 48), (64, 48))) == ("single", "auto: every image is 64x48")
    # a forced mode is what COLMAP gets, whatever the images
    for mode in ("single", "per_folder", "per_image"):
        assert resolve_camera_mode(mode, _facts((64, 48), (48, 64))) == (mode, "as requested")
    assert resolve_camera_mode("per_image", _facts((64, 48))) == ("per_image", "as requested")
    # the sizes are listed sorted, at most four, with "..." beyond
    four = _facts((64, 48), (48, 64), (32, 24), (64, 48), (16, 16))
    assert resolve_camera_mode("auto", four) == (
        "per_image",
        "auto: 4 image size(s) (16x16, 32x24, 48x64, 64x48) and 0 EXIF camera(s)",
    )
    five = _facts((64, 48), (48, 64), (32, 24), (16, 16), (8, 8), cameras=("A/B/5", "", "A/B/5", "", ""))
    assert resolve_camera_mode("auto", five) == (
        "per_image",
        "auto: 5 image size(s) (8x8, 16x16, 32x24, 48x64, ...) and 1 EXIF camera(s)",
    )
    with pytest.raises(ValueError) as caught:
        resolve_camera_mode("shared", _facts((64, 48)))
    assert str(caught.value) == "camera_mode must be one of auto/single/per_folder/per_image, got 'shared'"


def test_image_facts_read_the_stored_size_the_file_and_the_exif_camera(tmp_path):
    Image.new("RGB", (20, 10), (200, 10, 10)).save(tmp_path / "plain.png")
    exif = Image.Exif()
    exif[0x010F] = " Acme "  # make only: no model, no focal length
    Image.new("RGB", (12, 16), (10, 200, 10)).save(tmp_path / "tagged.jpg", format="JPEG", exif=exif)
    facts = image_facts(tmp_path, ["plain.png", "tagged.jpg"])
    assert facts == [
        {
            "name": "plain.png",
            "width": 20,
            "height": 10,
            "bytes": (tmp_path / "plain.png").stat().st_size,
            "sha256": file_sha256(tmp_path / "plain.png"),
            "exif_camera": "",
        },
        {
            "name": "tagged.jpg",
            "width": 12,
            "height": 16,
            "bytes": (tmp_path / "tagged.jpg").stat().st_size,
            "sha256": file_sha256(tmp_path / "tagged.jpg"),
            "exif_camera": "Acme",
        },
    ]


def test_image_facts_name_a_missing_an_unreadable_and_an_unpairable_image(tmp_path):
    with pytest.raises(FileNotFoundError) as missing:
        image_facts(tmp_path, ["gone.jpg"])
    assert str(missing.value) == f"image {tmp_path / 'gone.jpg'} does not exist"
    (tmp_path / "broken.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(ValueError) as broken:
        image_facts(tmp_path, ["broken.jpg"])
    assert str(broken.value).startswith(f"cannot read image {tmp_path / 'broken.jpg'}: ")
    assert broken.value.__cause__ is None and broken.value.__suppress_context__
    Image.new("RGB", (4, 4)).save(tmp_path / "with space.png")
    with pytest.raises(ValueError, match=r"image name 'with space.png' \(file .*with space.png\) contains"):
        image_facts(tmp_path, ["with space.png"])


def test_image_facts_name_the_large_photos_in_one_warning(tmp_path, monkeypatch, caplog):
    Image.new("RGB", (20, 10)).save(tmp_path / "big.png")
    Image.new("RGB", (4, 4)).save(tmp_path / "small.png")
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 150)
    with caplog.at_level(logging.WARNING, logger="covis_lightning.sfm.colmap"):
        image_facts(tmp_path, ["big.png", "small.png"])
    said = [r for r in caplog.records if r.name == "covis_lightning.sfm.colmap"]
    assert len(said) == 1 and said[0].levelno == logging.WARNING
    assert said[0].getMessage().startswith(f"1 photo(s) of {tmp_path} have more pixels than PIL's")
    assert "big.png (20x10, 0.0002 MP)" in said[0].getMessage()
    caplog.clear()
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 10_000)
    with caplog.at_level(logging.WARNING, logger="covis_lightning.sfm.colmap"):
        image_facts(tmp_path, ["big.png", "small.png"])
    assert not [r for r in caplog.records if r.name == "covis_lightning.sfm.colmap"]


def test_the_feature_key_holds_every_input_of_the_database():
    facts = [{"name": "a.jpg", "width": 4, "height": 3, "exif_camera": ""}]
    options = ColmapOptions(
        camera_mode="single", camera_model="PINHOLE", hfov_deg=70.0, max_image_size=640, max_num_features=99
    )
    key = feature_inputs(facts, options)
    assert key == {
        "images": facts,
        "camera_mode": "single",
        "camera_model": "PINHOLE",
        "hfov_deg": 70.0,
        "max_image_size": 640,
        "max_num_features": 99,
        "pycolmap": str(import_pycolmap().__version__),
    }
    key["images"][0]["name"] = "changed"
    assert facts[0]["name"] == "a.jpg"  # a copy: the caller's facts are not the key's


def test_defaults_that_differ_from_colmaps_and_stats_as_a_dict():
    options = ColmapOptions()
    assert (options.camera_mode, options.camera_model, options.hfov_deg) == ("auto", "SIMPLE_RADIAL", None)
    assert (options.min_num_inliers, options.min_model_size, options.seed) == (15, 3, 0)
    stats = SfMStats(3, 2, 1, 0.5, 3, 10, 0.7, 1, 1.0, 2.0, 3.0, 6.0, model_dir="m")
    assert stats.to_dict() == {
        "n_images": 3,
        "n_pairs": 2,
        "verified_pairs": 1,
        "verification_ratio": 0.5,
        "registered_images": 3,
        "points3d": 10,
        "mean_reproj_error": 0.7,
        "n_models": 1,
        "time_extract_s": 1.0,
        "time_match_s": 2.0,
        "time_map_s": 3.0,
        "time_s": 6.0,
        "model_dir": "m",
        "extra": {},
    }


def test_remove_database_deletes_the_database_and_its_sqlite_side_files_only(tmp_path):
    database = tmp_path / "features.db"
    for suffix in ("", "-wal", "-shm", "-journal", ".bak", "-other"):
        Path(f"{database}{suffix}").write_text("x")
    remove_database(database)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["features.db-other", "features.db.bak"]
    remove_database(str(database))  # nothing left to remove: no error


def test_progress_lines_say_each_new_count_below_the_total(monkeypatch, caplog):
    """Counts that did not grow, and the last image (extract_features says it), say nothing."""
    progress = ExtractionProgress("features.db", total=5)
    progress._reader = types.SimpleNamespace(stdout=iter(["1\n", "1\n", "0\n", "2\n", "5\n", "6\n"]))
    clock = iter([110.0, 140.0])
    progress._start = 100.0
    monkeypatch.setattr(colmap.time, "perf_counter", lambda: next(clock))
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.colmap"):
        progress._report()
    assert [r.getMessage() for r in caplog.records] == [
        "SIFT features: 1/5 images in 10 s (10.0 s/image), ETA 40 s",
        "SIFT features: 2/5 images in 40 s (20.0 s/image), ETA 60 s",
    ]
    assert progress.database_path == Path("features.db").resolve() and progress.total == 5


def test_progress_reader_process_counts_the_keypoints_rows_of_a_wal_database(tmp_path, monkeypatch, caplog):
    """The real reader process on a database COLMAP-like writes grow: one line per new count,
    nothing before the -wal file exists, and the process is gone after the block."""
    monkeypatch.setattr(colmap, "PROGRESS_POLL_S", 0.02)
    database = tmp_path / "features.db"
    writer = sqlite3.connect(database)
    writer.execute("PRAGMA journal_mode=WAL")
    writer.execute("CREATE TABLE keypoints (image_id INTEGER)")
    writer.commit()
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.colmap"):
        with ExtractionProgress(database, total=4) as progress:
            for image in range(1, 3):
                writer.execute("INSERT INTO keypoints VALUES (?)", (image,))
                writer.commit()
                for _ in range(250):  # up to 5 s on a loaded machine
                    if any(f" {image}/4 images" in r.getMessage() for r in caplog.records):
                        break
                    time.sleep(0.02)
        reader = progress._reader
    writer.close()
    lines = [r.getMessage() for r in caplog.records]
    assert [line.split(" in ")[0] for line in lines] == ["SIFT features: 1/4 images", "SIFT features: 2/4 images"]
    assert reader is not None and reader.poll() is not None  # stopped with the block
    assert not progress._thread.is_alive()


def test_a_pair_is_verified_with_a_valid_geometry_and_enough_inliers(tmp_path):
    """On a database written through pycolmap (no SIFT run): UNDEFINED, DEGENERATE and WATERMARK
    are failures whatever their inliers, >= 15 (the default) inliers otherwise; a pair without a
    row is a failure; the order of a pair's names does not matter."""
    pycolmap = import_pycolmap()
    path = tmp_path / "database.db"
    database = pycolmap.Database.open(str(path))
    camera = database.write_camera(pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", 50.0, 64, 48))
    ids = {name: database.write_image(pycolmap.Image(name=name, camera_id=camera)) for name in "abcdefg"}
    rows = {
        ("a", "b"): ("CALIBRATED", 15),
        ("a", "c"): ("UNCALIBRATED", 14),
        ("a", "d"): ("DEGENERATE", 50),
        ("a", "e"): ("WATERMARK", 40),
        ("a", "f"): ("UNDEFINED", 30),
        ("b", "c"): ("PLANAR", 20),
    }
    for (first, second), (config, inliers) in rows.items():
        geometry = pycolmap.TwoViewGeometry()
        geometry.config = getattr(pycolmap.TwoViewGeometryConfiguration, config)
        geometry.inlier_matches = np.stack([np.arange(inliers)] * 2, axis=1).astype(np.uint32)
        database.write_two_view_geometry(ids[first], ids[second], geometry)
    database.close()
    pairs = [("a", "b"), ("a", "c"), ("a", "d"), ("a", "e"), ("a", "f"), ("c", "b"), ("a", "g")]
    assert verified_pairs(path, pairs) == [True, False, False, False, False, True, False]
    assert verified_pairs(path, pairs, min_num_inliers=16) == [False, False, False, False, False, True, False]


def test_extraction_uses_the_facts_it_is_given_and_refuses_a_prior_it_cannot_place(tmp_path, monkeypatch):
    """facts= from the caller are not read again; a field of view with a camera model it cannot
    describe, or with images of two sizes, is refused before COLMAP runs (nothing extracted)."""
    Image.new("RGB", (32, 24), (90, 90, 90)).save(tmp_path / "a.png")
    Image.new("RGB", (24, 32), (90, 90, 90)).save(tmp_path / "b.png")
    facts = image_facts(tmp_path, ["a.png", "b.png"])

    def read_again(*args):
        raise AssertionError("image_facts called although the caller gave the facts")

    monkeypatch.setattr(colmap, "image_facts", read_again)
    database = tmp_path / "out" / "features.db"
    with pytest.raises(ValueError, match=r"^hfov_deg needs camera_model in \["):
        extract_features(tmp_path, ["a.png"], database, ColmapOptions(hfov_deg=90, camera_model="FOV"), facts[:1])
    with pytest.raises(ValueError) as mixed:
        extract_features(
            tmp_path, ["a.png", "b.png"], database, ColmapOptions(camera_mode="single", hfov_deg=90), facts
        )
    assert str(mixed.value) == (
        f"hfov_deg needs camera_mode 'single' and one image size in {tmp_path}, "
        "got mode 'single' and sizes [(24, 32), (32, 24)]"
    )
    assert not database.exists()


def test_mapping_starts_in_a_fresh_output_folder_with_the_options(tmp_path, monkeypatch):
    """An earlier run's models are removed first; a missing parent folder is made; COLMAP's
    mapper gets our min_model_size, threads, seed and min matches; the time is a duration."""
    pycolmap = import_pycolmap()
    database = tmp_path / "database.db"
    pycolmap.Database.open(str(database)).close()  # no images: the mapper returns no model at once
    asked = {}
    real = pycolmap.incremental_mapping

    def spy(*args, **kwargs):
        asked.update(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(pycolmap, "incremental_mapping", spy)
    options = ColmapOptions(min_model_size=4, num_threads=1, seed=7, min_num_inliers=21)
    fresh = tmp_path / "new" / "run" / "sparse"
    assert map_incremental(database, tmp_path, fresh, options)[0] == {}
    assert fresh.is_dir()
    stale = tmp_path / "sparse"
    (stale / "0").mkdir(parents=True)
    (stale / "0" / "cameras.bin").write_bytes(b"old")
    models, seconds = map_incremental(database, tmp_path, stale, options)
    assert models == {} and stale.is_dir() and list(stale.iterdir()) == []
    assert 0.0 <= seconds < 600.0
    mapping = asked["options"]
    assert (mapping.min_model_size, mapping.num_threads, mapping.random_seed, mapping.min_num_matches) == (4, 1, 7, 21)


def test_matching_asks_colmap_for_exactly_the_pairs_on_the_cpu_and_times_it(tmp_path, monkeypatch):
    """match_and_map into a new nested folder, twice (a rerun reuses the folder): COLMAP matches
    the pairs file on the CPU with our inlier minimum and seed; no pair -> no matching (0 s);
    the extraction time defaults to 0."""
    pycolmap = import_pycolmap()
    root, _ = make_room(tmp_path / "data", "Tiny", n_views=2, width=64, height=48)
    names = ["best_color_0.png", "best_color_1.png"]
    options = ColmapOptions(num_threads=1, min_num_inliers=17, seed=3)
    extract_features(root, names, tmp_path / "features.db", options)
    asked = {}
    real = pycolmap.match_image_pairs

    def spy(*args, **kwargs):
        asked.update(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(pycolmap, "match_image_pairs", spy)
    minimums = []
    verify = colmap.verified_pairs

    def verify_spy(database, pairs, min_num_inliers=15):
        minimums.append(min_num_inliers)
        return verify(database, pairs, min_num_inliers)

    monkeypatch.setattr(colmap, "verified_pairs", verify_spy)
    work = tmp_path / "runs" / "one" / "covggt"
    for _ in range(2):
        stats = match_and_map(tmp_path / "features.db", root, names, [(names[0], names[1])], work, options)
    assert stats.n_pairs == 1 and read_pairs(work / "pairs.txt") == [(names[0], names[1])]
    assert stats.time_extract_s == 0.0 and 0.0 < stats.time_match_s < 600.0
    assert asked["matching_options"].use_gpu is False and asked["matching_options"].num_threads == 1
    assert Path(asked["pairing_options"].match_list_path) == work / "pairs.txt"
    verification = asked["verification_options"]
    assert (verification.min_num_inliers, verification.ransac.random_seed) == (17, 3)
    assert asked["device"] == pycolmap.Device.cpu
    assert minimums == [17, 17]  # the pairs are counted with the options' inlier minimum
    asked.clear()
    empty = match_and_map(tmp_path / "features.db", root, names, [], tmp_path / "none", options, 2.5)
    assert asked == {} and empty.time_match_s == 0.0 and empty.verified_pairs == 0
    assert empty.time_extract_s == 2.5 and math.isnan(empty.verification_ratio)
    # two tiny views make no model: the stats say so (and name no model folder)
    for run in (stats, empty):
        assert (run.n_images, run.registered_images, run.points3d, run.n_models) == (2, 0, 0, 0)
        assert run.model_dir == "" and run.extra == {} and math.isnan(run.mean_reproj_error)
        assert run.time_s == pytest.approx(run.time_extract_s + run.time_match_s + run.time_map_s)
