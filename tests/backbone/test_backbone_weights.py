"""load_aggregator_weights: round trips, wrappers, head skipping, clear failures."""

from __future__ import annotations

import builtins
import logging

import pytest
import torch
from safetensors.torch import save_file

from covis_lightning.backbone import WeightLoadError, build_aggregator, load_aggregator_weights


def _pair(preset="tiny-dinov2"):
    torch.manual_seed(0)
    src = build_aggregator(preset).eval()
    with torch.no_grad():
        src.camera_token.normal_()
    torch.manual_seed(1)
    dst = build_aggregator(preset).eval()
    return src, dst


def _full_checkpoint(module):
    """A VGGT-style flat state dict: aggregator.* plus head keys."""
    sd = {f"aggregator.{k}": v.clone() for k, v in module.state_dict().items()}
    sd["camera_head.trunk.weight"] = torch.zeros(3, 3)
    sd["depth_head.proj.weight"] = torch.zeros(2)
    sd["depth_head.proj.bias"] = torch.zeros(2)
    return sd


def _same_outputs(a, b):
    images = torch.rand(1, 2, 3, 28, 42)
    with torch.no_grad():
        out_a, out_b = a(images), b(images)
    for layer in out_a:
        torch.testing.assert_close(out_a[layer], out_b[layer], rtol=0, atol=0)


def test_safetensors_round_trip_skips_heads_and_logs_their_count(tmp_path, caplog):
    src, dst = _pair()
    save_file(_full_checkpoint(src), tmp_path / "model.safetensors")
    with caplog.at_level(logging.INFO, logger="covis_lightning.backbone.weights"):
        report = load_aggregator_weights(dst, tmp_path / "model.safetensors")
    assert report["skipped"] == 3 and report["loaded"] == len(src.state_dict())
    assert "skipped 3 non-aggregator keys" in caplog.text and "depth_head.*: 2" in caplog.text
    _same_outputs(src, dst)


@pytest.mark.parametrize("wrapper", [None, "model", "state_dict"])
def test_pt_round_trip_flat_or_wrapped(tmp_path, wrapper):
    src, dst = _pair("tiny")
    sd = _full_checkpoint(src)
    torch.save(sd if wrapper is None else {wrapper: sd, "epoch": 3}, tmp_path / "model.pt")
    load_aggregator_weights(dst, tmp_path / "model.pt")
    _same_outputs(src, dst)


def test_bare_state_dict_of_this_module_loads(tmp_path):
    src, dst = _pair()
    torch.save(src.state_dict(), tmp_path / "agg.pt")
    load_aggregator_weights(dst, str(tmp_path / "agg.pt"))
    _same_outputs(src, dst)


def test_meta_built_module_is_materialised_by_the_load(tmp_path):
    src, _ = _pair()
    save_file(_full_checkpoint(src), tmp_path / "model.safetensors")
    with torch.device("meta"):
        dst = build_aggregator("tiny-dinov2")
    load_aggregator_weights(dst, tmp_path / "model.safetensors")
    assert not any(t.is_meta for t in list(dst.parameters()) + list(dst.buffers()))
    _same_outputs(src, dst.eval())
    built = build_aggregator("tiny-dinov2", weights=tmp_path / "model.safetensors").eval()
    _same_outputs(src, built)


def test_renamed_and_reshaped_keys_fail_with_one_message_naming_them(tmp_path):
    src, dst = _pair()
    sd = _full_checkpoint(src)
    sd["aggregator.frame_blocks.1.attn.qkv.wieght"] = sd.pop("aggregator.frame_blocks.1.attn.qkv.weight")
    sd["aggregator.camera_token"] = torch.zeros(1, 2, 1, 32)
    save_file(sd, tmp_path / "bad.safetensors")
    with pytest.raises(WeightLoadError) as info:
        load_aggregator_weights(dst, tmp_path / "bad.safetensors")
    text = str(info.value)
    assert "missing keys (1): frame_blocks.1.attn.qkv.weight" in text
    assert "unexpected keys (1): frame_blocks.1.attn.qkv.wieght" in text
    assert "camera_token (checkpoint (1, 2, 1, 32), module (1, 2, 1, 64))" in text
    assert "bad.safetensors" in text


def test_missing_file_and_missing_hub_client_get_clear_errors(tmp_path, monkeypatch):
    _, dst = _pair("tiny")
    with pytest.raises(WeightLoadError, match="weights file not found: .*nope.safetensors"):
        load_aggregator_weights(dst, tmp_path / "nope.safetensors")
    real_import = builtins.__import__

    def no_hub(name, *args, **kwargs):
        if name.startswith("huggingface_hub"):
            raise ImportError("no module named huggingface_hub")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_hub)
    with pytest.raises(WeightLoadError, match="pip install huggingface_hub"):
        load_aggregator_weights(dst, "facebook/VGGT-1B")
