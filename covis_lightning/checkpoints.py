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
from typing import Any

import torch

from covis_lightning.errors import UnsafeCheckpointError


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


__all__ = ["UnsafeCheckpointError", "safe_torch_load"]
