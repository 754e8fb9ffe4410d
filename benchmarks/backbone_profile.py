"""Where a vggt-1b block's time goes on this CPU (a script, not a test).

    python benchmarks/backbone_profile.py            # 518 px, 2 frames, 4 rounds

Runs one frame block and one global block of the vggt-1b shape (random weights, 2 frames
at 518 px: 2 x 1374 tokens) under torch.profiler, groups the ops into GEMMs (addmm/mm),
attention (SDPA) and the rest (norms, RoPE, GELU, residuals, bias copies), and prints each
group's share of the time next to its GFLOP/s as a fraction of a 4096^3 matmul sampled
right before and after the profiled rounds. The forward's "of matmul" figure in benchmarks/backbone.py is bounded
by these: GEMM share x GEMM efficiency + attention share x attention efficiency.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import torch
from backbone import InterleavedMatmul  # same directory: run as `python benchmarks/backbone_profile.py`
from torch.profiler import ProfilerActivity, profile

from covis_lightning.backbone.blocks import Block
from covis_lightning.backbone.cost import attention_flops, block_linear_flops
from covis_lightning.backbone.rope import Rope, token_positions

GROUPS = {"aten::addmm": "GEMM", "aten::mm": "GEMM", "aten::_scaled_dot_product_flash_attention_for_cpu": "attention"}


def _group_times(prof) -> dict[str, float]:
    seconds = defaultdict(float)
    for event in prof.key_averages():
        if event.key in ("aten::scaled_dot_product_attention", "aten::linear"):
            continue  # wrappers: their self time is ~0, their children are counted
        seconds[GROUPS.get(event.key, "rest")] += event.self_cpu_time_total / 1e6
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=518)
    parser.add_argument("--frames", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()

    torch.manual_seed(0)
    dim, heads, grid = 1024, 16, args.size // 14
    block = Block(dim, heads, 4.0, init_values=0.01, qk_norm=True).eval()
    rope = Rope(token_positions(5, grid, grid), dim // heads, 100.0)
    tokens = args.frames * (5 + grid * grid)
    cases = {
        "frame": (torch.randn(args.frames, tokens // args.frames, dim), rope, tokens // args.frames),
        "global": (torch.randn(1, tokens, dim), rope.repeat(args.frames), tokens),
    }
    probe = InterleavedMatmul()
    print(f"vggt-1b block, {args.frames} frames at {args.size} px ({tokens} tokens), {args.rounds} rounds")
    header = "| block | group | share of time | GFLOP | GFLOP/s | of matmul |"
    print(header + "\n|" + "---|" * 6)
    with torch.inference_mode():
        for name, (x, table, seq) in cases.items():
            block(x, table)  # warm-up
            flops = {"GEMM": block_linear_flops(tokens, dim), "attention": attention_flops(tokens, seq, dim), "rest": 0}
            before = probe.sample()  # the reference, sampled around the profiled rounds
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                for _ in range(args.rounds):
                    block(x, table)
            matmul = 2 / (1 / before + 1 / probe.sample()) / 1e9  # rate of the two samples together
            totals = _group_times(prof)
            whole = sum(totals.values())
            for group in ("GEMM", "attention", "rest"):
                seconds = totals[group] / args.rounds
                rate = flops[group] / seconds / 1e9 if flops[group] else 0.0
                share = 100 * totals[group] / whole
                eff = f"{100 * rate / matmul:.0f}%" if flops[group] else "-"
                print(f"| {name} | {group} | {share:.1f}% | {flops[group] / 1e9:.1f} | {rate:.0f} | {eff} |")
            block_rate = (flops["GEMM"] + flops["attention"]) / (whole / args.rounds) / 1e9
            print(f"| {name} | whole block | 100% | | {block_rate:.0f} | {100 * block_rate / matmul:.0f}% |")
    print(f"matmul 4096^3 sampled around the profiled rounds: {matmul:.0f} GFLOP/s (last block)")


if __name__ == "__main__":
    main()
