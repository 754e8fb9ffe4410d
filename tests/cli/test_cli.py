"""The real CLI, end to end, on the synthetic fixture with the tiny backbone.

Speed: the graph index of the synthetic fixture is built once per session (``index_cache``,
tests/conftest.py), and one tiny pairwise fit is shared by every test that only needs a trained
checkpoint (``trained_checkpoint``) instead of retraining per test.
"""

from __future__ import annotations

import csv
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from cli_helpers import write_config
from PIL import Image

from covis_lightning.analysis import load_predictions
from covis_lightning.backbone import PRESETS
from covis_lightning.cli import build_cli, main
from covis_lightning.config_files import expand_config_file
from covis_lightning.metrics import GraphIoU


def read_metrics(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv") as handle:
        return list(csv.DictReader(handle))


def last_value(rows: list[dict[str, str]], key: str) -> float:
    values = [float(r[key]) for r in rows if r.get(key) not in (None, "")]
    assert values, f"{key} was never logged"
    return values[-1]


def assert_logged_auc_is_that_of_the_predictions(run: Path, stage: str) -> None:
    """The logged per-graph AUC is the one of the pairs written to RUN_DIR/<stage>/predictions.npz,
    recomputed here from the file: the metric saw exactly the scored pairs, and the value is no
    placeholder (a range check like 0 <= auc <= 1 holds for any logged number)."""
    predictions = load_predictions(run / stage / "predictions.npz")
    metric = GraphIoU(protocol="per_graph")
    metric.update(
        torch.from_numpy(predictions.probs).float(),
        torch.from_numpy(predictions.labels).float(),
        torch.from_numpy(predictions.graph).long(),
    )
    want = float(metric.summary()["auc"])
    got = last_value(read_metrics(run), f"{stage}/auc_per_graph")
    assert predictions.num_pairs > 0 and np.isfinite(want)
    assert abs(got - want) < 1e-6, (got, want)
    # the IoU floor (positive rate of the labels) is logged beside IoU* for each protocol
    labelled = np.isfinite(predictions.labels)
    positive, graph = predictions.labels[labelled] > 0.5, predictions.graph[labelled]
    per_graph = np.mean([positive[graph == g].mean() for g in np.unique(graph)])
    floors = {"per_graph": per_graph, "pooled": positive.mean()}
    for protocol, floor in floors.items():
        assert abs(last_value(read_metrics(run), f"{stage}/iou_floor_{protocol}") - floor) < 1e-6, protocol


FAST = ["--trainer.limit_train_batches=2", "--trainer.limit_val_batches=2", "--trainer.limit_test_batches=2"]


def only_version(runs: Path) -> Path:
    versions = sorted(p for p in (runs / "t").iterdir() if p.name.startswith("version_"))
    return versions[-1]


@pytest.fixture(scope="session")
def trained_checkpoint(synthetic_root, index_cache, tmp_path_factory) -> tuple[Path, Path]:
    """ONE tiny pairwise fit (2 batches, 1 epoch) per session -> (checkpoint path, run dir).

    Read-only for the tests: they evaluate the checkpoint in their own folders.
    """
    folder = tmp_path_factory.mktemp("trained")
    cfg = write_config(folder / "cfg.yaml", synthetic_root, folder, cache=index_cache)
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(folder)
        main(["fit", "-c", str(cfg), *FAST])
    run = only_version(folder / "runs")
    return run / "checkpoints" / "last.ckpt", run


@pytest.fixture()
def trained(trained_checkpoint, synthetic_root, work, index_cache):
    """(config path in this test's folder, shared checkpoint, shared fit run dir).

    The config matches the one the checkpoint was trained with, but logs under work/runs.
    """
    ckpt, run = trained_checkpoint
    cfg = write_config(work / "cfg.yaml", synthetic_root, work, cache=index_cache)
    return cfg, ckpt, run


def test_fit_writes_head_only_checkpoint_config_and_val_predictions(trained):
    cfg, ckpt, run = trained
    state = torch.load(ckpt, weights_only=True)
    assert state["state_dict"] and not any(k.startswith("backbone.") for k in state["state_dict"])
    assert state["hyper_parameters"]["layers"] == "all"
    assert (run / "config.yaml").is_file()
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["model"]["backbone"] == "tiny" and saved["data"]["mode"] == "pairwise"
    assert (run / "val" / "predictions.npz").is_file()
    rows = read_metrics(run)
    assert_logged_auc_is_that_of_the_predictions(run, "val")
    gate_keys = [k for k in rows[0] if k.startswith("val/gate_pos/")]
    assert len(gate_keys) == 4 and any(k.startswith("val/gate_neg/") for k in rows[0])


def test_test_and_predict_from_checkpoint(trained, work):
    cfg, ckpt, _ = trained
    main(["test", "-c", str(cfg), "--ckpt_path", str(ckpt), "--trainer.limit_test_batches=2"])
    run = only_version(work / "runs")
    assert (run / "config.yaml").is_file() and (run / "test" / "predictions.npz").is_file()
    assert_logged_auc_is_that_of_the_predictions(run, "test")
    # test adds the AnalysisReport callback: report + adjacency figures with the views' images
    predictions = load_predictions(run / "test" / "predictions.npz")
    assert predictions.view_paths is not None
    used = {
        (int(g), int(v)) for g, a, b in zip(predictions.graph, predictions.view_i, predictions.view_j) for v in (a, b)
    }
    assert all(Path(predictions.view_paths[g, v]).is_file() for g, v in used)
    report = (run / "analysis" / "report.md").read_text()
    assert "adjacency" in report and list((run / "analysis").glob("*adjacency*.png"))

    out = work / "pred"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        main(
            [
                "predict",
                "-c",
                str(cfg),
                "--ckpt_path",
                str(ckpt),
                f"--model.predict_dir={out}",
                "--model.predict_budget=0.5",
            ]
        )
    messages = [str(w.message) for w in caught]
    assert not [m for m in messages if "dirpath has changed" in m or "callbacks used to create" in m], messages
    # predict into its own predict_dir makes no run folder (no empty runs/<name>/version_N)
    assert only_version(work / "runs") == run and (run / "config.yaml").is_file()
    assert json.loads((out / "predict.json").read_text())["model"]["checkpoint"] == str(ckpt)
    scores = sorted(out.rglob("scores.npy"))
    assert scores, "predict wrote no score matrix"
    folder = scores[0].parent
    matrix = np.load(scores[0])
    n = matrix.shape[0]
    assert matrix.shape == (n, n) and np.allclose(matrix, matrix.T, equal_nan=True)
    with open(folder / "edges.csv") as handle:
        edges = list(csv.DictReader(handle))
    assert list(edges[0]) == ["i", "j", "name_i", "name_j", "probability", "top_layer"]
    assert len(edges) == n * (n - 1) // 2
    assert all(1 <= int(e["top_layer"]) <= 4 for e in edges)
    pairs = (folder / "pairs.txt").read_text().splitlines()
    assert len(pairs) == int(np.ceil(0.5 * len(edges) - 1e-9))
    names = {e["name_i"] for e in edges} | {e["name_j"] for e in edges}
    assert all(len(line.split()) == 2 and set(line.split()) <= names for line in pairs)


def test_checkpoint_that_disagrees_with_config_names_the_field(trained, capsys):
    cfg, ckpt, _ = trained
    with pytest.raises(SystemExit):
        main(["test", "-c", str(cfg), "--ckpt_path", str(ckpt), "--model.pair_features=simple"])
    assert "model.pair_features" in capsys.readouterr().err


def test_checkpoint_merge_keeps_explicit_run_time_fields_and_reads_layer_specs_by_meaning(trained, work):
    """The checkpoint trained with layers="all" on the 4-layer tiny backbone: "1-4" is the same
    model (no error); an explicit lr is a run-time choice and stays (LightningCLI's own merge would
    let the checkpoint's lr win); the Trainer still resumes from the file."""
    cfg, ckpt, _ = trained
    saved = torch.load(ckpt, weights_only=True)["hyper_parameters"]
    assert saved["layers"] == "all" and saved["lr"] != 0.123
    cli = main(
        ["validate", "-c", str(cfg), "--ckpt_path", str(ckpt), "--model.layers=1-4", "--model.lr=0.123", *FAST[1:2]]
    )
    assert cli.model.hparams.lr == 0.123 and cli.model.hparams.layers == "all"
    assert cli.trainer.ckpt_path == str(ckpt) and cli.config["validate"]["ckpt_path"] == str(ckpt)


def test_data_patch_size_follows_the_backbone(trained):
    cfg, _, _ = trained
    cli = build_cli(["-c", str(cfg)], run=False)
    assert cli.config.data.patch_size == PRESETS["tiny"]["patch_size"] == cli.model.backbone.patch_size
    with pytest.raises(SystemExit):  # a link target: set the backbone, not the patch size
        build_cli(["-c", str(cfg), "--data.patch_size=16"], run=False)


def test_multiview_fit_and_pairwise_evaluation_of_its_checkpoint(synthetic_root, work, index_cache):
    cfg = write_config(work / "mv.yaml", synthetic_root, work, mode="multiview", cache=index_cache)
    main(["fit", "-c", str(cfg), "--data.batch_size=2", *FAST])
    ckpt = only_version(work / "runs") / "checkpoints" / "last.ckpt"
    assert torch.load(ckpt, weights_only=True)["hyper_parameters"]["mode"] == "multiview"
    main(["test", "-c", str(cfg), "--data.mode=pairwise", "--ckpt_path", str(ckpt), "--trainer.limit_test_batches=2"])
    run = only_version(work / "runs")
    assert yaml.safe_load((run / "hparams.yaml").read_text())["mode"] == "pairwise"  # data.mode wins
    assert_logged_auc_is_that_of_the_predictions(run, "test")


def test_zero_shot_validates_without_fit_and_refuses_fit(synthetic_root, work, index_cache, capsys):
    cfg = write_config(
        work / "zs.yaml",
        synthetic_root,
        work,
        cache=index_cache,
        head="zero_shot",
        layers="2-4",
        zero_shot_pooling="mean_max",
    )
    main(["validate", "-c", str(cfg), "--trainer.limit_val_batches=2"])
    run = only_version(work / "runs")
    assert_logged_auc_is_that_of_the_predictions(run, "val")
    with pytest.raises(SystemExit):
        main(["fit", "-c", str(cfg)])
    assert "zero_shot" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra",
    [
        [
            "--model.finetune_blocks=1",
            "--model.head=single",
            "--model.layers=4",
            "--model.lr=1e-5",
            "--model.weight_decay=1e-5",
        ],
        ["--model.regression_weight=0.5", "--model.scheduler=plateau", "--early_stopping.patience=2"],
    ],
)
def test_fine_tune_and_regression_fit(synthetic_root, work, index_cache, extra):
    cfg = write_config(work / "cfg.yaml", synthetic_root, work, cache=index_cache)
    main(["fit", "-c", str(cfg), *FAST, *extra])
    run = only_version(work / "runs")
    state = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    if "--model.finetune_blocks=1" in extra:
        trained_backbone = [k for k in state if k.startswith("backbone.")]
        assert trained_backbone and all(".3." in k for k in trained_backbone)  # only the last block
    else:
        assert any(k.startswith("head.regressor.") for k in state)
        assert "train/mse_epoch" in read_metrics(run)[0]


