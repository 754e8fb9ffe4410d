"""The FLOP model (backbone/cost.py) by hand: one block = its GEMMs + the two attention products."""

from covis_lightning.backbone.cost import attention_flops, block_flops, block_linear_flops


def test_block_flops_is_gemms_plus_attention_by_hand():
    # 10 tokens of width 4, MLP ratio 4: qkv (3) + proj (1) + MLP (2 x 4) = 12 dim x dim GEMMs
    assert block_linear_flops(10, 4) == 2 * 10 * 4 * 4 * 12 == 3840
    assert attention_flops(10, 5, 4) == 4 * 10 * 5 * 4 == 800  # QK^T and AV over sequences of 5
    assert block_flops(10, 5, 4) == 3840 + 800
    assert block_flops(10, 5, 4, mlp_ratio=2.0) == 2 * 10 * 4 * 4 * 8 + 800
