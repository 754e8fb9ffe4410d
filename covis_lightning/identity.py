"""Which experiment a config or a checkpoint is: the ONE rule, and finding an earlier run's last.ckpt.

Two runs are the same experiment when every field that shapes the trained tensors
(``ARCHITECTURE_FIELDS``) and, for resuming, every field that picks the data (``DATA_FIELDS``)
mean the same thing. Values are compared after normalising them the way a config author means
them: a layer spec as its layer list on the backbone's depth ("all" == "1-24" == "1-24" on a
24-layer backbone), a digit string as its number (finetune_blocks "2" == 2), lists and dicts
element by element (a head bank's specs included). The same rule serves the three places that
ask: a checkpoint loaded into the model (``CoVisModel.on_load_checkpoint``) and a checkpoint's
hparams merged into the CLI config (``--ckpt_path``), both through ``contradicts_checkpoint`` on
``CHECKPOINT_FIELDS``, and ``--ckpt_path last`` choosing among the runs of a shared logger folder.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from covis_lightning.backbone import PRESETS, parse_layers
from covis_lightning.checkpoints import safe_torch_load
from covis_lightning.config_files import config_get
from covis_lightning.errors import ConfigError, UnreadableCheckpointError, UnsafeCheckpointError

log = logging.getLogger(__name__)

# Hyper-parameters that define the trained tensors: a checkpoint must agree on them.
ARCHITECTURE_FIELDS = (
    "backbone",
    "layers",
    "head",
    "pair_features",
    "proj_dim",
    "num_queries",
    "summary_heads",
    "drop_special_tokens",
    "zero_shot_pooling",
    "finetune_blocks",
    "bank",
)
# Data fields that make a run another experiment (resume looks for a run of the same data).
# regression_target: the strength branch's target (paper: 0 for label-0 pairs; authors_code: rel_mat
# for every pair) shapes what a regression head learns, so runs with different targets never resume each other.
DATA_FIELDS = ("mode", "train_roots", "val_roots", "test_roots", "split_file", "protocol", "regression_target")
# What a checkpoint binds the config it is loaded under to: the architecture, and the strength branch's
# loss weight (whether it is > 0 shapes the tensors; its value is what they were trained for, so a
# resumed fit or an evaluation's val/loss under another weight would be another experiment).
CHECKPOINT_FIELDS = (*ARCHITECTURE_FIELDS, "regression_weight")
# What a model whose heads start from a file's weights (``model.init_head_from``) must share with it:
# every field that shapes the HEADS' tensors. finetune_blocks shapes backbone tensors, which are not
# taken from the file (a frozen run's head may start a fine-tune), and regression_weight's value is a
# training setting (whether it is > 0 shows as strength tensors the file has or lacks: check_state_fits).
# The file itself is no field of any rule: a run resumed with --ckpt_path takes its weights from the
# checkpoint, whatever model.init_head_from says, so it never makes a run another experiment.
INIT_FIELDS = tuple(field for field in ARCHITECTURE_FIELDS if field != "finetune_blocks")


def normalised(field: str, value: Any, backbone: str | None = None) -> Any:
    """``value`` of hyper-parameter ``field`` in a canonical form (see module doc)."""
    if field == "layers" and value is not None:
        depth = PRESETS.get(str(backbone), {}).get("depth")
        if depth is not None:
            try:
                return tuple(parse_layers(value, depth))
            except ValueError:
                pass  # not a valid spec for this backbone: compare as written
    if isinstance(value, str) and value.isdigit():
        return int(value)
    if isinstance(value, (list, tuple)):
        return [normalised(field, v, backbone) for v in value]
    if isinstance(value, Mapping):  # e.g. one head spec of a bank: its own layers, pair_features...
        return {str(k): normalised(str(k), v, backbone) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    return value


def same_value(field: str, a: Any, b: Any, backbone: str | None = None) -> bool:
    """Whether two values of ``field`` mean the same experiment."""
    return normalised(field, a, backbone) == normalised(field, b, backbone)


def contradicts_checkpoint(field: str, saved: Any, current: Any, backbone: str | None = None) -> bool:
    """Whether the config's ``current`` value of ``field`` contradicts the checkpoint's ``saved`` one:
    the ONE comparison behind the model's load check (``CoVisModel.on_load_checkpoint``) and the CLI's
    ``--ckpt_path`` merge. Only ``CHECKPOINT_FIELDS`` bind; run-time settings (lr, predict_*) never do."""
    return field in CHECKPOINT_FIELDS and not same_value(field, saved, current, backbone)


def init_contradiction(saved: Mapping[str, Any], current: Any, backbone: str | None = None) -> str | None:
    """The first of ``INIT_FIELDS`` on which the config ``current`` (a dict or namespace) contradicts a
    weights file's hparams ``saved``, as "model.field=saved there, current here"; None when none does."""
    for field in INIT_FIELDS:
        value = config_get(current, field)
        if field in saved and contradicts_checkpoint(field, saved[field], value, backbone):
            return f"model.{field}={saved[field]!r} there, {value!r} here"
    return None