def _files_under(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def test_fast_dev_run_writes_no_outputs(trained, work, caplog):
    """A smoke run leaves nothing behind: no last.ckpt (Lightning 2.6 saves one even under
    fast_dev_run, into <cwd>/checkpoints), no predictions, no analysis, no config copy."""
    cfg, ckpt, _ = trained
    before = _files_under(work)
    with caplog.at_level(logging.INFO):
        main(["fit", "-c", str(cfg), "--trainer.fast_dev_run=1"])
        main(["test", "-c", str(cfg), "--ckpt_path", str(ckpt), "--trainer.fast_dev_run=1"])
        main(["predict", "-c", str(cfg), "--ckpt_path", str(ckpt), "--trainer.fast_dev_run=1"])
    assert _files_under(work) == before
    messages = [r.getMessage() for r in caplog.records]
    assert "fast_dev_run: val predictions not written (fast_dev_run writes no outputs)" in messages
    assert "fast_dev_run: test predictions not written (fast_dev_run writes no outputs)" in messages
    assert "fast_dev_run: predictions not written (set model.predict_dir to keep them)" in messages
    # an explicit predict_dir is still honoured
    main(
        [
            "predict",
            "-c",
            str(cfg),
            "--ckpt_path",
            str(ckpt),
            "--trainer.fast_dev_run=1",
            f"--model.predict_dir={work / 'pred'}",
        ]
    )
    assert sorted((work / "pred").rglob("scores.npy"))


def test_extends_composes_and_interpolates(synthetic_root, work, index_cache, monkeypatch, capsys):
    full = write_config(work / "full.yaml", synthetic_root, work, cache=index_cache)
    base = work / "base"
    base.mkdir()
    (base / "data.yaml").write_text(yaml.safe_dump({"data": yaml.safe_load(full.read_text())["data"]}))
    (base / "all.yaml").write_text(
        yaml.safe_dump(
            {
                "extends": ["data.yaml"],
                "trainer": yaml.safe_load(full.read_text())["trainer"],
                "model": yaml.safe_load(full.read_text())["model"],
            }
        )
    )
    (work / "exp.yaml").write_text(
        "extends: [base/all.yaml]\nmodel:\n  lr: ${oc.env:COVIS_TEST_LR,0.001}\n  pair_features: simple\n"
    )
    assert [p.split("/")[-1] for p in expand_config_file(work / "exp.yaml")] == ["data.yaml", "all.yaml", "exp.yaml"]
    monkeypatch.setenv("COVIS_TEST_LR", "0.0042")
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "-c", "exp.yaml", "-c", str(base / "data.yaml"), "--print_config"])
    assert exit_info.value.code == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["model"]["lr"] == 0.0042 and printed["model"]["pair_features"] == "simple"
    assert printed["model"]["backbone"] == "tiny" and printed["data"]["image_size"] == 28
    assert printed["seed_everything"] == 2026  # model.mode is a link target (not printed)
    main(["fit", "-c", "exp.yaml", "--trainer.fast_dev_run=1"])


