"""Atomic file output: write to a temporary name in the same folder, then rename.

A crash or a kill mid-write leaves the previous file (or nothing) in place, never a
truncated file that a later run would trust. A SET of files that belong together (the
outputs of one validate / test / predict) is built with `staged_dir`: a staging folder,
a manifest written last (`write_manifest`, read back by `check_manifest`), then a swap.
Checkpoints (a file, a sharded folder, a bank's set of heads) go through `atomic_save`, the
one atomic checkpoint writer (staged as ``.<name>.partial`` beside the target).

Permissions: the finished file gets the mode a plain ``open(path, "w")`` would give it
(0666 minus the umask: 0644 under umask 022), not mkstemp's private 0600, so outputs on a
shared machine stay readable to collaborators.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import hashlib
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from covis_lightning.errors import IncompleteOutputError, OutputWriteError

# Errors of the place written to, not of the program: reported as one line naming the file
# (EISDIR / ENOTDIR: a folder where the file goes, a file where a folder goes).
_STORAGE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EISDIR, errno.ENOTDIR}


def _storage_cause(err: BaseException | None) -> OSError | None:
    """The storage OSError behind ``err``: ``err`` itself, or one it was raised from or while
    handling. torch's zip writer turns a failed ``write()`` of its file (a full disk) into
    ``RuntimeError: [enforce fail at inline_container.cc] unexpected pos``, raised during the OSError."""
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, OutputWriteError):
            return None  # already mapped, naming its own file
        if isinstance(err, OSError) and err.errno is not None and err.errno in _STORAGE_ERRNOS:
            return err
        err = err.__cause__ or err.__context__
    return None


def storage_error(path: str | os.PathLike, err: BaseException) -> OutputWriteError | None:
    """The one-line error for ``err`` raised while writing ``path`` (the USER's path, never a
    temporary or staging name), or None for other errors."""
    cause = _storage_cause(err)
    if cause is None:
        return None
    number = int(cause.errno or 0)  # set: _storage_cause checked it
    mapped = OutputWriteError(f"cannot write {os.fspath(path)}: {os.strerror(number)}")
    mapped.errno = number  # still an OSError with its errno, for callers that test it
    return mapped


def _current_umask() -> int:
    """The process umask. Linux reports it in /proc (read-only, thread-safe); elsewhere it can
    only be read by setting it, so set it straight back."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def umask_file_mode() -> int:
    """The mode a plain ``open(path, "w")`` gives a new file: 0666 minus the umask."""
    return 0o666 & ~_current_umask()


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file beside ``path``; on a clean exit fsync and rename it onto ``path``."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:
        raise (storage_error(path, err) or err) from None
    try:
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
            handle.flush()
            os.fchmod(handle.fileno(), 0o666 & ~_current_umask())  # mkstemp made it 0600
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        mapped = storage_error(path, err)
        if mapped is not None:
            raise mapped from None
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_open(path, "w", encoding="utf-8") as handle:
        handle.write(text)


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def atomic_save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    with atomic_open(path, "wb") as handle:
        np.save(handle, array, allow_pickle=False)


def atomic_save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    with atomic_open(path, "wb") as handle:
        # typed as Any: numpy's stub lets a ``**`` dict fill its ``allow_pickle: bool`` parameter
        payload: dict[str, Any] = dict(arrays)
        np.savez(handle, **payload)


# ----------------------------------------------------------------------------- checkpoints
PARTIAL_SUFFIX = ".partial"


def partial_path(path: str | os.PathLike) -> Path:
    """Where `atomic_save` stages ``path``: ``.<name>.partial`` beside it (hidden, same filesystem)."""
    path = Path(path)
    return path.with_name(f".{path.name}{PARTIAL_SUFFIX}")


