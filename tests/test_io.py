"""Complete-or-nothing output folders (covis_lightning.io.staged_dir / write_manifest / check_manifest):
a writer SIGKILLed at any point leaves the previous complete set or the new one, never a mix, and
no stale file of an earlier set survives beside a new one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import covis_lightning.io as cio
from covis_lightning.io import IncompleteOutputError, check_manifest, staged_dir

WRITER = """
import sys, time
from pathlib import Path
from covis_lightning.io import staged_dir
final, tag, pause = Path(sys.argv[1]), sys.argv[2], float(sys.argv[3])
with staged_dir(final, metadata={"model": tag}) as out:
    for name in ("scores.npy", "edges.csv", "pairs.txt"):
        (out / name).write_text(f"{tag} {name}\\n" * 2000)
        print(f"wrote {name}", flush=True)
        time.sleep(pause)
    print("manifest", flush=True)
print("done", flush=True)
"""


def _set(final: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(final.iterdir()) if p.name != "MANIFEST.json"}


def _write(final: Path, tag: str, files=("scores.npy", "edges.csv", "pairs.txt")) -> None:
    with staged_dir(final, metadata={"model": tag}) as out:
        for name in files:
            (out / name).write_text(f"{tag} {name}\n" * 2000)


def test_clean_write_has_a_manifest_with_every_file_and_the_metadata(tmp_path):
    final = tmp_path / "graph"
    _write(final, "new")
    manifest = check_manifest(final)
    assert sorted(manifest["files"]) == ["edges.csv", "pairs.txt", "scores.npy"]
    assert manifest["model"] == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["graph"]  # no staging folder left


def test_a_new_set_replaces_the_old_one_whole(tmp_path):
    final = tmp_path / "graph"
    _write(final, "old", files=("scores.npy", "edges.csv", "pairs.txt", "extra_from_old_run.txt"))
    _write(final, "new")
    assert sorted(_set(final)) == ["edges.csv", "pairs.txt", "scores.npy"]  # the stale file is gone
    assert all(text.startswith("new") for text in _set(final).values())
    check_manifest(final)


@pytest.mark.parametrize("exchange", [True, False])
def test_exception_in_the_writer_leaves_the_old_set(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(cio, "_exchange", lambda a, b: False)
    final = tmp_path / "graph"
    _write(final, "old")
    with pytest.raises(RuntimeError):
        with staged_dir(final) as out:
            (out / "scores.npy").write_text("half")
            raise RuntimeError("boom")
    assert all(text.startswith("old") for text in _set(final).values())
    check_manifest(final)
    assert [p.name for p in tmp_path.iterdir()] == ["graph"]


def test_two_rename_fallback_swaps_too(tmp_path, monkeypatch):
    monkeypatch.setattr(cio, "_exchange", lambda a, b: False)
    final = tmp_path / "graph"
    _write(final, "old")
    _write(final, "new")
    assert all(text.startswith("new") for text in _set(final).values())
    assert [p.name for p in tmp_path.iterdir()] == ["graph"]


@pytest.mark.parametrize("problem", ["missing", "changed", "extra", "no manifest"])
def test_check_manifest_names_the_problem(tmp_path, problem):
    final = tmp_path / "graph"
    _write(final, "new")
    if problem == "missing":
        (final / "edges.csv").unlink()
    elif problem == "changed":
        (final / "edges.csv").write_text("new edges.csv\n" * 1999 + "old edges.csv\n")  # same size
    elif problem == "extra":
        (final / "stale.txt").write_text("x")
    else:
        (final / "MANIFEST.json").unlink()
    with pytest.raises(IncompleteOutputError) as err:
        check_manifest(final)
    assert str(final) in str(err.value)
    word = {"missing": "edges.csv", "changed": "edges.csv", "extra": "stale.txt", "no manifest": "MANIFEST"}[problem]
    assert word in str(err.value)


def test_staged_files_honour_the_umask(tmp_path):
    before = os.umask(0o022)
    try:
        final = tmp_path / "graph"
        _write(final, "new")
    finally:
        os.umask(before)
    assert final.stat().st_mode & 0o777 == 0o755
    assert (final / "MANIFEST.json").stat().st_mode & 0o777 == 0o644


def test_file_sha256_is_the_whole_files_hash_and_only_a_manifest_writer_fsyncs(tmp_path, monkeypatch):
    import hashlib

    data = os.urandom((3 << 20) + 17)  # several 1 MiB blocks and a partial one
    (tmp_path / "big.bin").write_bytes(data)
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(cio.os, "fsync", lambda fd: synced.append(os.readlink(f"/proc/self/fd/{fd}")) or real_fsync(fd))
    assert cio.file_sha256(tmp_path / "big.bin") == hashlib.sha256(data).hexdigest()
    assert synced == []  # a reader hashing a file leaves it alone
    cio.write_manifest(tmp_path)
    assert str(tmp_path / "big.bin") in synced  # a manifest never names unwritten data
    synced.clear()
    check_manifest(tmp_path)
    assert not [path for path in synced if path.endswith("big.bin")]


@pytest.mark.parametrize("kill_after", ["wrote scores.npy", "wrote edges.csv", "manifest", "done"])
def test_sigkill_at_any_point_leaves_one_complete_set(tmp_path, kill_after):
    """Kill the writer after each step; the folder is the old set or the new one, whole."""
    final = tmp_path / "graph"
    _write(final, "old", files=("scores.npy", "edges.csv", "pairs.txt", "stale.txt"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(cio.__file__).parents[1]), *sys.path])}
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(final), "new", "0.3"], stdout=subprocess.PIPE, text=True, env=env
    )
    deadline = time.time() + 60
    for line in proc.stdout:
        if line.strip() == kill_after or time.time() > deadline:
            break
    if kill_after != "done":
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    contents = _set(final)
    tags = {text.split()[0] for text in contents.values()}
    assert len(tags) == 1, f"a mix of sets: {tags}"
    check_manifest(final)
    if kill_after == "done":
        assert tags == {"new"} and sorted(contents) == ["edges.csv", "pairs.txt", "scores.npy"]
    elif kill_after != "manifest":  # killed before the swap: the old set, whole
        assert tags == {"old"} and "stale.txt" in contents
    _write(final, "third")  # the next writer cleans what the killed one left
    assert [p.name for p in tmp_path.iterdir()] == ["graph"]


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