def test_extends_cycle_is_one_clear_error(work, capsys):
    (work / "a.yaml").write_text("extends: [b.yaml]\n")
    (work / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "-c", "a.yaml"])
    assert exit_info.value.code == 2
    assert "cycle" in capsys.readouterr().err
    (work / "c.yaml").write_text("extends: [missing.yaml]\n")
    with pytest.raises(SystemExit):
        main(["fit", "-c", "c.yaml"])
    err = capsys.readouterr().err
    assert "missing.yaml" in err and "c.yaml" in err


def test_wandb_offline_run_holds_metrics_and_config(synthetic_root, work, index_cache, monkeypatch):
    wandb = pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    cfg = write_config(work / "cfg.yaml", synthetic_root, work, cache=index_cache)
    cli = main(
        [
            "fit",
            "-c",
            str(cfg),
            *FAST,
            "--trainer.logger=lightning.pytorch.loggers.WandbLogger",
            f"--trainer.logger.init_args.save_dir={work}",
            "--trainer.logger.init_args.project=covis-test",
        ]
    )
    # In a CLI process wandb's exit hook finishes the run; in-process the records are flushed
    # to the .wandb file only when the run finishes (under load they may not be there yet).
    wandb.finish()
    runs = list((work / "wandb").glob("offline-run-*"))
    assert len(runs) == 1
    # the resolved config, saved into the run's files (synced by wandb)
    saved = yaml.safe_load((runs[0] / "files" / "config.yaml").read_text())
    assert saved["model"]["backbone"] == "tiny"
    # ... and pushed into the W&B run config under "cli"; the metric logged to the run's history
    blob = b"".join(p.read_bytes() for p in runs[0].glob("*.wandb"))
    (pushed,) = wandb_values(blob, b"cli")
    assert json.loads(pushed)["model"] == saved["model"] and json.loads(pushed)["data"] == saved["data"]
    logged = [float(v) for v in wandb_values(blob, b"val/auc_per_graph")]
    assert logged and logged[-1] == pytest.approx(float(cli.trainer.callback_metrics["val/auc_per_graph"]))


