"""Multiview windows vs pairwise scoring of a photo folder: backbone time and peak memory.

    python benchmarks/predict_windows.py                       # vggt-1b widths, 1 layer, 224 px, fp32
    python benchmarks/predict_windows.py --size 56 --precisions fp32 bf16
    python benchmarks/predict_windows.py --depth 24 --size 518 --patch-embed dinov2_vitl14_reg   # the real thing

N photos (default 10) scored three ways, as predict runs them (model/predict_windows.py):

- pairs: C(N, 2) passes of 2 views (45 for 10 photos), the patch stage once per photo (reuse);
- windows: the covering windows of ``--window`` photos (C(b, 2) passes of at most W views), the
  patch stage once per photo;
- one pass: the paper's multiview mode, all N views in one pass.

Each pass size S in {2, W, N} runs in a fresh subprocess per precision (so its peak RSS is its
own): the frame/global blocks of ``--depth`` layers on precomputed patch tokens, timed (median
of ``--repeats``), and the peak RSS above the loaded model (VmHWM reset before the pass). The patch stage of one
photo is timed once; it is the same N passes in every way. Every layer of the aggregator costs
the same, so a ``--depth`` below 24 is scaled to 24 layers for the totals (said in the output);
the head (7.5M parameters) is left out. Printed beside the figures: the CPU, whether it has
native bf16 (AVX-512 BF16 / AMX), the ``--matmul-size``^3 matmul rate in fp32 and bf16, and the
cost model's FLOPs (``backbone.cost.aggregator_flops``) for vggt-1b at 518 px, 24 layers, so the
measured ratios can be read against the model at full size. Ratios come from one run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time

import torch

from covis_lightning.backbone import build_aggregator
from covis_lightning.backbone.cost import aggregator_flops, patch_stage_flops
from covis_lightning.model.predict_windows import covering_windows

FULL_DEPTH = 24
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def _status_mb(field: str) -> float:
    """VmRSS / VmHWM of this process in MB (/proc/self/status, Linux); the max RSS elsewhere."""
    try:
        for line in open("/proc/self/status", encoding="utf-8"):
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _reset_peak() -> None:
    """Start VmHWM again from the current RSS (Linux >= 4.0), so that the model's build does not hide the pass."""
    try:
        with open("/proc/self/clear_refs", "w", encoding="utf-8") as handle:
            handle.write("5")
    except OSError:
        pass


def _cpu() -> tuple[str, bool]:
    try:
        text = open("/proc/cpuinfo", encoding="utf-8").read()
    except OSError:
        return "unknown", False
    name = next((line.split(":", 1)[1].strip() for line in text.splitlines() if line.startswith("model name")), "?")
    return name, any(flag in text for flag in ("avx512_bf16", "amx_bf16"))


def matmul_gflops(dtype: torch.dtype, n: int) -> float:
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    start = time.perf_counter()
    torch.matmul(a, b)  # one product: a bf16 one is slow where it is emulated
    return 2 * n**3 / (time.perf_counter() - start) / 1e9


def _model(args: argparse.Namespace):
    return build_aggregator(
        "vggt-1b", img_size=args.size, depth=args.depth, patch_embed=args.patch_embed
    ).freeze()  # frozen, as predict runs it (bf16 needs a frozen backbone)


def measure_pass(args: argparse.Namespace, views: int, precision: str) -> dict:
    """Child process: seconds (median) and peak RSS above the loaded model of one pass of ``views``."""
    torch.manual_seed(0)
    model = _model(args).set_precision(precision)
    image = torch.rand(1, 1, 3, args.size, args.size)
    with torch.no_grad():
        start = time.perf_counter()
        patch = model.embed_patches(image)  # [1, 1, h, w, C]
        patch_s = time.perf_counter() - start
        tokens = patch.expand(1, views, *patch.shape[2:]).contiguous()
        for _layer, out in model.iter_layers(None, "all", patch_tokens=tokens[:, :2]):  # warm-up
            del out
        base = _status_mb("VmRSS")
        _reset_peak()
        seconds = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            for _layer, out in model.iter_layers(None, "all", patch_tokens=tokens):
                del out
            seconds.append(time.perf_counter() - start)
    return {"seconds": statistics.median(seconds), "peak_mb": _status_mb("VmHWM") - base, "patch_s": patch_s}


