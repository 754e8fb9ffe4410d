"""Validation is part of what a resume restores: a fit stopped during (or just before) an epoch's
validation re-runs that validation on ``--ckpt_path last``, so metrics.csv, the best files (a bank's
per-head ones too), the plateau state and the weights equal an uninterrupted run's; a signal stops it
with exit status 143 after saving.

Each killed run is a real CLI subprocess; ``run_helpers.KillAt`` sends the signal at an exact
call inside epoch 0's validation (no timing). 3 training steps per epoch and a step save every 3 steps:
when epoch 0's validation starts, last.ckpt holds step 3, saved at the epoch's last batch BEFORE that
validation (Lightning resumed it as a finished epoch, and metrics.csv had val rows for epoch 1 only).
"""

from __future__ import annotations

import csv
import signal
from pathlib import Path

import pytest
import torch
from run_helpers import HELPERS, cli_subprocess, read_metrics, run_dirs, tiny_config, write_yaml
from wandb_helpers import history, read_records, run_records, summary

from covis_lightning.cli import main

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
        "class_path": "run_helpers.KillAt",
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
    assert resumed == first and run_dirs(tmp / "runs", kind) == [first]  # the run folder goes on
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


# ----------------------------------------------------------------------------- the W&B history
def wandb_fit_config(synthetic_root, tmp: Path) -> Path:
    """The single-head config with an offline WandbLogger (and the plateau schedule) instead of CSV."""
    logger = {
        "class_path": "lightning.pytorch.loggers.WandbLogger",
        "init_args": {"project": "p", "save_dir": str(tmp)},
    }
    model = {"scheduler": "plateau", "plateau_patience": 0}
    trainer = {"limit_train_batches": 3, "logger": logger}
    return write_yaml(tmp / "wandb.yaml", tiny_config(synthetic_root, tmp, name="w", model=model, trainer=trainer))


def wandb_val_rows(records) -> list[dict]:
    """Each validation's history row: the epoch, the step and every val/* value (W&B's own _step,
    _runtime, _timestamp left out: they count a process's calls and seconds)."""
    rows = []
    for row in history(records):
        values = {k: v for k, v in row.items() if k.startswith("val/")}
        if values:
            rows.append({"epoch": row.get("epoch"), "step": row.get("trainer/global_step"), **values})
    return rows


def test_wandb_history_of_a_run_stopped_in_validation_equals_the_uninterrupted_run(
    synthetic_root, tmp_path, monkeypatch
):
    """SIGTERM at epoch 0's first validation image, then --ckpt_path last: the W&B run (its files of
    both processes, one run id) has one val row per epoch equal to the uninterrupted run's, and its
    summary of the monitor is the same best value."""
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    straight_dir, stopped_dir = tmp_path / "straight", tmp_path / "stopped"
    straight_dir.mkdir()
    stopped_dir.mkdir()
    main(["fit", "-c", str(wandb_fit_config(synthetic_root, straight_dir)), *FLAGS])
    (straight_folder,) = (straight_dir / "wandb").glob("offline-run-*")
    straight = run_records(straight_folder)

    cfg = wandb_fit_config(synthetic_root, stopped_dir)
    hook = {"class_path": "run_helpers.KillAt", "init_args": {"point": "val_image", "signal_name": "SIGTERM"}}
    killer = write_yaml(stopped_dir / "kill.yaml", {"trainer": {"callbacks": [hook]}})
    run = cli_subprocess(
        ["fit", "-c", str(cfg), "-c", str(killer), *FLAGS],
        cwd=stopped_dir,
        timeout=600,
        pythonpath=(HELPERS,),
        WANDB_MODE="offline",
        WANDB_SILENT="true",
    )
    assert run.returncode == 128 + signal.SIGTERM, run.stderr[-3000:]
    (first,) = (stopped_dir / "wandb").glob("offline-run-*")
    main(["fit", "-c", str(cfg), *FLAGS, "--ckpt_path", "last"])
    second = [f for f in (stopped_dir / "wandb").glob("offline-run-*") if f != first]
    assert len(second) == 1 and second[0].name.split("-")[-1] == first.name.split("-")[-1]  # the same run id
    stopped, resumed = read_records(next(first.glob("*.wandb"))), run_records(second[0])

    want = wandb_val_rows(straight)
    assert [row["epoch"] for row in want] == [0, 1]
    assert wandb_val_rows(stopped) == []  # its validation never finished: nothing logged for epoch 0
    assert wandb_val_rows(stopped) + wandb_val_rows(resumed) == want
    monitor = "val/auc_per_graph"
    assert summary(resumed)[monitor] == summary(straight)[monitor] == max(row[monitor] for row in want)
