"""Does a head checkpoint fit this model? One rule for every stage that loads one (fit resume,
validate, test, predict), applied in ``CoVisModel.on_load_checkpoint``.

A head is only meaningful on the backbone features it was trained on. The checkpoint records the
backbone weights' fingerprint (``covis_frozen_backbone.weights_fingerprint``: the weights file's
``weights_fingerprint``, or ``random:<preset>:seed<k>`` for a seeded random backbone) and the
image size (hyper-parameter ``image_size``). A different fingerprint or image size is a
``CheckpointError`` naming both values, unless ``model.allow_backbone_mismatch`` is set (then a
WARNING). A checkpoint without a fingerprint (written before it was recorded) is checked for the
image size only. Damage is named too: no state dict, every key prefixed "module." (saved from a
DDP-wrapped model: stripped, logged), tensors of other shapes or unknown names.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from covis_lightning.backbone.weights import state_dict_mismatches
from covis_lightning.checkpoints import load_lightning_checkpoint
from covis_lightning.errors import CheckpointError
from covis_lightning.identity import init_contradiction

log = logging.getLogger(__name__)

DDP_PREFIX = "module."


def random_backbone_fingerprint(preset: str, seed: int) -> str:
    return f"random:{preset}:seed{seed}"


def check_backbone_identity(
    checkpoint: Mapping[str, Any], fingerprint: str | None, image_size: int | None, allow_mismatch: bool, source: str
) -> None:
    """Stop when the checkpoint was trained on other backbone weights or at another image size."""
    saved_fingerprint = (checkpoint.get("covis_frozen_backbone") or {}).get("weights_fingerprint")
    saved_size = (checkpoint.get("hyper_parameters") or {}).get("image_size")
    problems = []
    if saved_fingerprint and fingerprint and saved_fingerprint != fingerprint:
        problems.append(f"backbone weights {saved_fingerprint} (trained) vs {fingerprint} (this run's model.weights)")
    if saved_size and image_size and int(saved_size) != int(image_size):
        problems.append(f"image_size {saved_size} (trained) vs {image_size} (this run's data.image_size)")
    if not problems:
        return
    text = f"{source} does not fit this run: " + "; ".join(problems)
    if allow_mismatch:
        log.warning(
            "%s (allowed by model.allow_backbone_mismatch=true: metrics are not those of the trained head)", text
        )
        return
    raise CheckpointError(
        text + "; use the backbone and image size it was trained with, or set model.allow_backbone_mismatch=true"
    )


def checked_state(checkpoint: dict, own: Mapping[str, torch.Tensor], source: str) -> dict:
    """The checkpoint's state dict, with a DDP "module." prefix stripped in place (logged);
    `CheckpointError` when there is none."""
    state = checkpoint.get("state_dict")
    if not isinstance(state, dict) or not state:
        raise CheckpointError(
            f"{source}: no 'state_dict' (not a Lightning checkpoint of this suite; a backbone weights file "
            "belongs in model.weights)"
        )
    if all(key.startswith(DDP_PREFIX) for key in state) and not any(key.startswith(DDP_PREFIX) for key in own):
        log.info("%s: every key starts with %r (saved from a DDP-wrapped model); stripped it", source, DDP_PREFIX)
        for key in list(state):
            state[key[len(DDP_PREFIX) :]] = state.pop(key)
    return state


def check_state_fits(own: Mapping[str, torch.Tensor], state: Mapping[str, torch.Tensor], source: str) -> None:
    """Unknown tensor names or other shapes: one `CheckpointError` listing them (not torch's traceback)."""
    problems = state_dict_mismatches(own, state, source_name="checkpoint", target_name="model")
    if problems:
        raise CheckpointError(f"{source} does not fit the model: " + "; ".join(line.strip() for line in problems))


INIT_KEY = "model.init_head_from"


def check_init_checkpoint(
    checkpoint: Mapping[str, Any],
    path: str,
    model_cfg: Any,
    fingerprint: str | None,
    image_size: int | None,
    allow_mismatch: bool,
) -> None:
    """Can the heads of the model ``model_cfg`` describes start from ``checkpoint``'s weights
    (``model.init_head_from``)? The same head settings (``identity.INIT_FIELDS``, by the one
    comparison ``contradicts_checkpoint``) and the backbone it was trained on (``fingerprint`` None:
    the image size only, before the weights are loaded). One ``CheckpointError`` naming key and file."""
    saved = checkpoint.get("hyper_parameters") or {}
    if not isinstance(saved, Mapping):
        raise CheckpointError(f"{INIT_KEY} {path}: 'hyper_parameters' is a {type(saved).__name__}, not a mapping")
    differs = init_contradiction(saved, model_cfg, saved.get("backbone"))
    if differs is not None:
        raise CheckpointError(
            f"{INIT_KEY} {path} holds another head than this config: {differs}; set the same head settings, "
            "or start from another file"
        )
    check_backbone_identity(checkpoint, fingerprint, image_size, allow_mismatch, f"{INIT_KEY} {path}")


def check_init_head_from(subcommand: str, cfg: Any, resuming: bool) -> None:
    """``model.init_head_from``: the file read and checked now, before the weights load and before
    any run folder exists (missing, unreadable, another head: one line naming key and file); the
    model loads it when the fit starts and checks the backbone fingerprint then."""
    path = cfg.model.get("init_head_from")
    if not path:
        return
    if subcommand != "fit":
        if not cfg.get("ckpt_path"):
            log.warning(
                "%s is read by fit only: %s evaluates the config's fresh heads (--ckpt_path %s evaluates that file)",
                INIT_KEY,
                subcommand,
                path,
            )
        return
    if resuming:
        return  # the resumed checkpoint's weights win (the model logs that the file is not read)
    path = str(Path(path).expanduser())
    allow = bool(cfg.model.get("allow_backbone_mismatch"))
    check_init_checkpoint(
        load_lightning_checkpoint(path, INIT_KEY), path, cfg.model, None, cfg.data.get("image_size"), allow
    )


__all__ = [
    "INIT_KEY",
    "check_backbone_identity",
    "check_init_checkpoint",
    "check_init_head_from",
    "check_state_fits",
    "checked_state",
    "random_backbone_fingerprint",
]
