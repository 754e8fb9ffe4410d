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
    # named in a traceback of its own, and never what keeps the interpreter from exiting
    assert progress._thread.name == "sift-progress" and progress._thread.daemon


def test_a_failing_progress_reader_is_silent_and_extraction_goes_on(tmp_path, monkeypatch, capfd, caplog):
    """The reader process writes nothing but counts: its own failure (here: a poll interval it
    cannot read) reaches neither the terminal nor the log, and the block ends normally."""
    monkeypatch.setattr(colmap, "PROGRESS_POLL_S", "soon")
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.colmap"):
        with ExtractionProgress(tmp_path / "features.db", total=3) as progress:
            assert progress._reader is not None
            progress._reader.wait(timeout=60)  # the reader stops at once (float("soon"))
    assert progress._reader.returncode == 1
    assert capfd.readouterr() == ("", "") and caplog.records == []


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
        # a dropped option must fail here, not abort the process inside COLMAP
        assert set(kwargs) == {"matching_options", "pairing_options", "verification_options", "device"}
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


class _FakeModel:
    """What match_and_map reads of a pycolmap Reconstruction."""

    def __init__(self, registered: int, points: int, reprojection: float) -> None:
        self.registered, self.points, self.reprojection = registered, points, reprojection

    def num_reg_images(self) -> int:
        return self.registered

    def num_points3D(self) -> int:
        return self.points

    def compute_mean_reprojection_error(self) -> float:
        return self.reprojection


def _stats_of_models(tmp_path, monkeypatch, models: dict, options: ColmapOptions | None = None) -> SfMStats:
    """match_and_map of two pairs (one verified) with COLMAP's matching and mapping replaced:
    matching takes 1.5 s, mapping 3.25 s and returns ``models``; extraction took 0.5 s."""
    features = tmp_path / "features.db"
    features.write_bytes(b"copied, never read: matching and mapping are stand-ins")
    monkeypatch.setattr(colmap, "match_pairs", lambda database, pairs_path, options: 1.5)
    monkeypatch.setattr(colmap, "verified_pairs", lambda database, pairs, min_num_inliers=15: [True, False])
    monkeypatch.setattr(colmap, "map_incremental", lambda database, root, output, options: (models, 3.25))
    names = ["a.png", "b.png", "c.png"]
    pairs = [("a.png", "b.png"), ("b.png", "c.png")]
    return match_and_map(features, tmp_path, names, pairs, tmp_path / "work", options or ColmapOptions(), 0.5)


def test_the_reported_model_is_the_first_of_the_largest_and_its_figures_are_the_stats(tmp_path, monkeypatch):
    """Of the models COLMAP returns the one with most registered images is reported (the first
    of two equal ones), with its points and mean reprojection error; the times add up."""
    models = {0: _FakeModel(3, 40, 0.25), 1: _FakeModel(5, 1, 0.75), 2: _FakeModel(5, 90, 0.5)}
    stats = _stats_of_models(tmp_path, monkeypatch, models)
    assert stats.to_dict() == {
        "n_images": 3,
        "n_pairs": 2,
        "verified_pairs": 1,
        "verification_ratio": 0.5,
        "registered_images": 5,
        "points3d": 1,  # one point is enough for a reprojection error
        "mean_reproj_error": 0.75,
        "n_models": 3,
        "time_extract_s": 0.5,
        "time_match_s": 1.5,
        "time_map_s": 3.25,
        "time_s": 5.25,
        "model_dir": str(tmp_path / "work" / "sparse" / "1"),
        "extra": {},
    }


def test_a_model_without_points_has_no_reprojection_error(tmp_path, monkeypatch):
    """COLMAP says 0.0 px for a model without 3D points: reported as nan (undefined)."""
    stats = _stats_of_models(tmp_path, monkeypatch, {4: _FakeModel(3, 0, 0.0)})
    assert (stats.registered_images, stats.points3d, stats.n_models) == (3, 0, 1)
    assert math.isnan(stats.mean_reproj_error)
    assert stats.model_dir == str(tmp_path / "work" / "sparse" / "4") and stats.extra == {}


