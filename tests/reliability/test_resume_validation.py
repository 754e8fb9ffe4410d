"""Validation is part of what a resume restores: a fit stopped during (or just before) an epoch's
validation re-runs that validation on ``--ckpt_path last``, so metrics.csv, the best files (a bank's
per-head ones too), the plateau state and the weights equal an uninterrupted run's; a signal stops it
with exit status 143 after saving.

Each killed run is a real CLI subprocess; ``reliability_helpers.KillAt`` sends the signal at an exact
call inside epoch 0's validation (no timing). 3 training steps per epoch and a step save every 3 steps:
when epoch 0's validation starts, last.ckpt holds step 3, saved at the epoch's last batch BEFORE that
validation (Lightning resumed it as a finished epoch, and metrics.csv had val rows for epoch 1 only).
"""

from __future__ import annotations

import copy
import csv
import signal
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from reliability_helpers import HELPERS, cli_subprocess, read_metrics, run_dirs, tiny_config, write_yaml

from covis_lightning.cli import main
from covis_lightning.training.pending_validation import rerun_validation_first, validation_pending

FLAGS = ["--checkpoint.every_n_train_steps=3"]
BANK = {"a": {}, "b": {"head": "standard"}, "c": {"pair_features": "simple"}}


def config(synthetic_root, tmp: Path, kind: str) -> Path:
    model = {"scheduler": "plateau", "plateau_patience": 0, **({"bank": BANK} if kind == "bank" else {})}
    cfg = tiny_config(synthetic_root, tmp, name=kind, model=model, trainer={"limit_train_batches": 3})
    return write_yaml(tmp / f"{kind}.yaml", cfg)


@pytest.fixture(scope="module")
def straight(synthetic_root, tmp_path_factory):
    """The uninterrupted run of each kind ("single", "bank"), made once per module when first asked."""
    runs: dict[str, Path] = {}

    def get(kind: str) -> Path:
        if kind not in runs:
            tmp = tmp_path_factory.mktemp(f"straight_{kind}")
            torch.set_num_threads(1)
            main(["fit", "-c", str(config(synthetic_root, tmp, kind)), *FLAGS])
            runs[kind] = run_dirs(tmp / "runs", kind)[-1]
        return runs[kind]

    return get


def val_rows(run: Path) -> list[dict[str, str]]:
    """metrics.csv's validation rows: epoch, step and every val/* value (one row per validation)."""
    rows = []
    for row in read_metrics(run):
        values = {k: v for k, v in row.items() if k.startswith("val/") and v}
        if values:
            rows.append({"epoch": row["epoch"], "step": row["step"], **values})
    return rows


def checkpoints(run: Path) -> dict[str, dict]:
    folder = run / "checkpoints"
    return {
        str(p.relative_to(folder)): torch.load(p, weights_only=True, map_location="cpu")
        for p in sorted(folder.rglob("*.ckpt"))
        if not p.name.startswith(".")
    }


def assert_same_fit(resumed: Path, straight: Path) -> None:
    want = val_rows(straight)
    assert [r["epoch"] for r in want] == ["0", "1"]
    assert val_rows(resumed) == want
    got, expected = checkpoints(resumed), checkpoints(straight)
    assert sorted(got) == sorted(expected)  # the same best files (and heads/<name>/{best,last}.ckpt)
    for name, ckpt in expected.items():
        other = got[name]
        assert (other["epoch"], other["global_step"]) == (ckpt["epoch"], ckpt["global_step"]), name
        assert other["state_dict"].keys() == ckpt["state_dict"].keys(), name
        for key, tensor in ckpt["state_dict"].items():
            assert torch.equal(other["state_dict"][key], tensor), f"{name}: {key} differs"
        plateaus = {h: v["plateau"] for h, v in ckpt["covis_heads"].items()}
        assert {h: v["plateau"] for h, v in other["covis_heads"].items()} == plateaus, name
    # saved after the last validation completed: nothing to re-run from it
    assert got["last.ckpt"]["covis_validation_pending"] is False


def kill_and_resume(synthetic_root, tmp: Path, kind: str, point: str, signal_name: str = "SIGKILL", **kill) -> Path:
    cfg = config(synthetic_root, tmp, kind)
    hook = {
        "class_path": "reliability_helpers.KillAt",
        "init_args": {"point": point, "signal_name": signal_name, **kill},
    }
    killer = write_yaml(tmp / "kill.yaml", {"trainer": {"callbacks": [hook]}})
    run = cli_subprocess(
        ["fit", "-c", str(cfg), "-c", str(killer), *FLAGS], cwd=tmp, timeout=600, pythonpath=(HELPERS,)
    )
    expected = -signal.SIGKILL if signal_name == "SIGKILL" else 128 + signal.SIGTERM
    assert run.returncode == expected, run.stderr[-3000:]
    first = run_dirs(tmp / "runs", kind)[-1]
    saved = torch.load(first / "checkpoints" / "last.ckpt", weights_only=True)
    assert (saved["epoch"], saved["global_step"]) == (0, 3)  # epoch 0 trained, its validation not completed
    assert saved["covis_validation_pending"] is True
    main(["fit", "-c", str(cfg), *FLAGS, "--ckpt_path", "last"])
    resumed = run_dirs(tmp / "runs", kind)[-1]
    assert resumed != first
    return resumed


