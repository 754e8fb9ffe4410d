"""PredictProgress: CPU eval batch size, the whole-run estimate, per-batch progress and ETA."""

from __future__ import annotations

import logging

import lightning as L
import pytest
import torch
from PIL import Image

from covis_lightning.backbone.cost import aggregator_flops, patch_stage_flops
from covis_lightning.data.datamodule import CoVisionDataModule
from covis_lightning.model import predict_progress
from covis_lightning.model.module import CoVisModel
from covis_lightning.model.predict_progress import PredictProgress


def _folder(tmp_path, n=5):
    folder = tmp_path / "photos"
    folder.mkdir(parents=True)
    gen = torch.Generator().manual_seed(0)
    for k in range(n):
        pixels = (torch.rand(40, 48, 3, generator=gen) * 255).to(torch.uint8).numpy()
        Image.fromarray(pixels).save(folder / f"img{k}.png")
    return folder


def _run(tmp_path, monkeypatch, rate, eval_batch_size=None, n=5, target_batch_s=30.0):
    monkeypatch.setattr(predict_progress, "matmul_rate", lambda dtype, **_: rate)
    data = CoVisionDataModule(
        predict_folder=str(_folder(tmp_path, n)), image_size=56, batch_size=4, eval_batch_size=eval_batch_size
    )
    model = CoVisModel(backbone="tiny", layers="all", image_size=56, predict_dir=str(tmp_path / "out"))
    progress = PredictProgress() if target_batch_s is None else PredictProgress(target_batch_s=target_batch_s)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False, callbacks=[progress])
    trainer.predict(model, datamodule=data, return_predictions=False)
    return progress, data, model


def test_cpu_eval_batch_size_gives_progress_every_target_seconds(tmp_path, monkeypatch, caplog):
    with caplog.at_level(logging.INFO, logger="covis_lightning.model.predict_progress"):
        progress, data, model = _run(tmp_path, monkeypatch, rate=1.0)  # absurdly slow CPU
    per_pair = progress.pair_seconds(model)
    assert data.eval_batch_size == max(1, int(30.0 // per_pair)) == 1  # a pair costs far more than 30 s here
    assert any("eval batch size 1 on this CPU" in r.message for r in caplog.records)


def test_by_default_a_cpu_batch_holds_about_10_s_of_pairs(tmp_path, monkeypatch):
    """~10 s, not ~30 s: bigger vggt-1b batches ran slower per pair at 518 px (RESULTS.md)."""
    slow, _, model = _run(tmp_path / "probe", monkeypatch, rate=1.0)
    seconds_at_rate_1 = slow.pair_seconds(model)
    # a CPU where a pair costs 4 s: 2 pairs per batch (a 30 s target would fill the batch of 4)
    progress, data, model = _run(tmp_path / "run", monkeypatch, rate=seconds_at_rate_1 / 4.0, target_batch_s=None)
    assert progress.pair_seconds(model) == pytest.approx(4.0, rel=1e-6)
    assert data.eval_batch_size == 2


def test_a_fast_cpu_keeps_the_configured_batch_and_an_explicit_one_is_untouched(tmp_path, monkeypatch):
    _, data, _ = _run(tmp_path / "fast", monkeypatch, rate=1e15)
    assert data.eval_batch_size == 4
    _, data, _ = _run(tmp_path / "explicit", monkeypatch, rate=1.0, eval_batch_size=3)
    assert data.eval_batch_size == 3


def test_estimate_before_the_first_batch_then_progress_and_eta_per_batch(tmp_path, monkeypatch, caplog):
    with caplog.at_level(logging.INFO, logger="covis_lightning.model.predict_progress"):
        progress, data, model = _run(tmp_path, monkeypatch, rate=1e9, eval_batch_size=3, n=5)
    # this callback's own lines only: once a CLI run has set the package logger to INFO, the
    # prediction writer's "predict: wrote ..." summary reaches caplog too
    own = [r for r in caplog.records if r.name == "covis_lightning.model.predict_progress"]
    messages = [r.message for r in own if r.message.startswith("predict:")]
    assert messages[0].startswith("predict: 10 pairs, estimated ")
    assert messages[1].startswith("predict: first batch: 3/10 pairs in ")
    assert [m.split(" pairs")[0].split()[-1] for m in messages[1:]] == ["3/10", "6/10", "9/10", "10/10"]
    assert all("ETA" in m for m in messages[1:]) and messages[-1].endswith("ETA 0 s")
    # FLOPs: the patch stage once per photo (the reuse predict runs), the blocks once per pair
    backbone = model.backbone
    expected = 5 * patch_stage_flops(backbone, 1, 56, 56) + 10 * aggregator_flops(
        backbone, 2, 56, 56, 4, patch_stage=False
    )
    assert progress.total_flops == pytest.approx(expected)
    assert progress.done_flops == pytest.approx(expected) and progress.done_pairs == 10
    assert progress.eta_seconds == 0.0


def test_target_must_be_positive():
    with pytest.raises(ValueError, match="target_batch_s must be > 0"):
        PredictProgress(target_batch_s=0)


def test_other_modules_are_left_alone():
    from types import SimpleNamespace

    progress = PredictProgress()
    plain = torch.nn.Linear(2, 2)
    datamodule = SimpleNamespace(hparams={"eval_batch_size": None}, batch_size=32, eval_batch_size=32)
    trainer = SimpleNamespace(strategy=SimpleNamespace(root_device=torch.device("cpu")), datamodule=datamodule)
    progress.setup(trainer, plain, "predict")
    assert datamodule.eval_batch_size == 32
    progress.on_predict_start(trainer, plain)
    progress.on_predict_batch_start(trainer, plain, {}, 0)
    progress.on_predict_batch_end(trainer, plain, None, {}, 0)
    assert progress.done_pairs == 0