def mismatch(saved: Mapping[str, Any], current: Any, fields: tuple[str, ...], backbone: str | None) -> str | None:
    """The first of ``fields`` on which ``current`` (a dict or namespace) differs from ``saved``, as
    "field=saved there, current here"; None when they agree. A field absent on either side is skipped."""
    for field in fields:
        if field not in saved:
            continue
        value = config_get(current, field, saved[field])
        if not same_value(field, saved[field], value, backbone):
            return f"{field}={saved[field]!r} there, {value!r} here"
    return None


# --------------------------------------------------------------------------- --ckpt_path last
def resolve_last_checkpoint(config: Any) -> Path | None:
    """The newest ``last.ckpt`` a previous run of this experiment wrote, or None.

    Lightning resolves ``--ckpt_path last`` inside the NEW run's checkpoint folder, which for an
    auto-versioned logger (CSV ``version_N``, a fresh W&B id) is always empty, so a requeued job
    would silently start from scratch. This looks where earlier runs of the same config put theirs:
    ``checkpoint.dirpath`` when set, else ``<save_dir>/<name or project>/*/checkpoints/``.
    """
    dirpath = config_get(config_get(config, "checkpoint"), "dirpath")
    if dirpath:
        candidates = [Path(dirpath) / "last.ckpt"]
    else:
        trainer = config_get(config, "trainer")
        logger = config_get(trainer, "logger")
        loggers = logger if isinstance(logger, list) else [logger]
        roots = []
        for item in loggers:
            args = config_get(item, "init_args")
            if args is None:
                continue
            save_dir = config_get(args, "save_dir") or config_get(trainer, "default_root_dir") or "."
            name = (
                config_get(args, "name")
                if "wandb" not in str(config_get(item, "class_path", "")).lower()
                else config_get(args, "project")
            )
            roots.append(Path(save_dir) / (name or "lightning_logs"))
        if not roots:
            roots.append(Path(config_get(trainer, "default_root_dir") or ".") / "lightning_logs")
        candidates = [p for root in roots for p in root.glob("*/checkpoints/last.ckpt")]
        candidates += [Path(config_get(trainer, "default_root_dir") or ".") / "checkpoints" / "last.ckpt"]
    for path in candidates:
        if path.is_dir():  # a sharded (FSDP) save, or a folder made by hand: never skipped in silence
            raise ConfigError(
                f"--ckpt_path last: {path} is a folder, not a checkpoint file (a sharded checkpoint? --ckpt_path "
                "reads single files: save with the strategy's state_dict_type: full). Move it away to resume from "
                "an older checkpoint, or drop --ckpt_path to start from scratch"
            )
    found = sorted((p for p in candidates if p.is_file()), key=lambda p: p.stat().st_mtime, reverse=True)
    # Several experiments may share one logger folder (the default is runs/covis): resume only a
    # run of THIS experiment (same data and architecture), never the newest run of another one.
    skipped = []
    for path in found:
        reason = _other_experiment(path, config)
        if reason is None:
            log.info("--ckpt_path last -> %s", path)
            return path
        log.info("--ckpt_path last: skipping %s (%s)", path, reason)
        skipped.append(f"{path} ({reason})")
    # Name what was passed over: a requeue with an edited config would otherwise start from scratch
    # while its own last.ckpt sits right there, with only "none found" to say why.
    others = f"; skipped {len(skipped)} of another experiment: {skipped[0]}" if skipped else ""
    log.warning(
        "--ckpt_path last: no last.ckpt from an earlier run of this config found%s; starting from scratch", others
    )
    return None


def _other_experiment(ckpt_path: Path, config: Any) -> str | None:
    """Why the checkpoint belongs to another experiment than ``config`` (None = same one)."""
    try:
        ckpt = safe_torch_load(ckpt_path, what="checkpoint", mmap=True)
    except (UnreadableCheckpointError, UnsafeCheckpointError, OSError) as err:
        # Unreadable (a save killed mid-write by an older version, a full disk, a copy cut short):
        # it may well be THIS run's newest state, so neither resume an older one nor start from
        # scratch without a word; the user decides.
        if isinstance(err, UnreadableCheckpointError):
            reason = err.reason
        else:  # the safe loader's refusal of code, or the OS's error: its first sentence
            reason = (str(err).splitlines() or [type(err).__name__])[0].split(". ")[0]
        raise ConfigError(
            f"--ckpt_path last: {ckpt_path} is not a readable checkpoint ({reason}; "
            f"{ckpt_path.stat().st_size} bytes). Move it away to resume from an older checkpoint, "
            "or drop --ckpt_path to start from scratch"
        ) from None
    saved_model = ckpt.get("hyper_parameters") or {}
    backbone = saved_model.get("backbone")
    for section, saved, fields in (
        ("data", ckpt.get("datamodule_hyper_parameters") or {}, DATA_FIELDS),
        ("model", saved_model, ARCHITECTURE_FIELDS),
    ):
        differs = mismatch(saved, config_get(config, section), fields, backbone)
        if differs is not None:
            return f"{section}.{differs}"
    return None


__all__ = [
    "ARCHITECTURE_FIELDS",
    "CHECKPOINT_FIELDS",
    "DATA_FIELDS",
    "INIT_FIELDS",
    "contradicts_checkpoint",
    "init_contradiction",
    "mismatch",
    "normalised",
    "resolve_last_checkpoint",
    "same_value",
]
