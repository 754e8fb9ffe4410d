"""Transformer building blocks shared by the DINOv2 stage and the frame/global blocks.

Module and parameter names follow the released VGGT code so that its state dict loads
strictly (``norm1``, ``attn.qkv``, ``attn.q_norm``, ``ls1.gamma``, ``mlp.fc1`` ...).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .rope import Rope


class LayerScale(nn.Module):
    """Per-channel residual scaling ``x * gamma``."""

    def __init__(self, dim: int, init_values: float) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init_values)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


def records_graph(module: nn.Module, x: torch.Tensor) -> bool:
    """True when this call builds an autograd graph, so intermediates must not be reused
    in place (the frozen backbone and frozen blocks of a fine-tune run take the lean path)."""
    if not torch.is_grad_enabled():
        return False
    return x.requires_grad or any(p.requires_grad for p in module.parameters())


def _onednn_linear_op():
    """oneDNN's linear with post-ops (``torch.ops.mkldnn._linear_pointwise``), or None where
    this torch build has no oneDNN or its oneDNN cannot run it in bf16 (checked once)."""
    if not torch.backends.mkldnn.is_available():
        return None
    try:
        return usable_bf16_linear(torch.ops.mkldnn._linear_pointwise)
    except (AttributeError, RuntimeError):
        return None


def usable_bf16_linear(op):
    """``op`` if one tiny bf16 call with a GELU post-op gives F.linear's answer, else None (a
    build whose oneDNN lacks bf16 kernels, e.g. some ARM builds, then keeps F.linear)."""
    x = torch.linspace(-2, 2, 8).view(2, 4)
    weight, bias = torch.eye(4), torch.full((4,), 0.5)
    try:
        with torch.inference_mode():
            out = op(x.bfloat16(), weight.bfloat16(), bias.bfloat16(), "gelu", [], "none")
    except (RuntimeError, NotImplementedError):
        return None
    expected = F.gelu(x + 0.5)
    return op if out.shape == expected.shape and torch.allclose(out.float(), expected, atol=2e-2) else None


_ONEDNN_LINEAR = _onednn_linear_op()


def linear(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, gelu: bool = False, inplace: bool = False
) -> torch.Tensor:
    """``F.linear(x, weight, bias)``, then exact GELU if ``gelu``: the one way every block projects.

    A frozen bf16 backbone on a CPU takes oneDNN's linear with the bias add and the GELU
    as post-ops of the GEMM: one pass over the output instead of three (PyTorch's CPU
    addmm first copies the broadcast bias into the output; GELU is another sweep), and
    GELU of the fp32 accumulator before the one rounding to bf16. fp32, CUDA and any call
    that records an autograd graph (the op has no backward) take ``F.linear`` and
    ``F.gelu``: the released maths, kernel for kernel. ``inplace`` runs that GELU in place
    (no-autograd path only: GELU's backward needs its input).
    """
    if (
        _ONEDNN_LINEAR is not None
        and weight.dtype == torch.bfloat16
        and x.dtype == torch.bfloat16
        and x.device.type == "cpu"
        and torch.backends.mkldnn.enabled  # a user who turned oneDNN off gets F.linear
        and not torch.compiler.is_compiling()  # inductor cannot lower the op; it fuses by itself
        and not (torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad))
    ):
        # algorithm "none" = erf GELU (F.gelu's default); "" for no post-op
        return _ONEDNN_LINEAR(x, weight, bias, "gelu" if gelu else "none", [], "none" if gelu else "")
    out = F.linear(x, weight, bias)
    if not gelu:
        return out
    return torch.ops.aten.gelu_(out) if inplace else F.gelu(out)


class Mlp(nn.Module):
    """fc1 -> exact GELU -> fc2."""

    def __init__(self, dim: int, hidden: int, bias: bool = True) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden, bias=bias)
        self.fc2 = nn.Linear(hidden, dim, bias=bias)

    def forward(self, x: torch.Tensor, inplace: bool = False) -> torch.Tensor:
        """``inplace`` applies GELU over fc1's output in place (no-autograd path only:
        GELU's backward needs its input)."""
        hidden = linear(x, self.fc1.weight, self.fc1.bias, gelu=True, inplace=inplace)
        return linear(hidden, self.fc2.weight, self.fc2.bias)


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """softmax(q k^T / sqrt(D)) v for [B, H, N, D] views of [B, N, H, D] tensors.

    The one attention kernel of every block, on every device: PyTorch's SDPA (CPU flash
    attention with fp32 softmax statistics in bf16; flash / memory-efficient kernels on
    CUDA). benchmarks/backbone.py measured the alternatives inside the vggt-1b forward
    (contiguous heads-major copies, head-chunked bf16 bmm -> fp32 softmax -> bf16 bmm,
    query chunks; benchmarks/RESULTS.md) and none was faster within tolerance.
    """
    return F.scaled_dot_product_attention(q, k, v)


class Attention(nn.Module):
    """Multi-head self-attention with a fused qkv projection, optional qk-norm and 2D RoPE.

    x [B, N, C] -> [B, N, C]. q, k and v are projected separately from thirds of the fused
    ``qkv`` weight (same key as the released code) into [B, N, H, D] tensors: rows are
    contiguous, so qk-norm needs no copy, RoPE rotates them in place, and
    ``F.scaled_dot_product_attention`` (scale 1/sqrt(head_dim), no mask), given [B, H, N, D]
    views, writes its output in [B, N, H, D] order, so merging the heads is a view.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        qkv_bias: bool = True,
        proj_bias: bool = True,
        qk_norm: bool = False,
        norm_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        if dim % num_heads != 0:
            raise ValueError(f"embed_dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.q_norm = nn.LayerNorm(self.head_dim, eps=norm_eps) if qk_norm else nn.Identity()
        self.k_norm = nn.LayerNorm(self.head_dim, eps=norm_eps) if qk_norm else nn.Identity()
        self.proj = nn.Linear(dim, dim, bias=proj_bias)
        # Set by Aggregator.global_attention: when True the head-averaged probabilities
        # of the next call are kept in ``captured_probs`` [B, N, N].
        self.capture_probs = False
        self.captured_probs: torch.Tensor | None = None

    def _qkv(self, x: torch.Tensor, rope: Rope | None):
        """x [B, N, C] -> q, k, v as [B, H, N, D] views of [B, N, H, D] tensors."""
        B, N, C = x.shape
        weights = self.qkv.weight.chunk(3)
        biases = self.qkv.bias.chunk(3) if self.qkv.bias is not None else (None,) * 3
        q, k, v = (linear(x, w, b).view(B, N, self.num_heads, self.head_dim) for w, b in zip(weights, biases))
        q, k = self.q_norm(q), self.k_norm(k)
        if rope is not None:
            q, k = rope.apply_(q), rope.apply_(k)
        return q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2)

    def forward(self, x: torch.Tensor, rope: Rope | None = None) -> torch.Tensor:
        B, N, C = x.shape
        q, k, v = self._qkv(x, rope)
        if self.capture_probs:
            scores = (q.float() @ k.float().transpose(-2, -1)) * (self.head_dim**-0.5)
            self.captured_probs = scores.softmax(dim=-1).mean(dim=1)
        out = attend(q, k, v)
        return linear(out.transpose(1, 2).reshape(B, N, C), self.proj.weight, self.proj.bias)


class Block(nn.Module):
    """Pre-norm transformer block: x += ls1(attn(norm1 x)); x += ls2(mlp(norm2 x)).

    x [B, N, C] -> [B, N, C] (a new tensor; x itself is never modified). ``init_values``
    None/0 drops LayerScale (as the released code). Without an autograd graph GELU runs in
    place and the MLP adds into the block's own (fresh) residual stream in place: the same
    maths with two fewer full-size temporaries.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        proj_bias: bool = True,
        ffn_bias: bool = True,
        init_values: float | None = None,
        qk_norm: bool = False,
        norm_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=norm_eps)
        # q/k norms use eps 1e-5 in the aggregator blocks (DINOv2 has none).
        self.attn = Attention(dim, num_heads, qkv_bias, proj_bias, qk_norm, norm_eps=1e-5)
        self.ls1 = LayerScale(dim, init_values) if init_values else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=norm_eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), bias=ffn_bias)
        self.ls2 = LayerScale(dim, init_values) if init_values else nn.Identity()

    @staticmethod
    def _residual(x: torch.Tensor, update: torch.Tensor, scale: nn.Module) -> torch.Tensor:
        # x + update * gamma in one pass (one memory sweep instead of two).
        if isinstance(scale, LayerScale):
            return torch.addcmul(x, update, scale.gamma)
        return x + update

    def _mlp_residual_(self, x: torch.Tensor) -> torch.Tensor:
        """x += ls2(mlp(norm2 x)) in place, GELU in place (no-autograd path only)."""
        update = self.mlp(self._normed(self.norm2, x), inplace=True)
        if isinstance(self.ls2, LayerScale):
            return x.addcmul_(update, self.ls2.gamma)
        return x.add_(update)

    def _normed(self, norm: nn.LayerNorm, x: torch.Tensor) -> torch.Tensor:
        """LayerNorm of the residual stream (fp32 statistics and weights), rounded ONCE to the
        dtype of the GEMM weights (bf16 backbone; a no-op in fp32)."""
        return norm(x).to(self.attn.qkv.weight.dtype)

    def forward(self, x: torch.Tensor, rope: Rope | None = None) -> torch.Tensor:
        grad = records_graph(self, x)
        # The residual stream keeps its own dtype (fp32 in a bf16 backbone): the updates are
        # accumulated by addcmul in fp32, so the rounding does not compound over 48 blocks.
        x = self._residual(x, self.attn(self._normed(self.norm1, x), rope), self.ls1)
        if not grad:
            return self._mlp_residual_(x)
        return self._residual(x, self.mlp(self._normed(self.norm2, x)), self.ls2)
