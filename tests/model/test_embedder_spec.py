"""The view embedder's block order, written out from the spec (the authors' research code as
described in the project's Co-VGGT head notes):

    kv  = LayerNorm(Linear(tokens))                 projector, C_proj = 256
    a   = MultiheadAttention(q = learned queries, k = v = kv)
    out = LayerNorm(a + q)                          the only norm of the summariser
    out = out + FFN(out)                            FFN = Linear(256 -> 512), GELU, Linear(512 -> 256); no final norm

The reference below applies the module's own parameters in that order, so any reordering (a norm
moved after the FFN, a missing residual, a final norm) changes the output."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from covis_lightning.model.embedder import ViewEmbedder


def _spec_forward(m: ViewEmbedder, tokens: torch.Tensor) -> torch.Tensor:
    b, s, p, c = tokens.shape
    linear, norm = m.projector
    kv = F.layer_norm(
        F.linear(tokens.reshape(b * s, p, c), linear.weight, linear.bias), (m.proj_dim,), norm.weight, norm.bias
    )
    q = m.queries.unsqueeze(0).expand(b * s, -1, -1)
    attended, _ = m.attn(q, kv, kv, need_weights=False)
    out = F.layer_norm(attended + q, (m.proj_dim,), m.attn_norm.weight, m.attn_norm.bias)
    first, act, second = m.ffn
    out = out + F.linear(act(F.linear(out, first.weight, first.bias)), second.weight, second.bias)
    return out.reshape(b, s, m.num_queries * m.proj_dim)


def test_block_order_matches_the_spec():
    torch.manual_seed(0)
    m = ViewEmbedder(in_dim=48, proj_dim=16, num_queries=3, num_heads=4).eval()
    with torch.no_grad():  # non-trivial norm parameters, so a moved norm cannot hide behind identity affine
        for norm in (m.projector[1], m.attn_norm):
            norm.weight.uniform_(0.5, 1.5)
            norm.bias.uniform_(-0.5, 0.5)
    tokens = torch.randn(2, 3, 7, 48)
    with torch.no_grad():
        torch.testing.assert_close(m(tokens), _spec_forward(m, tokens), atol=1e-5, rtol=1e-5)


def test_layer_types_and_sizes_match_the_spec():
    m = ViewEmbedder(in_dim=2048)
    assert [type(x) for x in m.projector] == [nn.Linear, nn.LayerNorm]
    assert (m.projector[0].in_features, m.projector[0].out_features) == (2048, 256)
    assert m.queries.shape == (8, 256) and m.attn.num_heads == 4 and m.attn.embed_dim == 256
    assert [type(x) for x in m.ffn] == [nn.Linear, nn.GELU, nn.Linear]
    assert (m.ffn[0].in_features, m.ffn[0].out_features, m.ffn[2].out_features) == (256, 512, 256)
    norms = [name for name, module in m.named_modules() if isinstance(module, nn.LayerNorm)]
    assert norms == ["projector.1", "attn_norm"]  # no norm after the FFN
    assert m.out_dim == 2048
