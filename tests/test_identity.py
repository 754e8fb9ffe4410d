"""One "same experiment" rule (covis_lightning.identity): every architecture field, values by meaning."""

from __future__ import annotations

from covis_lightning.identity import ARCHITECTURE_FIELDS, DATA_FIELDS, mismatch, normalised, same_value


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
