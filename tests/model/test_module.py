"""CoVisModel on the tiny backbone with random images (hand-made Batches, no DataModule, no Trainer)."""

import dataclasses
import logging

import pytest
import torch

from covis_lightning.data.batch import Batch
from covis_lightning.model.module import CoVisModel

IMAGES = torch.rand(2, 3, 3, 56, 56)
PAIRS = torch.tensor([[0, 0, 1], [0, 1, 2], [1, 0, 2]])


def trainable(model):
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def test_default_model_has_the_papers_parameter_count(caplog):
    with caplog.at_level(logging.WARNING), torch.device("meta"):
        moe = CoVisModel()  # vggt-1b, layers 1-24, MoE, full features
        standard = CoVisModel(head="standard")
    assert trainable(moe) == 7_494_146
    assert trainable(standard) == 5_396_481
    assert "RANDOMLY initialised" in caplog.text  # vggt-1b without weights is loud


@pytest.mark.parametrize("head,layers", [("moe", "all"), ("standard", "2-4"), ("single", "3")])
def test_forward_shapes_and_frozen_backbone(head, layers):
    model = CoVisModel(backbone="tiny", layers=layers, head=head).train()
    out = model(IMAGES, PAIRS)
    n_layers = len(model.layers)
    assert out.logit.shape == (3,) and out.alpha.shape == (n_layers, 3)
    torch.testing.assert_close(out.prob, torch.sigmoid(out.logit))
    out.logit.sum().backward()
    assert all(p.grad is None for p in model.backbone.parameters())
    assert model.embedder.projector[0].weight.grad is not None


def test_single_head_rejects_several_layers():
    with pytest.raises(ValueError, match="exactly one layer"):
        CoVisModel(backbone="tiny", layers="3-4", head="single")


def test_bad_layer_spec_names_the_field():
    with pytest.raises(ValueError, match="model.layers"):
        CoVisModel(backbone="tiny", layers="1-24")  # tiny has depth 4


def test_random_backbone_is_reproducible_across_global_seeds():
    torch.manual_seed(1)
    a = CoVisModel(backbone="tiny", layers="all")
    torch.manual_seed(2)
    b = CoVisModel(backbone="tiny", layers="all")
    for (name, pa), pb in zip(a.backbone.state_dict().items(), b.backbone.state_dict().values()):
        torch.testing.assert_close(pa, pb, msg=name)


def test_finetune_last_block_gets_gradients():
    model = CoVisModel(
        backbone="tiny", layers="4", head="single", finetune_blocks=1, lr=1e-5, weight_decay=1e-5
    ).train()
    model(IMAGES, PAIRS).logit.sum().backward()
    assert model.backbone.frame_blocks[3].attn.qkv.weight.grad is not None
    assert model.backbone.frame_blocks[0].attn.qkv.weight.grad is None
    everything = CoVisModel(backbone="tiny", layers="all", finetune_blocks="all")
    assert trainable(everything) > trainable(model)


def test_zero_shot_has_no_parameters_and_scores_in_unit_interval():
    model = CoVisModel(backbone="tiny", layers="2-4", head="zero_shot")
    assert trainable(model) == 0
    out = model(IMAGES, PAIRS)
    assert ((out.prob >= 0) & (out.prob <= 1)).all()
    assert out.layer_scores.shape == (3, 3)
    same = model(IMAGES[:, [0, 0]], torch.tensor([[0, 0, 1]]))
    torch.testing.assert_close(same.prob, torch.ones(1), atol=1e-5, rtol=0)  # identical views
    with pytest.raises(ValueError, match="zero_shot"):
        model.on_fit_start()
    with pytest.raises(ValueError, match="no parameters"):
        CoVisModel(backbone="tiny", layers="all", head="zero_shot", regression_weight=1.0)


def test_regression_branch_loss():
    model = CoVisModel(backbone="tiny", layers="all", regression_weight=0.5)
    out = model(IMAGES, PAIRS)
    assert out.strength is not None and out.strength.shape == (3,)
    batch = dataclasses.replace(
        Batch.from_tensors(IMAGES, PAIRS, label=torch.tensor([1.0, 0.0, 1.0])),
        strength=torch.tensor([0.3, float("nan"), 0.9]),
    )
    losses = model._losses(out, batch)
    target = torch.tensor([0.3, 0.0, 0.9])  # nan strength falls back to the label
    torch.testing.assert_close(losses["mse"], torch.mean((out.strength - target) ** 2))
    torch.testing.assert_close(losses["loss"], losses["bce"] + 0.5 * losses["mse"])


