"""Whole SfM path on tiny ray-cast rooms, checked against COLMAP's own database."""

import csv
import sqlite3
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from room_helpers import make_room  # noqa: E402

from covis_lightning.pairs.pairs_file import read_pairs  # noqa: E402
from covis_lightning.sfm.colmap import ColmapOptions, extract_features, import_pycolmap, match_and_map  # noqa: E402

pycolmap = import_pycolmap()
pycolmap.logging.minloglevel = 2
VALID = {
    int(v)
    for k, v in pycolmap.TwoViewGeometryConfiguration.__members__.items()
    if k not in ("UNDEFINED", "DEGENERATE", "WATERMARK")
}
ROOM = dict(width=224, height=168, step_m=0.5, yaw_step_deg=20)


def database_counts(database: Path, min_inliers: int = 15) -> tuple[int, int]:
    """(rows in matches, verified rows in two_view_geometries) read with plain sqlite."""
    with sqlite3.connect(database) as con:
        n_match_rows = con.execute("SELECT COUNT(*) FROM matches").fetchone()[0]
        configs = con.execute("SELECT config, rows FROM two_view_geometries").fetchall()
    return n_match_rows, sum(1 for config, rows in configs if config in VALID and rows >= min_inliers)


def assert_consistent(stats, work: Path, names: list[str]) -> None:
    n_match_rows, n_verified = database_counts(work / "database.db")
    assert n_match_rows == stats.n_pairs == len(read_pairs(work / "pairs.txt"))  # one row per pair tried
    assert stats.verified_pairs == n_verified
    assert stats.verification_ratio == pytest.approx(n_verified / stats.n_pairs)
    model = pycolmap.Reconstruction(stats.model_dir)
    assert model.num_reg_images() == stats.registered_images
    assert model.num_points3D() == stats.points3d
    assert stats.mean_reproj_error == pytest.approx(model.compute_mean_reprojection_error())
    assert {model.image(i).name for i in model.reg_image_ids()} <= set(names)
    assert stats.time_s == pytest.approx(stats.time_extract_s + stats.time_match_s + stats.time_map_s)


def test_smallest_scene_three_views(tmp_path):
    root, _ = make_room(tmp_path / "data", "Tiny", n_views=3, **ROOM)
    names = [f"best_color_{k}.png" for k in range(3)]
    options = ColmapOptions(hfov_deg=90, num_threads=2)
    seconds = extract_features(root, names, tmp_path / "features.db", options)
    stats = match_and_map(
        tmp_path / "features.db",
        root,
        names,
        [(names[0], names[1]), (names[1], names[2]), (names[0], names[2])],
        tmp_path / "run",
        options,
        seconds,
    )
    assert stats.registered_images >= 2 and stats.points3d > 0
    assert_consistent(stats, tmp_path / "run", names)


def test_pairs_naming_unknown_image_fail_before_matching(tmp_path):
    root, _ = make_room(tmp_path / "data", "Tiny", n_views=2, width=64, height=48)
    names = ["best_color_0.png", "best_color_1.png"]
    options = ColmapOptions(num_threads=1)
    extract_features(root, names, tmp_path / "features.db", options)
    with pytest.raises(ValueError, match="'best_color_7.png', which is not in the COLMAP database"):
        match_and_map(
            tmp_path / "features.db", root, names, [(names[0], "best_color_7.png")], tmp_path / "run", options
        )


def test_cli_on_two_synthetic_scenes(tmp_path):
    from covis_lightning.sfm.__main__ import main

    scores_dir = tmp_path / "scores"
    for seed, scene in enumerate(["Alpha", "Bravo"]):
        _, covis = make_room(tmp_path / "data", scene, n_views=6, seed=seed, **ROOM)
        # an "oracle" Co-VGGT: the rooms' true co-visibility as the score matrix
        (scores_dir / f"{scene}-1" / "0").mkdir(parents=True)
        np.save(scores_dir / f"{scene}-1" / "0" / "scores.npy", covis)
    out = tmp_path / "out"
    assert (
        main(
            [
                "--scenes",
                str(tmp_path / "data"),
                "--scores",
                str(scores_dir),
                "--budget",
                "0.3",
                "--out",
                str(out),
                "--hfov-deg",
                "90",
                "--num-threads",
                "2",
            ]
        )
        == 0
    )

    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["scene"], r["method"], r["policy"]) for r in rows] == [
        (s, m, "all" if m == "exhaustive" else "topk_percent")
        for s in ("Alpha-1/0", "Bravo-1/0")
        for m in ("exhaustive", "random", "covggt", "retrieval")
    ]
    for r in rows:
        label = r["method"] if r["method"] == "exhaustive" else f"{r['method']}-{r['policy']}"
        work = out / "work" / r["scene"].replace("/", "_") / label
        n_match_rows, n_verified = database_counts(work / "database.db")
        assert int(r["n_pairs"]) == n_match_rows == (15 if r["method"] == "exhaustive" else 5)  # ceil(.3*15)
        assert int(r["verified_pairs"]) == n_verified
        if int(r["registered_images"]):
            assert pycolmap.Reconstruction(r["model_dir"]).num_points3D() == int(r["points3d"])
        if r["method"] == "exhaustive":
            assert int(r["registered_images"]) >= 5  # of 6: exhaustive reconstructs the room
        if r["method"] == "covggt":  # top-30% of the oracle = the adjacent views
            assert set(read_pairs(work / "pairs.txt")) == {
                (f"best_color_{k}.png", f"best_color_{k + 1}.png") for k in range(5)
            }
    markdown = (out / "results.md").read_text()
    assert "colour_hist8^3" in markdown and "| Co-VGGT (top-k) | 30% | 2 |" in markdown
    assert "Choose pairs (s)" in markdown and "Match + map (s)" in markdown
    for r in rows:  # the two time columns add up; exhaustive chooses nothing
        if r["method"] == "covggt":  # no predict.json beside these oracle scores: predict's time is unknown
            assert np.isnan(float(r["choose_s"])) and np.isnan(float(r["time_s"]))
            continue
        assert float(r["time_s"]) == pytest.approx(float(r["choose_s"]) + float(r["match_map_s"]))
        assert (float(r["choose_s"]) == 0.0) == (r["method"] == "exhaustive")


def test_missing_pycolmap_gives_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    with pytest.raises(ImportError, match=r"pip install \"covis_lightning\[sfm\]\""):
        import_pycolmap()
