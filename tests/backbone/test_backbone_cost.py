"""backbone/cost.py: the FLOP model, against counts made by hand for vggt-1b at 518 px."""

from __future__ import annotations

import pytest
import torch

from covis_lightning.backbone import build_aggregator
from covis_lightning.backbone.cost import aggregator_attention_flops, aggregator_flops, patch_stage_flops


def test_vggt_1b_flops_at_518_px_match_a_hand_count():
    with torch.device("meta"):
        model = build_aggregator("vggt-1b")
    c, n = 1024, 37 * 37
    dino_seq, seq = 1 + 4 + n, 5 + n
    linear = 2 * c * c * 12  # per token: qkv + proj + MLP (ratio 4)
    dino = 2 * n * c * 3 * 14 * 14 + 24 * (dino_seq * linear + 4 * dino_seq * dino_seq * c)
    frame = 2 * seq * linear + 4 * 2 * seq * seq * c
    global_ = 2 * seq * linear + 4 * 2 * seq * 2 * seq * c
    assert patch_stage_flops(model, 1, 518, 518) == pytest.approx(dino)
    assert aggregator_flops(model, 2, 518, 518, 24) == pytest.approx(2 * dino + 24 * (frame + global_))
    attention = 2 * 24 * 4 * dino_seq * dino_seq * c + 24 * (4 * 2 * seq * seq * c + 4 * 2 * seq * 2 * seq * c)
    assert aggregator_attention_flops(model, 2, 518, 518, 24) == pytest.approx(attention)
    assert attention / aggregator_flops(model, 2, 518, 518, 24) == pytest.approx(0.23, abs=0.005)
