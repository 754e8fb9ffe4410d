"""Run reliability: safe checkpoint loading, save-on-signal for preemption, W&B run resumption.

- ``safe_torch_load``: ``torch.load(weights_only=True)`` whose refusal of a code-carrying pickle is
  ONE clear ``UnsafeCheckpointError`` naming the file and the offending global (torch's own error is
  a multi-paragraph message from deep inside the unpickler).
- ``SaveOnSignal``: a Callback that, on SIGTERM (plain preemption, ``kill``, Kubernetes) writes
  ``<checkpoint dir>/last.ckpt`` at the next step boundary and stops the fit, so a restart with
  ``--ckpt_path last`` loses at most one step. SLURM's SIGUSR1 is left to Lightning's
  ``SLURMEnvironment(auto_requeue=True)`` (it saves ``hpc_ckpt_*.ckpt`` and requeues the job).
- ``ExactResume``: a resumed mid-epoch fit skips the batches already trained and restores the
  RNG states, so it ends with exactly the metrics of an uninterrupted run.
- ``WandbResume``: stores the W&B run id in ``<checkpoint dir>/wandb_run_id`` and, when a fit is
  resumed from a checkpoint in that folder, makes the WandbLogger continue that run (``resume="allow"``).

See docs/reliability.md.
"""

from __future__ import annotations

import logging
import os
import pickle
import re
import signal
import threading
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch import Callback, LightningModule, Trainer

from covis_lightning.io import atomic_write_text

log = logging.getLogger(__name__)


class UnsafeCheckpointError(ValueError):
    """A checkpoint / weights file holds pickled objects that could execute code; it was not loaded."""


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


# --------------------------------------------------------------------------- save on signal
class SaveOnSignal(Callback):
    """On SIGTERM, save ``last.ckpt`` at the next step boundary and stop the fit.

    Lightning's own SIGTERM handler only sets ``trainer.received_sigterm`` and, on one process,
    stops at the END of the epoch (hours on HM3D) without saving. This callback reads that flag
    after every training step, writes ``<checkpoint dir>/last.ckpt`` (Lightning's local writes are
    temp-file + rename) and raises Lightning's ``SIGTERMException``, so a restart with
    ``--ckpt_path last`` loses at most one step. Extra ``signals`` (e.g. "SIGUSR1" outside SLURM)
    get a handler of their own; under SLURM with ``auto_requeue`` SIGUSR1 stays Lightning's
    (it saves ``hpc_ckpt_*.ckpt`` and requeues the job).
    """

    def __init__(self, signals: tuple[str, ...] = (), filename: str = "last.ckpt") -> None:
        self.signals = tuple(signals)
        self.filename = filename
        self.received: str | None = None
        self._saved = False
        self._previous: dict[int, Any] = {}

    def _handler(self, signum, frame) -> None:
        self.received = signal.Signals(signum).name

    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        environment = trainer._accelerator_connector.cluster_environment
        slurm_requeue = getattr(environment, "auto_requeue", False)
        for name in self.signals:
            signum = getattr(signal, name)
            if slurm_requeue and signum == getattr(environment, "requeue_signal", None):
                continue
            self._previous[signum] = signal.signal(signum, self._handler)

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._restore_handlers()

    def on_exception(self, trainer: Trainer, pl_module: LightningModule, exception: BaseException) -> None:
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        # Lightning itself raises SIGTERMException when the signal lands during validation or
        # at an epoch boundary, before any training step ends: save there too, not only after a step.
        if isinstance(exception, SIGTERMException) and not self._saved:
            self._save(trainer, self.received or "SIGTERM")
        self._restore_handlers()

    def _restore_handlers(self) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}

    def checkpoint_path(self, trainer: Trainer) -> Path:
        callback = trainer.checkpoint_callback
        folder = getattr(callback, "dirpath", None) or os.path.join(trainer.default_root_dir, "checkpoints")
        return Path(folder) / self.filename

    def on_train_batch_end(self, trainer: Trainer, pl_module: LightningModule, outputs, batch, batch_idx: int) -> None:
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        received = self.received or ("SIGTERM" if trainer.received_sigterm else None)
        # save_checkpoint is collective under DDP: every rank must agree before anyone saves.
        flag = torch.tensor(1.0 if received else 0.0, device=pl_module.device)
        if trainer.world_size > 1:
            flag = trainer.strategy.reduce(flag, reduce_op="max")
        if float(flag) == 0.0:
            return
        self._save(trainer, received or "a signal (on another rank)")
        raise SIGTERMException()

    def _save(self, trainer: Trainer, received: str) -> None:
        path = self.checkpoint_path(trainer)
        trainer.save_checkpoint(path)
        self._saved = True
        log.warning(
            "received %s: saved %s at step %d; resume with --ckpt_path last", received, path, trainer.global_step
        )


