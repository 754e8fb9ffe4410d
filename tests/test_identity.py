"""One "same experiment" rule (covis_lightning.identity): every architecture field, values by meaning."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest
import torch

from covis_lightning.errors import ConfigError
from covis_lightning.identity import (
    ARCHITECTURE_FIELDS,
    CHECKPOINT_FIELDS,
    DATA_FIELDS,
    INIT_FIELDS,
    contradicts_checkpoint,
    init_contradiction,
    mismatch,
    normalised,
    resolve_last_checkpoint,
    same_value,
)


def test_layer_specs_compare_as_layer_lists_on_the_backbone_depth():
    assert same_value("layers", "all", "1-24", "vggt-1b") and same_value("layers", "all", [*range(1, 25)], "vggt-1b")
    assert same_value("layers", "14-24", ["14-24"], "vggt-1b")
    assert not same_value("layers", "all", "1-23", "vggt-1b")
    assert same_value("layers", "all", "1-4", "tiny") and not same_value("layers", "all", "1-24", "tiny")


def test_numbers_and_nested_bank_specs_by_meaning():
    assert same_value("finetune_blocks", "2", 2) and not same_value("finetune_blocks", "all", 24)
    a = {"l24": {"layers": "24", "pair_features": "full"}, "all": {"layers": "all"}}
    b = {"all": {"layers": "1-24"}, "l24": {"pair_features": "full", "layers": 24}}
    assert same_value("bank", a, b, "vggt-1b") and normalised("bank", a, "vggt-1b") == normalised("bank", b, "vggt-1b")


def test_every_architecture_field_counts():
    """The old resume rule checked 6 of them, as strings: e.g. num_queries was never compared."""
    saved = {
        "backbone": "tiny",
        "layers": "all",
        "head": "moe",
        "pair_features": "full",
        "proj_dim": 32,
        "num_queries": 2,
        "summary_heads": 2,
        "drop_special_tokens": False,
        "zero_shot_pooling": "mean",
        "finetune_blocks": 0,
        "bank": None,
    }
    assert set(saved) == set(ARCHITECTURE_FIELDS)
    assert mismatch(saved, dict(saved, layers="1-4"), ARCHITECTURE_FIELDS, "tiny") is None
    for field, other in (("num_queries", 4), ("summary_heads", 4), ("drop_special_tokens", True), ("bank", {"a": {}})):
        assert mismatch(saved, dict(saved, **{field: other}), ARCHITECTURE_FIELDS, "tiny").startswith(f"{field}=")
    assert "mode" in DATA_FIELDS and mismatch({"mode": "pairwise"}, {"mode": "multiview"}, DATA_FIELDS, None)


# One saved run, every field set; the value each field takes in the "other" run.
SAVED_MODEL = {
    "backbone": "tiny",
    "layers": "all",
    "head": "moe",
    "pair_features": "full",
    "proj_dim": 32,
    "num_queries": 2,
    "summary_heads": 2,
    "drop_special_tokens": False,
    "zero_shot_pooling": "mean",
    "finetune_blocks": 0,
    "bank": None,
}
SAVED_DATA = {
    "mode": "pairwise",
    "train_roots": ["data/gvgg"],
    "val_roots": ["data/gvgg"],
    "test_roots": ["data/gvgg"],
    "split_file": "splits/a.json",
    "protocol": "research",
    "regression_target": "paper",
}
OTHER = {
    ("model", "backbone"): "vggt-1b",
    ("model", "layers"): "1-3",
    ("model", "head"): "standard",
    ("model", "pair_features"): "simple",
    ("model", "proj_dim"): 64,
    ("model", "num_queries"): 4,
    ("model", "summary_heads"): 4,
    ("model", "drop_special_tokens"): True,
    ("model", "zero_shot_pooling"): "mean_max",
    ("model", "finetune_blocks"): 2,
    ("model", "bank"): {"a": {"layers": "2"}},
    ("data", "mode"): "multiview",
    ("data", "train_roots"): ["data/hvgg"],
    ("data", "val_roots"): ["data/hvgg"],
    ("data", "test_roots"): ["data/hvgg"],
    ("data", "split_file"): "splits/b.json",
    ("data", "protocol"): "benchmark",
    ("data", "regression_target"): "authors_code",
}


def test_the_identity_field_lists_in_full():
    """Dropping a field would let `--ckpt_path last` resume a run of other data or another head."""
    assert ARCHITECTURE_FIELDS == tuple(SAVED_MODEL)
    assert DATA_FIELDS == tuple(SAVED_DATA)


def test_a_checkpoint_binds_the_architecture_and_the_regression_weight_exactly():
    """The one comparison of the model's load check and the CLI's --ckpt_path merge."""
    assert CHECKPOINT_FIELDS == (*ARCHITECTURE_FIELDS, "regression_weight")
    assert contradicts_checkpoint("regression_weight", 0.5, 1.0) and not contradicts_checkpoint(
        "regression_weight", 0.5, 0.5
    )
    assert not contradicts_checkpoint("layers", "all", "1-4", "tiny") and contradicts_checkpoint(
        "layers", "all", "2-4", "tiny"
    )
    assert not contradicts_checkpoint("lr", 1e-4, 1e-5)  # a run-time setting never binds


def _last_ckpt_for(tmp_path, model: dict, data: dict):
    config = {"checkpoint": {"dirpath": str(tmp_path)}, "model": model, "data": data}
    return resolve_last_checkpoint(config)


@pytest.mark.parametrize("section,field", list(OTHER), ids=[f"{s}.{f}" for s, f in OTHER])
def test_a_run_differing_in_any_one_field_is_another_experiment(tmp_path, section, field, caplog):
    torch.save({"hyper_parameters": SAVED_MODEL, "datamodule_hyper_parameters": SAVED_DATA}, tmp_path / "last.ckpt")
    assert _last_ckpt_for(tmp_path, dict(SAVED_MODEL), dict(SAVED_DATA)) == tmp_path / "last.ckpt"
    model, data = dict(SAVED_MODEL), dict(SAVED_DATA)
    (model if section == "model" else data)[field] = OTHER[(section, field)]
    with caplog.at_level(logging.INFO, logger="covis_lightning.identity"):
        assert _last_ckpt_for(tmp_path, model, data) is None
    assert f"skipping {tmp_path / 'last.ckpt'} ({section}.{field}=" in caplog.text


# --------------------------------------------------------------------------- where --ckpt_path last looks
def _save_run(path, model=SAVED_MODEL, data=SAVED_DATA, mtime=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"hyper_parameters": model, "datamodule_hyper_parameters": data}, path)
    if mtime is not None:
        os.utime(path, (mtime, mtime))
    return path


def _config(trainer, checkpoint=None):
    return {"trainer": trainer, "checkpoint": checkpoint, "model": dict(SAVED_MODEL), "data": dict(SAVED_DATA)}


CSV = "lightning.pytorch.loggers.CSVLogger"


def test_last_is_the_newest_run_of_this_experiment_in_the_loggers_folder(tmp_path, caplog):
    runs = tmp_path / "runs" / "covis"
    older = _save_run(runs / "version_0" / "checkpoints" / "last.ckpt", mtime=1_000)
    newer = _save_run(runs / "version_1" / "checkpoints" / "last.ckpt", mtime=2_000)
    other = _save_run(runs / "version_2" / "checkpoints" / "last.ckpt", dict(SAVED_MODEL, head="standard"), mtime=3_000)
    _save_run(runs / "version_3" / "checkpoints" / "best.ckpt", mtime=4_000)  # not a last.ckpt
    trainer = {"logger": {"class_path": CSV, "init_args": {"save_dir": str(tmp_path / "runs"), "name": "covis"}}}
    with caplog.at_level(logging.INFO, logger="covis_lightning.identity"):
        assert resolve_last_checkpoint(_config(trainer)) == newer
    assert f"skipping {other} (model.head='standard' there, 'moe' here)" in caplog.text
    assert f"--ckpt_path last -> {newer}" in caplog.text
    os.utime(older, (5_000, 5_000))
    assert resolve_last_checkpoint(_config(trainer)) == older


def test_wandb_runs_are_found_under_the_project_and_a_nameless_logger_under_lightning_logs(tmp_path):
    wandb = _save_run(tmp_path / "w" / "proj" / "abc123" / "checkpoints" / "last.ckpt")
    logger = {"class_path": "lightning.pytorch.loggers.WandbLogger", "init_args": {"save_dir": str(tmp_path / "w")}}
    logger["init_args"].update(project="proj", name="not-a-folder")
    assert resolve_last_checkpoint(_config({"logger": logger})) == wandb
    # several loggers: each one with init_args counts; no save_dir: the trainer's default_root_dir
    mine = _save_run(tmp_path / "root" / "mine" / "version_0" / "checkpoints" / "last.ckpt")
    loggers = [True, {"class_path": CSV, "init_args": {"name": "mine"}}]
    assert resolve_last_checkpoint(_config({"default_root_dir": str(tmp_path / "root"), "logger": loggers})) == mine
    # no name: lightning_logs
    plain = _save_run(tmp_path / "other" / "lightning_logs" / "version_0" / "checkpoints" / "last.ckpt")
    nameless = {"class_path": CSV, "init_args": {"save_dir": str(tmp_path / "other")}}
    assert resolve_last_checkpoint(_config({"logger": nameless})) == plain


def test_without_a_configured_logger_last_is_looked_for_under_default_root_dir(tmp_path, monkeypatch):
    lightning = _save_run(tmp_path / "lightning_logs" / "version_4" / "checkpoints" / "last.ckpt", mtime=1_000)
    assert resolve_last_checkpoint(_config({"default_root_dir": str(tmp_path), "logger": False})) == lightning
    flat = _save_run(tmp_path / "checkpoints" / "last.ckpt", mtime=2_000)  # logger=False: Lightning writes here
    assert resolve_last_checkpoint(_config({"default_root_dir": str(tmp_path)})) == flat
    monkeypatch.chdir(tmp_path)  # nothing configured at all: the current folder
    assert resolve_last_checkpoint(_config(None)) == Path("checkpoints") / "last.ckpt"
    os.utime(lightning, (3_000, 3_000))
    assert resolve_last_checkpoint(_config(None)) == Path("lightning_logs") / "version_4" / "checkpoints" / "last.ckpt"
    # a logger without save_dir, and no default_root_dir: under the current folder too
    named = _save_run(tmp_path / "named" / "version_0" / "checkpoints" / "last.ckpt", mtime=4_000)
    logger = {"class_path": CSV, "init_args": {"name": "named"}}
    assert resolve_last_checkpoint(_config({"logger": logger})) == named.relative_to(tmp_path)


def test_no_run_of_this_experiment_starts_from_scratch_naming_what_it_passed_over(tmp_path, caplog):
    trainer = {"logger": {"class_path": CSV, "init_args": {"save_dir": str(tmp_path), "name": "x"}}}
    with caplog.at_level(logging.WARNING, logger="covis_lightning.identity"):
        assert resolve_last_checkpoint(_config(trainer)) is None
    assert caplog.messages == [
        "--ckpt_path last: no last.ckpt from an earlier run of this config found; starting from scratch"
    ]
    other = _save_run(
        tmp_path / "x" / "version_0" / "checkpoints" / "last.ckpt", data=dict(SAVED_DATA, mode="multiview")
    )
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="covis_lightning.identity"):
        assert resolve_last_checkpoint(_config(trainer)) is None
    assert caplog.messages == [
        "--ckpt_path last: no last.ckpt from an earlier run of this config found; skipped 1 of another "
        f"experiment: {other} (data.mode='multiview' there, 'pairwise' here); starting from scratch"
    ]


@pytest.mark.parametrize("content,reason", [(b"", "(empty file; 0 bytes)"), (b"not a zip at all", "; 16 bytes)")])
def test_an_unreadable_last_checkpoint_stops_naming_it(tmp_path, content, reason):
    (tmp_path / "last.ckpt").write_bytes(content)
    with pytest.raises(ConfigError) as err:
        resolve_last_checkpoint(_config({}, {"dirpath": str(tmp_path)}))
    message = str(err.value)
    assert message.startswith(f"--ckpt_path last: {tmp_path / 'last.ckpt'} is not a readable checkpoint (")
    assert f"; {len(content)} bytes). Move it away" in message and message.endswith(
        "drop --ckpt_path to start from scratch"
    )
    assert reason in message and "\n" not in message


def test_a_field_absent_on_either_side_is_not_compared():
    """A checkpoint of an older version lacks newer fields; a namespace may lack a field: neither
    side's absence makes another experiment, and the fields after it are still compared."""
    saved = {"head": "moe", "proj_dim": 32}
    assert mismatch(saved, {"proj_dim": 32}, ("layers", "head", "proj_dim"), "tiny") is None
    assert mismatch(saved, {"proj_dim": 64}, ("layers", "head", "proj_dim"), "tiny") == "proj_dim=32 there, 64 here"
    namespace = type("Namespace", (), {"head": "standard"})()
    assert mismatch(saved, namespace, ("proj_dim", "head"), "tiny") == "head='moe' there, 'standard' here"


