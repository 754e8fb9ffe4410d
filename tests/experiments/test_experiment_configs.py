"""Every experiment config (one per paper table row) parses and runs one batch on the fixture."""

from __future__ import annotations

import math

import pytest
import yaml
from experiment_helpers import (
    EXPERIMENTS,
    composed_section,
    experiment_configs,
    set_fixture_env,
    smoke_overrides,
    subcommand_for,
)

from covis_lightning.cli import build_cli, main

CONFIGS = experiment_configs()


def test_every_table_row_has_a_config():
    names = {p.relative_to(EXPERIMENTS).as_posix() for p in CONFIGS}
    expected = {
        # Tables 1 / 2
        *(
            f"{m}_{d}{z}.yaml"
            for m in ("pairwise", "multiview")
            for d in ("gibson", "hm3d")
            for z in ("", "_zero_shot")
        ),
        # aggregator ablation
        *(
            f"ablation/aggregator/{d}_{a}.yaml"
            for d in ("gibson", "hm3d")
            for a in ("simple", "product", "absolute", "standard", "full")
        ),
        # layer-count ablation
        *(
            f"ablation/layers/{m}_{r}.yaml"
            for m in ("pairwise", "multiview")
            for r in ("1-24", "14-24", "19-24", "21-24", "24", "1-12")
        ),
        # cross-domain
        *(
            f"cross_domain/{m}_{a}_to_{b}.yaml"
            for m in ("pairwise", "multiview")
            for a, b in (("gibson", "hm3d"), ("hm3d", "gibson"))
        ),
        # zero-shot layer ablation
        *(
            f"zero_shot_layers/{d}_{m}_{r}.yaml"
            for d in ("gibson", "hm3d")
            for m in ("pairwise", "multiview")
            for r in ("1-24", "4-24", "9-24", "14-24", "16-24", "19-24", "21-24", "24")
        ),
        # supplement
        "supplement/multiview_on_pairwise_gibson.yaml",
        "supplement/multiview_on_pairwise_hm3d.yaml",
        *(
            f"supplement/finetune_{m}_{s}_mlp.yaml"
            for m in ("pairwise", "multiview")
            for s in ("80m", "175m", "335m", "1.2b")
        ),
        "supplement/finetune_pairwise_1.2b_moe.yaml",
        "supplement/finetune_multiview_1.2b_moe.yaml",
        "supplement/regression_pairwise.yaml",
        "supplement/regression_multiview.yaml",
        "demo.yaml",
    }
    assert expected <= names, sorted(expected - names)


def test_rows_state_only_their_differences():
    """Composition, not copies: a row config names its bases and sets a handful of keys."""
    for path in CONFIGS:
        if path.name == "demo.yaml":
            continue
        content = yaml.safe_load(path.read_text()) or {}
        assert content.get("extends"), f"{path} does not extend a base config"
        leaves = sum(len(v) if isinstance(v, dict) else 1 for k, v in content.items() if k != "extends")
        assert leaves <= 8, f"{path} sets {leaves} keys: move shared ones into a base config"


@pytest.mark.parametrize("config", CONFIGS, ids=[p.relative_to(EXPERIMENTS).as_posix() for p in CONFIGS])
def test_config_runs_one_batch(config, synthetic_root, tmp_path, monkeypatch, index_cache):
    monkeypatch.chdir(tmp_path)
    set_fixture_env(monkeypatch, synthetic_root)
    cli = main(
        [subcommand_for(config), "-c", str(config), *smoke_overrides(config, synthetic_root, tmp_path, index_cache)]
    )
    metrics = cli.trainer.callback_metrics
    bank = cli.model.hparams.get("bank")  # a head bank logs each head under val/<head>/
    keys = [f"val/{name}/auc_per_graph" for name in bank] if bank else ["val/auc_per_graph"]
    for key in keys:
        assert key in metrics, (key, sorted(metrics))
        # nan when the validation batch reached the metric without a labelled pair (key present, value void)
        assert math.isfinite(float(metrics[key]))


