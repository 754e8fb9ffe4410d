"""Checkpoint files, read safely.

``safe_torch_load``: ``torch.load(weights_only=True)`` whose refusal of a code-carrying pickle is
ONE clear ``UnsafeCheckpointError`` naming the file and the offending global (torch's own error is
a multi-paragraph message from deep inside the unpickler), and whose failure to read a damaged or
foreign file is ONE ``UnreadableCheckpointError`` with a short reason (never called unsafe).

Low level on purpose (torch and errors only): the backbone's weight loader, the model and the CLI
use it. Which experiment a checkpoint belongs to, and the ``--ckpt_path last`` lookup, are in
:mod:`covis_lightning.identity`. See docs/reliability.md.
"""

from __future__ import annotations

import os
import pickle
import re
from pathlib import Path
from typing import Any

import torch

from covis_lightning.errors import CheckpointError, UnreadableCheckpointError, UnsafeCheckpointError


def safe_torch_load(path: str | os.PathLike, what: str = "checkpoint", mmap: bool = False) -> Any:
    """``torch.load(path, weights_only=True)`` on CPU.

    Only tensors, containers and primitive values are unpickled, so a file from the internet can
    never run code here. A pickle naming a global outside that set is one ``UnsafeCheckpointError``;
    a file torch cannot read at all (empty, truncated, not a torch file) is one
    ``UnreadableCheckpointError`` whose ``reason`` callers put in their own message.
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except pickle.UnpicklingError as err:
        found = re.search(r"GLOBAL (\S+)", str(err))
        if not found:  # torch's weights-only refusal of bytes it cannot parse: damage, not danger
            raise UnreadableCheckpointError(path, _unreadable_reason(path)) from None
        raise UnsafeCheckpointError(
            f"{what} {path}: refused to load: it contains pickled Python objects beyond tensors and plain "
            f"values, and unpickling them could run code (unsupported global {found.group(1)}). Only load "
            f"files you trust; re-save it as a state dict of tensors (torch.save(model.state_dict())) or as "
            f".safetensors"
        ) from None
    except OSError:  # a missing or unreadable path is the OS's error, already naming it
        raise
    except Exception:  # truncated zip, random bytes, a text file, ...
        raise UnreadableCheckpointError(path, _unreadable_reason(path)) from None


def _unreadable_reason(path: str | os.PathLike) -> str:
    """Why torch could not read ``path``, from its first bytes (torch's own messages run to
    paragraphs and differ with ``mmap``)."""
    if os.path.getsize(path) == 0:
        return "empty file"
    with open(path, "rb") as handle:
        head = handle.read(2)
    if head == b"PK":
        return "damaged or truncated zip archive"
    if head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"):
        return "a pickle, not a zip-format torch.save file"
    return "not a torch file"


def load_lightning_checkpoint(path: str | os.PathLike, what: str) -> dict:
    """A Lightning checkpoint file of this suite as a dict, or ONE error naming ``what`` (the key or
    option that named the file) and ``path``: missing, refused (code in the pickle), unreadable
    (truncated, empty, not a torch file) or not a Lightning checkpoint."""
    if not Path(path).is_file():
        raise CheckpointError(f"{what} {path}: no such checkpoint file")
    try:
        ckpt = safe_torch_load(path, what=what)
    except UnreadableCheckpointError as err:
        raise CheckpointError(f"{what} {path}: not a readable checkpoint ({err.reason})") from None
    wanted = ("state_dict", "pytorch-lightning_version")
    missing = [key for key in wanted if key not in ckpt] if isinstance(ckpt, dict) else list(wanted)
    if missing:
        raise CheckpointError(
            f"{what} {path}: not a Lightning checkpoint (no {' / '.join(repr(k) for k in missing)}); "
            "a backbone weights file belongs in model.weights"
        )
    return ckpt


__all__ = ["UnreadableCheckpointError", "UnsafeCheckpointError", "load_lightning_checkpoint", "safe_torch_load"]