def test_colmaps_only_model_below_min_model_size_is_named_apart_not_reported(tmp_path, monkeypatch):
    """A model smaller than min_model_size is no model: model_dir stays empty and its folder is
    named in extra["small_model_dir"] (its own figures are still the stats')."""
    stats = _stats_of_models(tmp_path, monkeypatch, {7: _FakeModel(2, 12, 0.5)}, ColmapOptions(min_model_size=3))
    assert stats.model_dir == ""
    assert stats.extra == {"small_model_dir": str(tmp_path / "work" / "sparse" / "7")}
    assert (stats.registered_images, stats.points3d, stats.mean_reproj_error, stats.n_models) == (2, 12, 0.5, 1)
    # the same model with min_model_size 2 is the reported model
    stats = _stats_of_models(tmp_path, monkeypatch, {7: _FakeModel(2, 12, 0.5)}, ColmapOptions(min_model_size=2))
    assert stats.model_dir == str(tmp_path / "work" / "sparse" / "7") and stats.extra == {}


def test_extraction_asks_colmap_for_exactly_the_named_images_on_the_cpu(tmp_path, monkeypatch, caplog):
    """Two of a folder's three images into a database in a new nested folder: COLMAP gets the
    names, the resolved camera mode, our reader and SIFT options and the CPU; the progress counts
    the named images; a large photo is named once (by image_facts, not again by the decode check)."""
    pycolmap = import_pycolmap()
    root, _ = make_room(tmp_path / "data", "Tiny", n_views=3, width=64, height=48)
    names = ["best_color_0.png", "best_color_2.png"]
    asked = {}
    real = pycolmap.extract_features

    def spy(*args, **kwargs):
        asked.update(kwargs)
        # a dropped option must fail here, not abort the process inside COLMAP
        assert set(kwargs) == {"image_names", "camera_mode", "reader_options", "extraction_options", "device"}
        return real(*args, **kwargs)

    monkeypatch.setattr(pycolmap, "extract_features", spy)
    totals = []

    class CountedProgress(ExtractionProgress):
        def __init__(self, database_path, total):
            totals.append(total)
            super().__init__(database_path, total)

    monkeypatch.setattr(colmap, "ExtractionProgress", CountedProgress)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 2000)  # 64x48 is over the warning limit, not the error one
    options = ColmapOptions(camera_model="PINHOLE", num_threads=1, max_image_size=640, max_num_features=500)
    database = tmp_path / "new" / "nested" / "features.db"
    with caplog.at_level(logging.WARNING):
        seconds = extract_features(root, names, database, options)
    assert sorted(colmap.database_image_names(database)) == names  # not the third image of the folder
    assert asked["image_names"] == names and asked["camera_mode"] == pycolmap.CameraMode.SINGLE
    assert asked["reader_options"].camera_model == "PINHOLE"
    extraction = asked["extraction_options"]
    assert extraction.use_gpu is False and (extraction.num_threads, extraction.max_image_size) == (1, 640)
    assert extraction.sift.max_num_features == 500 and asked["device"] == pycolmap.Device.cpu
    assert totals == [2] and 0.0 < seconds < 600.0
    large = [r for r in caplog.records if "more pixels than PIL's" in r.getMessage()]
    assert len(large) == 1 and large[0].name == "covis_lightning.sfm.colmap"


def _extract_with_counts(tmp_path, monkeypatch, sizes: list[tuple[int, int]], counts: dict, mode: str = "auto"):
    """extract_features of images n00.png... of ``sizes`` with COLMAP's extraction replaced: it
    writes an empty database and the database then holds ``counts`` (name -> keypoints)."""
    root = tmp_path / f"photos_{len(list(tmp_path.iterdir()))}"
    root.mkdir()
    names = [f"n{i:02d}.png" for i in range(len(sizes))]
    for name, size in zip(names, sizes):
        Image.new("RGB", size, (120, 30, 200)).save(root / name)
    pycolmap = import_pycolmap()
    monkeypatch.setattr(pycolmap, "extract_features", lambda database, *args, **kwargs: Path(database).write_bytes(b""))
    monkeypatch.setattr(colmap, "database_keypoint_counts", lambda database: counts)
    database = root / "features.db"
    return root, database, lambda: extract_features(root, names, database, ColmapOptions(camera_mode=mode))


