"""Resume after a crash: a fit SIGKILLed mid-epoch and restarted with ``--ckpt_path last`` ends with
exactly the metrics and weights of an uninterrupted run; SIGTERM saves a checkpoint at once."""

from __future__ import annotations

import logging
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch
from run_helpers import (
    HELPERS,
    REPO,
    assert_same_tensors,
    cli_subprocess,
    final_val_metrics,
    run_dirs,
    subprocess_env,
    tiny_config,
    trained_tensors,
    write_yaml,
)

from covis_lightning.cli import main
from covis_lightning.identity import resolve_last_checkpoint

# 28 train pairs / batch 4 = 7 steps per epoch; 2 epochs = 14 steps. A checkpoint every 2 steps and a
# kill when step 11 starts: last.ckpt holds step 10 = epoch 1 after 3 of 7 batches (mid-epoch), and
# step 11 is lost. Both runs' last.ckpt is then written at step 14, the final weights.
# The child imports run_helpers (the KillAtStep callback) from HELPERS, after this checkout.
EVERY = ["--checkpoint.every_n_train_steps=2"]


def test_sigkill_mid_epoch_then_ckpt_path_last_equals_uninterrupted(synthetic_root, tmp_path):
    cfg = write_yaml(tmp_path / "cfg.yaml", tiny_config(synthetic_root, tmp_path, name="resume"))
    kill = write_yaml(
        tmp_path / "kill.yaml",
        {"trainer": {"callbacks": [{"class_path": "run_helpers.KillAtStep", "init_args": {"step": 11}}]}},
    )
    killed = cli_subprocess(["fit", "-c", str(cfg), "-c", str(kill), *EVERY], cwd=tmp_path, pythonpath=(HELPERS,))
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    first = run_dirs(tmp_path / "runs", "resume")[-1]
    saved = torch.load(first / "checkpoints" / "last.ckpt", weights_only=True)
    assert saved["global_step"] == 10 and saved["epoch"] == 1  # mid-epoch, as intended

    main(["fit", "-c", str(cfg), *EVERY, "--ckpt_path", "last"])
    resumed = run_dirs(tmp_path / "runs", "resume")[-1]
    assert resumed == first and run_dirs(tmp_path / "runs", "resume") == [first]  # the run folder goes on

    main(["fit", "-c", str(cfg), *EVERY, "--trainer.logger.init_args.name=straight"])
    straight = run_dirs(tmp_path / "runs", "straight")[-1]

    got, want = final_val_metrics(resumed), final_val_metrics(straight)
    assert want and got == want
    assert torch.load(resumed / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 14
    assert_same_tensors(
        trained_tensors(resumed / "checkpoints" / "last.ckpt"), trained_tensors(straight / "checkpoints" / "last.ckpt")
    )


def test_ckpt_path_last_without_an_earlier_run_starts_from_scratch(synthetic_root, tmp_path):
    config = tiny_config(synthetic_root, tmp_path, name="fresh")
    assert resolve_last_checkpoint(config) is None


def test_sigterm_saves_last_checkpoint_at_the_next_step(synthetic_root, tmp_path):
    """A plain SIGTERM (preemption) mid-epoch: last.ckpt is written at once, the fit stops early."""
    cfg = write_yaml(
        tmp_path / "cfg.yaml", tiny_config(synthetic_root, tmp_path, name="term", trainer={"max_epochs": 50})
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "covis_lightning", "fit", "-c", str(cfg)],
        cwd=tmp_path,
        env=subprocess_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        metrics = None
        while time.monotonic() < deadline and proc.poll() is None:
            dirs = run_dirs(tmp_path / "runs", "term")
            if dirs and (dirs[-1] / "checkpoints").is_dir():  # epoch 0 validated: training is running
                metrics = dirs[-1]
                break
            time.sleep(0.2)
        assert metrics is not None, "fit never reached its first checkpoint"
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    state = torch.load(metrics / "checkpoints" / "last.ckpt", weights_only=True)
    assert state["epoch"] < 49, "SIGTERM did not stop the fit"
    assert "received SIGTERM" in out
    assert proc.returncode == 128 + signal.SIGTERM, "a preempted fit must not exit 0 (completed)"
    # the saved step is a step boundary inside an epoch or at its end, never a half-applied update
    assert state["global_step"] >= 7


def test_sigusr1_outside_slurm_saves_when_configured(synthetic_root, tmp_path):
    """SaveOnSignal(signals=["SIGUSR1"]) in trainer.callbacks: the step in flight finishes, last.ckpt
    holds it, and the fit stops with exit status 138 (128 + SIGUSR1)."""
    cfg = write_yaml(
        tmp_path / "cfg.yaml",
        tiny_config(
            synthetic_root,
            tmp_path,
            name="usr1",
            trainer={
                "max_epochs": 3,
                "callbacks": [
                    {"class_path": "covis_lightning.training.SaveOnSignal", "init_args": {"signals": ["SIGUSR1"]}},
                    {
                        "class_path": "run_helpers.SignalAtStep",
                        "init_args": {"step": 3, "signal_name": "SIGUSR1"},
                    },
                ],
            },
        ),
    )
    previous = signal.getsignal(signal.SIGUSR1)
    with pytest.raises(SystemExit) as stopped:
        main(["fit", "-c", str(cfg)])
    assert stopped.value.code == 128 + signal.SIGUSR1  # 138: stopped by SIGUSR1, after saving
    assert signal.getsignal(signal.SIGUSR1) == previous  # handler restored
    state = torch.load(run_dirs(tmp_path / "runs", "usr1")[-1] / "checkpoints" / "last.ckpt", weights_only=True)
    assert state["global_step"] == 4 and state["epoch"] == 0  # step 3 finished, mid-epoch


def test_ckpt_path_last_never_resumes_another_experiment(synthetic_root, tmp_path, caplog):
    """Two experiments share one logger folder: 'last' picks the run of the SAME data/architecture."""
    ours = tiny_config(
        synthetic_root,
        tmp_path,
        name="shared",
        trainer={"max_epochs": 1, "limit_train_batches": 1},
        model={"pair_features": "full"},
    )
    other = tiny_config(
        synthetic_root,
        tmp_path,
        name="shared",
        trainer={"max_epochs": 1, "limit_train_batches": 1},
        model={"pair_features": "simple"},
    )
    main(["fit", "-c", str(write_yaml(tmp_path / "ours.yaml", ours))])
    ours_run = run_dirs(tmp_path / "runs", "shared")[-1]
    main(["fit", "-c", str(write_yaml(tmp_path / "other.yaml", other))])  # newer, but another experiment
    assert resolve_last_checkpoint(ours) == ours_run / "checkpoints" / "last.ckpt"
    # Only the other experiment's run left: a fresh start, and the warning names what it passed over and why.
    shutil.rmtree(ours_run)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="covis_lightning.identity"):
        assert resolve_last_checkpoint(ours) is None
    [warning] = [
        r.getMessage() for r in caplog.records if r.levelno == logging.WARNING and r.name == "covis_lightning.identity"
    ]
    assert "skipped 1 of another experiment" in warning and "model.pair_features=" in warning
    assert str(run_dirs(tmp_path / "runs", "shared")[-1] / "checkpoints" / "last.ckpt") in warning