def test_layer_specs_that_do_not_parse_or_an_unknown_backbone_compare_as_written():
    assert normalised("layers", "25", "tiny") == 25 and normalised("layers", "1-99", "tiny") == "1-99"
    assert normalised("layers", "all", "no-such-backbone") == "all" and normalised("layers", None, "tiny") is None
    assert normalised("layers", "2-3", "tiny") == (2, 3) and normalised("num_queries", "4") == 4
    assert normalised("head", ["2", {"b": "x", "a": "3"}]) == [2, {"a": 3, "b": "x"}]
    assert list(normalised("bank", {"b": {}, "a": {}})) == ["a", "b"]
    assert normalised("bank", {2: {}, "a": {}}) == {"2": {}, "a": {}}  # keys of mixed types sort as text
    assert normalised("num_queries", "3", "tiny") == 3  # only "layers" is a layer spec
    assert normalised("layers", ["1-99", "all"], "tiny") == ["1-99", (1, 2, 3, 4)]  # element by element


def test_layers_of_the_saved_run_compare_on_its_backbone_depth(tmp_path):
    _save_run(tmp_path / "last.ckpt", dict(SAVED_MODEL, layers="all"))
    config = _config({}, {"dirpath": str(tmp_path)})
    config["model"]["layers"] = "1-4"  # "all" on the 4-layer tiny backbone
    assert resolve_last_checkpoint(config) == tmp_path / "last.ckpt"


