"""Unit tests of the head components on random token tensors (no backbone, no data)."""

import pytest
import torch

from covis_lightning.model import (
    CoVisHead,
    ViewEmbedder,
    gather_pair_features,
    pair_cosine,
    pair_feature_dim,
    pair_features,
    pool_tokens,
    zero_shot_probability,
)
from covis_lightning.model.experts import HeadDropout


def n_params(*modules):
    return sum(p.numel() for m in modules for p in m.parameters())


def test_default_parameter_count_matches_the_paper():
    embedder = ViewEmbedder(2048)
    moe = CoVisHead(pair_feature_dim("full", embedder.out_dim), num_layers=24, kind="moe")
    standard = CoVisHead(pair_feature_dim("full", embedder.out_dim), num_layers=24, kind="standard")
    assert n_params(embedder.projector) == 525_056
    assert n_params(embedder) - n_params(embedder.projector) == 528_640
    assert n_params(moe.gate) == 2_097_665  # gate MLP; the shared LN is counted with the expert
    assert n_params(moe.norm, moe.expert) == 4_342_785
    assert n_params(embedder, moe) == 7_494_146
    assert n_params(embedder, standard) == 5_396_481


def test_regression_branch_adds_one_expert_sized_mlp():
    embedder = ViewEmbedder(2048)
    head = CoVisHead(8192, num_layers=24, regression=True)
    assert n_params(head.regressor) == n_params(head.expert)
    assert 11.5e6 < n_params(embedder, head) < 12.5e6  # "about 12M" (supplement)


def test_embedder_shapes_and_token_count_independence():
    torch.manual_seed(0)
    embedder = ViewEmbedder(in_dim=32, proj_dim=16, num_queries=3, num_heads=4)
    out = embedder(torch.randn(2, 3, 11, 32))
    assert out.shape == (2, 3, 48)
    assert embedder(torch.randn(1, 2, 7, 32)).shape == (1, 2, 48)
    with pytest.raises(ValueError, match="32 channels"):
        embedder(torch.randn(1, 2, 7, 31))


def test_embedder_views_are_independent():
    """A view's embedding depends on its own tokens only (attention is per view)."""
    torch.manual_seed(0)
    embedder = ViewEmbedder(in_dim=8, proj_dim=8, num_queries=2, num_heads=2).eval()
    tokens = torch.randn(1, 2, 5, 8)
    changed = tokens.clone()
    changed[0, 1] = torch.randn(5, 8)
    a, b = embedder(tokens), embedder(changed)
    torch.testing.assert_close(a[0, 0], b[0, 0])
    assert not torch.allclose(a[0, 1], b[0, 1])


@pytest.mark.parametrize("kind,width", [("full", 4), ("simple", 2), ("product", 3), ("absolute", 3)])
def test_pair_features_layout(kind, width):
    e_i, e_j = torch.randn(5, 6), torch.randn(5, 6)
    f = pair_features(e_i, e_j, kind)
    assert f.shape == (5, width * 6) == (5, pair_feature_dim(kind, 6))
    torch.testing.assert_close(f[:, :6], e_i)
    torch.testing.assert_close(f[:, 6:12], e_j)
    if kind in ("full", "absolute"):
        torch.testing.assert_close(f[:, 12:18], (e_i - e_j).abs())
    if kind in ("full", "product"):
        torch.testing.assert_close(f[:, -6:], e_i * e_j)


def test_pair_features_unknown_kind():
    with pytest.raises(ValueError, match="pair_features"):
        pair_features(torch.randn(1, 2), torch.randn(1, 2), "concat")
    with pytest.raises(ValueError, match="pair_features"):
        pair_feature_dim("concat", 2)


def test_gather_pair_features_indexes_batch_and_views():
    emb = torch.arange(2 * 3 * 2, dtype=torch.float32).reshape(2, 3, 2)
    pairs = torch.tensor([[0, 0, 2], [1, 1, 2]])
    f = gather_pair_features(emb, pairs, "simple")
    torch.testing.assert_close(f, torch.cat([emb[[0, 1], [0, 1]], emb[[0, 1], [2, 2]]], dim=-1))


def test_moe_head_mixture_is_a_convex_combination():
    torch.manual_seed(0)
    head = CoVisHead(feature_dim=16, num_layers=3, kind="moe").eval()
    out = head(torch.randn(3, 7, 16))
    assert out.logit.shape == (7,) and out.alpha.shape == (3, 7) == out.layer_logits.shape
    torch.testing.assert_close(out.alpha.sum(0), torch.ones(7))
    torch.testing.assert_close(out.logit, (out.alpha * out.layer_logits).sum(0))
    assert out.strength_logit is None