# Each case is ~3 fits (about 80 s on 2 loaded cores): one single-head and one bank case run by default, the
# rest with -m slow. The unit tests below cover the rule and the loop state for every case.
@pytest.mark.parametrize(
    "point, signal_name",
    [
        ("val_image", "SIGTERM"),
        pytest.param("val_image", "SIGKILL", marks=pytest.mark.slow),
        pytest.param("last_save", "SIGKILL", marks=pytest.mark.slow),
    ],
)
def test_single_head_stopped_in_validation_resumes_into_it(synthetic_root, tmp_path, straight, point, signal_name):
    resumed = kill_and_resume(synthetic_root, tmp_path, "single", point, signal_name)
    assert_same_fit(resumed, straight("single"))


@pytest.mark.parametrize(
    "point, kill",
    [
        ("head_export", {"head": "b"}),
        pytest.param("val_image", {}, marks=pytest.mark.slow),
        pytest.param("last_save", {}, marks=pytest.mark.slow),
    ],
)
def test_bank_stopped_in_validation_resumes_into_it(synthetic_root, tmp_path, straight, point, kill):
    resumed = kill_and_resume(synthetic_root, tmp_path, "bank", point, **kill)
    assert_same_fit(resumed, straight("bank"))
    assert bank_summary(resumed) == bank_summary(straight("bank"))  # each head's best epoch and its metrics


def bank_summary(run: Path) -> list[dict[str, str]]:
    with open(run / "bank_summary_fit.csv") as handle:
        return [{k: v for k, v in row.items() if k != "head_ms_per_step"} for row in csv.DictReader(handle)]


# ----------------------------------------------------------------------------- the rule and the loop state
def progress(ready: int, started: int, processed: int, completed: int) -> dict[str, int]:
    return {"ready": ready, "started": started, "processed": processed, "completed": completed}


def fresh_trainer():
    from lightning.pytorch import Trainer

    return Trainer(
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )


def saved_in_epoch_0(val_batches_done: int) -> dict:
    """A fit_loop state as Lightning 2.6 saves it in epoch 0 of 7 batches: from the last batch's
    on_train_batch_end (val_batches_done None) or during the validation after it."""
    state = fresh_trainer().fit_loop.state_dict()
    last_done = 6 if val_batches_done is None else 7
    state["epoch_loop.batch_progress"] = {
        "total": progress(7, 7, 7, last_done),
        "current": progress(7, 7, 7, last_done),
        "is_last_batch": True,
    }
    done = val_batches_done or 0
    state["epoch_loop.val_loop.batch_progress"] = {
        "total": progress(done, done, done, done),
        "current": progress(done, done, done, done),
        "is_last_batch": False,
    }
    state["epoch_progress"] = {"total": progress(1, 1, 0, 0), "current": progress(1, 1, 0, 0)}
    return state


def restart_stages(fit_state: dict) -> tuple[str, str, str]:
    fit_loop = fresh_trainer().fit_loop
    fit_loop.load_state_dict(fit_state)
    fit_loop.update_restart_stage()
    return fit_loop._restart_stage, fit_loop.epoch_loop._restart_stage, fit_loop.epoch_loop.val_loop._restart_stage


@pytest.mark.parametrize("val_batches_done", [None, 1, 3])
def test_a_pending_checkpoint_is_resumed_inside_its_validation(val_batches_done):
    state = saved_in_epoch_0(val_batches_done)
    # as saved, Lightning resumes past the validation: a finished epoch, or a validation that ran
    assert restart_stages(copy.deepcopy(state))[2] == "none"
    assert rerun_validation_first({"fit_loop": state})
    assert restart_stages(state) == ("restarted_mid_epoch", "restarted_on_last", "restarted_mid_evaluation")
    assert state["epoch_loop.val_loop.batch_progress"]["current"]["completed"] == 0  # from its first batch


def test_an_unknown_loop_layout_is_left_alone():
    assert rerun_validation_first({}) is False
    assert rerun_validation_first({"fit_loop": {"epoch_loop.batch_progress": {}}}) is False


def fake_trainer(*, fn="fit", sanity=False, processed=7, completed=6, val_due=True):
    epoch_loop = SimpleNamespace(
        batch_progress=SimpleNamespace(current=SimpleNamespace(processed=processed, completed=completed)),
        _should_check_val_fx=lambda fetcher: val_due,
    )
    return SimpleNamespace(
        state=SimpleNamespace(fn=fn),
        sanity_checking=sanity,
        fit_loop=SimpleNamespace(epoch_loop=epoch_loop, _data_fetcher=object()),
    )


def test_which_fit_checkpoints_leave_a_validation_pending():
    # saved during a fit validation (a signal there): its metrics are lost with the process
    assert validation_pending(fake_trainer(completed=7, val_due=False), validating=True)
    # saved from the last batch's on_train_batch_end, Lightning about to validate
    assert validation_pending(fake_trainer(), validating=False)
    # a mid-epoch step save: no validation due after this batch
    assert not validation_pending(fake_trainer(val_due=False), validating=False)
    # saved after the batch completed (an epoch-end save, after its validation) or outside a fit / in the sanity check
    assert not validation_pending(fake_trainer(completed=7), validating=False)
    assert not validation_pending(fake_trainer(fn="validate"), validating=True)
    assert not validation_pending(fake_trainer(sanity=True), validating=True)