@pytest.mark.parametrize("mode", ["pairwise", "multiview"])
def test_cross_domain_row_selects_on_the_source_and_tests_the_target_val(
    mode, synthetic_root, tmp_path, monkeypatch, index_cache
):
    monkeypatch.chdir(tmp_path)
    set_fixture_env(monkeypatch, synthetic_root)
    graphs = {}
    for name in (f"cross_domain/{mode}_gibson_to_hm3d.yaml", f"{mode}_hm3d.yaml"):
        config = EXPERIMENTS / name
        cli = build_cli(["-c", str(config), *smoke_overrides(config, synthetic_root, tmp_path, index_cache)], run=False)
        cli.datamodule.setup("fit")
        graphs[name] = cli.datamodule.graphs
    cross = graphs[f"cross_domain/{mode}_gibson_to_hm3d.yaml"]
    assert {g.dataset for g in cross["train"] + cross["val"]} == {"gibson"}  # no target data in selection
    # `test` scores exactly the graphs an in-domain HM3D run validates on (HM3D's own 10 %)
    assert [g.name for g in cross["test"]] == [g.name for g in graphs[f"{mode}_hm3d.yaml"]["val"]]


@pytest.mark.parametrize("config", [p for p in CONFIGS if p.name != "demo.yaml"], ids=lambda p: p.stem)
def test_every_paper_row_trains_with_the_papers_batch_of_32(config):
    """Pairwise: 32 pairs per step. Multiview: 1 graph per step, one optimizer step per 32 graphs."""
    data, trainer = composed_section(config, "data"), composed_section(config, "trainer")
    accumulate = trainer.get("accumulate_grad_batches", 1)
    if data["mode"] == "multiview":
        assert (data["batch_size"], accumulate) == (1, 32), config
    else:
        assert (data["batch_size"], accumulate) == (32, 1), config


def test_multiview_accumulation_reaches_the_trainer(synthetic_root, tmp_path, monkeypatch, index_cache):
    monkeypatch.chdir(tmp_path)
    set_fixture_env(monkeypatch, synthetic_root)
    config = EXPERIMENTS / "multiview_gibson.yaml"
    overrides = [a for a in smoke_overrides(config, synthetic_root, tmp_path, index_cache) if "batch_size" not in a]
    cli = build_cli(["-c", str(config), *overrides], run=False)
    assert cli.trainer.accumulate_grad_batches == 32 and cli.datamodule.batch_size == 1


def test_reproduce_md_gives_every_row_its_command_and_paper_number():
    """docs/reproduce.md cannot drift from the rows: each row's line has its path and paper numbers."""
    import re

    page = (EXPERIMENTS.parent / "docs" / "reproduce.md").read_text().splitlines()
    for config in CONFIGS:
        rel = config.relative_to(EXPERIMENTS).as_posix()
        if config.name == "demo.yaml" or rel.startswith("bank/"):  # a bank trains several rows listed here
            continue
        first = config.read_text().splitlines()[0]
        iou, auc = re.search(r"IoU\* / AUC ([0-9]+\.[0-9]+) / ([0-9]+\.[0-9]+)", first).groups()
        lines = [line for line in page if f"-c experiments/{rel}`" in line or f"-c experiments/{rel} " in line]
        assert lines, f"docs/reproduce.md has no command for {rel}"
        assert any(f"| {iou} / {auc} |" in line for line in lines), (rel, iou, auc)


def test_sfm_head_config_uses_the_benchmark_protocol(synthetic_root, tmp_path, monkeypatch, index_cache):
    monkeypatch.chdir(tmp_path)
    set_fixture_env(monkeypatch, synthetic_root)
    config = EXPERIMENTS / "sfm_gibson20_head.yaml"
    cli = build_cli(["-c", str(config), *smoke_overrides(config, synthetic_root, tmp_path, index_cache)], run=False)
    assert cli.datamodule.hparams["protocol"] == "benchmark" and cli.datamodule.hparams["mode"] == "pairwise"