def _unreadable_reason(tmp_path, monkeypatch=None, error=None) -> str:
    if error is not None:

        def refuse(*args, **kwargs):
            raise error

        monkeypatch.setattr("covis_lightning.identity.safe_torch_load", refuse)
    with pytest.raises(ConfigError) as err:
        resolve_last_checkpoint(_config({}, {"dirpath": str(tmp_path)}))
    return str(err.value).split("is not a readable checkpoint (", 1)[1].rsplit("; ", 1)[0]


def test_the_reason_an_unreadable_last_checkpoint_gives_is_the_safe_loaders_or_the_errors_first_sentence(
    tmp_path, monkeypatch
):
    path = tmp_path / "last.ckpt"
    # bytes torch cannot parse: checkpoints.safe_torch_load's short reason (never "could run code")
    path.write_bytes(b"not a zip at all")
    assert _unreadable_reason(tmp_path) == "not a torch file"
    path.write_bytes(b"PK\x03\x04 cut short")
    assert _unreadable_reason(tmp_path) == "damaged or truncated zip archive"
    # a checkpoint that carries pickled code: the safe loader's own one-line refusal
    torch.save({"hyper_parameters": Path("x")}, path)
    assert _unreadable_reason(tmp_path).startswith(f"checkpoint {path}: refused to load: it contains pickled")
    # an error without a message is named by its type
    assert _unreadable_reason(tmp_path, monkeypatch, OSError()) == "OSError"
    assert _unreadable_reason(tmp_path, monkeypatch, OSError("disk gone. Retry")) == "disk gone"


