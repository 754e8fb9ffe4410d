"""Aggregator: key layout, faithfulness to a naive spec re-statement, early exit, slots."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from backbone_helpers import reference_aggregator

from covis_lightning.backbone import build_aggregator

TSV = Path(__file__).resolve().parents[1] / "fixtures" / "specs" / "vggt_1b_aggregator_keys.tsv"
TINY_DINO = dict(depth=2, heads=4)


def _randomise_special(model):
    """Released init puts the special tokens at ~1e-6; make them matter in tests."""
    with torch.no_grad():
        model.camera_token.normal_()
        model.register_token.normal_()
        for module in model.modules():
            if hasattr(module, "gamma"):
                module.gamma.uniform_(0.5, 1.5)
        if hasattr(model.patch_embed, "cls_token"):
            model.patch_embed.cls_token.normal_()
            model.patch_embed.register_tokens.normal_()
    return model


def _model(preset="tiny", seed=0, **kw):
    torch.manual_seed(seed)
    return _randomise_special(build_aggregator(preset, **kw)).eval()


def test_vggt_1b_layout_matches_the_released_keys_on_meta_device():
    expected = {}
    for line in TSV.read_text().splitlines():
        if line.strip():
            key, shape = line.split("\t")
            expected[key.removeprefix("aggregator.")] = tuple(int(s) for s in shape.split(","))
    with torch.device("meta"):
        model = build_aggregator("vggt-1b")
    got = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert set(got) == set(expected), sorted(set(got) ^ set(expected))[:10]
    assert got == expected
    assert sum(v.numel() for v in model.state_dict().values()) == 909_112_320
    assert (model.depth, model.embed_dim, model.out_dim, model.num_special_tokens) == (24, 1024, 2048, 5)
    # The supplement's fine-tuning rows are expressible: last k layers, or everything.
    per_layer = 2 * 12_598_528
    assert model.set_trainable_blocks(3) == 3 * per_layer
    assert model.set_trainable_blocks("all") == 909_112_320 - 1024  # mask_token stays frozen
    assert model.set_trainable_blocks(0) == 0


@pytest.mark.parametrize(
    "preset,dino,size,kw",
    [
        ("tiny", None, (56, 56), {}),
        ("tiny", None, (28, 42), {}),
        ("tiny-dinov2", TINY_DINO, (56, 56), {}),  # pretraining grid: stored pos_embed
        ("tiny-dinov2", TINY_DINO, (42, 70), {}),  # non-square: interpolated pos_embed
        ("tiny-dinov2", TINY_DINO, (28, 28), {}),  # square but smaller: antialiased downsizing
        ("tiny", None, (28, 42), dict(aa_order=("global", "frame"), aa_block_size=2)),
    ],
)
def test_every_layer_matches_the_naive_reference(preset, dino, size, kw):
    model = _model(preset, **kw)
    images = torch.rand(2, 3, 3, *size)
    sd = {k: v.double() for k, v in model.state_dict().items()}
    ref, _ = reference_aggregator(
        sd,
        images.double(),
        patch=14,
        heads=4,
        depth=model.depth,
        dino=dino,
        aa_order=model.aa_order,
        aa_block_size=model.aa_block_size,
    )
    with torch.no_grad():
        out32 = model(images)
        out64 = model.double()(images.double())
    assert sorted(out32) == list(range(1, model.depth + 1))
    for layer in out32:
        expected = ref[layer - 1]
        assert out32[layer].shape == (2, 3, 5 + (size[0] // 14) * (size[1] // 14), 128)
        assert out32[layer].dtype == torch.float32
        # float64 run: the same maths in the same order as the released code (RoPE cos/sin
        # taken in the token dtype), so only float64 rounding is left; float32: rounding only.
        torch.testing.assert_close(out64[layer], expected, rtol=1e-12, atol=1e-12)
        rel = (out32[layer].double() - expected).norm() / expected.norm()
        assert rel < 1e-5, (layer, float(rel))


def test_early_exit_equals_the_full_run_and_computes_nothing_deeper():
    model = _model()
    calls = []
    for kind in ("frame_blocks", "global_blocks"):
        for i, block in enumerate(getattr(model, kind)):
            block.register_forward_hook(lambda m, a, o, name=f"{kind}.{i}": calls.append(name))
    images = torch.rand(1, 2, 3, 28, 28)
    with torch.no_grad():
        full = model(images)
        calls.clear()
        part = model(images, layers=[1, 2])
    assert sorted(part) == [1, 2]
    assert calls == ["frame_blocks.0", "global_blocks.0", "frame_blocks.1", "global_blocks.1"]
    for layer in part:
        torch.testing.assert_close(part[layer], full[layer], rtol=0, atol=0)
    # A generator consumer that stops early also stops the computation.
    calls.clear()
    it = model.iter_layers(images, "1-4")
    layer, _ = next(it)
    assert layer == 1 and calls == ["frame_blocks.0", "global_blocks.0"]


def test_drop_special_tokens_removes_exactly_the_first_five():
    model = _model()
    images = torch.rand(1, 2, 3, 28, 42)
    with torch.no_grad():
        kept = model(images, layers="2")
        dropped = model(images, layers="2", drop_special_tokens=True)
    assert dropped[2].shape == (1, 2, 6, 128)
    torch.testing.assert_close(dropped[2], kept[2][:, :, 5:], rtol=0, atol=0)


def test_frame_zero_and_other_frames_use_different_special_token_slots():
    model = _model()
    frame = torch.rand(1, 1, 3, 28, 28)
    images = frame.expand(1, 3, 3, 28, 28).contiguous()  # three identical frames
    with torch.no_grad():
        out = model(images, layers="4")[4]
        # Frames 1 and 2 share slot 1: identical inputs give identical outputs ...
        torch.testing.assert_close(out[0, 1], out[0, 2], rtol=1e-5, atol=1e-5)
        # ... frame 0 uses slot 0, which differs.
        assert (out[0, 0] - out[0, 1]).abs().max() > 1e-2
        # Make the slots equal: the difference must vanish.
        model.camera_token[:, 0] = model.camera_token[:, 1]
        model.register_token[:, 0] = model.register_token[:, 1]
        same = model(images, layers="4")[4]
    torch.testing.assert_close(same[0, 0], same[0, 1], rtol=1e-5, atol=1e-5)


def test_non_multiple_of_patch_input_gets_a_clear_error():
    model = _model()
    with pytest.raises(ValueError, match=r"30x28 is not a multiple of the patch size 14"):
        model(torch.rand(1, 2, 3, 30, 28))
    with pytest.raises(ValueError, match=r"\[B, S, 3, H, W\]"):
        model(torch.rand(1, 2, 4, 28, 28))
    with pytest.raises(ValueError, match=r"outside 1..4"):
        model(torch.rand(1, 2, 3, 28, 28), layers="3-5")


def test_pair_reuse_equals_naive_per_pair_runs():
    model = _model("tiny-dinov2")
    views = torch.rand(4, 3, 28, 42)
    pairs = torch.tensor([[0, 1], [0, 2], [1, 3], [2, 3], [3, 0]])
    calls = []
    model.patch_embed.register_forward_hook(lambda m, a, o: calls.append(a[0].shape[0]))
    got = {}
    with torch.no_grad():
        for chunk, layer, tokens in model.iter_pair_layers(views, pairs, layers="2-3", chunk_size=2):
            for offset, index in enumerate(range(chunk.start, chunk.stop)):
                got[(index, layer)] = tokens[offset]
        assert calls == [4]  # the DINOv2 stage ran once, on the 4 views
        for index, (i, j) in enumerate(pairs.tolist()):
            naive = model(views[[i, j]].unsqueeze(0), layers="2-3")
            for layer in (2, 3):
                torch.testing.assert_close(got[(index, layer)], naive[layer][0], rtol=1e-5, atol=1e-5)
    assert len(got) == 2 * len(pairs)


def test_global_attention_is_a_row_stochastic_matrix_matching_the_reference():
    model = _model("tiny")
    images = torch.rand(1, 2, 3, 28, 28)
    with torch.no_grad():
        probs = model.global_attention(images, layer=3)
    assert probs.shape == (1, 2 * 9, 2 * 9)
    torch.testing.assert_close(probs.sum(-1), torch.ones(1, 18), rtol=1e-5, atol=1e-5)
    sd = {k: v.double() for k, v in model.state_dict().items()}
    _, ref_attn = reference_aggregator(sd, images.double(), patch=14, heads=4, depth=4)
    torch.testing.assert_close(probs.double(), ref_attn[2], rtol=1e-4, atol=1e-5)
    assert model.global_blocks[2].attn.captured_probs is None  # nothing kept afterwards


def test_frozen_use_builds_no_graph_and_finetuning_trains_the_last_blocks():
    model = _model().freeze()
    assert not model.training and not any(p.requires_grad for p in model.parameters())
    out = model(torch.rand(1, 2, 3, 28, 28), layers="4")[4]
    assert out.grad_fn is None and not out.requires_grad

    count = model.set_trainable_blocks(1)
    per_block = sum(p.numel() for p in model.frame_blocks[3].parameters())
    assert count == 2 * per_block
    model.train()
    out = model(torch.rand(1, 2, 3, 28, 28), layers="4")[4]
    out.square().mean().backward()
    assert model.global_blocks[3].attn.qkv.weight.grad is not None
    assert model.frame_blocks[2].attn.qkv.weight.grad is None
    with pytest.raises(ValueError, match="0..4"):
        model.set_trainable_blocks(5)


def test_gradient_checkpointing_gives_the_same_gradients():
    images = torch.rand(1, 2, 3, 28, 28)
    grads = []
    for flag in (False, True):
        model = _model("tiny-dinov2", gradient_checkpointing=flag).train()
        model.set_trainable_blocks("all")
        model(images, layers="4")[4].square().mean().backward()
        grads.append([p.grad.clone() for p in model.parameters() if p.grad is not None])
    assert len(grads[0]) == len(grads[1]) > 0
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


def test_gradients_through_the_graph_path_match_the_reference_in_float64():
    # The graph path (fine-tuning) shares the in-place RoPE with the frozen path: its
    # backward must still be exact. Reference gradients come from plain autograd over
    # the spec re-statement.
    model = _model("tiny-dinov2").double().train()
    model.set_trainable_blocks("all")
    images = torch.rand(1, 2, 3, 28, 42, dtype=torch.float64)
    model(images, layers="3")[3].square().sum().backward()

    sd = {k: v.detach().clone().requires_grad_(v.is_floating_point()) for k, v in model.state_dict().items()}
    ref, _ = reference_aggregator(sd, images, patch=14, heads=4, depth=3, dino=TINY_DINO)
    ref[2].square().sum().backward()
    named = dict(model.named_parameters())
    checked = 0
    for key, param in named.items():
        if param.grad is None:
            continue
        # pos_embed is resized in float32 by design (as the released code): fp32 level.
        tol = 1e-6 if key.endswith("pos_embed") else 1e-10
        torch.testing.assert_close(param.grad, sd[key].grad, rtol=tol, atol=tol * 1e-2, msg=key)
        checked += 1
    assert checked > 40


def test_lean_no_grad_path_equals_the_graph_path_and_never_touches_its_input():
    model = _model("tiny-dinov2")
    images = torch.rand(2, 3, 3, 28, 42)
    with torch.no_grad():
        lean = model(images)
    model.requires_grad_(True)
    graph = model(images)
    assert all(out.requires_grad for out in graph.values())
    for layer in lean:
        torch.testing.assert_close(graph[layer].detach(), lean[layer], rtol=1e-6, atol=1e-6)

    block = model.frame_blocks[0]
    x = torch.randn(2, 11, 64)
    before = x.clone()
    with torch.no_grad():
        block(x)
    assert torch.equal(x, before)
