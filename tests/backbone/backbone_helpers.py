"""A deliberately naive, literal re-statement of the VGGT aggregator spec, for tests.

It reads weights straight from a state dict and follows the spec step by step (per-half
RoPE via table lookup, explicit softmax attention, per-group frame/global loop), so it
shares no code with covis_lightning.backbone. Run it in float64 as ground truth.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def _ln(x, sd, prefix, eps):
    return F.layer_norm(x, x.shape[-1:], sd[prefix + ".weight"], sd[prefix + ".bias"], eps)


def _rope_1d(x, pos, freq):
    dim = x.shape[-1]
    # The released code builds the angle table in float32, casts it to the token dtype,
    # and only then takes cos/sin (in that dtype).
    inv_freq = 1.0 / (freq ** (torch.arange(0, dim, 2).float() / dim))
    table = torch.arange(int(pos.max()) + 1).float()[:, None] * inv_freq[None]
    table = torch.cat((table, table), dim=-1).to(x.dtype)
    cos = table.cos()[pos][:, None]  # [B, 1, N, dim]
    sin = table.sin()[pos][:, None]
    x1, x2 = x[..., : dim // 2], x[..., dim // 2 :]
    return x * cos + torch.cat((-x2, x1), dim=-1) * sin


def _rope_2d(x, pos, freq):
    half = x.shape[-1] // 2
    return torch.cat((_rope_1d(x[..., :half], pos[..., 0], freq), _rope_1d(x[..., half:], pos[..., 1], freq)), dim=-1)


def _block(x, sd, prefix, heads, eps, qk_norm, pos=None, freq=None):
    B, N, C = x.shape
    d = C // heads
    h = _ln(x, sd, prefix + ".norm1", eps)
    qkv = F.linear(h, sd[prefix + ".attn.qkv.weight"], sd.get(prefix + ".attn.qkv.bias"))
    qkv = qkv.reshape(B, N, 3, heads, d).permute(2, 0, 3, 1, 4)
    q, k, v = qkv[0], qkv[1], qkv[2]
    if qk_norm:
        q = _ln(q, sd, prefix + ".attn.q_norm", 1e-5)
        k = _ln(k, sd, prefix + ".attn.k_norm", 1e-5)
    if pos is not None:
        q, k = _rope_2d(q, pos, freq), _rope_2d(k, pos, freq)
    attn = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(d), dim=-1)
    a = (attn @ v).transpose(1, 2).reshape(B, N, C)
    a = F.linear(a, sd[prefix + ".attn.proj.weight"], sd.get(prefix + ".attn.proj.bias"))
    g1 = sd.get(prefix + ".ls1.gamma")
    x = x + (a * g1 if g1 is not None else a)
    h = _ln(x, sd, prefix + ".norm2", eps)
    h = F.linear(h, sd[prefix + ".mlp.fc1.weight"], sd.get(prefix + ".mlp.fc1.bias"))
    h = F.linear(F.gelu(h), sd[prefix + ".mlp.fc2.weight"], sd.get(prefix + ".mlp.fc2.bias"))
    g2 = sd.get(prefix + ".ls2.gamma")
    return x + (h * g2 if g2 is not None else h), attn.mean(dim=1)


def reference_aggregator(
    sd,
    images,
    *,
    patch,
    heads,
    depth,
    dino=None,
    qk_norm=True,
    freq=100.0,
    aa_order=("frame", "global"),
    aa_block_size=1,
):
    """images [B,S,3,H,W] -> (list of depth tensors [B,S,P,2C], list of global attn [B,SP,SP]).

    ``dino``: None for the conv patch embed, else dict(depth=, heads=) of the DINOv2 stage.
    """
    B, S, _, H, W = images.shape
    # float32 constants (buffers in the released code), then cast.
    mean = torch.tensor([0.485, 0.456, 0.406]).to(images.dtype).view(1, 1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).to(images.dtype).view(1, 1, 3, 1, 1)
    x = ((images - mean) / std).reshape(B * S, 3, H, W)
    gh, gw = H // patch, W // patch
    if dino is None:
        t = F.conv2d(x, sd["patch_embed.proj.weight"], sd["patch_embed.proj.bias"], stride=patch)
        tokens = t.flatten(2).transpose(1, 2)
    else:
        t = F.conv2d(
            x, sd["patch_embed.patch_embed.proj.weight"], sd["patch_embed.patch_embed.proj.bias"], stride=patch
        )
        t = t.flatten(2).transpose(1, 2)
        n = t.shape[0]
        t = torch.cat((sd["patch_embed.cls_token"].expand(n, -1, -1), t), dim=1)
        pe = sd["patch_embed.pos_embed"]
        m = int(math.sqrt(pe.shape[1] - 1))
        if not (gh * gw == m * m and gh == gw):
            c = pe.shape[-1]
            grid = pe[:, 1:].float().reshape(1, m, m, c).permute(0, 3, 1, 2)
            grid = F.interpolate(grid, size=(gh, gw), mode="bicubic", antialias=True)
            pe = torch.cat((pe[:, :1], grid.permute(0, 2, 3, 1).reshape(1, gh * gw, c).to(pe.dtype)), dim=1)
        t = t + pe
        reg = sd["patch_embed.register_tokens"]
        t = torch.cat((t[:, :1], reg.expand(n, -1, -1), t[:, 1:]), dim=1)
        for i in range(dino["depth"]):
            t, _ = _block(t, sd, f"patch_embed.blocks.{i}", dino["heads"], 1e-6, False)
        t = _ln(t, sd, "patch_embed.norm", 1e-6)
        tokens = t[:, 1 + reg.shape[1] :]

    def slots(tok):  # [1, 2, k, C] -> [B*S, k, C]
        first = tok[:, 0:1].expand(B, 1, *tok.shape[2:])
        rest = tok[:, 1:].expand(B, S - 1, *tok.shape[2:])
        return torch.cat((first, rest), dim=1).reshape(B * S, *tok.shape[2:])

    tokens = torch.cat((slots(sd["camera_token"]), slots(sd["register_token"]), tokens), dim=1)
    n_special = 1 + sd["register_token"].shape[2]
    P, C = tokens.shape[1], tokens.shape[2]
    rows, cols = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
    pos = torch.stack((rows.flatten(), cols.flatten()), dim=-1) + 1
    pos = torch.cat((torch.zeros(n_special, 2, dtype=pos.dtype), pos), dim=0)
    pos = pos[None].expand(B * S, P, 2)
    use_pos = freq > 0
    outputs, global_attn = [], []
    fi = gi = 0
    for _ in range(depth // aa_block_size):
        inter = {}
        for kind in aa_order:
            inter[kind] = []
            for _ in range(aa_block_size):
                if kind == "frame":
                    tokens = tokens.reshape(B * S, P, C)
                    tokens, _ = _block(
                        tokens, sd, f"frame_blocks.{fi}", heads, 1e-5, qk_norm, pos if use_pos else None, freq
                    )
                    fi += 1
                else:
                    tokens = tokens.reshape(B, S * P, C)
                    gpos = pos.reshape(B, S * P, 2)
                    tokens, a = _block(
                        tokens, sd, f"global_blocks.{gi}", heads, 1e-5, qk_norm, gpos if use_pos else None, freq
                    )
                    global_attn.append(a)
                    gi += 1
                inter[kind].append(tokens.reshape(B, S, P, C))
        for f, g in zip(inter["frame"], inter["global"]):
            outputs.append(torch.cat((f, g), dim=-1))
    return outputs, global_attn
