"""`python -m covis_lightning.sfm reconstruct`: a photo folder (mixed-case names, mixed sizes
and EXIF orientations) goes predict -> pairs.txt -> one COLMAP model with the default camera
mode; wrong camera modes, bad pair files and --resume are checked against what ran."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from PIL import Image

sys.path.insert(0, str(Path(__file__).parent))
from photo_helpers import LISTED, make_photo_folder  # noqa: E402

from covis_lightning.pairs.pairs_file import read_pairs, write_pairs  # noqa: E402
from covis_lightning.sfm.__main__ import main  # noqa: E402
from covis_lightning.sfm.colmap import ColmapOptions, feature_inputs, image_facts, import_pycolmap  # noqa: E402
from covis_lightning.sfm.reconstruct import _pairs_for, check_out_dir, reconstruct  # noqa: E402
from covis_lightning.sfm.stages import digest  # noqa: E402

pycolmap = import_pycolmap()
pycolmap.logging.minloglevel = 2
OPTIONS = ColmapOptions(num_threads=2)


@pytest.fixture(scope="module")
def photos(tmp_path_factory) -> Path:
    return make_photo_folder(tmp_path_factory.mktemp("photos") / "holiday")


def _predict(photos: Path, tmp: Path, budget: float = 1.0) -> Path:
    """Zero-shot predict (tiny random backbone) on the folder, as a user runs it (a new process,
    so the CLI's own logging setup is what shows) -> the folder's pairs.txt."""
    config = {
        "trainer": {"accelerator": "cpu", "devices": 1, "enable_progress_bar": False},
        "model": {"backbone": "tiny", "head": "zero_shot", "layers": "all", "predict_policy": "topk_percent"},
        "data": {"mode": "pairwise", "predict_folder": str(photos), "image_size": 28, "batch_size": 32},
    }
    (tmp / "predict.yaml").write_text(yaml.safe_dump(config))
    out = tmp / "pred"
    command = ["predict", "-c", "predict.yaml", f"--model.predict_dir={out}", f"--model.predict_budget={budget}"]
    done = subprocess.run(
        [sys.executable, "-m", "covis_lightning", *command], cwd=tmp, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    # predict says where it wrote and what it chose; it leaves no run folder and no config.yaml behind
    assert f"predict: wrote 1 graph(s) under {out}" in done.stderr
    assert "28 pairs scored, 28 selected for pairs.txt (topk_percent, budget 1)" in done.stderr
    assert sorted(p.name for p in tmp.iterdir()) == ["pred", "predict.yaml"]
    return out / photos.name / "pairs.txt"


def test_photo_folder_predict_then_reconstruct_with_the_default_camera_mode(photos, tmp_path, capsys):
    pairs = _predict(photos, tmp_path)
    named = read_pairs(pairs)
    assert sorted({n for pair in named for n in pair}) == sorted(LISTED) and len(named) == 28
    out = tmp_path / "recon"
    assert (
        main(["reconstruct", "--images", str(photos), "--pairs", str(pairs), "--out", str(out), "--num-threads", "2"])
        == 0
    )
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["camera_mode"] == "per_image" and "4 image size(s)" in summary["camera_mode_reason"]
    assert summary["n_images"] == 8 and summary["registered_images"] >= 7 and summary["points3d"] > 100
    model = pycolmap.Reconstruction(out / "model")
    assert model.num_reg_images() == summary["registered_images"] and model.num_points3D() == summary["points3d"]
    assert {model.image(i).name for i in model.reg_image_ids()} <= set(LISTED)
    # COLMAP sees the stored pixels: the EXIF-rotated portrait shot is 168x224 to it
    sizes = {
        model.image(i).name: (model.image(i).camera.width, model.image(i).camera.height) for i in model.reg_image_ids()
    }
    if "IMG_9.jpeg" in sizes:
        assert sizes["IMG_9.jpeg"] == (168, 224)
    for line in (
        f"registered images  {summary['registered_images']} of 8",
        "camera mode        per_image",
        "3D points",
    ):
        assert line in printed


def test_a_truncated_photo_is_refused_as_predict_refuses_it(photos, tmp_path, capsys):
    """COLMAP alone would import a truncated JPEG (grey remainder) and register it."""
    folder = tmp_path / "photos"
    shutil.copytree(photos, folder)
    data = (folder / "e.jpg").read_bytes()
    (folder / "e.jpg").write_bytes(data[: len(data) // 3])  # a copy cut short
    code = main(["reconstruct", "--images", str(folder), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and "1 image(s)" in err and "e.jpg (image file is truncated" in err
    assert not (tmp_path / "r" / "features.db").exists()


def test_single_camera_on_mixed_sizes_is_an_error_naming_the_images(photos, tmp_path):
    with pytest.raises(ValueError) as err:
        reconstruct(photos, tmp_path / "r", None, ColmapOptions(camera_mode="single", num_threads=2))
    message = str(err.value)
    assert "not imported" in message and "camera mode 'single' needs one image size" in message
    assert "IMG_10.JPG (256x192)" in message and "a.jpg" not in message.split("not imported:")[1]
    assert not (tmp_path / "r" / "features.db").exists()  # a partial database is never reused


def test_pairs_file_naming_other_images_fails_before_extraction(photos, tmp_path, capsys):
    write_pairs(tmp_path / "pairs.txt", [("a.jpg", "b.jpg")])  # b.jpg: the listing has B.jpg
    code = main(
        ["reconstruct", "--images", str(photos), "--pairs", str(tmp_path / "pairs.txt"), "--out", str(tmp_path / "r")]
    )
    assert code == 2 and "b.jpg" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_self_pair_in_the_users_pairs_file_fails_before_extraction(photos, tmp_path, capsys):
    pairs = tmp_path / "my_pairs.txt"
    pairs.write_text("a.jpg B.jpg\nc.png c.png\n")  # written by hand: write_pairs would refuse it
    code = main(["reconstruct", "--images", str(photos), "--pairs", str(pairs), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and str(pairs) in err and "c.png" in err and "with itself" in err
    assert not (tmp_path / "r").exists()  # no features were extracted first
    code = main(
        ["reconstruct", "--images", str(photos), "--pairs", str(tmp_path / "nope.txt"), "--out", str(tmp_path / "r")]
    )
    assert code == 2 and "pairs file not found" in capsys.readouterr().err


def test_duplicate_pairs_are_dropped_with_a_warning_keeping_file_order(photos, tmp_path, caplog):
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("a.jpg B.jpg\nc.png d.JPG\nB.jpg a.jpg\na.jpg B.jpg\ne.jpg f.jpg\n")
    with caplog.at_level(logging.WARNING, logger="covis_lightning.sfm.reconstruct"):
        chosen = _pairs_for(photos, LISTED, pairs)
    assert chosen == [("a.jpg", "B.jpg"), ("c.png", "d.JPG"), ("e.jpg", "f.jpg")]
    assert "2 duplicate pair(s)" in caplog.text and str(pairs) in caplog.text


def test_image_facts_hash_each_photo_with_the_one_file_hash_and_never_write_to_it(photos, monkeypatch):
    import hashlib

    def no_fsync(fd):
        raise AssertionError("an input photo was fsynced")

    monkeypatch.setattr(os, "fsync", no_fsync)
    facts = image_facts(photos, LISTED)
    assert [fact["sha256"] for fact in facts] == [hashlib.sha256((photos / n).read_bytes()).hexdigest() for n in LISTED]


def test_feature_key_changes_with_every_option_the_database_depends_on(photos):
    """--resume must not reuse a database built with another camera mode/model, fov or SIFT setting."""
    facts = image_facts(photos, LISTED)
    base = digest(feature_inputs(facts, OPTIONS))
    for change in (
        {"camera_mode": "per_folder"},
        {"camera_model": "PINHOLE"},
        {"hfov_deg": 90.0},
        {"max_image_size": 1600},
        {"max_num_features": 2048},
    ):
        assert digest(feature_inputs(facts, dataclasses.replace(OPTIONS, **change))) != base, change
    assert digest(feature_inputs(facts, dataclasses.replace(OPTIONS, num_threads=1))) == base  # no effect on output


class _Killed(BaseException):
    """Stands in for SIGKILL: nothing after the raise point runs, no except clause catches it."""


def test_resume_after_a_kill_mid_stage_never_reuses_half_written_outputs(photos, tmp_path, monkeypatch, caplog):
    import covis_lightning.sfm.reconstruct as module

    out, pairs = tmp_path / "r", tmp_path / "pairs.txt"
    write_pairs(pairs, [(LISTED[k], LISTED[k + 1]) for k in range(7)])
    first = reconstruct(photos, out, pairs, OPTIONS)
    real_extract, real_match = module.extract_features, module.match_and_map

    def killed_extraction(image_root, names, database, options, facts=None):
        Path(database).unlink()
        Path(database).write_bytes(b"")  # COLMAP had just created the new database
        raise _Killed

    monkeypatch.setattr(module, "extract_features", killed_extraction)
    with pytest.raises(_Killed):  # another feature setting, killed mid-extraction
        reconstruct(photos, out, pairs, dataclasses.replace(OPTIONS, max_num_features=1024), resume=True)
    monkeypatch.setattr(module, "extract_features", real_extract)
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm"):
        again = reconstruct(photos, out, pairs, OPTIONS, resume=True)  # the first run's settings
    assert "features: reused" not in caplog.text and again["registered_images"] == first["registered_images"]

    def killed_mapping(database, image_root, names, name_pairs, work, options, time_extract):
        shutil.rmtree(Path(work) / "sparse")  # mid-way through rewriting the models
        raise _Killed

    monkeypatch.setattr(module, "match_and_map", killed_mapping)
    write_pairs(pairs, [(LISTED[k], LISTED[k + 1]) for k in range(6)])
    with pytest.raises(_Killed):
        reconstruct(photos, out, pairs, OPTIONS, resume=True)
    monkeypatch.setattr(module, "match_and_map", real_match)
    write_pairs(pairs, [(LISTED[k], LISTED[k + 1]) for k in range(7)])  # back to the recorded pairs
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm"):
        again = reconstruct(photos, out, pairs, OPTIONS, resume=True)
    assert "matching + mapping: reused" not in caplog.text
    assert again["registered_images"] == first["registered_images"] and (out / "model" / "images.bin").is_file()


def test_an_out_folder_holding_the_users_files_is_refused_and_untouched(photos, tmp_path, capsys):
    project = tmp_path / "project"  # e.g. `reconstruct --images photos --out .` in a project folder
    (project / "model").mkdir(parents=True)
    (project / "model" / "my_weights.txt").write_text("precious")
    code = main(["reconstruct", "--images", str(photos), "--out", str(project)])
    err = capsys.readouterr().err
    assert code == 2 and f"--out {project} holds files that no reconstruct wrote" in err
    assert (project / "model" / "my_weights.txt").read_text() == "precious"
    assert sorted(p.name for p in project.iterdir()) == ["model"]
    (project / "model" / "my_weights.txt").unlink()  # an empty folder is fine: checked, not run here
    check_out_dir(project / "model")


def test_a_killed_runs_sqlite_side_files_never_meet_a_new_database(photos, tmp_path, monkeypatch):
    """SIGKILL leaves features.db-wal / work/database.db-wal; SQLite would replay them into the
    next run's fresh database of the same name."""
    import covis_lightning.sfm.colmap as colmap

    out, pairs = tmp_path / "r", tmp_path / "pairs.txt"
    write_pairs(pairs, [(LISTED[k], LISTED[k + 1]) for k in range(7)])
    for stale in (
        out / "features.db",
        out / "features.db-wal",
        out / "work" / "database.db-wal",
        out / "work" / "database.db-shm",
    ):
        stale.parent.mkdir(parents=True, exist_ok=True)
        stale.write_bytes(b"left by a killed run")
    seen = {}
    real_extract, real_match = pycolmap.extract_features, colmap.match_pairs

    def extract(database_path, *args, **kwargs):
        seen["features"] = sorted(p.name for p in Path(database_path).parent.glob("features.db*"))
        return real_extract(database_path, *args, **kwargs)

    def match(database, *args, **kwargs):
        seen["work"] = sorted(p.name for p in Path(database).parent.glob("database.db*"))
        return real_match(database, *args, **kwargs)

    monkeypatch.setattr(pycolmap, "extract_features", extract)
    monkeypatch.setattr(colmap, "match_pairs", match)
    summary = reconstruct(photos, out, pairs, OPTIONS)
    assert seen == {"features": [], "work": ["database.db"]}
    assert summary["model"] is not None and summary["registered_images"] >= 3


def test_resume_reuses_only_unchanged_stages(photos, tmp_path, caplog):
    out = tmp_path / "r"
    pairs = tmp_path / "pairs.txt"
    adjacent = [(LISTED[k], LISTED[k + 1]) for k in range(7)]
    write_pairs(pairs, adjacent)
    first = reconstruct(photos, out, pairs, OPTIONS)
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.stages"):
        again = reconstruct(photos, out, pairs, OPTIONS, resume=True)
    assert "features: reused" in caplog.text and "matching + mapping: reused" in caplog.text
    assert again["registered_images"] == first["registered_images"] and again["n_pairs"] == 7
    caplog.clear()
    write_pairs(pairs, adjacent + [(LISTED[0], LISTED[2]), (LISTED[1], LISTED[3])])
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.stages"):
        changed = reconstruct(photos, out, pairs, OPTIONS, resume=True)
    assert "features: reused" in caplog.text and "matching + mapping: recomputing" in caplog.text
    assert "n_pairs, pairs" in caplog.text and changed["n_pairs"] == 9
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.stages"):
        reconstruct(photos, out, pairs, ColmapOptions(num_threads=2, max_num_features=2048), resume=True)
    assert "features: recomputing" in caplog.text and "max_num_features" in caplog.text
    assert "matching + mapping: recomputing" in caplog.text and "features" in caplog.text
    # an image replaced under the same name (another size) is a changed input too
    caplog.clear()
    copy = tmp_path / "copy"
    shutil.copytree(photos, copy)
    reconstruct(copy, out, pairs, OPTIONS, resume=True)
    Image.open(copy / "f.jpg").resize((200, 150)).save(copy / "f.jpg")
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.stages"):
        reconstruct(copy, out, pairs, OPTIONS, resume=True)
    assert "features: recomputing, changed since" in caplog.text and ": images (changed f.jpg)" in caplog.text
    # rewritten in place with the same size and mtime (here: another JPEG comment of the same
    # length) is a changed input; a touch alone (new mtime, same bytes) is not
    caplog.clear()
    reconstruct(copy, out, pairs, OPTIONS, resume=True)
    target = copy / "e.jpg"
    Image.open(target).save(target, quality=90, comment=b"aaaa")
    reconstruct(copy, out, pairs, OPTIONS, resume=True)  # records this version
    before = target.stat()
    data = target.read_bytes()
    assert data.count(b"aaaa") == 1
    target.write_bytes(data.replace(b"aaaa", b"bbbb"))  # same length, other bytes
    assert target.stat().st_size == before.st_size
    os.utime(target, ns=(before.st_atime_ns, before.st_mtime_ns))
    stamp = target.stat().st_mtime_ns
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.stages"):
        reconstruct(copy, out, pairs, OPTIONS, resume=True)
    assert "features: recomputing, changed since" in caplog.text
    caplog.clear()
    os.utime(target, ns=(stamp + 10**9, stamp + 10**9))
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.stages"):
        reconstruct(copy, out, pairs, OPTIONS, resume=True)
    assert "features: reused" in caplog.text
