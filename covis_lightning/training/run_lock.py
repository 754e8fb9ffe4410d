"""One fit per run folder, and no leftovers of killed saves.

- ``RunFolderLock``: a fit takes ``RUN_DIR/fit.lock`` (its pid, host and start time) before it
  writes anything there and removes it at the end. A second fit into the same folder at the same
  time (a fixed logger ``version``, a reused W&B id, or two CSV runs racing for one
  ``version_N``) is refused with one line naming the other process; a lock whose process is gone
  (same host, dead pid: a killed run) is taken over with a warning. Without it the second run died
  in the CSV logger and both runs' configs ended up beside the first run's checkpoints.
- ``remove_leftovers``: the ``.<name>.partial`` / ``.<name>.*.tmp`` files a killed save left in a
  checkpoint folder (and its ``heads/<name>/`` folders) are deleted, with a warning naming each,
  when a fit starts in that folder or resumes from it.

See docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

from lightning.pytorch import Callback, LightningModule, Trainer

from covis_lightning.errors import ConfigError
from covis_lightning.io import stale_partials
from covis_lightning.run_folder import run_dir

log = logging.getLogger(__name__)

LOCK_NAME = "fit.lock"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's process
    return True


def lock_holder(folder: str | os.PathLike) -> dict[str, Any] | None:
    """Who holds ``folder``'s lock: ``{"pid", "host", "started"}`` of a fit that may still run, or
    None (no lock, an unreadable one, or one of a dead process on this host)."""
    try:
        holder = json.loads((Path(folder) / LOCK_NAME).read_text(encoding="utf-8"))
        pid, host = int(holder["pid"]), str(holder["host"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if host == socket.gethostname() and (pid == os.getpid() or not _alive(pid)):
        return None  # a killed run (or this process's own earlier fit that never released it)
    return holder


def take_lock(folder: str | os.PathLike) -> Path:
    """Create ``folder/fit.lock`` for this process; ``ConfigError`` naming the holder if another
    live fit has it; a stale lock is replaced with a warning."""
    path = Path(folder) / LOCK_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        except FileExistsError:
            holder = lock_holder(folder)
            if holder is not None:
                raise ConfigError(
                    f"run folder {folder} is in use by another fit: pid {holder['pid']} on host {holder['host']} "
                    f"(started {holder.get('started', '?')}; lock file {path}). Wait for it, or give this run its "
                    "own folder (another logger version, W&B id or checkpoint.dirpath); if that process is gone, "
                    "delete the lock file"
                ) from None
            log.warning("taking over the stale lock %s (%s): that fit is no longer running", path, _describe(path))
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            json.dump(record, handle)
        return path
    raise ConfigError(f"run folder {folder}: cannot take the lock {path} (another fit started at the same moment?)")


def _describe(path: Path) -> str:
    try:
        holder = json.loads(path.read_text(encoding="utf-8"))
        return f"pid {holder.get('pid')} on host {holder.get('host')}"
    except (OSError, ValueError, AttributeError):
        return "unreadable"


def release_lock(path: Path) -> None:
    """Remove the lock if it is still this process's."""
    try:
        if int(json.loads(path.read_text(encoding="utf-8"))["pid"]) == os.getpid():
            path.unlink()
    except (OSError, ValueError, KeyError, TypeError):
        pass


def remove_leftovers(checkpoint_folder: str | os.PathLike) -> list[Path]:
    """Delete what killed saves left in ``checkpoint_folder`` and its ``heads/<name>/`` folders
    (``io.stale_partials``), with one warning naming them; returns them."""
    folder = Path(checkpoint_folder)
    heads = folder / "heads"
    places = [folder, *(sorted(p for p in heads.iterdir() if p.is_dir()) if heads.is_dir() else [])]
    found = [p for place in places for p in stale_partials(place)]
    if not found:
        return []
    sizes = 0
    for path in found:
        sizes += _size(path)
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
    log.warning(
        "removed %d leftover(s) of an interrupted save (%.1f MB): %s",
        len(found),
        sizes / 1e6,
        ", ".join(map(str, found)),
    )
    return found


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


class RunFolderLock(Callback):
    """Hold ``RUN_DIR/fit.lock`` for the length of a fit; clean the checkpoint folder's leftovers (module doc)."""

    def __init__(self) -> None:
        self._lock: Path | None = None

    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        if stage != "fit" or getattr(trainer, "fast_dev_run", False):
            return
        folder = run_dir(trainer)  # collective
        if not trainer.is_global_zero:
            return
        self._lock = take_lock(folder)
        # ModelCheckpoint resolves its default folder in its own (later) setup: the same rule, run_dir/checkpoints
        remove_leftovers(getattr(trainer.checkpoint_callback, "dirpath", None) or folder / "checkpoints")

    def _release(self) -> None:
        if self._lock is not None:
            release_lock(self._lock)
            self._lock = None

    def teardown(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        self._release()

    def on_exception(self, trainer: Trainer, pl_module: LightningModule, exception: BaseException) -> None:
        self._release()


__all__ = ["LOCK_NAME", "RunFolderLock", "lock_holder", "release_lock", "remove_leftovers", "take_lock"]
