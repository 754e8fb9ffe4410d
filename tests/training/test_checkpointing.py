"""Checkpoints a fit can trust (covis_lightning.training.checkpointing): last.ckpt is always the latest
state whatever top-k does, "best" files hold the weights whose score they carry, saves are atomic in the
checkpoint's own folder, and a full disk names the path."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from run_helpers import read_metrics, run_dirs, tiny_config, write_yaml

from covis_lightning.cli import main
from covis_lightning.errors import OutputWriteError
from covis_lightning.training.checkpointing import atomic_save_checkpoint

STEPS = 14  # 7 steps per epoch, 2 epochs


def _fit(synthetic_root, tmp: Path, *extra: str) -> Path:
    cfg = write_yaml(tmp / "cfg.yaml", tiny_config(synthetic_root, tmp, name="ck"))
    main(["fit", "-c", str(cfg), *extra])
    return run_dirs(tmp / "runs", "ck")[-1] / "checkpoints"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _load(path: Path) -> dict:
    return torch.load(path, weights_only=True, map_location="cpu")


def test_last_ckpt_is_the_final_state_when_the_last_epoch_is_not_a_new_best(synthetic_root, tmp_path, work):
    # monitor "step" with mode min: the first validation is the best forever, no later one enters top-1
    folder = _fit(synthetic_root, tmp_path, "--checkpoint.monitor=step", "--checkpoint.mode=min")
    assert _load(folder / "last.ckpt")["global_step"] == STEPS  # Lightning 2.6 alone leaves step 7 here
    assert (folder / "last.ckpt").stat().st_mode & 0o777 == 0o666 & ~_umask()  # not mkstemp's private 0600
    [best] = sorted(folder.glob("best-*.ckpt"))
    assert _load(best)["global_step"] == 7


def test_last_ckpt_is_refreshed_at_every_validation_not_only_at_train_end(synthetic_root, tmp_path, work):
    # A kill during epoch k resumes from last.ckpt as it is then: it must hold epoch k-1's final step
    # even when that epoch was not a new best (monitor "step", mode min: only the first one is).
    probe = tmp_path / "probe.json"
    callback = {"class_path": "run_helpers.LastCkptProbe", "init_args": {"out": str(probe)}}
    config = tiny_config(synthetic_root, tmp_path, name="ck", trainer={"max_epochs": 3, "callbacks": [callback]})
    main(
        [
            "fit",
            "-c",
            str(write_yaml(tmp_path / "cfg.yaml", config)),
            "--checkpoint.monitor=step",
            "--checkpoint.mode=min",
        ]
    )
    assert json.loads(probe.read_text()) == [7, 14]  # at the starts of epochs 1 and 2


def test_a_second_fit_into_the_same_folder_replaces_last_ckpt(synthetic_root, tmp_path, work, caplog):
    # a fixed logger version (or W&B id, or checkpoint.dirpath): Lightning alone writes last-v1.ckpt
    # beside the first run's last.ckpt, and --ckpt_path last would resume the first run
    config = tiny_config(synthetic_root, tmp_path, name="ck", trainer={"max_epochs": 1, "limit_train_batches": 2})
    config["trainer"]["logger"]["init_args"]["version"] = "fixed"
    cfg = write_yaml(tmp_path / "cfg.yaml", config)
    main(["fit", "-c", str(cfg)])
    main(["fit", "-c", str(cfg), "--trainer.limit_train_batches=3"])
    folder = tmp_path / "runs" / "ck" / "fixed" / "checkpoints"
    assert not list(folder.glob("last-v*.ckpt"))
    assert _load(folder / "last.ckpt")["global_step"] == 3  # the second run's state
    assert any("earlier run's last.ckpt" in r.getMessage() for r in caplog.records)


def test_step_saves_refresh_last_and_best_files_hold_their_own_weights(synthetic_root, tmp_path, work):
    folder = _fit(synthetic_root, tmp_path, "--checkpoint.every_n_train_steps=5", "--checkpoint.save_top_k=2")
    assert _load(folder / "last.ckpt")["global_step"] == STEPS  # Lightning alone: step 10
    scores = {
        int(row["step"]): float(row["val/auc_per_graph"])
        for row in read_metrics(folder.parent)
        if row["val/auc_per_graph"]
    }
    best = sorted(folder.glob("best-*.ckpt"))
    assert best
    for path in best:
        ckpt = _load(path)
        step = ckpt["global_step"]
        # saved right after the validation that scored these weights (validation logs at step - 1)
        assert step - 1 in scores, f"{path.name} holds step {step}, which no validation scored"
        state = next(v for k, v in ckpt["callbacks"].items() if k.startswith("CovisCheckpoint"))
        assert float(state["current_score"]) == pytest.approx(scores[step - 1])


class _FakeTrainer:
    """What atomic_save_checkpoint needs from a Trainer: save_checkpoint, rank, a barrier."""

    def __init__(self, payload: bytes, fail_after: int | None = None) -> None:
        self.payload, self.fail_after, self.is_global_zero, self.written_to = payload, fail_after, True, []
        self.strategy = SimpleNamespace(barrier=lambda name=None: None)

    def save_checkpoint(self, path, weights_only=False) -> None:
        self.written_to.append(Path(path))
        with open(path, "wb") as handle:
            if self.fail_after is None:
                handle.write(self.payload)
                return
            handle.write(self.payload[: self.fail_after])
        raise OSError(errno.ENOSPC, "No space left on device")


def test_atomic_save_writes_beside_the_target_then_renames(tmp_path):
    target = tmp_path / "ckpts" / "last.ckpt"
    trainer = _FakeTrainer(b"new state")
    atomic_save_checkpoint(trainer, target)
    assert target.read_bytes() == b"new state"
    assert trainer.written_to[0].parent == target.parent  # never $TMPDIR: the rename stays on one filesystem
    assert sorted(p.name for p in target.parent.iterdir()) == ["last.ckpt"]


def test_failed_save_keeps_the_previous_checkpoint_and_names_the_path(tmp_path):
    target = tmp_path / "last.ckpt"
    target.write_bytes(b"previous good state")
    with pytest.raises(OutputWriteError, match=r"cannot write .*last\.ckpt: No space left on device"):
        atomic_save_checkpoint(_FakeTrainer(b"x" * 100, fail_after=10), target)
    assert target.read_bytes() == b"previous good state"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]


def test_sharded_checkpoint_folder_is_swapped_whole(tmp_path):
    class Sharded(_FakeTrainer):
        def save_checkpoint(self, path, weights_only=False) -> None:
            os.makedirs(path)
            (Path(path) / "shard0").write_bytes(self.payload)

    target = tmp_path / "last.ckpt"
    atomic_save_checkpoint(Sharded(b"old"), target)
    atomic_save_checkpoint(Sharded(b"new"), target)
    assert (target / "shard0").read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]