def atomic_save(path: str | os.PathLike, save: Callable[[Path], object], *, swap: bool = True) -> None:
    """The one atomic checkpoint writer: ``save(temporary)`` writes a checkpoint file (or a folder:
    a sharded checkpoint, a set of head checkpoints) at `partial_path` beside ``path``; then it is
    given a plain ``open()``'s mode, fsynced (every file of a folder) and renamed onto ``path``: a
    file by ``os.replace``, a folder by an atomic exchange (Linux; else two renames).

    Beside ``path``, never under $TMPDIR: across filesystems a rename is a copy, and a kill during
    it leaves a truncated file. A kill mid-save leaves the previous ``path`` and a ``.partial``
    that the next save (and `stale_partials`) removes. Any failure removes the temporary; a full
    disk, also when torch's writer wraps it in a RuntimeError, is one `OutputWriteError` naming
    ``path`` (not the hidden temporary).

    ``swap=False``: this process only writes its part of a collective save (a non-zero rank); the
    process with ``swap=True`` prepares the temporary and renames it.
    """
    path = Path(path)
    temporary = partial_path(path)
    try:
        if swap:
            path.parent.mkdir(parents=True, exist_ok=True)
            _remove(temporary)
        save(temporary)
        if swap:
            if temporary.is_dir():
                for file in (p for p in temporary.rglob("*") if p.is_file()):
                    _fsync(file)
                if not (path.is_dir() and _exchange(temporary, path)):
                    old = path.with_name(f".{path.name}.old")
                    _remove(old)
                    if path.exists():
                        os.rename(path, old)
                    os.rename(temporary, path)
                _remove(temporary)  # the previous folder, after an exchange
                _remove(path.with_name(f".{path.name}.old"))
            else:
                os.chmod(temporary, umask_file_mode())  # as a plain open() would: never a private temp mode
                _fsync(temporary)
                os.replace(temporary, path)
            _fsync(path.parent)
    except BaseException as err:
        if swap:
            _remove(temporary)
        mapped = storage_error(path, err)
        if mapped is None:
            raise
        raise mapped from None


def save_torch_file(obj: Any, path: str | os.PathLike, shown_as: str | os.PathLike | None = None) -> None:
    """``torch.save(obj)`` into ``path``, plainly: call it inside `atomic_save` or a staging folder.
    With ``shown_as`` (the file the user will look for, not the staged ``path``) a full disk is one
    `OutputWriteError` naming it; without, the error is left to the enclosing `atomic_save`, which
    names its own target. Through a Python file, so a failed write keeps its OSError (as the
    RuntimeError's context); torch's own file writer says only "file write failed"."""
    import torch  # here: the rest of this module is torch-free

    try:
        with open(path, "wb") as handle:
            torch.save(obj, handle)
    except BaseException as err:
        mapped = storage_error(shown_as, err) if shown_as is not None else None
        if mapped is None:
            raise
        raise mapped from None


def stale_partials(folder: str | os.PathLike) -> list[Path]:
    """Leftovers of killed writers directly in ``folder``: `atomic_save`'s ``.<name>.partial`` and
    `atomic_open`'s ``.<name>.<random>.tmp`` (files or folders)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(
        p
        for p in folder.iterdir()
        if p.name.startswith(".") and (p.name.endswith(PARTIAL_SUFFIX) or p.name.endswith(".tmp"))
    )


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


# ----------------------------------------------------------------------------- complete-or-nothing folders
MANIFEST_NAME = "MANIFEST.json"
MANIFEST_VERSION = 1
_STAGING_MARK, _OLD_MARK = ".staging-", ".old-"


def file_sha256(path: str | os.PathLike, *, fsync: bool = False) -> str:
    """sha256 of a file's bytes (hex), read 1 MiB at a time: the project's one file hash.

    ``fsync=True`` also flushes the file to disk, so a manifest never names unwritten data
    (files written plainly, e.g. by matplotlib, reach the disk before the swap); a reader
    hashing someone else's file (an input image, a file a manifest lists) leaves it alone.
    """
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
        if fsync:
            os.fsync(handle.fileno())
    return digest.hexdigest()


def _fsync(path: Path) -> None:
    """fsync a file or a folder by name (not every filesystem lets a folder be opened for it)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _listing(folder: Path) -> list[str]:
    return sorted(
        p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file() and p.name != MANIFEST_NAME
    )


