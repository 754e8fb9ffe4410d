"""Non-finite models are an error (model/finite.py): a head checkpoint whose weights hold NaN/inf, or
whose outputs overflow to NaN/inf, stops validate / test / predict with one line naming the
checkpoint and the first bad tensor, and nothing is written (no predictions, no score files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from run_helpers import (
    HELPERS,
    cli_error,
    cli_subprocess,
    photo_predict_args,
    read_metrics,
    run_dirs,
    tiny_config,
    write_yaml,
)

from covis_lightning.cli import main
from covis_lightning.model.predict_journal import journal_dir
from covis_lightning.model.predict_writer import PredictScoreWriter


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


# ----------------------------------------------------------------------------- DDP: one rank's pairs non-finite
# A rank that raised alone would leave the others waiting in their next collective (predict's per-batch
# gather on rank 0, validation's epoch-end metric sync); Lightning's child observer then SIGKILLs rank 0
# (exit 137, only rank 1's line). model/finite.stop_on_any_rank makes every rank stop with the same line.


def _nan_on_rank_1(tmp: Path) -> Path:
    hook = {"class_path": "run_helpers.NonFiniteInputsOnRank", "init_args": {"rank": 1, "batch_idx": 0}}
    return write_yaml(tmp / "nan_on_rank_1.yaml", {"trainer": {"callbacks": [hook]}})


def _two_rank_error(args: list[str], tmp: Path) -> str:
    """Run ``args`` on 2 gloo ranks: it must end (no rank waiting for the other), not 0, with no
    traceback, every rank printing the same one error line (returned)."""
    done = cli_subprocess(args, cwd=tmp, timeout=300, pythonpath=(HELPERS,))
    assert done.returncode != 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    errors = [line for line in done.stderr.splitlines() if "error:" in line]
    assert len(errors) == 2 and errors[0] == errors[1], done.stderr[-3000:]  # rank 0's and rank 1's
    return errors[0]


def test_two_rank_validate_stops_every_rank_when_one_ranks_pairs_are_non_finite(trained_run, tmp_path):
    """15 validation pairs, eval batches of 7: rank 0 runs 2 batches, rank 1 one (the eval sampler
    does not pad), so the ranks can only agree at the epoch end; rank 1's one batch is NaN."""
    cfg = write_yaml(
        tmp_path / "cfg.yaml",
        tiny_config(
            None,
            tmp_path,
            name="ddp",
            split=trained_run.tmp / "split.json",
            data={"train_roots": [str(trained_run.root)], "eval_batch_size": 7},
            model={"save_predictions": True},
        ),
    )
    flags = ["--trainer.accelerator=cpu", "--trainer.devices=2", "--trainer.strategy=ddp"]
    args = ["validate", "-c", str(cfg), "-c", str(_nan_on_rank_1(tmp_path)), "--ckpt_path", str(trained_run.ckpt)]
    message = _two_rank_error([*args, *flags], tmp_path)
    assert str(trained_run.ckpt) in message and "first non-finite tensor: the input images" in message, message
    assert _written(tmp_path) == []
    assert not any(read_metrics(run) for run in run_dirs(tmp_path / "runs", "ddp") if (run / "metrics.csv").is_file())


def test_two_rank_predict_stops_every_rank_when_one_ranks_pairs_are_non_finite(tmp_path, monkeypatch):
    """A predict killed after its last batch left a complete journal; resumed on 2 ranks, the one pair
    replayed lands on both (the padded sampler): rank 0 takes it from the journal without scoring,
    rank 1 scores it, NaN. Both stop with rank 1's line; no output folder."""
    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(1)
    for k in range(4):
        Image.fromarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)).save(photos / f"img{k}.png")
    out = tmp_path / "out"

    def killed_before_writing(self, trainer, pl_module):
        raise KeyboardInterrupt  # Lightning's graceful stop: the journal holds every pair, no output

    def args(devices: int) -> list[str]:
        # every pair (no retrieval pass: it would fill the patch cache from the images before they are poisoned)
        return [*photo_predict_args(photos, out, devices), "--model.predict_candidates=all"]

    monkeypatch.setattr(PredictScoreWriter, "on_predict_epoch_end", killed_before_writing)
    with pytest.raises(SystemExit):
        main(args(devices=1))
    monkeypatch.undo()
    assert len((journal_dir(out) / "scored.jsonl").read_text().splitlines()) == 6  # all pairs of 4 photos

    two = args(devices=2)
    message = _two_rank_error([two[0], "-c", str(_nan_on_rank_1(tmp_path)), *two[1:]], tmp_path)
    assert "non-finite scores" in message and "first non-finite tensor: the input images" in message, message
    assert not out.exists() and _written(tmp_path) == []