def test_unlabelled_pairs_are_ignored_by_the_loss():
    model = CoVisModel(backbone="tiny", layers="all")
    out = model(IMAGES, PAIRS)
    losses = model._losses(out, Batch.from_tensors(IMAGES, PAIRS, label=torch.tensor([1.0, float("nan"), 0.0])))
    expected = torch.nn.functional.binary_cross_entropy_with_logits(out.logit[[0, 2]], torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(losses["bce"], expected)


def test_patch_stage_reuse_gives_the_same_scores():
    model = CoVisModel(backbone="tiny", layers="all").eval()
    views = torch.rand(4, 3, 56, 56)
    pairs = [(0, 1), (0, 2), (1, 3), (2, 3)]
    images = torch.stack([views[[i, j]] for i, j in pairs])  # [4, 2, 3, H, W]
    batch = dataclasses.replace(
        Batch.from_tensors(images, torch.tensor([[b, 0, 1] for b in range(4)]), graph_name=["scene"] * 4),
        view_index=torch.tensor(pairs),
    )
    with torch.no_grad():
        cached = model(images, batch.pairs, patch_tokens=model._cached_patch_tokens(batch))
        plain = model(images, batch.pairs)
    assert len(model._patch_cache) == 4  # one patch-stage result per view, not per pair
    torch.testing.assert_close(cached.logit, plain.logit, atol=1e-5, rtol=1e-5)


def _checkpoint(model):
    ckpt = {"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams)}
    model.on_save_checkpoint(ckpt)
    return ckpt


def test_checkpoint_drops_frozen_backbone_and_reloads():
    model = CoVisModel(backbone="tiny", layers="all")
    ckpt = _checkpoint(model)
    assert not any(k.startswith("backbone.") for k in ckpt["state_dict"])
    fresh = CoVisModel(backbone="tiny", layers="all")
    fresh.on_load_checkpoint(ckpt)
    fresh.load_state_dict(ckpt["state_dict"], strict=True)
    with torch.no_grad():
        torch.testing.assert_close(fresh.eval()(IMAGES, PAIRS).logit, model.eval()(IMAGES, PAIRS).logit)


def test_finetuned_checkpoint_keeps_only_trained_backbone_blocks():
    model = CoVisModel(backbone="tiny", layers="all", finetune_blocks=1)
    keys = _checkpoint(model)["state_dict"].keys()
    backbone_keys = [k for k in keys if k.startswith("backbone.")]
    assert backbone_keys and all(".3." in k for k in backbone_keys)  # only the last block


@pytest.mark.parametrize("field,value", [("layers", "2-4"), ("pair_features", "simple"), ("head", "standard")])
def test_checkpoint_with_other_architecture_names_the_field(field, value):
    ckpt = _checkpoint(CoVisModel(backbone="tiny", layers="all"))
    other = CoVisModel(backbone="tiny", **{"layers": "all", field: value})
    with pytest.raises(ValueError, match=f"model.{field}"):
        other.on_load_checkpoint(ckpt)


def test_checkpoint_regression_weight_must_match_exactly_as_in_the_cli_merge():
    """identity.contradicts_checkpoint is the one rule: 0.5 vs 1.0 is another experiment, not just
    "regression branch on in both" (the CLI's --ckpt_path merge refuses the same pair)."""
    ckpt = _checkpoint(CoVisModel(backbone="tiny", layers="all", regression_weight=0.5))
    CoVisModel(backbone="tiny", layers="all", regression_weight=0.5).on_load_checkpoint(ckpt)  # no error
    with pytest.raises(
        ValueError, match=r"model.regression_weight=0.5 but the config says model.regression_weight=1.0"
    ):
        CoVisModel(backbone="tiny", layers="all", regression_weight=1.0).on_load_checkpoint(ckpt)


def test_checkpoint_missing_head_tensors_is_an_error():
    ckpt = _checkpoint(CoVisModel(backbone="tiny", layers="all"))
    del ckpt["state_dict"]["head.gate.0.weight"]
    with pytest.raises(ValueError, match="head.gate.0.weight"):
        CoVisModel(backbone="tiny", layers="all").on_load_checkpoint(ckpt)


def test_layers_all_and_range_are_the_same_setting():
    ckpt = _checkpoint(CoVisModel(backbone="tiny", layers="all"))
    CoVisModel(backbone="tiny", layers="1-4").on_load_checkpoint(ckpt)  # no error