def test_sigterm_during_validation_saves_the_trained_epoch(synthetic_root, tmp_path):
    """SIGTERM that lands in a validation loop: Lightning raises before any further training step
    ends; SaveOnSignal still writes last.ckpt holding every finished step (epoch 1 trained)."""
    cfg = write_yaml(
        tmp_path / "cfg.yaml",
        tiny_config(synthetic_root, tmp_path, name="termval", trainer={"max_epochs": 5, "limit_train_batches": 3}),
    )
    hook = write_yaml(
        tmp_path / "hook.yaml",
        {"trainer": {"callbacks": [{"class_path": "run_helpers.SignalInValidation", "init_args": {"epoch": 1}}]}},
    )
    run = cli_subprocess(["fit", "-c", str(cfg), "-c", str(hook)], cwd=tmp_path, pythonpath=(HELPERS,))
    out = run.stdout + run.stderr
    assert "received SIGTERM" in out, out[-2000:]
    assert run.returncode == 143  # saved, then the status of a preemption (Lightning's own raise: 0)
    state = torch.load(run_dirs(tmp_path / "runs", "termval")[-1] / "checkpoints" / "last.ckpt", weights_only=True)
    assert state["global_step"] == 6  # 2 epochs x 3 steps: epoch 1's training is not lost


def test_child_process_imports_this_checkout_and_keeps_the_callers_pythonpath(tmp_path, monkeypatch):
    """A decoy ``covis_lightning`` first on the caller's PYTHONPATH must lose to this checkout, and the
    caller's other entries must survive (PYTHONPATH extended, not replaced)."""
    decoy = tmp_path / "decoy"
    (decoy / "covis_lightning").mkdir(parents=True)
    (decoy / "covis_lightning" / "__init__.py").write_text("")
    (decoy / "decoy_marker.py").write_text("")
    monkeypatch.setenv("PYTHONPATH", str(decoy))
    code = "import covis_lightning, decoy_marker; print(covis_lightning.__file__)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=subprocess_env(HELPERS), capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(REPO / "covis_lightning" / "__init__.py")