def wandb_values(blob: bytes, key: bytes) -> list[bytes]:
    """The ``value_json`` of every config item / history item named ``key`` in a .wandb file.

    The file is a log of protobuf records; an item is ``key`` (field 1, or field 2 for history's
    nested key), then ``value_json`` (field 16: tag bytes 0x82 0x01, a varint length, the JSON).
    Reading the wire format directly avoids wandb's internal (and often renamed) reader modules.
    """
    out = []
    for tag in (b"\x0a", b"\x12"):
        start = 0
        needle = tag + bytes([len(key)]) + key + b"\x82\x01"
        while (found := blob.find(needle, start)) >= 0:
            pos, length, shift = found + len(needle), 0, 0
            while True:
                byte = blob[pos]
                pos += 1
                length |= (byte & 0x7F) << shift
                shift += 7
                if not byte & 0x80:
                    break
            out.append(blob[pos : pos + length])
            start = pos + length
    return out


@pytest.mark.slow  # ~60 s on 2 shared cores
def test_short_training_run_loss_falls(synthetic_root, work, index_cache):
    cfg = write_config(work / "cfg.yaml", synthetic_root, work, cache=index_cache, lr=3e-3)
    main(
        [
            "fit",
            "-c",
            str(cfg),
            "--trainer.max_epochs=4",
            "--trainer.limit_train_batches=3",
            "--trainer.limit_val_batches=1",
            "--data.batch_size=16",
        ]
    )
    rows = read_metrics(only_version(work / "runs"))
    losses = [float(r["train/loss_epoch"]) for r in rows if r.get("train/loss_epoch")]
    assert len(losses) == 4
    assert losses[-1] < losses[0]


