"""2D rotary position embedding of the VGGT frame/global blocks.

Head dim D: the first D/2 channels rotate with the patch ROW, the last D/2 with the
COLUMN. Each half uses D/4 frequencies ``inv_freq_i = freq^(-2i/(D/2))`` duplicated to
D/2 channels, with the rotate-half convention ``x*cos + cat(-x2, x1)*sin`` inside the
half. Patches sit at (row+1, col+1); the special tokens at (0, 0).
"""

from __future__ import annotations

import torch


def token_positions(num_special: int, grid_h: int, grid_w: int, device=None) -> torch.Tensor:
    """(row, col) of one frame's tokens: [num_special + h*w, 2] int64, specials at (0, 0)."""
    rows = torch.arange(grid_h, device=device).repeat_interleave(grid_w) + 1
    cols = torch.arange(grid_w, device=device).repeat(grid_h) + 1
    pos = torch.stack((rows, cols), dim=-1)
    return torch.cat((torch.zeros(num_special, 2, dtype=pos.dtype, device=device), pos), dim=0)


class Rope:
    """Precomputed cos/sin [N, D] for one token layout; ``apply_(x [..., N, H, D])``.

    Computed once per forward and shared by all blocks (the released code recomputes the
    same values per block). The angle = position * inv_freq in fp32, exactly as there;
    cos/sin in the dtype of the rotated tensor, exactly as there, except that bf16/fp16
    tables are computed in fp32 and rounded (a bf16 backbone rotates bf16 q/k).
    """

    def __init__(self, positions: torch.Tensor, head_dim: int, freq: float) -> None:
        if head_dim % 4 != 0:
            raise ValueError(f"2D RoPE needs a head dim divisible by 4, got {head_dim}")
        half = head_dim // 2
        inv_freq = 1.0 / (freq ** (torch.arange(0, half, 2, device=positions.device).float() / half))
        parts = []
        for axis in (0, 1):
            angles = positions[:, axis].float()[:, None] * inv_freq[None, :]
            parts.append(torch.cat((angles, angles), dim=-1))
        # fp32 angles [N, D]; cos/sin are taken in the dtype of the rotated tensor, as the
        # released code does (``angles.to(dtype)`` BEFORE cos/sin): identical in fp32 and
        # float64 (half precisions: see _table).
        self.angles = torch.cat(parts, dim=-1)
        self.quarter = head_dim // 4
        self._tables: dict = {}

    def _table(self, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """(cos, signed sin) [N, D] in ``dtype``, computed once per dtype."""
        table = self._tables.get(dtype)
        if table is None:
            # cos/sin in at least fp32: bf16 angles (8 mantissa bits) would be off by up to
            # 0.1 rad at position 37. fp32 and fp64 are computed exactly as the released code.
            work = torch.promote_types(dtype, torch.float32)
            angles = self.angles.to(work)
            sin = angles.sin()
            # rotate-half = cat(-x2, x1) = (swap of the two quarters) * (-1, +1): fold the
            # sign into sin (exact) so apply_() needs one copy (the swap) and two in-place passes.
            sign = torch.ones(2, 2, 1, device=sin.device, dtype=work)
            sign[:, 0] = -1.0
            signed_sin = (sin.unflatten(-1, (2, 2, self.quarter)) * sign).flatten(-3)
            table = (angles.cos().to(dtype), signed_sin.to(dtype))
            self._tables[dtype] = table
        return table

    def repeat(self, times: int) -> Rope:
        """The same table for ``times`` frames concatenated frame-major (global blocks)."""
        out = Rope.__new__(Rope)
        out.angles, out.quarter, out._tables = self.angles.repeat(times, 1), self.quarter, {}
        return out

    def apply_(self, x: torch.Tensor) -> torch.Tensor:
        """Rotate x [..., N, H, D] (tokens before heads) IN PLACE and return it.

        In place is autograd-safe here: the rotation's backward needs only the constant
        tables, and the callers own x (a fresh q/k-norm or projection output).
        """
        cos, sin = self._table(x.dtype)
        cos, sin = cos[:, None], sin[:, None]  # [N, 1, D]: broadcast over heads
        # (x2, x1) per half: rolling each half by a quarter is the same copy as flipping the
        # quarters, and about 2.5x faster on CPU (flip's kernel moves 16-channel pieces slowly)
        swapped = torch.roll(x.unflatten(-1, (2, 2 * self.quarter)), self.quarter, dims=-1).flatten(-2)
        return x.mul_(cos).addcmul_(swapped, sin)
