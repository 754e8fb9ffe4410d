"""`reconstruct` replaces OUT/model/ and OUT/summary.json so that a kill at any point of the
replacement leaves the previous model and summary or the new ones, and pycolmap reads the model.

The kills are injected into :func:`covis_lightning.sfm.reconstruct.publish` (the copy, the
manifest, the swap, the removal of the old copy, the summary write), between two real runs'
outputs, so every case costs file copies, not COLMAP work."""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from photo_helpers import LISTED, make_photo_folder  # noqa: E402

import covis_lightning.io as io_module  # noqa: E402
import covis_lightning.sfm.reconstruct as reconstruct_module  # noqa: E402
from covis_lightning.pairs.pairs_file import write_pairs  # noqa: E402
from covis_lightning.sfm.__main__ import main  # noqa: E402
from covis_lightning.sfm.colmap import ColmapOptions, import_pycolmap  # noqa: E402
from covis_lightning.sfm.reconstruct import publish, reconstruct, settle_interrupted_publish  # noqa: E402

pycolmap = import_pycolmap()
pycolmap.logging.minloglevel = 2
OPTIONS = ColmapOptions(num_threads=2)


class _Killed(BaseException):
    """Stands in for SIGKILL: nothing after the raise point runs, no except clause catches it."""


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two finished reconstructs of one folder with different pair lists (different models)."""
    base = tmp_path_factory.mktemp("publish")
    photos = make_photo_folder(base / "photos")
    chain = [(LISTED[k], LISTED[k + 1]) for k in range(7)]
    write_pairs(base / "old.txt", chain)
    write_pairs(base / "new.txt", chain + [(LISTED[0], LISTED[2]), (LISTED[1], LISTED[3]), (LISTED[2], LISTED[4])])
    old = reconstruct(photos, base / "old", base / "old.txt", OPTIONS)
    new = reconstruct(photos, base / "new", base / "new.txt", OPTIONS)
    record = json.loads((base / "new" / "work" / "stats.json").read_text())
    assert old["model"] and new["model"] and (old["n_pairs"], new["n_pairs"]) == (7, 10)
    return base, old, new, record["stats"]["model_dir"]


def _model_files(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir() if p.name != "MANIFEST.json"}


def _which(out: Path, runs) -> str:
    """'old' or 'new': the run whose complete model AND summary the folder holds (else it fails)."""
    base, old, new, _ = runs
    summary = json.loads((out / "summary.json").read_text())
    model = pycolmap.Reconstruction(out / "model")  # a model pycolmap reads
    assert model.num_reg_images() == summary["registered_images"] and model.num_points3D() == summary["points3d"]
    for name, run in (("old", old), ("new", new)):
        if summary == run:
            assert _model_files(out / "model") == _model_files(base / name / "model"), f"{name} summary, other model"
            return name
    raise AssertionError(f"summary.json is neither run's: {summary}")


def _old_output(runs, tmp_path: Path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(runs[0] / "old", out, symlinks=True)
    return out


def _kill_on_call(n: int, real=None):
    """``real`` until its n-th call, which dies, as does every later one (a killed process's
    cleanup code does not run either)."""
    calls = []

    def killer(*args, **kwargs):
        calls.append(args)
        if len(calls) >= n:
            raise _Killed
        return real(*args, **kwargs)

    return killer


KILL_POINTS = {
    # name: (object, attribute, n-th call that dies) while publishing the new model over the old
    "copying the second model file into the staging folder": (shutil, "copy2", 2),
    "writing the staged model's manifest": (io_module, "write_manifest", 1),
    "the swap of the staged model with the old one": (io_module, "_exchange", 1),
    "deleting the old model after the swap": (shutil, "rmtree", 1),
    "writing summary.json after the swap": (reconstruct_module, "atomic_write_json", 1),
}


@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_a_kill_while_replacing_the_model_leaves_the_old_pair_or_the_new_one(runs, tmp_path, monkeypatch, point):
    _, old, new, new_model_dir = runs
    out = _old_output(runs, tmp_path)
    assert _which(out, runs) == "old"
    owner, attribute, n = KILL_POINTS[point]
    with monkeypatch.context() as patch:
        patch.setattr(owner, attribute, _kill_on_call(n, getattr(owner, attribute)))
        with pytest.raises(_Killed):
            publish(out, new_model_dir, new)
    # the model in place is complete at once, and its manifest carries the summary that describes it
    carried = json.loads((out / "model" / "MANIFEST.json").read_text())["summary"]
    assert carried == (new if _model_files(out / "model") == _model_files(runs[0] / "new" / "model") else old)
    settle_interrupted_publish(out)  # what the next reconstruct in this folder runs first
    assert _which(out, runs) == ("old" if point.startswith(("copying", "writing the staged", "the swap")) else "new")
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []  # no staging copy left


def test_the_summary_that_lags_a_swapped_in_model_is_settled_by_the_next_run(runs, tmp_path, monkeypatch, caplog):
    """Killed between the swap and the summary write; the next reconstruct fails on bad input,
    and still leaves the folder holding the new model with ITS summary, saying so."""
    _, _, new, new_model_dir = runs
    out = _old_output(runs, tmp_path)
    with monkeypatch.context() as patch:
        patch.setattr(reconstruct_module, "atomic_write_json", _kill_on_call(1))
        with pytest.raises(_Killed):
            publish(out, new_model_dir, new)
    with caplog.at_level(logging.WARNING, logger="covis_lightning.sfm.reconstruct"):
        code = main(["reconstruct", "--images", str(runs[0] / "photos"), "--pairs", "nope.txt", "--out", str(out)])
    assert code == 2 and _which(out, runs) == "new"
    assert f"{out / 'summary.json'} did not describe the model in {out / 'model'}" in caplog.text
    assert "rewritten from" in caplog.text


@pytest.mark.parametrize("point", ["before the old model is moved aside", "while deleting the old model"])
def test_a_run_without_a_model_replaces_the_old_one_complete_or_not_at_all(runs, tmp_path, monkeypatch, point):
    """No model this time: summary.json says so first, then the old model goes, never half of it."""
    _, old, _, _ = runs
    out = _old_output(runs, tmp_path)
    empty = dict(old, model=None, registered_images=0, points3d=0)

    def killed_mid_delete(folder, *args, **kwargs):
        (Path(folder) / "points3D.bin").unlink()  # the first file gone, then the kill
        raise _Killed

    with monkeypatch.context() as patch:
        if point.startswith("before"):
            patch.setattr(reconstruct_module.tempfile, "mkdtemp", _kill_on_call(1))
        else:
            patch.setattr(shutil, "rmtree", killed_mid_delete)
        with pytest.raises(_Killed):
            publish(out, "", empty)
    settle_interrupted_publish(out)
    if (out / "model").exists():
        assert _which(out, runs) == "old"
    else:
        assert json.loads((out / "summary.json").read_text()) == empty
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []
    publish(out, "", empty)  # uninterrupted: no model, and the summary says none
    assert not (out / "model").exists() and json.loads((out / "summary.json").read_text())["model"] is None


def test_a_kill_between_the_two_renames_of_the_fallback_swap_puts_the_old_model_back(runs, tmp_path, monkeypatch):
    """Where the filesystem cannot exchange two folders, io.staged_dir renames the old model aside
    and the staged one in: a kill between leaves no OUT/model until the next run puts the old back."""
    _, _, new, new_model_dir = runs
    out = _old_output(runs, tmp_path)
    with monkeypatch.context() as patch:
        patch.setattr(io_module, "_exchange", lambda a, b: False)
        patch.setattr(io_module.os, "rename", _kill_on_call(2, io_module.os.rename))
        with pytest.raises(_Killed):
            publish(out, new_model_dir, new)
    assert not (out / "model").exists()
    settle_interrupted_publish(out)
    assert _which(out, runs) == "old"
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []


def test_a_full_disk_while_staging_the_model_is_one_line_and_keeps_the_old_pair(runs, tmp_path, monkeypatch, capsys):
    import errno

    out = _old_output(runs, tmp_path)

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(shutil, "copy2", full)  # the model copy into the staging folder
    pairs = runs[0] / "new.txt"
    code = main(
        ["reconstruct", "--images", str(runs[0] / "photos"), "--pairs", str(pairs), "--out", str(out), "--resume"]
    )
    monkeypatch.undo()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == [f"covis_lightning.sfm: error: cannot write {out / 'model'}: No space left on device"]
    assert _which(out, runs) == "old"
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []
