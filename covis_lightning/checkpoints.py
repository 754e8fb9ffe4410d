"""Checkpoint files: safe loading, the ``--ckpt_path last`` lookup, and which experiment a checkpoint belongs to.

- ``safe_torch_load``: ``torch.load(weights_only=True)`` whose refusal of a code-carrying pickle is
  ONE clear ``UnsafeCheckpointError`` naming the file and the offending global (torch's own error is
  a multi-paragraph message from deep inside the unpickler).
- ``resolve_last_checkpoint``: the newest ``last.ckpt`` an earlier run of the same experiment wrote.

Low level on purpose (torch, io and errors only): the backbone's weight loader and the CLI both use it.
See docs/reliability.md.
"""

from __future__ import annotations

import logging
import os
import pickle
import re
from pathlib import Path
from typing import Any

import torch

from covis_lightning.errors import ConfigError, UnsafeCheckpointError

log = logging.getLogger(__name__)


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


# --------------------------------------------------------------------------- --ckpt_path last
def config_value(node: Any, key: str, default: Any = None) -> Any:
    """``node[key]`` of a config node that may be a dict, a jsonargparse Namespace or None."""
    if node is None:
        return default
    if isinstance(node, dict):
        return node.get(key, default)
    return getattr(node, key, default)


def resolve_last_checkpoint(config: Any) -> Path | None:
    """The newest ``last.ckpt`` a previous run of this config wrote, or None.

    Lightning resolves ``--ckpt_path last`` inside the NEW run's checkpoint folder, which for an
    auto-versioned logger (CSV ``version_N``, a fresh W&B id) is always empty, so a requeued job
    would silently start from scratch. This looks where earlier runs of the same config put theirs:
    ``checkpoint.dirpath`` when set, else ``<save_dir>/<name or project>/*/checkpoints/``.
    """
    dirpath = config_value(config_value(config, "checkpoint"), "dirpath")
    if dirpath:
        candidates = [Path(dirpath) / "last.ckpt"]
    else:
        trainer = config_value(config, "trainer")
        logger = config_value(trainer, "logger")
        loggers = logger if isinstance(logger, list) else [logger]
        roots = []
        for item in loggers:
            args = config_value(item, "init_args")
            if args is None:
                continue
            save_dir = config_value(args, "save_dir") or config_value(trainer, "default_root_dir") or "."
            name = (
                config_value(args, "name")
                if "wandb" not in str(config_value(item, "class_path", "")).lower()
                else config_value(args, "project")
            )
            roots.append(Path(save_dir) / (name or "lightning_logs"))
        if not roots:
            roots.append(Path(config_value(trainer, "default_root_dir") or ".") / "lightning_logs")
        candidates = [p for root in roots for p in root.glob("*/checkpoints/last.ckpt")]
        candidates += [Path(config_value(trainer, "default_root_dir") or ".") / "checkpoints" / "last.ckpt"]
    found = sorted((p for p in candidates if p.is_file()), key=lambda p: p.stat().st_mtime, reverse=True)
    # Several experiments may share one logger folder (the default is runs/covis): resume only a
    # run of THIS experiment (same data and architecture), never the newest run of another one.
    for path in found:
        mismatch = _other_experiment(path, config)
        if mismatch is None:
            log.info("--ckpt_path last -> %s", path)
            return path
        log.info("--ckpt_path last: skipping %s (%s)", path, mismatch)
    log.warning("--ckpt_path last: no last.ckpt from an earlier run of this config found; starting from scratch")
    return None


RESUME_DATA_FIELDS = ("mode", "train_roots", "val_roots", "test_roots", "split_file", "protocol")
RESUME_MODEL_FIELDS = ("backbone", "layers", "head", "pair_features", "proj_dim", "finetune_blocks")


def _other_experiment(ckpt_path: Path, config: Any) -> str | None:
    """Why the checkpoint belongs to another experiment than ``config`` (None = same one)."""
    try:
        ckpt = safe_torch_load(ckpt_path, what="checkpoint", mmap=True)
    except Exception as err:
        # Unreadable (a save killed mid-write by an older version, a full disk, a copy cut short):
        # it may well be THIS run's newest state, so neither resume an older one nor start from
        # scratch without a word; the user decides.
        reason = (str(err).splitlines() or [type(err).__name__])[0].split(". ")[0]
        raise ConfigError(
            f"--ckpt_path last: {ckpt_path} is not a readable checkpoint ({reason}; "
            f"{ckpt_path.stat().st_size} bytes). Move it away to resume from an older checkpoint, "
            "or drop --ckpt_path to start from scratch"
        ) from None
    for section, saved_key, fields in (
        ("data", "datamodule_hyper_parameters", RESUME_DATA_FIELDS),
        ("model", "hyper_parameters", RESUME_MODEL_FIELDS),
    ):
        saved = ckpt.get(saved_key) or {}
        current = config_value(config, section)
        for field in fields:
            if (
                field in saved
                and config_value(current, field, saved[field]) is not None
                and str(config_value(current, field, saved[field])) != str(saved[field])
            ):
                return f"{section}.{field}={saved[field]!r} there, {config_value(current, field)!r} here"
    return None


__all__ = ["UnsafeCheckpointError", "safe_torch_load", "resolve_last_checkpoint", "config_value"]