def test_standard_head_averages_layer_logits_and_single_needs_one_layer():
    torch.manual_seed(0)
    head = CoVisHead(feature_dim=16, num_layers=4, kind="standard").eval()
    out = head(torch.randn(4, 5, 16))
    torch.testing.assert_close(out.logit, out.layer_logits.mean(0))
    assert head.gate is None
    single = CoVisHead(feature_dim=16, num_layers=1, kind="single").eval()
    out = single(torch.randn(1, 5, 16))
    torch.testing.assert_close(out.logit, out.layer_logits[0])
    with pytest.raises(ValueError, match="exactly one layer"):
        CoVisHead(feature_dim=16, num_layers=2, kind="single")
    with pytest.raises(ValueError, match=r"L=4"):
        head(torch.randn(3, 5, 16))


def test_head_defaults_and_wrong_inputs():
    """The paper's dropout 0.2 reaches every expert and regressor MLP (not the gate); an unknown
    head type and features that are not [L, P, F] are refused with their one message."""
    head = CoVisHead(feature_dim=8, num_layers=2, regression=True, expert_hidden=(6, 4))
    assert head.kind == "moe" and head.num_layers == 2
    for mlp in (head.expert, head.regressor):
        assert [m.p for m in mlp if isinstance(m, HeadDropout)] == [0.2, 0.2]
        assert [type(m).__name__ for m in mlp][:3] == ["Linear", "GELU", "HeadDropout"]
        assert [m.out_features for m in mlp if isinstance(m, torch.nn.Linear)] == [6, 4, 1]
    # the gate is an MLP (no dropout: its weights are read), not a linear map of the feature
    assert [type(m).__name__ for m in head.gate] == ["Linear", "GELU", "Linear"]
    assert CoVisHead(8, 2, dropout=0.35).expert[2].p == 0.35
    with pytest.raises(ValueError, match=r"^head must be one of moe, standard, single, got 'concat'$"):
        CoVisHead(feature_dim=8, num_layers=2, kind="concat")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^head='single' needs exactly one layer, got 2 layers$"):
        CoVisHead(feature_dim=8, num_layers=2, kind="single")
    with pytest.raises(ValueError, match=r"^head expects features \[L=2, P, F\], got \(2, 8\)$"):
        head(torch.randn(2, 8))  # the right L, but not three dimensions
    with pytest.raises(ValueError, match=r"got \(3, 5, 8\)$"):
        head(torch.randn(3, 5, 8))


def test_a_single_pair_keeps_its_shapes():
    """P = 1: the squeezes drop the feature axis only, never the pair axis."""
    torch.manual_seed(0)
    head = CoVisHead(feature_dim=8, num_layers=3, kind="moe", regression=True, expert_hidden=(4,)).eval()
    out = head(torch.randn(3, 1, 8))
    assert out.logit.shape == (1,) == out.strength_logit.shape
    assert out.alpha.shape == (3, 1) == out.layer_logits.shape
    torch.testing.assert_close(out.alpha.sum(0), torch.ones(1))


def test_head_dropout_draws_its_mask_from_its_generator():
    """With a generator, the mask is torch.rand(x.shape) >= p from that stream (in x's dtype),
    scaled by 1 / (1 - p); p = 1 drops everything (zeros, not 0/0); eval, p = 0 or no generator
    is nn.Dropout's own behaviour."""
    x = torch.randn(4, 6, dtype=torch.float64) + 3.0
    drop = HeadDropout(0.3).train()
    assert drop.p == 0.3 and drop.generator is None
    drop.generator = torch.Generator().manual_seed(5)
    mask = torch.rand(x.shape, generator=torch.Generator().manual_seed(5), dtype=torch.float64) >= 0.3
    torch.testing.assert_close(drop(x), x * mask / 0.7)
    # p equal to a drawn value: that element is kept (>=, not >)
    first = float(torch.rand((), generator=torch.Generator().manual_seed(7), dtype=torch.float64))
    edge = HeadDropout(first).train()
    edge.generator = torch.Generator().manual_seed(7)
    assert edge(torch.ones((), dtype=torch.float64)).item() == pytest.approx(1.0 / (1.0 - first))
    everything = HeadDropout(1.0).train()
    everything.generator = torch.Generator().manual_seed(0)
    assert everything(x).eq(0).all()
    # eval, p = 0 and no generator: nn.Dropout's path (identity, or torch's global stream)
    drop.eval()
    assert drop(x) is x or torch.equal(drop(x), x)
    none = HeadDropout(0.0).train()
    none.generator = torch.Generator().manual_seed(0)
    state = none.generator.get_state()
    torch.testing.assert_close(none(x), x)
    assert torch.equal(none.generator.get_state(), state)  # p = 0 draws nothing from the head's stream
    plain = HeadDropout(0.3).train()
    torch.manual_seed(11)
    expected = torch.nn.functional.dropout(x, 0.3, training=True)
    torch.manual_seed(11)
    torch.testing.assert_close(plain(x), expected)