# --------------------------------------------------------------------------- exact mid-epoch resume
class _SkipFirst:
    """A sampler that drops its first ``skip`` items once, then behaves like ``inner``.

    ``len`` stays the inner length so the loop's batch count (and progress bookkeeping) is unchanged;
    the shortened iteration simply ends the resumed epoch where the original one ended.
    """

    def __init__(self, inner, skip: int) -> None:
        self.inner, self.skip = inner, int(skip)

    def __len__(self) -> int:
        return len(self.inner)

    def __iter__(self):
        skip, self.skip = self.skip, 0
        iterator = iter(self.inner)
        for _ in range(skip):
            next(iterator, None)
        yield from iterator

    def __getattr__(self, name: str):  # set_epoch etc. reach the wrapped sampler
        if name == "inner":  # not set yet (e.g. while unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)


class ExactResume(Callback):
    """Make a fit resumed from a mid-epoch checkpoint continue exactly where the saved one stood.

    Lightning restores weights, optimizer, loop counters and the epoch (so ``SeededSampler`` gives
    the same order), but a plain DataLoader restarts the epoch at its first batch, and the global
    RNG (dropout) is not restored. This callback (1) stores the torch / numpy / python RNG states in
    the checkpoint and restores them right before the next training step runs, and (2) makes the
    train loader skip the batches the saved run had already trained on in that epoch (indices only:
    skipped images are never loaded). Both hold with any ``num_workers``.
    """

    def __init__(self) -> None:
        self._pending_rng: dict | None = None
        self._restore_at_batch = False

    def state_dict(self) -> dict:
        import random

        import numpy as np

        # Plain tensors / ints only, so the checkpoint still loads with weights_only=True.
        name, keys, pos, has_gauss, cached = np.random.get_state()
        return {
            "torch": torch.get_rng_state(),
            "python": random.getstate(),
            "numpy": {
                "name": str(name),
                "keys": torch.from_numpy(keys.astype(np.int64)),
                "pos": int(pos),
                "has_gauss": int(has_gauss),
                "cached": float(cached),
            },
        }

    def load_state_dict(self, state_dict: dict) -> None:
        self._pending_rng = dict(state_dict)

    def _restore_rng(self) -> None:
        import random

        import numpy as np

        state, self._pending_rng = self._pending_rng, None
        if not state:
            return
        torch.set_rng_state(state["torch"])
        n = state["numpy"]
        np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
        random.setstate(state["python"])

    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        # Runs after the checkpoint was restored and the loaders were built, before the first
        # train iterator exists (Lightning skips on_train_epoch_start when restarting mid-epoch).
        if self._pending_rng is None:
            return
        if not trainer.fit_loop.restarted_mid_epoch:
            # Saved at an epoch boundary: restore now, before the epoch's iterators draw their
            # seeds from the global RNG, as in the uninterrupted run.
            self._restore_rng()
            return
        # "processed": the batches whose step finished (the save happens before "completed" is bumped)
        done = int(trainer.fit_loop.epoch_loop.batch_progress.current.processed)
        loader = trainer.train_dataloader
        batch_sampler = getattr(loader, "batch_sampler", None)
        if (
            batch_sampler is None
            or not hasattr(batch_sampler, "sampler")
            or not getattr(batch_sampler, "batch_size", None)
        ):
            log.warning("mid-epoch resume: the train loader has no batch sampler; its epoch restarts at batch 0")
        elif done > 0:
            batch_sampler.sampler = _SkipFirst(batch_sampler.sampler, done * batch_sampler.batch_size)
            log.info(
                "mid-epoch resume: skipping the %d batch(es) already trained in epoch %d", done, trainer.current_epoch
            )
        self._restore_at_batch = True  # the new iterator draws a seed first; the saved run had not

    def on_train_batch_start(self, trainer: Trainer, pl_module: LightningModule, batch, batch_idx: int) -> None:
        if self._restore_at_batch:
            self._restore_at_batch = False
            self._restore_rng()


# --------------------------------------------------------------------------- W&B resume
WANDB_ID_FILE = "wandb_run_id"


def wandb_id_file(checkpoint_dir: str | os.PathLike) -> Path:
    return Path(checkpoint_dir) / WANDB_ID_FILE


