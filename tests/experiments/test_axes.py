"""experiments/axes.yaml is the one source of every ablation axis: the row files and sweeps
on disk are exactly what it generates, and the CLI reads each row as the axis says."""

from __future__ import annotations

import pytest
import yaml
from experiment_helpers import EXPERIMENTS, load_generator, set_fixture_env, smoke_overrides

from covis_lightning.cli import build_cli
from covis_lightning.model.bank import resolve_bank

GENERATE = load_generator()
ROWS = GENERATE.all_rows()
AXIS_DIRS = ("ablation", "zero_shot_layers", "cross_domain")


def test_rows_and_sweeps_are_up_to_date_with_axes_yaml(capsys):
    assert GENERATE.main(["--check"]) == 0, capsys.readouterr().out


def test_check_reports_a_row_edited_by_hand(tmp_path, monkeypatch):
    row = ROWS[0]
    copy = {path: text for path, text in GENERATE.outputs().items()}
    edited = copy[EXPERIMENTS / row.path].replace('"1-24"', '"1-23"')
    assert edited != copy[EXPERIMENTS / row.path]
    monkeypatch.setattr(GENERATE, "outputs", lambda axes=None: {**copy, EXPERIMENTS / row.path: edited})
    assert GENERATE.main(["--check"]) == 1


def test_no_hand_written_row_on_an_axis():
    generated = {row.path for row in ROWS}
    on_axes = {p.relative_to(EXPERIMENTS).as_posix() for d in AXIS_DIRS for p in (EXPERIMENTS / d).rglob("*.yaml")} | {
        p.relative_to(EXPERIMENTS).as_posix() for p in (EXPERIMENTS / "supplement").glob("finetune_*.yaml")
    }
    assert on_axes <= generated, sorted(on_axes - generated)


def test_finetune_rows_share_base_finetune():
    finetune = [row for row in ROWS if row.axis == "finetune"]
    assert len(finetune) == 10 and all("base/finetune.yaml" in row.extends for row in finetune)
    assert all(not {"model.lr", "model.weight_decay"} & set(row.settings) for row in finetune)
    assert {row.path for row in finetune if row.compose == ["scale/fsdp.yaml"]} == {
        f"supplement/finetune_{m}_1.2b_{h}.yaml" for m in ("pairwise", "multiview") for h in ("mlp", "moe")
    }


@pytest.mark.parametrize("row", ROWS, ids=[row.path for row in ROWS])
def test_cli_reads_each_row_as_its_axis_defines_it(row, synthetic_root, tmp_path, monkeypatch, index_cache):
    monkeypatch.chdir(tmp_path)
    set_fixture_env(monkeypatch, synthetic_root)
    config = EXPERIMENTS / row.path
    overrides = smoke_overrides(config, synthetic_root, tmp_path, index_cache)
    cli = build_cli(["-c", str(config), *overrides], run=False)
    for key, value in row.settings.items():
        group, field = key.split(".", 1)
        if f"--{key}=" in " ".join(overrides):
            continue  # the smoke run replaces it with the fixture's (e.g. test_split_file)
        assert str({"model": cli.model, "data": cli.datamodule}[group].hparams[field]) == str(value), key
    assert cli.datamodule.hparams["mode"] == row.coords.get("mode", "multiview")


BANKS = GENERATE.all_banks()


def test_every_bank_table_has_its_bank_files():
    paths = {bank.path for bank in BANKS}
    expected = {
        *(f"bank/layers_{m}_{d}.yaml" for m in ("pairwise", "multiview") for d in ("gibson", "hm3d")),
        *(f"bank/aggregator_{d}.yaml" for d in ("gibson", "hm3d")),
        *(f"bank/zero_shot_layers_{d}_{m}.yaml" for m in ("pairwise", "multiview") for d in ("gibson", "hm3d")),
        *(f"bank/regression_weight_{m}.yaml" for m in ("pairwise", "multiview")),
    }
    assert paths == expected
    on_disk = {p.relative_to(EXPERIMENTS).as_posix() for p in (EXPERIMENTS / "bank").glob("*.yaml")}
    assert on_disk == expected


@pytest.mark.parametrize("bank", BANKS, ids=[bank.path for bank in BANKS])
def test_each_bank_has_one_head_per_axis_value_as_its_row_sets_it(bank):
    """The heads as the model resolves them (test_experiment_configs runs each bank file)."""
    content = yaml.safe_load((EXPERIMENTS / bank.path).read_text())
    specs = resolve_bank(content["model"]["bank"], {})
    assert list(specs) == list(bank.heads)
    rows = {row.value: row for row in ROWS if row.axis == bank.axis}
    for name, keys in bank.heads.items():
        for key, value in keys.items():
            assert str(getattr(specs[name], key)) == str(value), (name, key)
        row = rows.get(name)  # the matching row file sets the same head keys
        if row is not None:
            for key, value in row.settings.items():
                assert str(getattr(specs[name], key.split(".", 1)[1])) == str(value), (name, key)
    assert content["extends"], bank.path