def test_photos_without_keypoints_are_named_in_one_warning_ten_at_most(tmp_path, monkeypatch, caplog):
    counts = {f"n{i:02d}.png": 0 for i in range(12)} | {"n00.png": 1}  # one keypoint is enough
    root, database, extract = _extract_with_counts(tmp_path, monkeypatch, [(4, 4)] * 12, counts)
    with caplog.at_level(logging.WARNING, logger="covis_lightning.sfm.colmap"):
        extract()
    said = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert [r.getMessage() for r in said] == [
        f"11 photo(s) of {root} have no SIFT keypoints (blank, blurred or too small?) and cannot be registered: "
        + ", ".join(f"n{i:02d}.png" for i in range(1, 11))
        + " and 1 more"
    ]
    caplog.clear()
    counts["n01.png"] = 5  # ten of them: all named, nothing more
    root, database, extract = _extract_with_counts(tmp_path, monkeypatch, [(4, 4)] * 12, counts)
    with caplog.at_level(logging.WARNING, logger="covis_lightning.sfm.colmap"):
        extract()
    assert [r.getMessage().split(": ", 1)[1] for r in caplog.records if r.levelno == logging.WARNING] == [
        ", ".join(f"n{i:02d}.png" for i in range(2, 12))
    ]
    caplog.clear()
    _extract_with_counts(tmp_path, monkeypatch, [(4, 4)] * 2, {"n00.png": 3, "n01.png": 1})[2]()
    assert not [r for r in caplog.records if r.levelno == logging.WARNING]


def test_images_colmap_did_not_import_are_an_error_naming_them_and_the_database_is_removed(tmp_path, monkeypatch):
    sizes = [(4, 3)] * 6 + [(3, 4)] * 6
    root, database, extract = _extract_with_counts(tmp_path, monkeypatch, sizes, {"n00.png": 9}, mode="per_image")
    with pytest.raises(ValueError) as eleven:
        extract()
    listed = ", ".join(f"n{i:02d}.png ({'4x3' if i < 6 else '3x4'})" for i in range(1, 11))
    assert str(eleven.value) == (
        f"COLMAP imported 1 of 12 images of {root}; not imported: {listed} and 1 more "
        "(run with -v to see COLMAP's reason)"
    )
    assert not database.exists()
    counts = {"n00.png": 9, "n01.png": 9}  # ten missing: all named, nothing more
    root, database, extract = _extract_with_counts(tmp_path, monkeypatch, sizes, counts, mode="per_image")
    with pytest.raises(ValueError, match=r"not imported: n02.png \(4x3\), .*, n11.png \(3x4\) \(run with -v"):
        extract()
    # the hint: mode single with two sizes is the likely reason, not with one size
    single_hint = "(camera mode 'single' needs one image size: use camera mode auto or per_image)"
    for mode, two_sizes, hint in [
        ("single", True, single_hint),
        ("single", False, "(run with -v to see COLMAP's reason)"),
        ("auto", True, "(run with -v to see COLMAP's reason)"),  # auto -> per_image
    ]:
        sizes = [(4, 3), (3, 4)] if two_sizes else [(4, 3), (4, 3)]
        root, database, extract = _extract_with_counts(tmp_path, monkeypatch, sizes, {"n00.png": 9}, mode=mode)
        with pytest.raises(ValueError) as caught:
            extract()
        size = "3x4" if two_sizes else "4x3"
        assert str(caught.value) == (
            f"COLMAP imported 1 of 2 images of {root}; not imported: n01.png ({size}) {hint}"
        ), mode
