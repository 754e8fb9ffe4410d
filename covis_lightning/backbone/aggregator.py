"""Clean-room VGGT aggregator: DINOv2 patch stage + alternating frame/global blocks.

Shapes: images [B, S, 3, H, W] in [0, 1]; per layer tokens [B, S, P, 2C] with
P = 5 + (H/p)(W/p) (camera, 4 registers, patches) and 2C = concat(frame_out, global_out).
Layers are 1-based (Co-VGGT "L17" = entry 16 of the released output_list).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any, cast

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from .blocks import Block, LayerScale
from .dinov2 import DINOV2_VARIANTS, DinoV2, PatchEmbed
from .layer_spec import LayerSpec, parse_layers
from .precision import DTYPES
from .reuse import PatchTokenCache
from .rope import Rope, token_positions

logger = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PATCH_EMBEDS = ("conv",) + tuple(DINOV2_VARIANTS)


@dataclass(frozen=True)
class AggregatorConfig:
    """The aggregator's architecture, one field per constructor argument (``gradient_checkpointing``
    is a run-time switch, not architecture). The defaults are the released VGGT-1B aggregator;
    a preset (:data:`PRESET_DELTAS`) names only the fields it changes."""

    img_size: int = 518  # training resolution: the DINOv2 position-embedding grid is img_size / patch_size
    patch_size: int = 14  # pixels per patch side; input height and width must be multiples of it
    embed_dim: int = 1024  # token width C of every block; each layer outputs 2C (frame + global)
    depth: int = 24  # layers = (frame block, global block) pairs; layer specs are 1-based up to this
    num_heads: int = 16  # attention heads per block (embed_dim must divide by it)
    mlp_ratio: float = 4.0  # block MLP hidden width = embed_dim * mlp_ratio
    num_register_tokens: int = 4  # register tokens per view, after the camera token (5 special tokens)
    qkv_bias: bool = True  # bias on the attention's qkv projection
    proj_bias: bool = True  # bias on the attention's output projection
    ffn_bias: bool = True  # bias on the block MLP's two linears
    qk_norm: bool = True  # LayerNorm on queries and keys before the dot product
    rope_freq: float = 100.0  # 2D RoPE base frequency; <= 0 switches RoPE off (as in VGGT)
    init_values: float | None = 0.01  # LayerScale init (None or 0: no LayerScale)
    aa_order: tuple[str, ...] = ("frame", "global")  # which attention comes first inside a layer
    aa_block_size: int = 1  # blocks of each kind run back to back before switching (depth must divide by it)
    patch_embed: str = "dinov2_vitl14_reg"  # patch stage: "conv" or a DINOv2 variant (PATCH_EMBEDS)
    patch_embed_dims: tuple[int, int, int] | None = None  # custom DINOv2 (width, depth, heads); None = the variant's


DEFAULT_CONFIG = AggregatorConfig()


class Aggregator(nn.Module):
    """VGGT aggregator, weight-compatible with the released ``aggregator.*`` sub-tree.

    Attributes: ``depth``, ``embed_dim``, ``out_dim`` (2*embed_dim), ``patch_size``,
    ``img_size``, ``num_special_tokens`` (1 camera + registers), ``gradient_checkpointing``
    (per block, only while training with grad enabled), ``precision`` ("fp32" or "bf16",
    see :meth:`set_precision`; built fp32).
    """

    weights_report: dict[str, Any]  # set by build_aggregator(weights=...): source and fingerprint of the file

    def __init__(
        self,
        img_size: int = DEFAULT_CONFIG.img_size,
        patch_size: int = DEFAULT_CONFIG.patch_size,
        embed_dim: int = DEFAULT_CONFIG.embed_dim,
        depth: int = DEFAULT_CONFIG.depth,
        num_heads: int = DEFAULT_CONFIG.num_heads,
        mlp_ratio: float = DEFAULT_CONFIG.mlp_ratio,
        num_register_tokens: int = DEFAULT_CONFIG.num_register_tokens,
        qkv_bias: bool = DEFAULT_CONFIG.qkv_bias,
        proj_bias: bool = DEFAULT_CONFIG.proj_bias,
        ffn_bias: bool = DEFAULT_CONFIG.ffn_bias,
        qk_norm: bool = DEFAULT_CONFIG.qk_norm,
        rope_freq: float = DEFAULT_CONFIG.rope_freq,
        init_values: float | None = DEFAULT_CONFIG.init_values,
        aa_order: Sequence[str] = DEFAULT_CONFIG.aa_order,
        aa_block_size: int = DEFAULT_CONFIG.aa_block_size,
        patch_embed: str = DEFAULT_CONFIG.patch_embed,
        patch_embed_dims: Sequence[int] | None = DEFAULT_CONFIG.patch_embed_dims,
        gradient_checkpointing: bool = False,
    ) -> None:
        super().__init__()
        if sorted(aa_order) != ["frame", "global"]:
            raise ValueError(f"aa_order must order 'frame' and 'global' once each, got {list(aa_order)}")
        if aa_block_size < 1 or depth % aa_block_size != 0:
            raise ValueError(f"depth {depth} is not a multiple of aa_block_size {aa_block_size}")
        if img_size % patch_size != 0:
            raise ValueError(f"img_size {img_size} is not a multiple of patch_size {patch_size}")
        self.img_size = img_size
        self.patch_size = patch_size
        self.embed_dim = embed_dim
        self.out_dim = 2 * embed_dim
        self.depth = depth
        self.num_heads = num_heads
        self.aa_order = tuple(aa_order)
        self.aa_block_size = aa_block_size
        self.num_register_tokens = num_register_tokens
        self.num_special_tokens = 1 + num_register_tokens  # = patch_start_idx
        self.rope_freq = rope_freq
        self.precision = "fp32"
        self.gradient_checkpointing = gradient_checkpointing
        self.patch_embed_name = patch_embed

        self.patch_embed = self._build_patch_embed(patch_embed, patch_embed_dims, num_register_tokens)
        block_args: dict[str, Any] = dict(
            dim=embed_dim,
            num_heads=num_heads,
            mlp_ratio=mlp_ratio,
            qkv_bias=qkv_bias,
            proj_bias=proj_bias,
            ffn_bias=ffn_bias,
            init_values=init_values,
            qk_norm=qk_norm,
            norm_eps=1e-5,
        )
        self.frame_blocks = nn.ModuleList(Block(**block_args) for _ in range(depth))
        self.global_blocks = nn.ModuleList(Block(**block_args) for _ in range(depth))
        # Slot 0: frame 0 of each sequence (the reference); slot 1: frames 1..S-1.
        self.camera_token = nn.Parameter(torch.randn(1, 2, 1, embed_dim) * 1e-6)
        self.register_token = nn.Parameter(torch.randn(1, 2, num_register_tokens, embed_dim) * 1e-6)
        # Non-persistent: not in the released state dict.
        self.register_buffer("_mean", torch.tensor(IMAGENET_MEAN).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("_std", torch.tensor(IMAGENET_STD).view(1, 1, 3, 1, 1), persistent=False)

    def _build_patch_embed(self, name: str, dims: Sequence[int] | None, num_reg: int) -> nn.Module:
        if name == "conv":
            return PatchEmbed(self.patch_size, 3, self.embed_dim)
        if name not in DINOV2_VARIANTS:
            raise ValueError(f"patch_embed {name!r} is not one of {PATCH_EMBEDS}")
        width, depth, heads = dims if dims is not None else DINOV2_VARIANTS[name]
        if width != self.embed_dim:
            raise ValueError(
                f"patch_embed {name!r} has width {width} but embed_dim is {self.embed_dim}; "
                "the aggregator has no projection between them"
            )
        return DinoV2(self.img_size, self.patch_size, width, depth, heads, 4.0, num_reg, init_values=1.0)

    def reset_buffers(self) -> None:
        """Recreate the ImageNet buffers (after a meta-device build loaded with assign=True)."""
        device = next(self.parameters()).device
        self._mean = torch.tensor(IMAGENET_MEAN, device=device).view(1, 1, 3, 1, 1)
        self._std = torch.tensor(IMAGENET_STD, device=device).view(1, 1, 3, 1, 1)

    def set_precision(self, precision: str) -> Aggregator:
        """Run the backbone in "fp32" or "bf16" (see covis_lightning.backbone.precision).

        bf16 casts, once and in place, the weights of every block's attention (qkv, q/k norms,
        proj) and MLP, and the patch conv: the modules whose inputs are already rounded. The
        block LayerNorms (they read the fp32 residual stream), LayerScale, the special tokens,
        pos_embed and the final DINOv2 norm stay fp32, so layer outputs stay fp32. Only for a
        frozen backbone: bf16 weights are no master weights to train. "fp32" casts back (exact
        for the values; the bits lost by a bf16 round are not restored).
        """
        if precision not in DTYPES:
            raise ValueError(f"precision must be one of {sorted(DTYPES)}, got {precision!r}")
        dtype = DTYPES[precision]
        if dtype != torch.float32 and any(p.requires_grad for p in self.parameters()):
            raise ValueError("bf16 backbone precision needs a frozen backbone (no trainable blocks)")
        blocks = [*self.frame_blocks, *self.global_blocks]
        conv: nn.Module
        if isinstance(self.patch_embed, DinoV2):
            blocks += list(self.patch_embed.blocks)
            conv = self.patch_embed.patch_embed
        else:
            conv = self.patch_embed
        for block in blocks:
            block.attn.to(dtype)  # qkv, q_norm, k_norm, proj
            block.mlp.to(dtype)
        conv.to(dtype)
        self.precision = precision
        return self

    # ----------------------------------------------------------------- helpers

    def _run_block(self, block: nn.Module, x: torch.Tensor, rope: Rope | None = None) -> torch.Tensor:
        if self.gradient_checkpointing and self.training and torch.is_grad_enabled():
            return checkpoint(block, x, rope, use_reentrant=False)
        return block(x, rope)

    def _check_images(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() == 4:
            images = images.unsqueeze(0)  # [S, 3, H, W] -> one sequence
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f"images must be [B, S, 3, H, W], got {tuple(images.shape)}")
        h, w = images.shape[-2:]
        if h % self.patch_size or w % self.patch_size:
            raise ValueError(
                f"image size {h}x{w} is not a multiple of the patch size {self.patch_size}; "
                f"preprocess with covis_lightning.backbone.preprocess_image"
            )
        return images

    # ------------------------------------------------------------------- stages
    def embed_patches(self, images: torch.Tensor) -> torch.Tensor:
        """Per-view patch stage: images [B, S, 3, H, W] -> [B, S, H/p, W/p, C].

        Depends on each image alone, so a caller can compute it once per view and reuse
        it across sequences (``iter_layers(..., patch_tokens=...)``).
        """
        images = self._check_images(images)
        b, s, _, h, w = images.shape
        x = ((images - self._mean) / self._std).reshape(b * s, 3, h, w)
        if isinstance(self.patch_embed, DinoV2):
            tokens = self.patch_embed(x, run_block=self._run_block)
        else:
            tokens = self.patch_embed(x)
        return tokens.reshape(b, s, h // self.patch_size, w // self.patch_size, -1)

    def _special_tokens(self, s: int) -> torch.Tensor:
        """[S, 5, C]: slot 0 for frame 0, slot 1 for frames 1..S-1."""
        specials = torch.cat((self.camera_token, self.register_token), dim=2)[0]  # [2, 5, C]
        slots = torch.ones(s, dtype=torch.long, device=specials.device)
        slots[0] = 0
        return specials[slots]

    def iter_layers(
        self,
        images: torch.Tensor | None,
        layers: LayerSpec = "all",
        drop_special_tokens: bool = False,
        patch_tokens: torch.Tensor | None = None,
    ) -> Iterator[tuple[int, torch.Tensor]]:
        """Yield ``(layer, tokens [B, S, P, 2C])`` for the requested 1-based layers, in order.

        Nothing past the deepest requested layer is computed. ``drop_special_tokens``
        removes the 5 camera/register tokens (P = h*w). ``patch_tokens`` [B, S, h, w, C]
        from :meth:`embed_patches` replaces the patch stage (``images`` may then be None).
        """
        wanted = set(parse_layers(layers, self.depth))
        deepest = max(wanted)
        if patch_tokens is None:
            if images is None:
                raise ValueError("iter_layers needs images or patch_tokens")
            patch_tokens = self.embed_patches(images)
        if patch_tokens.dim() != 5 or patch_tokens.shape[-1] != self.embed_dim:
            raise ValueError(f"patch_tokens must be [B, S, h, w, {self.embed_dim}], got {tuple(patch_tokens.shape)}")
        b, s, gh, gw, c = patch_tokens.shape
        device = patch_tokens.device
        n_special = self.num_special_tokens
        p = n_special + gh * gw

        specials = self._special_tokens(s).unsqueeze(0).expand(b, -1, -1, -1)
        # cat type-promotes: the fp32 special tokens keep the residual stream fp32 when the
        # conv patch stage of a bf16 backbone returns bf16 (as the released code under autocast).
        tokens = torch.cat((specials, patch_tokens.reshape(b, s, gh * gw, c)), dim=2)
        tokens = tokens.reshape(b * s, p, c)
        rope_frame = rope_global = None
        if self.rope_freq > 0:
            head_dim = self.embed_dim // self.num_heads
            rope_frame = Rope(token_positions(n_special, gh, gw, device), head_dim, self.rope_freq)
            rope_global = rope_frame.repeat(s)  # frames concatenated frame-major

        def run(kind: str, index: int, x: torch.Tensor) -> torch.Tensor:
            if kind == "frame":
                return self._run_block(self.frame_blocks[index], x.reshape(b * s, p, c), rope_frame)
            return self._run_block(self.global_blocks[index], x.reshape(b, s * p, c), rope_global)

        first, second = self.aa_order
        k = self.aa_block_size
        for start in range(0, deepest, k):
            # The second kind's blocks of a group start from the first kind's LAST output,
            # so the first kind always runs the whole group.
            first_out = []
            for index in range(start, start + k):
                tokens = run(first, index, tokens)
                first_out.append(tokens)
            for offset, index in enumerate(range(start, min(start + k, deepest))):
                layer = index + 1
                tokens = run(second, index, tokens)
                if layer in wanted:
                    outs = {first: first_out[offset], second: tokens}
                    frame_out = outs["frame"].reshape(b, s, p, c)
                    global_out = outs["global"].reshape(b, s, p, c)
                    if drop_special_tokens:
                        frame_out, global_out = frame_out[:, :, n_special:], global_out[:, :, n_special:]
                    out = torch.cat((frame_out, global_out), dim=-1)
                    yield layer, out
                    del out

    def forward(
        self, images: torch.Tensor, layers: LayerSpec = "all", drop_special_tokens: bool = False
    ) -> dict[int, torch.Tensor]:
        """images [B, S, 3, H, W] -> {layer: tokens [B, S, P, 2C]} for exactly ``layers``."""
        return dict(self.iter_layers(images, layers, drop_special_tokens))

    # --------------------------------------------------------------- scene pairs
    def iter_pair_layers(
        self,
        view_images: torch.Tensor,
        pairs: torch.Tensor,
        layers: LayerSpec = "all",
        chunk_size: int = 8,
        drop_special_tokens: bool = False,
    ) -> Iterator[tuple[slice, int, torch.Tensor]]:
        """Score pairs of one scene, running the patch stage once per view.

        view_images [N, 3, H, W]; pairs [P, 2] long (i, j): view i takes the frame-0
        slot. Yields ``(pair_slice, layer, tokens [len(slice), 2, P_tok, 2C])`` chunk by
        chunk, layers increasing inside a chunk. Equal to running each pair alone. The reuse
        is :class:`PatchTokenCache` keyed by view number (predict uses the same cache).
        """
        if view_images.dim() != 4:
            raise ValueError(f"view_images must be [N, 3, H, W], got {tuple(view_images.shape)}")
        pairs = torch.as_tensor(pairs, dtype=torch.long, device=view_images.device)
        if pairs.dim() != 2 or pairs.shape[1] != 2:
            raise ValueError(f"pairs must be [P, 2], got {tuple(pairs.shape)}")
        n = view_images.shape[0]
        if pairs.numel() and (pairs.min() < 0 or pairs.max() >= n):
            raise ValueError(f"pairs index views outside 0..{n - 1}")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        cache = PatchTokenCache(self)
        cache.tokens(view_images[None], [list(range(n))])  # every view in one patch-stage call
        for begin in range(0, pairs.shape[0], chunk_size):
            chunk = slice(begin, min(begin + chunk_size, pairs.shape[0]))
            index = pairs[chunk]  # [p, 2] view numbers: the cache keys
            patch_tokens = cache.tokens(view_images[index], index.tolist())  # [p, 2, h, w, C]
            for layer, tokens in self.iter_layers(None, layers, drop_special_tokens, patch_tokens):
                yield chunk, layer, tokens

    # ----------------------------------------------------------------- analysis
    def global_attention(self, images: torch.Tensor, layer: int) -> torch.Tensor:
        """Head-averaged softmax attention of the GLOBAL block of ``layer`` (1-based).

        images [B, S, 3, H, W] -> [B, S*P, S*P] (rows sum to 1; tokens frame-major, each
        frame [camera, registers, patches]). Materialises the full matrix: small inputs.
        """
        (layer,) = parse_layers(int(layer), self.depth)
        attn = cast(Block, self.global_blocks[layer - 1]).attn
        attn.capture_probs = True
        try:
            for _ in self.iter_layers(images, [layer]):
                pass
            probs = attn.captured_probs
        finally:
            attn.capture_probs = False
            attn.captured_probs = None
        if probs is None:
            raise RuntimeError(f"global block {layer} did not run")
        return probs

    # ---------------------------------------------------------------- training
    def freeze(self) -> Aggregator:
        """Frozen feature extractor: eval mode, no parameter requires grad."""
        self.eval()
        self.requires_grad_(False)
        return self

    def set_trainable_blocks(self, k: int | str) -> int:
        """Train the last ``k`` layers (frame + global block each) or ``"all"``.

        ``"all"`` includes the patch stage and special tokens (the unused DINOv2
        mask_token stays frozen, as in the released code). Returns the number of
        trainable parameters.
        """
        self.requires_grad_(False)
        if k == "all":
            self.requires_grad_(True)
            mask = getattr(self.patch_embed, "mask_token", None)
            if mask is not None:
                mask.requires_grad_(False)
        else:
            if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= self.depth:
                raise ValueError(f"set_trainable_blocks: k must be 'all' or an int in 0..{self.depth}, got {k!r}")
            for index in range(self.depth - k, self.depth):
                self.frame_blocks[index].requires_grad_(True)
                self.global_blocks[index].requires_grad_(True)
        count = sum(p.numel() for p in self.parameters() if p.requires_grad)
        logger.info("backbone: %s trainable parameters (k=%s)", f"{count:,}", k)
        return count


# Each preset as its difference from DEFAULT_CONFIG (LightGlue's default_conf manner).
PRESET_DELTAS: dict[str, dict[str, Any]] = {
    "vggt-1b": {},
    # Conv patch embed, 4 layers of width 64 at 56 px: fast on CPU.
    "tiny": dict(img_size=56, embed_dim=64, depth=4, num_heads=4, patch_embed="conv"),
    # The tiny model behind a small DINOv2-style patch stage (2 blocks of width 64, 4 heads).
    "tiny-dinov2": dict(
        img_size=56, embed_dim=64, depth=4, num_heads=4, patch_embed="dinov2_vits14_reg", patch_embed_dims=(64, 2, 4)
    ),
    # 24 layers like vggt-1b but tiny width: every paper layer range ("14-24", "19-24", ...)
    # and fine-tuning depth is valid, and it still builds and runs in milliseconds (config tests).
    "tiny-24": dict(img_size=28, embed_dim=32, num_heads=2, mlp_ratio=2.0, patch_embed="conv"),
}
# Every field of every preset, resolved: what build_aggregator, the CLI links and identity read.
PRESETS: dict[str, dict[str, Any]] = {
    name: asdict(replace(DEFAULT_CONFIG, **delta)) for name, delta in PRESET_DELTAS.items()
}


def build_aggregator(preset: str = "vggt-1b", weights=None, **overrides) -> Aggregator:
    """Build an :class:`Aggregator` from a preset ("vggt-1b", "tiny", "tiny-dinov2", "tiny-24").

    ``overrides`` replace preset fields (e.g. ``depth=2``). With ``weights`` (a path or
    hub id, see :func:`load_aggregator_weights`) the module is built on the meta device
    and materialised by the load: no random init, no second copy of the weights. Build
    under ``with torch.device("meta"):`` to get the layout without allocating anything.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown backbone preset {preset!r}; choose one of {sorted(PRESETS)}")
    config = {**PRESETS[preset], **overrides}
    try:
        if weights is None:
            return Aggregator(**config)
        with torch.device("meta"):
            module = Aggregator(**config)
    except TypeError as exc:
        raise TypeError(f"build_aggregator({preset!r}): {exc}") from None
    from .weights import load_aggregator_weights  # local import: weights.py is optional here

    module.weights_report = load_aggregator_weights(module, weights)  # source and fingerprint of the file
    return module


def realistic_scales(model: Aggregator, seed: int = 0) -> Aggregator:
    """Released-like scales on a randomly initialised aggregator, in place: LayerScale gammas
    drawn in 0.05..1 (VGGT's trained ones span that; the random init's 0.01 makes every block
    nearly an identity, so a precision or speed check would measure the patch stage alone)
    and O(1) camera / register tokens. For benchmarks and tests without the checkpoint."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, LayerScale):
                module.gamma.copy_(torch.rand(module.gamma.shape, generator=gen) * 0.95 + 0.05)
        model.camera_token.normal_(generator=gen)
        model.register_token.normal_(generator=gen)
    return model
