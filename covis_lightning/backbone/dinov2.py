"""Patch-embedding stages: a plain conv, or a full DINOv2 ViT with register tokens.

Both map normalised images [N, 3, H, W] to patch tokens [N, (H/p)*(W/p), C].
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .blocks import Block

# (width, depth, heads) of the DINOv2 variants the released aggregator can use.
DINOV2_VARIANTS: dict[str, tuple[int, int, int]] = {
    "dinov2_vits14_reg": (384, 12, 6),
    "dinov2_vitb14_reg": (768, 12, 12),
    "dinov2_vitl14_reg": (1024, 24, 16),
    "dinov2_vitg2_reg": (1536, 40, 24),
}


class PatchEmbed(nn.Module):
    """Conv p x p, stride p: [N, 3, H, W] -> [N, (H/p)(W/p), C] (key ``proj``)."""

    def __init__(self, patch_size: int, in_chans: int, embed_dim: int) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Images arrive in fp32; a bf16 backbone rounds them here, once, for the conv.
        return self.proj(x.to(self.proj.weight.dtype)).flatten(2).transpose(1, 2)


def interpolate_pos_embed(pos_embed: torch.Tensor, grid_h: int, grid_w: int) -> torch.Tensor:
    """Resize the patch part of a [1, 1 + M*M, C] pos_embed to a grid_h x grid_w grid.

    Bicubic with antialias, computed in fp32, explicit output size (DINOv2 with
    interpolate_offset 0 as VGGT configures it). Returns [1, 1 + grid_h*grid_w, C].
    """
    num_pos = pos_embed.shape[1] - 1
    side = int(math.sqrt(num_pos))
    if side * side != num_pos:
        raise ValueError(f"pos_embed has {num_pos} patch positions, not a square grid")
    dtype = pos_embed.dtype
    pos = pos_embed.float()
    cls_pos, patch_pos = pos[:, :1], pos[:, 1:]
    dim = pos.shape[-1]
    patch_pos = F.interpolate(
        patch_pos.reshape(1, side, side, dim).permute(0, 3, 1, 2),
        size=(grid_h, grid_w),
        mode="bicubic",
        antialias=True,
    )
    patch_pos = patch_pos.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, dim)
    return torch.cat((cls_pos, patch_pos), dim=1).to(dtype)


class DinoV2(nn.Module):
    """DINOv2 ViT with registers; returns the final-normed PATCH tokens only.

    Token order inside: [cls, registers, patches]; pos_embed is added to cls and patches
    BEFORE the registers are inserted. cls/register outputs are dropped but they attend.
    LayerNorm eps 1e-6, LayerScale, plain exact-GELU MLP, no qk-norm, no RoPE.
    """

    def __init__(
        self,
        img_size: int,
        patch_size: int,
        embed_dim: int,
        depth: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        num_register_tokens: int = 4,
        init_values: float = 1.0,
    ) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.num_register_tokens = num_register_tokens
        grid = img_size // patch_size
        # Parameter order matches the released state dict.
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + grid * grid, embed_dim))
        self.register_tokens = (
            nn.Parameter(torch.zeros(1, num_register_tokens, embed_dim)) if num_register_tokens else None
        )
        # Unused at inference (masked-image training only) but part of the checkpoint.
        self.mask_token = nn.Parameter(torch.zeros(1, embed_dim), requires_grad=False)
        self.patch_embed = PatchEmbed(patch_size, 3, embed_dim)
        self.blocks = nn.ModuleList(
            Block(embed_dim, num_heads, mlp_ratio, init_values=init_values, qk_norm=False, norm_eps=1e-6)
            for _ in range(depth)
        )
        self.norm = nn.LayerNorm(embed_dim, eps=1e-6)
        self._init_weights()

    def _init_weights(self) -> None:
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        if self.register_tokens is not None:
            nn.init.normal_(self.register_tokens, std=1e-6)
        for module in self.blocks.modules():
            if isinstance(module, nn.Linear):
                nn.init.trunc_normal_(module.weight, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)

    def pos_embed_for(self, grid_h: int, grid_w: int) -> torch.Tensor:
        """[1, 1 + h*w, C]; the stored table when the grid is the square pretraining grid."""
        if grid_h * grid_w == self.pos_embed.shape[1] - 1 and grid_h == grid_w:
            return self.pos_embed
        return interpolate_pos_embed(self.pos_embed, grid_h, grid_w)

    def forward(self, images: torch.Tensor, run_block=None) -> torch.Tensor:
        """images [N, 3, H, W] (normalised) -> patch tokens [N, (H/p)(W/p), C].

        ``run_block(block, x)`` lets the caller wrap each block (gradient checkpointing).
        """
        n, _, h, w = images.shape
        x = self.patch_embed(images)
        x = torch.cat((self.cls_token.expand(n, -1, -1), x), dim=1)
        x = x + self.pos_embed_for(h // self.patch_size, w // self.patch_size)
        if self.register_tokens is not None:
            x = torch.cat((x[:, :1], self.register_tokens.expand(n, -1, -1), x[:, 1:]), dim=1)
        for block in self.blocks:
            x = block(x) if run_block is None else run_block(block, x)
        # LayerNorm is per token, so norming only the kept patch tokens is exact.
        return self.norm(x[:, 1 + self.num_register_tokens :])
