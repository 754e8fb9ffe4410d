"""Head bank through the real CLI on the synthetic fixture: equivalence with single-head runs,
exported head checkpoints, zero-shot banks, and one clear error per bad bank config."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch
from cli_helpers import write_config
from lightning.pytorch import Trainer

from covis_lightning.checkpoints import safe_torch_load
from covis_lightning.cli import main
from covis_lightning.model.module import CoVisModel

STEPS = ["--trainer.limit_train_batches=3", "--trainer.max_epochs=2", "--trainer.limit_val_batches=4"]
HEAD = {"layers": "2-4", "regression_weight": 0.5}  # the head compared across runs
OTHERS = {
    "b": {"layers": "1-3", "head": "standard"},
    "c": {"layers": "4", "pair_features": "simple"},
    "d": {"layers": "1-4", "drop_special_tokens": True},
}
METRICS = ("auc_per_graph", "iou_star_per_graph", "auc_pooled", "ece", "loss")


def run_dir(tmp: Path) -> Path:
    return next((tmp / "runs" / "t").glob("version_*"))


def val_rows(tmp: Path, prefix: str) -> list[dict[str, float]]:
    with open(run_dir(tmp) / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get(f"{prefix}/auc_per_graph")]
    return [{m: float(r[f"{prefix}/{m}"]) for m in METRICS} for r in rows]


def fit(tmp: Path, root, cache, **model):
    tmp.mkdir(parents=True, exist_ok=True)
    config = write_config(tmp / "c.yaml", root, tmp, cache=cache, scheduler="plateau", plateau_patience=0, **model)
    return main(["fit", "-c", str(config), *STEPS]).model


def head_weights(model, name: str = "main") -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.bank[name].state_dict().items()}


@pytest.fixture(scope="module")
def single_run(synthetic_root, tmp_path_factory, index_cache):
    tmp = tmp_path_factory.mktemp("single")
    model = fit(tmp, synthetic_root, index_cache, **HEAD)
    return {"state": head_weights(model), "val": val_rows(tmp, "val")}


@pytest.fixture(scope="module")
def bank_run(synthetic_root, tmp_path_factory, index_cache):
    tmp = tmp_path_factory.mktemp("bank")
    # "main" listed last: a head's streams depend on its name only, not on its place in the bank.
    model = fit(tmp, synthetic_root, index_cache, bank={**OTHERS, "main": HEAD})
    return tmp, head_weights(model)


def assert_same_head(state_a: dict, state_b: dict) -> None:
    assert set(state_a) == set(state_b)
    for key in state_a:
        torch.testing.assert_close(state_a[key], state_b[key], rtol=1e-6, atol=1e-7, msg=key)


def test_bank_of_one_equals_single_head_run(single_run, synthetic_root, tmp_path, index_cache):
    model = fit(tmp_path, synthetic_root, index_cache, bank={"main": HEAD})
    assert_same_head(head_weights(model), single_run["state"])
    exported = safe_torch_load(run_dir(tmp_path) / "checkpoints" / "heads" / "main" / "last.ckpt", what="test")
    assert exported["global_step"] == 6  # the last epoch's weights (2 epochs x 3 steps)
    assert_same_head(exported["state_dict"], single_run["state"])
    # the bank's own checkpoint (for --ckpt_path last) is the final state, and no bank-level "best"
    # file exists: there is no one score to rank a bank by
    folder = run_dir(tmp_path) / "checkpoints"
    assert safe_torch_load(folder / "last.ckpt", what="test")["global_step"] == 6
    assert not list(folder.glob("best-*.ckpt"))
    bank_val = val_rows(tmp_path, "val/main")
    assert len(bank_val) == len(single_run["val"]) == 2
    for ours, theirs in zip(bank_val, single_run["val"]):
        assert ours == pytest.approx(theirs, rel=1e-6, abs=1e-7)


def test_head_beside_three_others_equals_single_head_run(single_run, bank_run):
    bank_run, weights = bank_run
    assert_same_head(weights, single_run["state"])
    exported = safe_torch_load(run_dir(bank_run) / "checkpoints" / "heads" / "main" / "last.ckpt", what="test")
    assert_same_head(exported["state_dict"], single_run["state"])
    for ours, theirs in zip(val_rows(bank_run, "val/main"), single_run["val"]):
        assert ours == pytest.approx(theirs, rel=1e-6, abs=1e-7)
    # ... while the other heads really trained (they are not copies of the compared head)
    other = safe_torch_load(run_dir(bank_run) / "checkpoints" / "heads" / "d" / "last.ckpt", what="test")
    assert other["hyper_parameters"]["drop_special_tokens"] is True


def test_exported_head_checkpoint_reproduces_the_banks_val_metrics(bank_run, synthetic_root, tmp_path, index_cache):
    bank_run, _ = bank_run
    rows = val_rows(bank_run, "val/b")
    best_epoch = max(range(len(rows)), key=lambda k: rows[k]["auc_per_graph"])
    ckpt = run_dir(bank_run) / "checkpoints" / "heads" / "b" / "best.ckpt"
    assert safe_torch_load(ckpt, what="test")["epoch"] == best_epoch
    # The row config of head b: the single-head keys it was given in the bank.
    row = write_config(tmp_path / "row.yaml", synthetic_root, tmp_path, cache=index_cache, **OTHERS["b"])
    cli = main(["validate", "-c", str(row), "--ckpt_path", str(ckpt), "--trainer.limit_val_batches=4"])
    logged = {m: float(cli.trainer.callback_metrics[f"val/{m}"]) for m in METRICS}
    assert logged == pytest.approx(rows[best_epoch], rel=1e-6, abs=1e-7)
    # the summary names each head's own best epoch and metrics
    with open(run_dir(bank_run) / "bank_summary_fit.csv") as f:
        summary = {r["head"]: r for r in csv.DictReader(f)}
    assert set(summary) == {"b", "c", "d", "main"}
    assert int(summary["b"]["best_epoch"]) == best_epoch
    assert float(summary["b"]["auc_per_graph"]) == pytest.approx(rows[best_epoch]["auc_per_graph"])
    assert int(summary["c"]["params"]) > 0 and float(summary["c"]["head_ms_per_step"]) > 0
    assert "| b | 1-3 | standard |" in (run_dir(bank_run) / "bank_summary_fit.md").read_text()


ZERO_SHOT_RANGES = ("1-24", "4-24", "9-24", "14-24", "16-24", "19-24", "21-24", "24")


def test_zero_shot_bank_equals_the_single_zero_shot_validations(synthetic_root, tmp_path, index_cache):
    common = {"backbone": "tiny-24", "head": "zero_shot", "zero_shot_pooling": "mean_max"}
    bank = {f"z{r.replace('-', '_')}": {"layers": r} for r in ZERO_SHOT_RANGES}
    config = write_config(tmp_path / "bank.yaml", synthetic_root, tmp_path, cache=index_cache, bank=bank, **common)
    cli = main(["validate", "-c", str(config), "--trainer.limit_val_batches=3"])
    banked = cli.trainer.callback_metrics
    summary = (run_dir(tmp_path) / "bank_summary_validate.md").read_text()
    for name, entry in bank.items():  # each range alone, on the same validation batches
        alone = CoVisModel(**common, **entry, image_size=28, save_predictions=False)
        trainer = Trainer(
            accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False, limit_val_batches=3
        )
        metrics = trainer.validate(alone, datamodule=cli.datamodule, verbose=False)[0]
        for metric in METRICS:
            assert float(banked[f"val/{name}/{metric}"]) == pytest.approx(metrics[f"val/{metric}"], abs=1e-6)
        assert f"| {name} | {entry['layers']} | zero_shot |" in summary


def bank_error(capsys, tmp_path, root, cache, *extra, subcommand="fit", **model) -> str:
    config = write_config(tmp_path / "c.yaml", root, tmp_path, cache=cache, **model)
    with pytest.raises(SystemExit) as exit_info:
        main([subcommand, "-c", str(config), *extra])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize(
    "model,extra,subcommand,needle",
    [
        ({"bank": {"ok": {}, "deep": {"layers": "3-9"}}}, [], "fit", "model.bank.deep.layers"),
        (
            {"bank": [{"name": "x"}, {"name": "x", "layers": "2"}]},
            [],
            "fit",
            "model.bank.x: head name 'x' appears twice",
        ),
        ({"bank": {}}, [], "fit", "model.bank is empty"),
        ({"bank": {"ok": {}, "bad": {"layer": "2"}}}, [], "fit", "model.bank.bad: unknown key"),
        ({"bank": {"a": {}}, "finetune_blocks": 1}, [], "fit", "model.bank shares one frozen backbone pass"),
        ({"bank": {"a": {}}}, ["--early_stopping.patience=2"], "fit", "early_stopping.patience with model.bank"),
        ({"bank": {"z": {"head": "zero_shot"}}}, [], "fit", "only zero-shot heads"),
        ({"bank": {"a": {}, "b": {}}}, [], "predict", "model.bank: predict scores one head"),
    ],
    ids=["beyond-depth", "duplicate", "empty", "unknown-key", "finetune", "early-stopping", "zero-shot-fit", "predict"],
)
def test_bad_bank_config_is_one_clear_error(
    capsys, tmp_path, synthetic_root, index_cache, monkeypatch, model, extra, subcommand, needle
):
    monkeypatch.chdir(tmp_path)
    line = bank_error(capsys, tmp_path, synthetic_root, index_cache, *extra, subcommand=subcommand, **model)
    assert line.startswith("covis_lightning: error:") and needle in line, line