@pytest.mark.slow  # ~60 s: spawns 2 gloo processes
def test_ddp_two_processes_match_one_process(trained, work):
    """Validation metrics are torchmetrics states summed over ranks: 2 gloo ranks == 1 process."""
    cfg, ckpt, _ = trained
    # The fixture's val set split evenly over 2 ranks (no DistributedSampler padding): 2 graphs
    # per multiview batch, 1 batch per rank would be a different set; use pairwise, all pairs.
    results = {}
    for devices, strategy in ((1, "auto"), (2, "ddp_spawn")):
        main(
            [
                "validate",
                "-c",
                str(cfg),
                "--ckpt_path",
                str(ckpt),
                f"--trainer.devices={devices}",
                f"--trainer.strategy={strategy}",
                "--model.save_predictions=false",
            ]
        )
        results[devices] = read_metrics(only_version(work / "runs"))[-1]
    for key in ("val/auc_per_graph", "val/iou_star_per_graph", "val/auc_pooled", "val/bce", "val/gate_pos/L04"):
        assert float(results[2][key]) == pytest.approx(float(results[1][key]), abs=1e-6), key


def test_predict_with_another_experiments_config_names_both_image_sizes(trained, work, capsys):
    """The issue's case: a tiny head trained at 28 px, predicted with experiments/pairwise_gibson.yaml
    (518 px). One error naming both sizes, before any weights are fetched or anything is written."""
    _, ckpt, _ = trained
    photos = work / "photos"
    photos.mkdir()
    for k in range(2):
        Image.new("RGB", (40, 30), (60 * k, 10, 10)).save(photos / f"{k}.png")
    gibson = Path(__file__).parents[2] / "experiments" / "pairwise_gibson.yaml"
    out = work / "out"
    args = ["predict", "-c", str(gibson), "--ckpt_path", str(ckpt), f"--data.predict_folder={photos}"]
    with pytest.raises(SystemExit) as exit_info:
        main([*args, f"--model.predict_dir={out}"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "image_size 28 (trained) vs 518 (this run's data.image_size)" in err
    assert str(ckpt) in err and "Hugging Face" not in err and not out.exists()
