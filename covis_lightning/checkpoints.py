"""Checkpoint files, read safely.

``safe_torch_load``: ``torch.load(weights_only=True)`` whose refusal of a code-carrying pickle is
ONE clear ``UnsafeCheckpointError`` naming the file and the offending global (torch's own error is
a multi-paragraph message from deep inside the unpickler).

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

from covis_lightning.errors import CheckpointError, UnsafeCheckpointError


def safe_torch_load(path: str | os.PathLike, what: str = "checkpoint", mmap: bool = False) -> Any:
    """``torch.load(path, weights_only=True)`` on CPU; a refused pickle is one ``UnsafeCheckpointError``.

    Only tensors, containers and primitive values are unpickled, so a file from the internet can
    never run code here.
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except pickle.UnpicklingError as err:
        found = re.search(r"GLOBAL (\S+)", str(err))
        detail = (
            f"unsupported global {found.group(1)}" if found else (str(err).splitlines() or ["unsupported object"])[-1]
        )
        raise UnsafeCheckpointError(
            f"{what} {path}: refused to load: it contains pickled Python objects beyond tensors and plain "
            f"values, and unpickling them could run code ({detail}). Only load files you trust; re-save "
            f"it as a state dict of tensors (torch.save(model.state_dict())) or as .safetensors"
        ) from None


def load_lightning_checkpoint(path: str | os.PathLike, what: str) -> dict:
    """A Lightning checkpoint file of this suite as a dict, or ONE error naming ``what`` (the key or
    option that named the file) and ``path``: missing, refused (code in the pickle), unreadable
    (truncated, empty, not a torch file) or not a Lightning checkpoint."""
    if not Path(path).is_file():
        raise CheckpointError(f"{what} {path}: no such checkpoint file")
    try:
        ckpt = safe_torch_load(path, what=what)
    except UnsafeCheckpointError:
        raise
    except Exception as err:  # truncated / not a torch file: name it instead of a deep zip-reader error
        reason = str(err).split(". ")[0] if str(err) else type(err).__name__
        if Path(path).stat().st_size == 0:
            reason = "empty file"  # torch's own message for it is about mmap and the zip format
        raise CheckpointError(f"{what} {path}: not a readable checkpoint ({reason})") from None
    wanted = ("state_dict", "pytorch-lightning_version")
    missing = [key for key in wanted if key not in ckpt] if isinstance(ckpt, dict) else list(wanted)
    if missing:
        raise CheckpointError(
            f"{what} {path}: not a Lightning checkpoint (no {' / '.join(repr(k) for k in missing)}); "
            "a backbone weights file belongs in model.weights"
        )
    return ckpt


__all__ = ["UnsafeCheckpointError", "load_lightning_checkpoint", "safe_torch_load"]