def write_manifest(folder: str | os.PathLike, metadata: dict | None = None) -> dict:
    """Write ``folder/MANIFEST.json`` naming every file below it with size and sha256, plus
    ``metadata`` (e.g. the model that made the files). Written last: it marks the set complete."""
    folder = Path(folder)
    files = {
        name: {"bytes": (folder / name).stat().st_size, "sha256": file_sha256(folder / name, fsync=True)}
        for name in _listing(folder)
    }
    manifest = {"version": MANIFEST_VERSION, "files": files, **(metadata or {})}
    atomic_write_json(folder / MANIFEST_NAME, manifest)
    return manifest


def check_manifest(folder: str | os.PathLike, hashes: bool = True) -> dict:
    """The manifest of a complete output folder; `IncompleteOutputError` naming the folder and the
    first problem otherwise (no manifest, a listed file missing or changed, a file not listed)."""
    folder = Path(folder)
    path = folder / MANIFEST_NAME
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
        files = manifest["files"]
    except FileNotFoundError:
        raise IncompleteOutputError(
            f"{folder}: no {MANIFEST_NAME}, so not a complete output set (interrupted?)"
        ) from None
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise IncompleteOutputError(f"{path}: unreadable manifest ({err})") from None
    for name, entry in sorted(files.items()):
        file = folder / name
        if not file.is_file():
            raise IncompleteOutputError(f"{folder}: {name} is listed in {MANIFEST_NAME} but missing")
        if file.stat().st_size != entry["bytes"] or (hashes and file_sha256(file) != entry["sha256"]):
            raise IncompleteOutputError(f"{folder}: {name} differs from the one {MANIFEST_NAME} lists (changed since?)")
    extra = sorted(set(_listing(folder)) - set(files))
    if extra:
        raise IncompleteOutputError(f"{folder}: {extra[0]} is not part of the set {MANIFEST_NAME} lists (stale?)")
    return manifest


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two existing paths (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    if sys.platform != "linux":
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    done = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0
    return done  # EINVAL / ENOSYS (filesystem or kernel without it): fall back


def remove_stale_staging(final: str | os.PathLike) -> list[Path]:
    """Delete the staging / old copies an interrupted `staged_dir` left beside ``final``."""
    final = Path(final)
    removed = []
    if final.parent.is_dir():
        for p in final.parent.iterdir():
            if p.name.startswith((f".{final.name}{_STAGING_MARK}", f".{final.name}{_OLD_MARK}")) and p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
    return removed


@contextlib.contextmanager
def staged_dir(final: str | os.PathLike, metadata: dict | None = None) -> Iterator[Path]:
    """Build a folder of outputs complete-or-nothing.

    Yields an empty staging folder beside ``final`` (same filesystem); write every file of the
    set into it. On a clean exit the manifest (`write_manifest`, with ``metadata``) is written
    last and the staging folder replaces ``final`` (an atomic exchange on Linux, else two
    renames): readers see the old complete set or the new one, never a mix, and no stale file
    of the old set survives. On an exception (or a kill) ``final`` is untouched; leftovers of a
    killed writer are removed by the next `staged_dir` on the same ``final``.
    """
    final = Path(final)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(final)
        staging = Path(tempfile.mkdtemp(prefix=f".{final.name}{_STAGING_MARK}", dir=final.parent))
        os.chmod(staging, 0o777 & ~_current_umask())  # mkdtemp made it 0700
    except OSError as err:
        raise (storage_error(final, err) or err) from None
    try:
        yield staging
        write_manifest(staging, metadata)
        _fsync(staging)
        if final.is_dir() and _exchange(staging, final):
            shutil.rmtree(staging)  # now holds the previous set
        else:
            old = None
            if final.exists():
                old = final.parent / f".{final.name}{_OLD_MARK}{staging.name.rsplit('-', 1)[-1]}"
                os.rename(final, old)
            os.rename(staging, final)
            if old is not None:
                shutil.rmtree(old) if old.is_dir() else old.unlink()
        _fsync(final.parent)
    except BaseException as err:
        shutil.rmtree(staging, ignore_errors=True)
        mapped = storage_error(final, err)
        if mapped is not None:
            raise mapped from None
        raise
