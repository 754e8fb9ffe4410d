"""Helpers for tests that run a fit (tests/reliability/, tests/training/, tests/test_io.py): tiny configs
on the synthetic fixture, CLI runs in-process and in subprocesses, test-only callbacks that kill or
signal a run at an exact point, stand-ins for a crash or a full disk, and readers for what a run
leaves on disk.

Every run here uses the tiny backbone at 28 px and a hand-made split with few pairs so a fit is a
few seconds; the validation graph has an ODD pair count (15) so DDP padding would show up.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from lightning.pytorch import Callback

REPO = Path(__file__).resolve().parents[1]
# A child process imports the test-only callbacks below from this folder (``pythonpath=(HELPERS,)``).
HELPERS = Path(__file__).resolve().parent

# 6 + 6 + 6 + 10 = 28 training pairs; 15 validation pairs (odd on purpose).
TRAIN_GRAPHS = [("Synth003-2", "0"), ("Synth004-2", "0"), ("Synth005-2", "0"), ("Synth004-1", "0")]
VAL_GRAPHS = [("Synth003-1", "0")]
VAL_PAIRS = 15


def write_split(path: Path, train=TRAIN_GRAPHS, val=VAL_GRAPHS) -> Path:
    def entries(graphs):
        return [{"scene_version": s, "split_id": f} for s, f in graphs]

    path.write_text(
        json.dumps(
            {
                "info": {"dataset_type": "gibson", "source": "tests/reliability"},
                "train": entries(train),
                "val": entries(val),
            }
        )
    )
    return path


def tiny_config(
    root,
    tmp: Path,
    *,
    name: str = "r",
    split: Path | None = None,
    model: dict | None = None,
    data: dict | None = None,
    trainer: dict | None = None,
) -> dict:
    """A complete config dict for the synthetic fixture and the tiny backbone (CPU, 1 device)."""
    split = split or write_split(tmp / "split.json")
    return {
        "seed_everything": 7,
        "trainer": {
            "accelerator": "cpu",
            "devices": 1,
            "max_epochs": 2,
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "log_every_n_steps": 1,
            "num_sanity_val_steps": 0,
            "default_root_dir": str(tmp / "runs"),
            "logger": {
                "class_path": "lightning.pytorch.loggers.CSVLogger",
                "init_args": {"save_dir": str(tmp / "runs"), "name": name},
            },
            **(trainer or {}),
        },
        "model": {
            "backbone": "tiny",
            "layers": "all",
            "proj_dim": 16,
            "num_queries": 2,
            "summary_heads": 2,
            "gradient_checkpointing": False,
            "lr": 3e-3,
            **(model or {}),
        },
        "data": {
            "mode": "pairwise",
            "train_roots": [str(root.gibson_root)] if root else [],
            "split_file": str(split),
            "image_size": 28,
            "batch_size": 4,
            "cache_dir": str(tmp / "cache"),
            "swap_pairs": True,
            "hflip": True,
            "color_jitter": 0.2,
            # the hand-made split is version-level on purpose (Synth003-2 trains, Synth003-1 validates)
            "allow_scene_overlap": True,
            **(data or {}),
        },
    }


def write_yaml(path: Path, config: dict) -> Path:
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def run_dirs(runs: Path, name: str = "r") -> list[Path]:
    folder = runs / name
    return (
        sorted((p for p in folder.iterdir() if p.name.startswith("version_")), key=lambda p: int(p.name.split("_")[1]))
        if folder.is_dir()
        else []
    )


def read_metrics(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv") as handle:
        return list(csv.DictReader(handle))


def final_val_metrics(run_dir: Path) -> dict[str, float]:
    """The last logged value of every val/* column of a CSVLogger run."""
    out: dict[str, float] = {}
    for row in read_metrics(run_dir):
        for key, value in row.items():
            if key.startswith("val/") and value not in (None, ""):
                out[key] = float(value)
    return out


def trained_tensors(ckpt: Path) -> dict[str, torch.Tensor]:
    return torch.load(ckpt, weights_only=True, map_location="cpu")["state_dict"]


def assert_same_tensors(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), f"tensor {key} differs"


def subprocess_env(*pythonpath: Path, **extra: str) -> dict[str, str]:
    """The child's environment. PYTHONPATH starts with THIS checkout, then ``pythonpath``, then whatever the
    caller had: extended, never replaced, so the child imports the code under test even when another copy
    of the package is installed in the interpreter."""
    env = dict(os.environ)
    env.update({"PYTHONHASHSEED": "0", "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled", **extra})
    inherited = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *map(str, pythonpath), *inherited])
    env.pop("PYTEST_CURRENT_TEST", None)
    return env


def cli_subprocess(
    args: list[str], cwd: Path, timeout: float = 120, pythonpath: tuple[Path, ...] = (), **env: str
) -> subprocess.CompletedProcess:
    """``python -m covis_lightning ARGS`` as a user runs it (a fresh interpreter); ``pythonpath`` is added
    after this checkout (see subprocess_env)."""
    return subprocess.run(
        [sys.executable, "-m", "covis_lightning", *args],
        cwd=cwd,
        env=subprocess_env(*pythonpath, **env),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def cli_error(capsys, args: list[str]) -> str:
    """Run ``main(args)``; it must exit with status 2 and print one error line, returned here."""
    from covis_lightning.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2
    lines = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert lines, "no message"
    assert not any(line.startswith("Traceback") for line in lines), "\n".join(lines)
    errors = [line for line in lines if "error:" in line]
    assert len(errors) == 1, "\n".join(lines)
    return errors[0]


def photo_predict_args(photos, out, devices: int, expand: int = 0) -> list[str]:
    """A real CLI predict of a photo folder: tiny zero-shot head, retrieval shortlist (2 nearest per
    photo, ``expand`` more per photo by score), 2 pairs a batch."""
    return [
        "predict",
        "--model.backbone=tiny",
        "--model.head=zero_shot",
        "--model.layers=all",
        "--data.image_size=28",
        f"--data.predict_folder={photos}",
        f"--model.predict_dir={out}",
        "--model.predict_candidates=retrieval",
        "--model.predict_candidates_per_photo=2",
        f"--model.predict_candidates_expand={expand}",
        "--data.eval_batch_size=2",
        "--trainer.accelerator=cpu",
        f"--trainer.devices={devices}",
        *(["--trainer.strategy=ddp"] if devices > 1 else []),
        "--trainer.enable_progress_bar=false",
    ]


class KillAtStep(Callback):
    """Test-only callback (used from a subprocess): SIGKILL its own process when training step
    ``step`` starts, i.e. after the checkpoints of earlier steps were written and before this step's
    update lands anywhere. A real kill, at a point that does not depend on timing."""

    def __init__(self, step: int):
        self.step = step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            os.kill(os.getpid(), 9)


class HeadSnapshot(Callback):
    """Test-only callback: when the first training step starts, save the model's head tensors (the
    state dict without the backbone, in the checkpoint's single-head layout) and the trainer's
    counters to ``out``: what the fit starts from."""

    def __init__(self, out: str):
        self.out, self.done = Path(out), False

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if self.done:
            return
        from covis_lightning.model.bank import SINGLE_HEAD

        prefix = "" if pl_module.is_bank else f"bank.heads.{SINGLE_HEAD}."
        heads = {
            k[len(prefix) :] if prefix and k.startswith(prefix) else k: v.detach().clone()
            for k, v in pl_module.state_dict().items()
            if not k.startswith("backbone.")
        }
        counters = {"epoch": trainer.current_epoch, "global_step": trainer.global_step}
        torch.save({"heads": heads, **counters, "optimizer_steps": _optimizer_steps(trainer)}, self.out)
        self.done = True


def _optimizer_steps(trainer) -> int:
    """How many steps the AdamW state holds (0 for a fresh optimizer)."""
    state = trainer.optimizers[0].state
    return max((int(s["step"]) for s in state.values() if "step" in s), default=0)


class SignalAtStep(Callback):
    """Test-only callback: send ``signal_name`` to its own process when training step ``step`` starts."""

    def __init__(self, step: int, signal_name: str = "SIGTERM"):
        self.step, self.signal_name = step, signal_name

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            import signal

            os.kill(os.getpid(), getattr(signal, self.signal_name))


class SignalInValidation(Callback):
    """Test-only callback: send ``signal_name`` to its own process during the first validation
    batch of epoch ``epoch`` (Lightning then raises SIGTERMException from its evaluation loop,
    before any further training step ends)."""

    def __init__(self, epoch: int = 1, signal_name: str = "SIGTERM"):
        self.epoch, self.signal_name = epoch, signal_name

    def on_validation_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
        if trainer.current_epoch == self.epoch and batch_idx == 0 and not trainer.sanity_checking:
            import signal

            os.kill(os.getpid(), getattr(signal, self.signal_name))


class LastCkptProbe(Callback):
    """Test-only callback: at the start of every epoch after the first, append the global_step that
    last.ckpt holds then (i.e. what a kill at that moment would resume from) to the JSON list ``out``."""

    def __init__(self, out: str):
        self.out = Path(out)

    def on_train_epoch_start(self, trainer, pl_module):
        if trainer.current_epoch >= 1:
            last = Path(trainer.checkpoint_callback.dirpath) / "last.ckpt"
            steps = json.loads(self.out.read_text()) if self.out.is_file() else []
            steps.append(torch.load(last, weights_only=True, map_location="cpu")["global_step"])
            self.out.write_text(json.dumps(steps))


class Interrupted(Exception):
    """Stands in for a crash (or a kill) in the middle of a write."""


def no_temp_files(folder: Path) -> None:
    """No temporary file (``*.tmp``) of an atomic write is left anywhere under ``folder``."""
    leftovers = [p.name for p in folder.rglob("*") if p.name.endswith(".tmp")]
    assert not leftovers, leftovers


class DiskFillsUp:
    """A disk that fills up during one write, for ``monkeypatch.setattr(covis_lightning.io, "open", ...)``:
    the ``nth`` file opened for writing whose path ends with ``suffix`` takes ``room`` bytes, then
    its ``write()`` raises ENOSPC, as a full disk does (torch's zip writer then fails the way it
    really does: a RuntimeError raised while handling the OSError). Other opens are untouched."""

    def __init__(self, suffix: str, nth: int = 1, room: int = 1000):
        self.suffix, self.nth, self.room, self.seen = suffix, nth, room, 0

    def __call__(self, path, mode="r", *args, **kwargs):
        handle = open(path, mode, *args, **kwargs)
        if "w" not in mode or not str(path).endswith(self.suffix):
            return handle
        self.seen += 1
        return _FillingFile(handle, self.room) if self.seen == self.nth else handle


class _FillingFile:
    def __init__(self, handle, room: int):
        self.handle, self.room = handle, room

    def write(self, data) -> int:
        if len(data) > self.room:
            self.handle.write(bytes(data)[: self.room])
            self.room = 0
            import errno

            raise OSError(errno.ENOSPC, "No space left on device")
        self.room -= len(data)
        return self.handle.write(data)

    def __getattr__(self, name):
        return getattr(self.handle, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.handle.close()


class KillAt(Callback):
    """Test-only callback (used from a subprocess): send ``signal_name`` to its own process at one
    exact point of epoch ``epoch``'s validation, found by wrapping the call that does it (no timing):

    - ``"val_image"``: the first image file the validation opens (``PIL.Image.open``);
    - ``"head_export"``: a bank head's exported checkpoint being serialised (``torch.save`` of the
      dict export_head_checkpoint makes, ``covis_bank_head == head``), before any of its file exists;
    - ``"last_save"``: the fit's last.ckpt being written after that validation (the strategy's
      checkpoint_io, whatever temporary name the atomic save uses), before its rename.

    It fires once. SIGKILL ends the process there; SIGTERM is Lightning's preemption path."""

    def __init__(self, point: str, epoch: int = 0, signal_name: str = "SIGKILL", head: str | None = None):
        if point not in ("val_image", "head_export", "last_save"):
            raise ValueError(f"KillAt: unknown point {point!r}")
        self.point, self.epoch, self.signal_name, self.head = point, epoch, signal_name, head
        self.armed = False

    def _fire(self) -> None:
        import signal

        self.armed = False
        os.kill(os.getpid(), getattr(signal, self.signal_name))

    def setup(self, trainer, pl_module, stage):
        if self.point == "val_image":
            from PIL import Image

            original_open = Image.open

            def watched_open(*args, **kwargs):
                if self.armed:
                    self._fire()
                return original_open(*args, **kwargs)

            Image.open = watched_open
        elif self.point == "head_export":
            original_save = torch.save

            def watched_save(obj, *args, **kwargs):
                if self.armed and isinstance(obj, dict) and obj.get("covis_bank_head") == self.head:
                    self._fire()
                return original_save(obj, *args, **kwargs)

            torch.save = watched_save
        else:
            checkpoint_io = trainer.strategy.checkpoint_io
            original_write = checkpoint_io.save_checkpoint

            def watched_write(checkpoint, path, *args, **kwargs):
                if self.armed and "last.ckpt" in Path(path).name:
                    self._fire()
                return original_write(checkpoint, path, *args, **kwargs)

            checkpoint_io.save_checkpoint = watched_write

    def on_validation_start(self, trainer, pl_module):
        if trainer.current_epoch == self.epoch and not trainer.sanity_checking and self.point != "last_save":
            self.armed = True

    def on_validation_end(self, trainer, pl_module):
        # (checkpoint callbacks' on_validation_end runs after this one: Lightning calls them last)
        if trainer.current_epoch == self.epoch and not trainer.sanity_checking and self.point == "last_save":
            self.armed = True


class NonFiniteInputsOnRank(Callback):
    """Test-only callback (used from a subprocess): NaN in the input images of batch ``batch_idx`` on
    rank ``rank`` alone (predict, validate or test), as an input that overflows the model on the
    pairs of one DDP rank would be; every other rank's batches stay finite."""

    def __init__(self, rank: int = 1, batch_idx: int = 0):
        self.rank, self.batch_idx = rank, batch_idx

    def _poison(self, trainer, batch, batch_idx: int) -> None:
        if trainer.global_rank == self.rank and batch_idx == self.batch_idx and not trainer.sanity_checking:
            batch.images[0] = float("nan")

    def on_predict_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
        self._poison(trainer, batch, batch_idx)

    def on_validation_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
        self._poison(trainer, batch, batch_idx)

    def on_test_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
        self._poison(trainer, batch, batch_idx)
