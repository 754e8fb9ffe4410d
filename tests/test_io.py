"""covis_lightning/io.py: one atomic writer (a single file, a torch file or a folder swapped in whole;
a full disk is one error naming the user's path) and complete-or-nothing output folders
(staged_dir / write_manifest / check_manifest): a writer SIGKILLed at any point leaves the previous
complete set or the new one, never a mix, and no stale file of an earlier set survives beside a new one."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from run_helpers import DiskFillsUp, Interrupted, no_temp_files

import covis_lightning.io as cio
from covis_lightning.errors import OutputWriteError
from covis_lightning.io import IncompleteOutputError, atomic_save, check_manifest, save_torch_file, staged_dir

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


def test_torch_save_on_a_full_disk_is_one_error_naming_the_users_file(tmp_path, monkeypatch):
    """torch's zip writer turns the ENOSPC of its file into a RuntimeError (inline_container.cc);
    the one writer still reports the user's path, never the hidden .partial, and keeps the old file."""
    import covis_lightning.io as cio

    target = tmp_path / "head.ckpt"
    target.write_bytes(b"previous good state")
    monkeypatch.setattr(cio, "open", DiskFillsUp(".partial"), raising=False)
    with pytest.raises(OutputWriteError) as err:
        atomic_save(target, lambda temporary: save_torch_file({"w": torch.zeros(10_000)}, temporary))
    assert str(err.value) == f"cannot write {target}: No space left on device"
    assert target.read_bytes() == b"previous good state"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["head.ckpt"]


def test_a_folder_is_swapped_in_whole_or_not_at_all(tmp_path):
    """A set of files saved as one (a bank's heads/): a failure part-way leaves the old set as it was."""
    target = tmp_path / "heads"

    def write(files: dict[str, bytes], fail_at: str | None = None):
        def save(temporary: Path) -> None:
            for name, data in files.items():
                if name == fail_at:
                    raise OSError(errno.ENOSPC, "No space left on device")
                (temporary / name).parent.mkdir(parents=True, exist_ok=True)
                (temporary / name).write_bytes(data)

        return save

    atomic_save(target, write({"a/last.ckpt": b"a0", "b/last.ckpt": b"b0"}))
    with pytest.raises(OutputWriteError, match=r"cannot write .*heads: No space left on device"):
        atomic_save(target, write({"a/last.ckpt": b"a1", "b/last.ckpt": b"b1"}, fail_at="b/last.ckpt"))
    assert {p.relative_to(target).as_posix(): p.read_bytes() for p in target.rglob("*.ckpt")} == {
        "a/last.ckpt": b"a0",
        "b/last.ckpt": b"b0",
    }
    atomic_save(target, write({"a/last.ckpt": b"a2"}))
    assert sorted(p.relative_to(target).as_posix() for p in target.rglob("*.ckpt")) == ["a/last.ckpt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["heads"]


def test_interrupted_text_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "report.md"
    cio.atomic_write_text(path, "old report\n")

    real_fdopen = cio.os.fdopen

    class HalfThenCrash:  # a file handle that writes half the text, then dies
        def __init__(self, *args, **kwargs):
            self.handle = real_fdopen(*args, **kwargs)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.handle.close()

        def write(self, text):
            self.handle.write(text[: len(text) // 2])
            self.handle.flush()
            raise Interrupted

    monkeypatch.setattr(cio.os, "fdopen", HalfThenCrash)
    with pytest.raises(Interrupted):
        cio.atomic_write_text(path, "new report " * 1000)
    monkeypatch.undo()
    assert path.read_text() == "old report\n"
    no_temp_files(tmp_path)