def test_head_dropout_draws_its_mask_on_the_inputs_device(monkeypatch):
    """The mask is drawn where x lives (a CUDA head's mask on the GPU): on this CPU-only suite a
    spy on torch.rand sees the device asked for, which the CPU default would hide."""
    asked = []
    rand = torch.rand

    def spy(*args, **kwargs):
        asked.append(kwargs.get("device"))
        return rand(*args, **kwargs)

    drop = HeadDropout(0.5).train()
    drop.generator = torch.Generator().manual_seed(0)
    x = torch.ones(3, 2)
    monkeypatch.setattr(torch, "rand", spy)
    drop(x)
    assert asked == [x.device]


def test_regression_uses_the_same_gate():
    torch.manual_seed(0)
    head = CoVisHead(feature_dim=16, num_layers=3, kind="moe", regression=True).eval()
    x = torch.randn(3, 4, 16)
    out = head(x)
    per_layer = head.regressor(head.norm(x)).squeeze(-1)
    torch.testing.assert_close(out.strength_logit, (out.alpha * per_layer).sum(0))


def test_zero_shot_pools_tokens_not_channels():
    tokens = torch.randn(2, 3, 5, 4)
    assert pool_tokens(tokens, "mean").shape == (2, 3, 4)
    torch.testing.assert_close(pool_tokens(tokens, "mean"), tokens.mean(2))
    both = pool_tokens(tokens, "mean_max")
    assert both.shape == (2, 3, 8)
    torch.testing.assert_close(both[..., 4:], tokens.amax(2))
    with pytest.raises(ValueError, match="zero_shot_pooling"):
        pool_tokens(tokens, "max")


def test_zero_shot_probability_is_rescaled_mean_cosine():
    emb = torch.tensor([[[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]]])
    pairs = torch.tensor([[0, 0, 1], [0, 0, 2], [0, 0, 3]])
    cos = pair_cosine(emb, pairs)
    torch.testing.assert_close(cos, torch.tensor([1.0, -1.0, 0.0]))
    p = zero_shot_probability(torch.stack([cos, torch.zeros(3)]))
    torch.testing.assert_close(p, torch.tensor([0.75, 0.25, 0.5]))


def test_zero_shot_scores_are_cosines_of_non_unit_embeddings_whatever_their_scale():
    """Pooled VGGT features are far from unit length: the score is the cosine (angle only), not the
    dot product, which agrees with it on unit vectors alone."""
    g = torch.Generator().manual_seed(0)
    emb = torch.randn(2, 4, 16, generator=g) * 7.0 + 0.5
    assert (emb.norm(dim=-1) > 5).all()
    pairs = torch.tensor([[0, 0, 1], [0, 2, 3], [1, 0, 3], [1, 1, 2]])
    a, b = emb[pairs[:, 0], pairs[:, 1]].double(), emb[pairs[:, 0], pairs[:, 2]].double()
    expected = (a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1))
    torch.testing.assert_close(pair_cosine(emb, pairs), expected.float())
    scales = torch.rand(2, 4, 1, generator=g) * 100 + 0.01  # one positive factor per view
    torch.testing.assert_close(pair_cosine(emb * scales, pairs), pair_cosine(emb, pairs))
    # the whole zero-shot path: a layer's tokens scaled by any positive factor score the same
    tokens = [torch.randn(2, 4, 5, 8, generator=g) + 0.3, torch.randn(2, 4, 5, 8, generator=g)]
    for pooling in ("mean", "mean_max"):

        def score(layers, pooling=pooling):
            return zero_shot_probability(torch.stack([pair_cosine(pool_tokens(t, pooling), pairs) for t in layers]))

        torch.testing.assert_close(score([tokens[0] * 30.0, tokens[1] * 0.01]), score(tokens))


def test_zero_shot_cosine_is_computed_in_float32_and_holds_for_tiny_vectors():
    """bf16 backbone tokens are scored in float32 (bf16 rounds the cosine to 2-3 digits), and the
    cosine of short vectors is still the cosine (eps only guards a zero vector)."""
    g = torch.Generator().manual_seed(1)
    emb = torch.randn(1, 3, 64, generator=g)
    pairs = torch.tensor([[0, 0, 1], [0, 1, 2]])
    low = pair_cosine(emb.bfloat16(), pairs)
    assert low.dtype == torch.float32
    torch.testing.assert_close(low, pair_cosine(emb.bfloat16().float(), pairs), rtol=0, atol=0)
    assert pair_cosine(emb.double(), pairs).dtype == torch.float32
    torch.testing.assert_close(pair_cosine(emb * 1e-3, pairs), pair_cosine(emb, pairs))
    assert pair_cosine(torch.zeros(1, 2, 4), torch.tensor([[0, 0, 1]])).tolist() == [0.0]


def test_zero_shot_probability_stays_in_the_unit_interval_when_rounding_overshoots():
    """cosine_similarity may return 1 + a few ulp (or -1 - ...): p is still a probability."""
    p = zero_shot_probability(torch.tensor([[1.25, -1.25, 0.5]]))
    assert p.tolist() == [1.0, 0.0, 0.75]
