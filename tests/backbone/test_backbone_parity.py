"""Parity tool (covis_lightning.backbone.parity) without the released code.

A "released" side is built from our own Aggregator behind the released API
(``forward(images) -> (output_list, patch_start_idx)``). A faithful copy must give 0 error,
and a perturbed one must be caught on the right layers.
"""

from __future__ import annotations

import pytest
import torch

from covis_lightning.backbone import Aggregator
from covis_lightning.backbone.parity import (
    CONFIGS,
    DEFAULT_TOLERANCES,
    ConfigResult,
    ParityError,
    compare_layers,
    failures,
    main,
    randomise,
    released_kwargs,
    render_table,
    run_config,
    transfer_weights,
)

TINY = CONFIGS["tiny"]


class ReleasedApi(Aggregator):
    """Our aggregator behind the released constructor and forward API."""

    def forward(self, images):
        out = super().forward(images, layers="all")
        return [out[layer] for layer in sorted(out)], self.num_special_tokens


def _pair(config=TINY):
    """(ours, released copy) with the same random weights, both in eval mode."""
    ours = Aggregator(**config.our_config()).eval()
    released = ReleasedApi(**released_kwargs(config.our_config(), ReleasedApi)).eval()
    randomise(ours, seed=0)
    transfer_weights(ours, released)
    return ours, released


def _images(dtype=torch.float32):
    return torch.rand(2, 3, 3, 56, 70, generator=torch.Generator().manual_seed(0)).to(dtype)


def _failed_layers(diffs, dtype):
    """The layers ``failures`` reports for one dtype's diffs, as strings."""
    lines = failures([ConfigResult(TINY, {}, 0, {dtype: diffs})], DEFAULT_TOLERANCES)
    return [line.split(" layer ")[1].split(":")[0] for line in lines]


@pytest.mark.parametrize("name", ["tiny", "tiny-global-first-aa-block2"])
def test_an_exact_copy_gives_zero_error_on_every_layer_and_passes(name):
    result = run_config(CONFIGS[name], ReleasedApi)
    assert set(result.diffs) == {torch.float32, torch.float64}
    for diffs in result.diffs.values():
        assert [d.layer for d in diffs] == [1, 2, 3, 4]
        assert all(d.rel_err == 0.0 and d.max_abs == 0.0 for d in diffs)
    assert failures([result], DEFAULT_TOLERANCES) == []
    assert render_table(result, DEFAULT_TOLERANCES).count("| yes |") == 4


def test_released_kwargs_come_from_our_config():
    config = CONFIGS["tiny-global-first"].our_config()
    kwargs = released_kwargs(config, ReleasedApi)
    assert kwargs["aa_order"] == ["global", "frame"]
    assert kwargs["patch_embed"] == "conv" and kwargs["embed_dim"] == 64 and kwargs["depth"] == 4
    assert "gradient_checkpointing" not in kwargs and "patch_embed_dims" not in kwargs
    with pytest.raises(ParityError, match="patch_embed_dims"):
        released_kwargs({**config, "patch_embed_dims": (64, 2, 4)}, ReleasedApi)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_a_changed_layerscale_fails_from_its_layer_on(dtype):
    ours, released = _pair()
    with torch.no_grad():
        released.global_blocks[2].ls2.gamma.mul_(1.01)  # layer 3's global block
    ours.to(dtype), released.to(dtype)
    diffs = compare_layers(ours, released, _images(dtype))
    assert [d.rel_err for d in diffs[:2]] == [0.0, 0.0]
    assert all(d.rel_err > 1e-4 for d in diffs[2:])
    assert _failed_layers(diffs, dtype) == ["3", "4"]


def test_swapped_special_token_slots_fail_every_layer():
    """Frame 0 taking the other frames' camera token (a slot bug) shows from layer 1 on."""
    ours, released = _pair()
    with torch.no_grad():
        released.camera_token.copy_(released.camera_token.flip(1))
    diffs = compare_layers(ours, released, _images())
    assert _failed_layers(diffs, torch.float32) == ["1", "2", "3", "4"]


def test_a_renamed_key_gives_one_error_listing_both_names():
    ours = Aggregator(**TINY.our_config())
    released = ReleasedApi(**released_kwargs(TINY.our_config(), ReleasedApi))
    released.camera_tok = released._parameters.pop("camera_token")
    with pytest.raises(ParityError) as info:
        transfer_weights(ours, released)
    message = str(info.value)
    assert "only in ours (1): camera_token" in message
    assert "only in released (1): camera_tok" in message


def test_a_vggt_src_without_vggt_is_a_clear_error_and_exit_2(tmp_path, capsys):
    assert main(["--vggt-src", str(tmp_path), "--configs", "tiny"]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path) in err and "no 'vggt' package" in err


def test_an_unknown_configuration_is_refused(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--configs", "tiny,nope"])
    assert info.value.code == 2
    assert "nope" in capsys.readouterr().err
