"""Atomic outputs: an interrupted write leaves the previous file intact and no truncated or temporary
file behind; readers check what they load (format version, shapes) and refuse a damaged file."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from run_helpers import REPO, Interrupted, no_temp_files, write_split

from covis_lightning import io as cio
from covis_lightning.analysis.predictions import PREDICTIONS_VERSION, load_predictions, save_predictions
from covis_lightning.data import CoVisionDataModule
from covis_lightning.io import check_manifest
from covis_lightning.model.predict_writer import GraphScoreCollector
from covis_lightning.pairs.pairs_file import read_pairs, write_pairs


def _predictions(path: Path, probs) -> None:
    n = len(probs)
    save_predictions(
        path,
        probs=np.asarray(probs, np.float32),
        labels=np.zeros(n, np.float32),
        graph=np.zeros(n, np.int64),
        view_i=np.zeros(n, np.int64),
        view_j=np.arange(1, n + 1),
        graph_names={0: "G/0"},
    )


def test_interrupted_predictions_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "val" / "predictions.npz"
    _predictions(path, [0.1, 0.9])

    def crash(handle, **arrays):
        handle.write(b"PK\x03\x04 half a zip")
        raise Interrupted

    monkeypatch.setattr(cio.np, "savez", crash)
    with pytest.raises(Interrupted):
        _predictions(path, [0.5, 0.5, 0.5])
    monkeypatch.undo()
    np.testing.assert_array_equal(load_predictions(path).probs, np.array([0.1, 0.9], np.float32))
    no_temp_files(tmp_path)


def test_interrupted_score_matrix_write_keeps_old_scores(tmp_path, monkeypatch):
    """predict writes scores.npy / edges.csv / pairs.txt per graph; a crash keeps the previous ones."""
    old = np.eye(3, dtype=np.float32)
    target = tmp_path / "G" / "0" / "scores.npy"
    cio.atomic_save_npy(target, old)

    def crash(handle, array, allow_pickle=False):
        handle.write(b"\x93NUMPY half")
        raise Interrupted

    monkeypatch.setattr(cio.np, "save", crash)
    collector = GraphScoreCollector()
    collector.graphs["G/0"] = {
        "names": {0: "a", 1: "b", 2: "c"},
        "edges": {(0, 1): (0.9, -1), (0, 2): (0.1, -1), (1, 2): (0.5, -1)},
    }
    with pytest.raises(Interrupted):
        collector.write(tmp_path, policy="topk_percent", budget=0.5)
    monkeypatch.undo()
    np.testing.assert_array_equal(np.load(target), old)
    no_temp_files(tmp_path)


def test_interrupted_pairs_file_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "pairs.txt"
    write_pairs(path, [("a.png", "b.png")])
    monkeypatch.setattr(cio.os, "replace", lambda *a: (_ for _ in ()).throw(Interrupted()))
    with pytest.raises(Interrupted):
        write_pairs(path, [("a.png", "c.png"), ("b.png", "c.png")])
    monkeypatch.undo()
    assert read_pairs(path) == [("a.png", "b.png")]
    no_temp_files(tmp_path)


def test_predictions_reader_checks_version_and_shapes(tmp_path):
    path = tmp_path / "p.npz"
    _predictions(path, [0.2, 0.7])
    arrays = dict(np.load(path, allow_pickle=False))
    bad_version = dict(arrays, version=np.asarray(PREDICTIONS_VERSION + 1))
    np.savez(tmp_path / "v.npz", **bad_version)
    with pytest.raises(ValueError, match="version"):
        load_predictions(tmp_path / "v.npz")
    bad_shape = dict(arrays, labels=np.zeros(5, np.float32))
    np.savez(tmp_path / "s.npz", **bad_shape)
    with pytest.raises(ValueError, match="labels has 5 entries"):
        load_predictions(tmp_path / "s.npz")


def test_damaged_index_cache_is_rebuilt_not_trusted(synthetic_root, tmp_path, caplog):
    split = write_split(tmp_path / "split.json")
    cache = tmp_path / "cache"

    def graphs():
        dm = CoVisionDataModule(
            train_roots=[str(synthetic_root.gibson_root)],
            split_file=str(split),
            image_size=28,
            cache_dir=str(cache),
            allow_scene_overlap=True,  # the suite's version-level split
        )
        dm.setup("fit")
        return {g.name: (g.pairs, g.labels) for g in dm.graphs["train"]}

    clean = graphs()
    [index] = list(cache.glob("*.json"))
    index.write_text(index.read_text()[:100])  # a truncated index (e.g. from a tool without atomic writes)
    with caplog.at_level("WARNING"):
        assert graphs() == clean
    assert any("index cache" in r.getMessage() for r in caplog.records)
    json.loads(index.read_text())  # rewritten whole


# Writers that are allowed to write in place, and why.
IN_PLACE_OK = {
    "covis_lightning/io.py": "the atomic helpers themselves",
    "covis_lightning/data/synthetic.py": "writes inside a temporary root that is renamed into place at the end",
    "covis_lightning/checkpoints.py": "mentions torch.save in a message only",
    "covis_lightning/model/predict_journal.py": "the predict journal is append-only by design (fsynced per batch; "
    "a line a kill tore is ignored on resume) and lives beside the output folder, never in it",
    "covis_lightning/training/run_lock.py": "the run-folder lock is created with O_CREAT | O_EXCL (its existence "
    "is the lock, which a rename over it would break); the holder's pid/host go into that new file, never over "
    "an output",
}
WRITE_CALL = re.compile(
    r"\bnp\.save[z]?\(|\btorch\.save\(|\.write_text\(|\.write_bytes\(|open\([^)]*['\"][wa]b?['\"]|\.savefig\("
)


def test_no_in_place_writes_in_the_package():
    """Every output goes through covis_lightning.io (temp name + os.replace)."""
    offenders = []
    for path in sorted((REPO / "covis_lightning").rglob("*.py")):
        rel = path.relative_to(REPO).as_posix()
        if rel in IN_PLACE_OK:
            continue
        lines = path.read_text().splitlines()
        for number, line in enumerate(lines, 1):
            if WRITE_CALL.search(line) and "atomic_open" not in line and not line.strip().startswith("#"):
                # a write into the handle an atomic_open on the line before yields is atomic
                # (torch.save(obj, handle), fig.savefig(handle, ...)); anything else is in place
                into_handle = re.search(r"\(\s*(\w+\s*,\s*)?handle\b", line) is not None
                if into_handle and number >= 2 and "with atomic_open(" in lines[number - 2]:
                    continue
                offenders.append(f"{rel}:{number}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_outputs_honour_the_umask(tmp_path, umask, mode):
    """Outputs get 0666 minus the umask like a plain open(), not mkstemp's private 0600."""
    import os

    old = os.umask(umask)
    try:
        cio.atomic_write_text(tmp_path / "a.txt", "x")
        cio.atomic_save_npy(tmp_path / "b.npy", np.zeros(2))
        write_pairs(tmp_path / "pairs.txt", [("a.jpg", "b.jpg")])
    finally:
        os.umask(old)
    for name in ("a.txt", "b.npy", "pairs.txt"):
        assert (tmp_path / name).stat().st_mode & 0o777 == mode, name


