"""How fast attention would have to be for the vggt-1b forward to reach a matmul-rate target
(a script, not a test).

    python benchmarks/attention_bound.py            # 518 px, 2 frames, 1 round (about 3 min)

Runs the whole vggt-1b forward (random weights, all 24 layers) twice per round: once as
is, and once with ``F.scaled_dot_product_attention`` replaced by a copy of v (attention
for free: same shapes and output layout, none of its FLOPs). ``backbone.InterleavedMatmul``
samples a 4096^3 matmul after every transformer block, so each block's cost is (seconds x
the rate sampled next to it), free of this machine's drift. From the two costs:

- the attention efficiency the real forward achieves (attention FLOPs / extra cost), and
- the attention efficiency that a forward target (default 85 % of matmul) would require
  with everything else (GEMMs, norms, RoPE, GELU, residuals) exactly as it is now.

It then times the attention of one frame and one global block on its own (medians of
``--isolated-rounds`` interleaved rounds, each between two matmul samples): SDPA on the
strided [B, N, H, D] views the block passes, SDPA on contiguous [B, H, N, D] tensors, and
the two attention GEMMs alone through ``torch.mm`` per head, with no softmax at all.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from unittest import mock

import torch
import torch.nn.functional as F

# same directory: run as `python benchmarks/attention_bound.py`
from backbone import BlockTiming, InterleavedMatmul

from covis_lightning.backbone import build_aggregator
from covis_lightning.backbone.cost import block_flops


def free_attention(q, k, v, *args, **kwargs):
    # clone keeps v's strides, so the heads merge downstream exactly as after real SDPA
    return v.clone()


def block_kind(timing: BlockTiming, frames: int) -> str:
    if not timing.rope:
        return "dinov2"
    return "frame" if timing.batch == frames else "global"


def block_costs(probe: InterleavedMatmul, dim: int, frames: int, kind: str | None = None):
    """(seconds, drift-free cost in FLOP-at-matmul-rate, linear FLOPs, attention FLOPs) of
    the blocks of ``probe``'s last call (of one ``kind``, or all)."""
    seconds = cost = linear = attention = 0.0
    for t in probe.blocks:
        if kind is None or block_kind(t, frames) == kind:
            tokens = t.batch * t.seq
            attn = 4 * tokens * t.seq * dim
            seconds, cost = seconds + t.seconds, cost + t.seconds * t.rate
            linear, attention = linear + block_flops(tokens, t.seq, dim) - attn, attention + attn
    return seconds, cost, linear, attention


def attention_gemms(q, k, v):
    """The QK^T and PV products of attention, head by head, without the softmax."""
    out = torch.empty_like(q)
    for b in range(q.shape[0]):
        for h in range(q.shape[1]):
            torch.mm(q[b, h] @ k[b, h].T, v[b, h], out=out[b, h])
    return out


def isolated_attention(frames: int, seq: int, heads: int, head_dim: int, rounds: int) -> None:
    """Attention kernels on their own, as fractions of a matmul sampled before and after."""
    probe = InterleavedMatmul()
    kernels = {
        "SDPA, strided [B,N,H,D] views": (F.scaled_dot_product_attention, False),
        "SDPA, contiguous [B,H,N,D]": (F.scaled_dot_product_attention, True),
        "two GEMMs per head, no softmax": (attention_gemms, True),
    }
    print("\n| block | attention kernel | of matmul (median) | min | max |")
    print("|---|---|---|---|---|")
    with torch.inference_mode():
        for name, batch, length in (("frame", frames, seq), ("global", 1, frames * seq)):

            def make(contiguous, batch=batch, length=length):
                t = torch.randn(batch, length, heads, head_dim).transpose(1, 2)
                return t.contiguous() if contiguous else t

            inputs = {key: [make(contiguous) for _ in range(3)] for key, (_, contiguous) in kernels.items()}
            flops = 4 * batch * heads * length * length * head_dim
            rates = {key: [] for key in kernels}
            for key, (fn, _) in kernels.items():
                fn(*inputs[key])  # warm-up
            for _ in range(rounds):
                for key, (fn, _) in kernels.items():
                    before = probe.sample()
                    start = time.perf_counter()
                    fn(*inputs[key])
                    seconds = time.perf_counter() - start
                    reference = (before + probe.sample()) / 2
                    rates[key].append(flops / seconds / reference)
            for key, values in rates.items():
                print(f"| {name} | {key} | {statistics.median(values):.0%} | {min(values):.0%} | {max(values):.0%} |")


def forward_bound(model, frames: int, size: int, rounds: int, target: float) -> None:
    """The whole-forward table: real SDPA vs free attention, and what the target needs."""
    images = torch.rand(1, frames, 3, size, size)
    probe = InterleavedMatmul()  # a matmul sample after every block
    dim = model.embed_dim
    print("| round | attention | blocks s | dinov2 | frame | global | all blocks |")
    print("|---|---|---|---|---|---|---|")
    costs = {"sdpa": [], "free": []}
    for round_ in range(1, rounds + 1):
        for mode in costs:
            if mode == "free":
                with mock.patch.object(F, "scaled_dot_product_attention", free_attention):
                    probe.time_forward(model, images, "all")
            else:
                probe.time_forward(model, images, "all")
            seconds, cost, linear, attention = block_costs(probe, dim, frames)
            costs[mode].append(cost)
            cells = []
            for kind in ("dinov2", "frame", "global"):
                _, k_cost, k_linear, k_attention = block_costs(probe, dim, frames, kind)
                cells.append(f"{(k_linear + k_attention) / k_cost:.1%}")
            total = linear + attention
            print(f"| {round_} | {mode} | {seconds:.1f} | " + " | ".join(cells) + f" | {total / cost:.1%} |")
    # the best (lowest) cost of each mode: the most favourable reading for the target
    sdpa, free = min(costs["sdpa"]), min(costs["free"])
    print(f"\nattention FLOPs: {attention / 1e9:.0f} of {total / 1e9:.0f} GFLOP ({attention / total:.0%})")
    print(f"everything but attention: {linear / free:.1%} of matmul rate")
    print(f"attention inside the forward: {attention / (sdpa - free):.1%} of matmul rate")
    budget = total / target - free
    need = f"{attention / budget:.0%} of matmul rate" if budget > 0 else "impossible (the rest alone is over budget)"
    print(f"attention needed for a {target:.0%} forward, the rest unchanged: {need}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=518)
    parser.add_argument("--frames", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=1, help="0 skips the whole-forward table")
    parser.add_argument("--target", type=float, default=0.85, help="forward efficiency target (fraction)")
    parser.add_argument("--isolated-rounds", type=int, default=8, help="0 skips the isolated attention table")
    args = parser.parse_args()
    if args.frames < 2:
        parser.error("--frames must be >= 2 (frame and global blocks are told apart by their batch)")

    torch.manual_seed(0)
    model = build_aggregator("vggt-1b").eval().requires_grad_(False)  # other sizes: pos-embed interpolation
    print(
        f"vggt-1b, {args.frames} frames at {args.size} px, {torch.get_num_threads()} threads, "
        f"load {os.getloadavg()[0]:.1f}; cost = block seconds x matmul rate sampled after each block"
    )
    if args.rounds:
        forward_bound(model, args.frames, args.size, args.rounds, args.target)
    if args.isolated_rounds:
        seq = model.num_special_tokens + (args.size // model.patch_size) ** 2
        isolated_attention(args.frames, seq, model.num_heads, model.embed_dim // model.num_heads, args.isolated_rounds)


if __name__ == "__main__":
    main()
