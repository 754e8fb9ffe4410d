"""A head bank under a Lightning Trainer: per-head clipping and plateau keep the heads
independent, the W&B summary table, resume of a bank's own last.ckpt."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger

from covis_lightning.data import CoVisionDataModule
from covis_lightning.model.bank_outputs import SUMMARY_COLUMNS
from covis_lightning.model.module import CoVisModel

SMALL = {"backbone": "tiny", "layers": "all", "proj_dim": 16, "num_queries": 2, "summary_heads": 2}
TARGET = {"layers": "2-4"}


class _RecordingExperiment:
    """The CSV writer, plus the ``log`` of a W&B run (the bank's per-head charts), recorded."""

    def __init__(self, writer, logged: list):
        self._writer, self._logged = writer, logged

    def __getattr__(self, name):
        return getattr(self._writer, name)

    def log(self, data):
        self._logged.append(data)


class WandbLogger(CSVLogger):
    """Stands in for lightning's WandbLogger (matched by class name): records log_table calls and
    what is logged on the run itself (``experiment.log``)."""

    tables: list = []
    logged: list = []

    @property
    def experiment(self):
        return _RecordingExperiment(super().experiment, self.logged)

    def log_table(self, key, columns, data):
        self.tables.append((key, columns, data))


def datamodule(root, cache) -> CoVisionDataModule:
    return CoVisionDataModule(
        train_roots=[str(root.gibson_root)],
        split_file=str(root.gibson_split),
        image_size=28,
        batch_size=8,
        cache_dir=str(cache),
    )


def small_trainer(root_dir, logger=False, **trainer_kwargs) -> L.Trainer:
    """3 train / 2 val batches for 2 epochs, writing only under root_dir (never the cwd: the bank
    writes its summary into the trainer's root)."""
    return L.Trainer(
        accelerator="cpu",
        devices=1,
        logger=logger,
        enable_progress_bar=False,
        enable_model_summary=False,
        enable_checkpointing=False,
        num_sanity_val_steps=0,
        limit_train_batches=3,
        limit_val_batches=2,
        max_epochs=2,
        default_root_dir=str(root_dir),
        **trainer_kwargs,
    )


def fit(tmp_path, root, bank, logger=False, **trainer_kwargs):
    L.seed_everything(2026)
    model = CoVisModel(
        **SMALL, image_size=28, bank=bank, save_predictions=False, lr=1e-2, **trainer_kwargs.pop("model", {})
    )
    trainer = small_trainer(tmp_path, logger=logger, **trainer_kwargs)
    trainer.fit(model, datamodule=datamodule(root, tmp_path / "cache"))
    return model, trainer


def weights(model, name="t"):
    return {k: v.detach().clone() for k, v in model.bank[name].state_dict().items()}


@pytest.mark.parametrize("algorithm", ["norm", "value"])
def test_gradient_clipping_is_per_head(tmp_path, synthetic_root, algorithm):
    clip = {"gradient_clip_val": 1e-3, "gradient_clip_algorithm": algorithm}
    alone, _ = fit(tmp_path / "a", synthetic_root, {"t": TARGET}, **clip)
    # a head with large gradients beside it: a global norm would shrink the target's step too
    crowd, _ = fit(
        tmp_path / "b", synthetic_root, {"big": {"layers": "1-4", "regression_weight": 50.0}, "t": TARGET}, **clip
    )
    for key, value in weights(crowd).items():
        torch.testing.assert_close(value, weights(alone)[key], rtol=1e-6, atol=1e-7, msg=key)


def test_plateau_lowers_only_the_stalled_heads_lr(tmp_path, synthetic_root):
    model, trainer = fit(
        tmp_path,
        synthetic_root,
        {"t": TARGET, "u": {"layers": "1-3", "head": "standard"}, "v": {"layers": "4", "pair_features": "simple"}},
        model={"scheduler": "plateau", "plateau_patience": 0, "plateau_factor": 0.1},
    )
    lrs = {g["name"]: g["lr"] for g in trainer.optimizers[0].param_groups}
    for name in ("t", "u", "v"):
        # patience 0: a head whose epoch-1 val AUC did not beat epoch 0 has its own lr cut, no other's
        improved = model.recorder.best[name]["epoch"] == 1
        assert lrs[name] == pytest.approx(1e-2 if improved else 1e-3), name


def test_summary_goes_to_a_wandb_table(tmp_path, synthetic_root):
    WandbLogger.tables, WandbLogger.logged = [], []
    logger = WandbLogger(save_dir=str(tmp_path), name="w")
    fit(tmp_path, synthetic_root, {"t": TARGET, "z": {"head": "zero_shot"}}, logger=logger)
    key, columns, data = WandbLogger.tables[-1]
    assert key == "bank_summary/fit" and tuple(columns) == SUMMARY_COLUMNS
    assert [row[0] for row in data] == ["t", "z"]
    assert data[0][columns.index("best_epoch")] in (0, 1)
    (charts,) = WandbLogger.logged  # one chart per summary metric, logged once at the end of the fit
    assert charts and all(key.startswith("bank/val_") for key in charts)
    run_dir = tmp_path / "w" / "version_0"
    assert (run_dir / "bank_summary_fit.md").is_file() and (run_dir / "bank_summary_fit.csv").is_file()


def test_bank_last_checkpoint_resumes_each_heads_stream_and_record(tmp_path, synthetic_root):
    straight, _ = fit(tmp_path / "s", synthetic_root, {"t": TARGET})
    first, trainer = fit(tmp_path / "r", synthetic_root, {"t": TARGET}, max_steps=3)
    ckpt = tmp_path / "r.ckpt"
    trainer.save_checkpoint(ckpt)
    assert set(torch.load(ckpt, weights_only=False)["covis_heads"]) == {"t"}
    L.seed_everything(2026)
    resumed = CoVisModel(**SMALL, image_size=28, bank={"t": TARGET}, save_predictions=False, lr=1e-2)
    trainer = small_trainer(tmp_path / "resumed")
    # weights_only=False: this test's own file (the DataModule hparams hold a PoseConvention object)
    trainer.fit(
        resumed, datamodule=datamodule(synthetic_root, tmp_path / "cache"), ckpt_path=str(ckpt), weights_only=False
    )
    assert resumed.recorder.best["t"]["epoch"] in (0, 1)
    for key, value in weights(straight).items():  # dropout masks continued from the saved stream
        torch.testing.assert_close(weights(resumed)[key], value, rtol=1e-5, atol=1e-6, msg=key)