# --------------------------------------------------------------------------- validate / test outputs
EVAL_WRITER = """
import sys, time
import numpy as np
import covis_lightning.analysis.predictions as cap
from covis_lightning.model.predict_writer import PredictionCollector
run_dir, tag, pause = sys.argv[1], sys.argv[2], float(sys.argv[3])
real = cap.save_predictions
def slow(path, **kw):
    real(path, **kw)
    print("saved", flush=True)
    time.sleep(pause)
cap.save_predictions = slow
n = 4
rows = {"prob": np.full(n, 0.25 if tag == "old" else 0.75, np.float32), "label": np.array([0, 1, 0, 1], np.float32),
        "graph": np.zeros(n, np.int64), "graph_name": np.array(["G/0"] * n), "i": np.array([0, 0, 0, 1]),
        "j": np.array([1, 2, 3, 2]), "alpha": np.zeros((n, 1), np.float32), "overlap": np.full(n, np.nan, np.float32),
        "layer_probs": np.zeros((n, 1), np.float32)}
PredictionCollector.write(run_dir, "test", rows, layers=[1], gated=False, meta={"model": tag})
print("done", flush=True)
"""


def _eval_write(run_dir: Path, tag: str, pause: float = 0.0, kill_after: str | None = None) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(cio.__file__).parents[1]), *sys.path])}
    proc = subprocess.Popen(
        [sys.executable, "-c", EVAL_WRITER, str(run_dir), tag, str(pause)], stdout=subprocess.PIPE, text=True, env=env
    )
    for line in proc.stdout:
        if kill_after and line.strip() == kill_after:
            os.kill(proc.pid, signal.SIGKILL)
            break
    assert proc.wait(timeout=120) in ((-signal.SIGKILL,) if kill_after else (0,))


def _eval_write_here(run_dir: Path, tag: str) -> None:
    """The same write as EVAL_WRITER, in this process."""
    import numpy as np

    from covis_lightning.model.predict_writer import PredictionCollector

    n = 4
    rows = {
        "prob": np.full(n, 0.25 if tag == "old" else 0.75, np.float32),
        "label": np.array([0, 1, 0, 1], np.float32),
        "graph": np.zeros(n, np.int64),
        "graph_name": np.array(["G/0"] * n),
        "i": np.array([0, 0, 0, 1]),
        "j": np.array([1, 2, 3, 2]),
        "alpha": np.zeros((n, 1), np.float32),
        "overlap": np.full(n, np.nan, np.float32),
        "layer_probs": np.zeros((n, 1), np.float32),
    }
    PredictionCollector.write(run_dir, "test", rows, layers=[1], gated=False, meta={"model": tag})


def test_eval_predictions_are_staged_and_an_old_analysis_goes(tmp_path):
    from covis_lightning.analysis import load_predictions

    run = tmp_path / "run"
    _eval_write_here(run, "old")
    (run / "test" / "leftover_from_old_code.txt").write_text("stale")
    (run / "analysis").mkdir()
    (run / "analysis" / "report.md").write_text("analysis of the old predictions")
    # an extra file beside a manifest is refused by the reader, not silently mixed in
    with pytest.raises(ValueError, match="leftover_from_old_code.txt"):
        load_predictions(run / "test" / "predictions.npz")
    _eval_write_here(run, "new")
    assert sorted(p.name for p in (run / "test").iterdir()) == ["MANIFEST.json", "predictions.npz"]
    assert not (run / "analysis").exists()
    manifest = check_manifest(run / "test")
    assert manifest["model"] == {"model": "new"} and manifest["stage"] == "test"
    assert float(load_predictions(run / "test" / "predictions.npz").probs[0]) == 0.75


def test_eval_writer_killed_mid_write_leaves_the_old_predictions(tmp_path):
    from covis_lightning.analysis import load_predictions

    run = tmp_path / "run"
    _eval_write_here(run, "old")
    _eval_write(run, "new", pause=30, kill_after="saved")  # the new file is complete in staging, not swapped
    assert float(load_predictions(run / "test" / "predictions.npz").probs[0]) == 0.25
    check_manifest(run / "test")
    from covis_lightning.analysis.predictions import find_predictions

    assert find_predictions(run) == [run / "test" / "predictions.npz"]  # the staging copy is never read