def _child(args: argparse.Namespace, views: int, precision: str) -> dict:
    command = [sys.executable, __file__, "--child", str(views), precision, *sys.argv[1:]]
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--photos", type=int, default=10)
    parser.add_argument("--window", type=int, default=4)
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--depth", type=int, default=1, help="layers run (each costs the same; scaled to 24)")
    parser.add_argument("--patch-embed", default="conv", help="conv, or dinov2_vitl14_reg as vggt-1b")
    parser.add_argument("--precisions", nargs="+", default=["fp32"], choices=sorted(DTYPES))
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--matmul-size", type=int, default=4096)
    parser.add_argument("--child", nargs=2, metavar=("VIEWS", "PRECISION"), help=argparse.SUPPRESS)
    args, _ = parser.parse_known_args()
    threads = torch.get_num_threads()
    if args.child:
        print(json.dumps(measure_pass(args, int(args.child[0]), args.child[1])))
        return

    n, w = args.photos, args.window
    windows = covering_windows(n, w)
    sizes = sorted({2, max(len(x) for x in windows), n})
    cpu, native_bf16 = _cpu()
    print(f"CPU: {cpu}, {os.cpu_count()} cores, {threads} torch threads, native bf16: {native_bf16}")
    print(f"load {os.getloadavg()[0]:.1f}; torch {torch.__version__}")
    for precision in args.precisions:
        rate = matmul_gflops(DTYPES[precision], args.matmul_size)
        print(f"{args.matmul_size}^3 matmul {precision}: {rate:.2f} GFLOP/s")
    scale = FULL_DEPTH / args.depth
    print(
        f"\n{n} photos, window {w}: pairs = {math.comb(n, 2)} passes of 2, windows = {len(windows)} passes of <= "
        f"{max(len(x) for x in windows)}, one pass of {n}; vggt-1b widths at {args.size} px, patch stage "
        f"{args.patch_embed}, {args.depth} layer(s) run, blocks scaled x{scale:g} to {FULL_DEPTH} layers\n"
    )
    with torch.device("meta"):
        meta = build_aggregator("vggt-1b", img_size=args.size, depth=args.depth, patch_embed=args.patch_embed)
    print("| precision | views per pass | pass s (run) | GFLOP (run) | GFLOP/s | peak MB above the model |")
    print("|---|---|---|---|---|---|")
    results: dict[str, dict[int, dict]] = {}
    for precision in args.precisions:
        results[precision] = {}
        for views in sizes:
            got = _child(args, views, precision)
            flops = aggregator_flops(meta, views, args.size, args.size, args.depth, patch_stage=False)
            results[precision][views] = got
            print(
                f"| {precision} | {views} | {got['seconds']:.2f} | {flops / 1e9:.1f} | "
                f"{flops / got['seconds'] / 1e9:.1f} | {got['peak_mb']:.0f} |"
            )
    print("\nTotals for the folder (blocks scaled to 24 layers, + N patch-stage passes):\n")
    print("| precision | way | backbone passes | seconds | x pairs | peak MB above the model |")
    print("|---|---|---|---|---|---|")
    window_size = max(len(x) for x in windows)
    for precision, runs in results.items():
        patch = n * statistics.median(r["patch_s"] for r in runs.values())
        ways = {
            "pairs": (math.comb(n, 2), runs[2]),
            f"windows of {w}": (len(windows), runs[window_size]),
            f"one pass of {n}": (1, runs[n]),
        }
        pairs_s = patch + ways["pairs"][0] * ways["pairs"][1]["seconds"] * scale
        for way, (passes, run) in ways.items():
            total = patch + passes * run["seconds"] * scale
            print(f"| {precision} | {way} | {passes} | {total:.1f} | {total / pairs_s:.2f}x | {run['peak_mb']:.0f} |")

    with torch.device("meta"):
        full = build_aggregator("vggt-1b")
    px = 518

    def model_flops(passes: int, views: int) -> float:
        return n * patch_stage_flops(full, 1, px, px) + passes * aggregator_flops(
            full, views, px, px, FULL_DEPTH, patch_stage=False
        )

    pairs_f = model_flops(math.comb(n, 2), 2)
    print(f"\nCost model, vggt-1b at {px} px, 24 layers, DINOv2 patch stage once per photo:")
    for way, (passes, views) in {
        "pairs": (math.comb(n, 2), 2),
        f"windows of {w}": (len(windows), window_size),
        f"one pass of {n}": (1, n),
    }.items():
        flops = model_flops(passes, views)
        print(f"  {way}: {flops / 1e12:.1f} TFLOP ({flops / pairs_f:.2f}x pairs)")


if __name__ == "__main__":
    main()