def test_a_head_started_from_a_file_shares_every_architecture_field_but_finetune_blocks():
    """model.init_head_from: the head tensors come from the file, so every field that shapes them must
    agree; finetune_blocks shapes the backbone (a frozen run's head may start a fine-tune)."""
    assert INIT_FIELDS == tuple(f for f in ARCHITECTURE_FIELDS if f != "finetune_blocks")
    saved = {"backbone": "tiny", "layers": "all", "head": "moe", "proj_dim": 32, "num_queries": 2, "finetune_blocks": 0}
    assert init_contradiction(saved, dict(saved, layers="1-4"), "tiny") is None  # "all" on 4 layers
    assert init_contradiction(saved, dict(saved, finetune_blocks=2), "tiny") is None
    assert init_contradiction(saved, dict(saved, proj_dim=64), "tiny") == "model.proj_dim=32 there, 64 here"
    assert init_contradiction(saved, dict(saved, head="standard", num_queries=4), "tiny") == (
        "model.head='moe' there, 'standard' here"  # the first contradicting field, in INIT_FIELDS order
    )
    # a field the file lacks (an older version) is not compared; one the config lacks reads as None
    assert init_contradiction({"proj_dim": 32}, {"proj_dim": 32, "summary_heads": 8}, "tiny") is None
    assert init_contradiction({"summary_heads": 2}, {}, "tiny") == "model.summary_heads=2 there, None here"


def test_a_folder_where_last_ckpt_should_be_stops_naming_it(tmp_path):
    (tmp_path / "last.ckpt").mkdir()
    with pytest.raises(ConfigError) as err:
        resolve_last_checkpoint(_config({}, {"dirpath": str(tmp_path)}))
    assert str(err.value) == (
        f"--ckpt_path last: {tmp_path / 'last.ckpt'} is a folder, not a checkpoint file (a sharded checkpoint? "
        "--ckpt_path reads single files: save with the strategy's state_dict_type: full). Move it away to resume "
        "from an older checkpoint, or drop --ckpt_path to start from scratch"
    )