def read_wandb_id(ckpt_path: str | os.PathLike | None) -> str | None:
    """The W&B run id stored beside ``ckpt_path`` (a file), or None."""
    if not ckpt_path:
        return None
    path = wandb_id_file(Path(ckpt_path).parent)
    if not path.is_file():
        return None
    text = path.read_text(encoding="utf-8").strip()
    return text or None


class WandbResume(Callback):
    """Write the W&B run id into the checkpoint folder so a resumed fit continues the same run."""

    def on_fit_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if not trainer.is_global_zero:
            return
        for logger in trainer.loggers:
            if type(logger).__name__ != "WandbLogger":
                continue
            run_id = getattr(logger, "version", None)
            callback = trainer.checkpoint_callback
            folder = getattr(callback, "dirpath", None)
            if run_id and folder:
                atomic_write_text(wandb_id_file(folder), f"{run_id}\n")


__all__ = [
    "UnsafeCheckpointError",
    "safe_torch_load",
    "SaveOnSignal",
    "ExactResume",
    "WandbResume",
    "read_wandb_id",
    "wandb_id_file",
    "WANDB_ID_FILE",
    "resolve_last_checkpoint",
    "continue_wandb_run",
    "eval_sampler",
]


# --------------------------------------------------------------------------- --ckpt_path last
def _get(node: Any, key: str, default: Any = None) -> Any:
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
    dirpath = _get(_get(config, "checkpoint"), "dirpath")
    if dirpath:
        candidates = [Path(dirpath) / "last.ckpt"]
    else:
        trainer = _get(config, "trainer")
        logger = _get(trainer, "logger")
        loggers = logger if isinstance(logger, list) else [logger]
        roots = []
        for item in loggers:
            args = _get(item, "init_args")
            if args is None:
                continue
            save_dir = _get(args, "save_dir") or _get(trainer, "default_root_dir") or "."
            name = (
                _get(args, "name")
                if "wandb" not in str(_get(item, "class_path", "")).lower()
                else _get(args, "project")
            )
            roots.append(Path(save_dir) / (name or "lightning_logs"))
        if not roots:
            roots.append(Path(_get(trainer, "default_root_dir") or ".") / "lightning_logs")
        candidates = [p for root in roots for p in root.glob("*/checkpoints/last.ckpt")]
        candidates += [Path(_get(trainer, "default_root_dir") or ".") / "checkpoints" / "last.ckpt"]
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
    except Exception as err:  # unreadable / unsafe: never resume from it
        return f"unreadable: {str(err).splitlines()[0] if str(err) else type(err).__name__}"
    for section, saved_key, fields in (
        ("data", "datamodule_hyper_parameters", RESUME_DATA_FIELDS),
        ("model", "hyper_parameters", RESUME_MODEL_FIELDS),
    ):
        saved = ckpt.get(saved_key) or {}
        current = _get(config, section)
        for field in fields:
            if (
                field in saved
                and _get(current, field, saved[field]) is not None
                and str(_get(current, field, saved[field])) != str(saved[field])
            ):
                return f"{section}.{field}={saved[field]!r} there, {_get(current, field)!r} here"
    return None


def continue_wandb_run(config: Any, ckpt_path: str | os.PathLike) -> str | None:
    """Point a WandbLogger of ``config`` at the run stored beside ``ckpt_path`` (id, resume="allow")."""
    run_id = read_wandb_id(ckpt_path)
    logger = _get(_get(config, "trainer"), "logger")
    loggers = logger if isinstance(logger, list) else [logger]
    for item in loggers:
        args = _get(item, "init_args")
        if (
            run_id
            and args is not None
            and "wandb" in str(_get(item, "class_path", "")).lower()
            and not _get(args, "id")
        ):
            args["id"] = run_id
            args["resume"] = "allow"  # forwarded to wandb.init
            log.info("resuming W&B run %s", run_id)
            return run_id
    return None


# --------------------------------------------------------------------------- exact DDP evaluation
def eval_sampler(dataset, trainer: Trainer | None):
    """The sampler of a validation / test loader: None on one process; under DDP a split that
    gives every sample to exactly ONE rank.

    Lightning's default ``DistributedSampler`` pads the last round by repeating samples so every
    rank gets the same count; a repeated pair would be counted twice in graph IoU / AUC (and land
    twice in predictions.npz). Ranks may therefore run one batch fewer; evaluation only syncs at
    epoch end (torchmetrics states, all_gather of rows), so uneven counts are safe.
    """
    if trainer is None or getattr(trainer, "world_size", 1) <= 1:
        return None
    from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler

    return UnrepeatedDistributedSampler(
        dataset, num_replicas=trainer.world_size, rank=trainer.global_rank, shuffle=False
    )
