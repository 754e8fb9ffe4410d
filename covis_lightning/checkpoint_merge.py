"""``--ckpt_path``: the checkpoint's hparams merged into the CLI config before anything is built.

Head checkpoints hold no frozen backbone, so the model is rebuilt from the config; the config
must therefore describe the checkpoint's architecture. ``merge_checkpoint``:

- resolves ``last`` (an earlier run of this experiment, ``identity.resolve_last_checkpoint``);
- refuses, in one line naming the file, a missing, unreadable or non-Lightning file, and one
  trained on other images than the config's (before the weights download);
- takes every field a checkpoint binds (``identity.CHECKPOINT_FIELDS``: the architecture fields and
  ``regression_weight``) from the checkpoint; an explicit config value that disagrees is an error
  naming the field (``identity.contradicts_checkpoint``, the comparison the model's load check
  uses too: "all" == "1-24" on a 24-layer backbone);
- keeps an explicit config value of a run-time field (lr, predict_*, weights path, ...), else
  takes the checkpoint's; ``mode`` and ``image_size`` always follow the data (linked).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from covis_lightning.checkpoints import load_lightning_checkpoint
from covis_lightning.errors import CheckpointError, ConfigError, UnsafeCheckpointError
from covis_lightning.identity import CHECKPOINT_FIELDS, contradicts_checkpoint, resolve_last_checkpoint, same_value
from covis_lightning.model.checkpoint_fit import check_backbone_identity
from covis_lightning.training import continue_wandb_run, remove_leftovers
from covis_lightning.training.run_continuation import continue_logger_version
from covis_lightning.training.run_lock import lock_holder

log = logging.getLogger(__name__)

LINKED_FROM_DATA = ("mode", "image_size")  # model fields the data decides, even with --ckpt_path


def merge_checkpoint(cfg: Any, subcommand: str, model_defaults: Mapping[str, Any]) -> str | None:
    """Merge the ``--ckpt_path`` checkpoint of ``cfg`` (one subcommand's config) into ``cfg.model``.

    Returns the checkpoint file (None: no file, or a value Lightning resolves itself such as
    "best" or a URL) and sets ``cfg.ckpt_path`` to None, so LightningCLI's own merge (which lets
    the checkpoint win on EVERY field, run-time ones included) finds nothing; the caller puts
    the file back before the Trainer runs. ``model_defaults``: the parser's model defaults, to
    tell an explicit config value from an untouched one.
    """
    ckpt_path = _checkpoint_file(cfg)
    if ckpt_path is None:
        return None
    ckpt = _load_lightning_checkpoint(ckpt_path)
    if subcommand == "fit":
        _check_resumable(ckpt, ckpt_path)
        continue_wandb_run(cfg, ckpt_path)
        continue_logger_version(cfg, ckpt_path)  # the same run folder: best score, metrics.csv go on
    saved = _saved_hparams(ckpt, ckpt_path)
    # The image-size half of the checkpoint-fit rule (model.checkpoint_fit), applied now: before the
    # model is built, so a mismatch costs no backbone weights download (the fingerprint needs them).
    if not cfg.model.get("allow_backbone_mismatch"):  # allowed: the load-time check logs the warning
        check_backbone_identity(ckpt, None, cfg.data.get("image_size"), False, f"--ckpt_path {ckpt_path}")
    _merge_hparams(cfg.model, saved, model_defaults, ckpt_path)
    if saved.get("mode") and saved["mode"] != cfg.model.mode:
        log.info("checkpoint trained in %s mode, evaluated in %s mode", saved["mode"], cfg.model.mode)
    cfg["ckpt_path"] = None
    return ckpt_path


def _checkpoint_file(cfg: Any) -> str | None:
    """The local checkpoint file ``cfg.ckpt_path`` names (``last`` resolved), or None."""
    ckpt_path = cfg.get("ckpt_path")
    if ckpt_path == "last":  # find the previous run's last.ckpt (Lightning looks in the new, empty run dir)
        found = resolve_last_checkpoint(cfg)
        ckpt_path = cfg["ckpt_path"] = str(found) if found else None
        if found is not None and lock_holder(found.parent.parent) is None:
            remove_leftovers(found.parent)  # the killed run's .partial files, unless that run still writes there
    if ckpt_path and not Path(ckpt_path).is_file() and _is_local_path(ckpt_path):
        raise ConfigError(f"--ckpt_path {ckpt_path}: no such checkpoint file")
    if not ckpt_path or not Path(ckpt_path).is_file():
        return None  # none, or a value Lightning resolves itself ("best", "hpc", a registry / URL)
    return str(ckpt_path)


def _check_resumable(ckpt: dict, ckpt_path: str) -> None:
    """fit resumes a run: its optimizer and loop states must be in the file. An exported head
    checkpoint (``checkpoints/heads/<name>/*.ckpt`` of a bank, a weights-only save) holds weights
    only; Lightning would fail on it with a KeyError after creating a run folder."""
    if "optimizer_states" in ckpt and "loops" in ckpt:
        return
    kind = "an exported bank head checkpoint" if "covis_bank_head" in ckpt else "a weights-only checkpoint"
    raise ConfigError(
        f"--ckpt_path {ckpt_path} is {kind}: it holds the head's weights only, no optimizer or training-loop "
        f"state, so fit cannot resume from it. To train from its weights (a fresh optimizer and epoch count), "
        f"pass --model.init_head_from {ckpt_path} instead of --ckpt_path; evaluate it with validate / test / "
        "predict --ckpt_path (and its row config); to continue the training it came from, resume that run's "
        "own checkpoints/last.ckpt (--ckpt_path last)"
    )


def _is_local_path(ckpt_path: str) -> bool:
    """False for Lightning's special values ("best", "last", "hpc", "registry...") and URLs."""
    return ckpt_path not in ("best", "last", "hpc") and not ckpt_path.startswith("registry") and "://" not in ckpt_path


def _load_lightning_checkpoint(ckpt_path: str) -> dict:
    """The checkpoint dict, or one ``ConfigError`` saying why the file is not a Lightning checkpoint."""
    try:
        return load_lightning_checkpoint(ckpt_path, "--ckpt_path")
    except (CheckpointError, UnsafeCheckpointError) as err:
        raise ConfigError(str(err)) from None


def _saved_hparams(ckpt: dict, ckpt_path: str) -> dict[str, Any]:
    """The model settings the checkpoint was trained with (LightningCLI's private keys dropped)."""
    saved = ckpt.get("hyper_parameters") or {}
    if not isinstance(saved, Mapping):  # dict() of a list raised a TypeError traceback
        raise ConfigError(
            f"--ckpt_path {ckpt_path}: 'hyper_parameters' is a {type(saved).__name__}, not a mapping of model "
            "settings: a damaged checkpoint, or not one of this suite"
        )
    saved = dict(saved)
    for private in ("_instantiator", "_class_path"):
        saved.pop(private, None)
    return saved


def _merge_hparams(model_cfg: Any, saved: Mapping[str, Any], defaults: Mapping[str, Any], ckpt_path: str) -> None:
    """Each saved field into ``model_cfg`` by the rules of the module doc."""
    backbone = saved.get("backbone", model_cfg.backbone)
    for field, value in saved.items():
        if field in LINKED_FROM_DATA or field not in model_cfg:
            continue
        current, default = model_cfg[field], defaults[field]
        explicit = not same_value(field, current, default, backbone)
        if field in CHECKPOINT_FIELDS:  # the checkpoint decides: an explicit config value must agree
            contradicts = contradicts_checkpoint(field, value, current, backbone)
            if explicit and contradicts:
                raise ConfigError(
                    f"--ckpt_path {ckpt_path} was trained with model.{field}={value!r}, but the config "
                    f"sets model.{field}={current!r}; drop it from the config or use a matching checkpoint"
                )
            if contradicts:
                log.warning(
                    "--ckpt_path %s: model.%s=%r from the checkpoint (the config's default was %r)",
                    ckpt_path,
                    field,
                    value,
                    current,
                )
            model_cfg[field] = value
        elif not explicit:
            model_cfg[field] = value


__all__ = ["merge_checkpoint", "LINKED_FROM_DATA"]
