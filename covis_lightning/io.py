"""Atomic file output: write to a temporary name in the same folder, then rename.

A crash or a kill mid-write leaves the previous file (or nothing) in place, never a
truncated file that a later run would trust.

Permissions: the finished file gets the mode a plain ``open(path, "w")`` would give it
(0666 minus the umask: 0644 under umask 022), not mkstemp's private 0600, so outputs on a
shared machine stay readable to collaborators.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

# Errors of the place written to, not of the program: reported as one line naming the file.
_STORAGE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM}


class OutputWriteError(OSError):
    """An output could not be written (disk full, quota, read-only, no permission); names the path."""


def storage_error(path: str | os.PathLike, err: OSError) -> OutputWriteError | None:
    """The one-line error for ``err`` raised while writing ``path``, or None for other errors."""
    if err.errno not in _STORAGE_ERRNOS:
        return None
    mapped = OutputWriteError(f"cannot write {os.fspath(path)}: {os.strerror(err.errno)}")
    mapped.errno = err.errno  # still an OSError with its errno, for callers that test it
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
        if isinstance(err, OSError) and not isinstance(err, OutputWriteError):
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
        np.savez(handle, **arrays)