def test_sfm_config_reads_the_root_the_docs_create():
    """One root layout: sfm_gibson20.yaml's scenes live under base/gibson.yaml's default root."""
    text = (EXPERIMENTS / "sfm_gibson20.yaml").read_text()
    assert sum(line.startswith("scenes:") for line in text.splitlines()) == 1
    (root,) = yaml.safe_load(text)["scenes"]
    default = yaml.safe_load((EXPERIMENTS / "base" / "gibson.yaml").read_text())["data"]["train_roots"][0]
    prefix = default.split(",", 1)[1].rstrip("}").rstrip("*")  # ${oc.env:COVIS_GIBSON_ROOT,data/covision/gvgg*}
    assert root == f"{prefix}/temp/More_vis", (root, prefix)
    assert "data/covision/gvgg" in (EXPERIMENTS.parent / "docs" / "reproduce.md").read_text()


@pytest.mark.parametrize("mode", ["pairwise", "multiview"])
def test_regression_rows_resolve_to_the_papers_target(mode, synthetic_root, tmp_path, monkeypatch, index_cache):
    """Table S5 rows train the paper's target: 0 for label-0 pairs (data.regression_target: paper)."""
    monkeypatch.chdir(tmp_path)
    set_fixture_env(monkeypatch, synthetic_root)
    config = EXPERIMENTS / f"supplement/regression_{mode}.yaml"
    cli = build_cli(["-c", str(config), *smoke_overrides(config, synthetic_root, tmp_path, index_cache)], run=False)
    assert cli.datamodule.hparams.regression_target == "paper" and cli.model.hparams.regression_weight > 0
    cli.datamodule.setup("fit")
    assert cli.datamodule.datasets["train"].regression_target == "paper"


# The authors' split files record the zero-shot embedding mode of each task (info.emb_mode).
EMB_MODE_POOLING = {"avg": "mean", "avg_max": "mean_max"}
ZERO_SHOT_ROWS = [p for p in CONFIGS if "zero_shot" in p.relative_to(EXPERIMENTS).as_posix()]


def _recorded_pooling(mode: str) -> str:
    import json

    info = json.loads((EXPERIMENTS / "splits" / f"gibson_{mode}_2026_0.8.json").read_text())["info"]
    return EMB_MODE_POOLING[info["emb_mode"]]


def test_the_split_files_record_avg_max_for_multiview_and_avg_for_pairwise():
    assert (_recorded_pooling("multiview"), _recorded_pooling("pairwise")) == ("mean_max", "mean")


def test_every_zero_shot_row_composes_its_tasks_recorded_pooling():
    """Table 1 / 2 rows, the zero-shot layer rows (Table 6 / S1) and their banks, by their extends chain."""
    assert len(ZERO_SHOT_ROWS) >= 4 + 32 + 4
    for config in ZERO_SHOT_ROWS:
        mode, model = composed_section(config, "data")["mode"], composed_section(config, "model")
        assert model["head"] == "zero_shot" and model["zero_shot_pooling"] == _recorded_pooling(mode), config


@pytest.mark.parametrize(
    "name",
    ["multiview_gibson_zero_shot.yaml", "multiview_hm3d_zero_shot.yaml", "bank/zero_shot_layers_hm3d_multiview.yaml"]
    + ["pairwise_gibson_zero_shot.yaml", "bank/zero_shot_layers_gibson_pairwise.yaml"],
)
def test_zero_shot_rows_resolve_to_the_authors_recorded_pooling(name, synthetic_root, tmp_path, monkeypatch):
    """Through the CLI: every head of the row (each head of a bank too) pools as the split file records."""
    monkeypatch.chdir(tmp_path)
    set_fixture_env(monkeypatch, synthetic_root)
    cli = build_cli(["-c", str(EXPERIMENTS / name), "--model.backbone=tiny-24", "--model.weights=null"], run=False)
    heads = cli.model.bank.values()
    assert heads and all(h.zero_shot for h in heads)
    assert {h.spec.zero_shot_pooling for h in heads} == {_recorded_pooling(cli.datamodule.hparams.mode)}, name
