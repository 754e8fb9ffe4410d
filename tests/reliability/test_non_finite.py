"""Non-finite models are an error (model/finite.py): a head checkpoint whose weights hold NaN/inf, or
whose outputs overflow to NaN/inf, stops validate / test / predict with one line naming the
checkpoint and the first bad tensor, and nothing is written (no predictions, no score files)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from run_helpers import cli_error


def _checkpoint_with(trained_run, tmp: Path, name: str, edit) -> tuple[Path, str]:
    ckpt = torch.load(trained_run.ckpt, weights_only=True)
    key = next(k for k in ckpt["state_dict"] if k.startswith("head.") and ckpt["state_dict"][k].ndim == 2)
    edit(ckpt["state_dict"], key)
    path = tmp / name
    torch.save(ckpt, path)
    return path, key


def _poison(value: float):
    def edit(state, key):
        state[key] = state[key].clone()
        state[key][0, 0] = value

    return edit


def _written(tmp: Path) -> list[str]:
    """Every predictions / scores file under tmp (the run folders and the predict folder)."""
    return sorted(str(p) for p in tmp.rglob("*") if p.name in ("predictions.npz", "scores.npy", "MANIFEST.json"))


@pytest.mark.parametrize(
    ("stage", "value", "kind"),
    [("validate", float("nan"), "NaN"), ("test", float("inf"), "inf"), ("predict", float("nan"), "NaN")],
)
def test_non_finite_head_weights_stop_the_stage_at_load(trained_run, tmp_path, work, capsys, stage, value, kind):
    path, key = _checkpoint_with(trained_run, tmp_path, f"{stage}.ckpt", _poison(value))
    extra = [f"--model.predict_dir={tmp_path / 'out'}"] if stage == "predict" else []
    message = cli_error(capsys, [stage, "-c", str(trained_run.cfg), "--ckpt_path", str(path), *extra])
    assert str(path) in message and f"tensor {key} holds {kind} (1 of" in message, message
    assert _written(tmp_path) == [] and _written(work) == []


@pytest.mark.parametrize("stage", ["validate", "predict"])
def test_overflowing_outputs_stop_the_stage_naming_the_first_bad_module(trained_run, tmp_path, work, capsys, stage):
    """Finite weights, scaled so the head's first layer overflows to inf (then NaN): found per batch."""

    def scale(state, key):
        state[key] = state[key] * 3e38

    path, key = _checkpoint_with(trained_run, tmp_path, "overflow.ckpt", scale)
    extra = [f"--model.predict_dir={tmp_path / 'out'}"] if stage == "predict" else []
    message = cli_error(capsys, [stage, "-c", str(trained_run.cfg), "--ckpt_path", str(path), *extra])
    module = "bank.heads.main." + key.removesuffix(".weight")  # the checkpoint's head.* is the bank's head "main"
    assert str(path) in message and "non-finite scores" in message, message
    assert f"first non-finite tensor: output of {module} (inf" in message, message
    assert _written(tmp_path) == [] and _written(work) == []
