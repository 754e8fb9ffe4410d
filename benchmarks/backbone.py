"""Backbone benchmark (a script, not a test): time, peak memory and GFLOP/s per forward.

    python benchmarks/backbone.py                 # tiny presets + vggt-1b at 224/518 px
    python benchmarks/backbone.py --skip-1b       # tiny presets and the reuse sweep only
    python benchmarks/backbone.py --repeats 3     # best of 3 instead of 1 for the 1B runs
    python benchmarks/backbone.py --skip-reuse --skip-early-exit   # fp32 vs bf16 + kernels

Rows: tiny presets; vggt-1b (random weights) at 224 and 518 px with 2 frames in fp32 AND
bf16 (alternated, same weights; each row's GFLOP/s next to the same-dtype matmul rate
sampled between its blocks, the time inside attention, the bf16/fp32 time ratio), the
per-layer error of bf16 vs fp32, and the bf16 attention kernels (SDPA on views or
contiguous heads-major copies, head-chunked bmm with fp32 softmax, query chunks) each
swapped into the whole forward; the fp32 early-exit cost of layers 1-12 vs all at 518 px;
reuse vs naive pair scoring for
N = 4, 8, 16 views; and the forward's GFLOP/s next to a large fp32 matmul measured in
the same run. The reuse sweep runs vggt-1b at 112 px (8x8 patches), so 120 pairs fit in
minutes while every GEMM keeps vggt-1b's width; the FLOP share of the patch stage, which
is what reuse saves, is about vggt-1b's at 518 px (both are printed).

The machine's speed drifts (shared host), so every ratio is drift-corrected: the vggt-1b
rows sample a 4096^3 matmul after every transformer block and report the forward against
the rate sampled in those same windows; early-exit and reuse ratios compare costs in
"matmul FLOPs" (seconds x the matmul rate sampled between the blocks of each call).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import ctypes
import itertools
import os
import re
import time
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from covis_lightning.backbone import blocks, build_aggregator, realistic_scales

# the one cost model (predict's estimate uses it too)
from covis_lightning.backbone.cost import aggregator_attention_flops, aggregator_flops


# ----------------------------------------------------------------------- memory
def _reset_peak_rss() -> bool:
    try:  # Linux: writing 5 resets VmHWM (the peak resident set) of this process
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")
        return True
    except OSError:
        return False


def _trim_heap() -> None:
    """Hand freed heap pages back to the OS (glibc), so VmRSS is live memory before a
    measured call and its VmHWM growth is the call's own peak, not what an earlier, larger
    call left cached in the heap."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def _rss_mb(field: str) -> float:
    with open("/proc/self/status") as handle:
        match = re.search(rf"^{field}:\s+(\d+) kB", handle.read(), re.M)
    return int(match.group(1)) / 1024 if match else float("nan")


# ------------------------------------------------------------------------ timing
def _best_time(fn, repeats: int) -> tuple[float, float]:
    """(best seconds, peak RSS growth in MB over the calls)."""
    base = _rss_mb("VmRSS")
    can_reset = _reset_peak_rss()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    peak = _rss_mb("VmHWM") - base if can_reset else float("nan")
    return best, peak


def matmul_gflops(n: int = 4096, repeats: int = 3) -> float:
    probe = InterleavedMatmul(n)
    probe.sample()  # warm up
    return max(probe.sample() for _ in range(repeats)) / 1e9


def _forward(model, images, layers):
    with torch.inference_mode():
        for _ in model.iter_layers(images, layers):
            pass


@dataclass(frozen=True)
class BlockTiming:
    """One transformer block of a timed forward: its input [batch, seq, C], whether it got
    RoPE (frame/global blocks do, DINOv2 blocks don't), its seconds, the matmul FLOP/s
    sampled right after it."""

    batch: int
    seq: int
    rope: bool
    seconds: float
    rate: float


class InterleavedMatmul:
    """The matmul rate sampled BETWEEN the blocks of a forward, and the forward's own time.

    This machine's speed drifts by up to 2x within a minute (shared host), so a matmul
    measured before or after a 30 s forward can be off by that much. Sampling an n^3
    matmul after the transformer blocks (DINOv2, frame and global; after every block, or
    once ``every_s`` seconds have passed) puts the reference in the same time windows as
    the work it is compared with. seconds x rate is then a drift-free cost.

    ``blocks`` keeps one :class:`BlockTiming` per block of the last ``time_blocks`` call,
    with the rate of the sample taken right after it (with ``every_s`` 0: its own sample).
    """

    def __init__(self, n: int = 4096, every_s: float = 0.0, dtype: torch.dtype = torch.float32) -> None:
        # out= keeps the probe from allocating: the forward's peak memory stays its own.
        # dtype: the bf16 rows compare the forward with a bf16 matmul (the rate it can reach).
        self.a, self.b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
        self.out = torch.empty(n, n, dtype=dtype)
        self.flops_each = 2 * n**3
        self.every_s = every_s
        self.seconds, self.samples, self.last, self.rate = 0.0, 0, 0.0, float("nan")
        self.blocks: list[BlockTiming] = []

    def sample(self) -> float:
        """Run one matmul; returns (and keeps as ``rate``) its FLOP/s."""
        start = time.perf_counter()
        torch.matmul(self.a, self.b, out=self.out)
        self.last = time.perf_counter()
        self.seconds += self.last - start
        self.samples += 1
        self.rate = self.flops_each / (self.last - start)
        return self.rate

    def time_blocks(self, model, fn) -> tuple[float, float]:
        """(seconds of fn() with the samples taken out, matmul GFLOP/s of its samples)."""
        inner = model._run_block  # every block of a forward runs through this hook

        def run_block(block, x, rope=None):
            start = time.perf_counter()
            out = inner(block, x, rope)
            seconds = time.perf_counter() - start
            if time.perf_counter() - self.last >= self.every_s:
                self.sample()
            self.blocks.append(BlockTiming(x.shape[0], x.shape[1], rope is not None, seconds, self.rate))
            return out

        self.seconds, self.samples, self.blocks = 0.0, 0, []
        self.sample()  # one sample before the call too
        before = self.seconds
        model._run_block = run_block
        try:
            start = time.perf_counter()
            fn()
            wall = time.perf_counter() - start
        finally:
            del model._run_block  # back to the class's method
        inside = self.seconds - before
        return wall - inside, self.samples * self.flops_each / self.seconds / 1e9

    def time_forward(self, model, images, layers) -> tuple[float, float]:
        return self.time_blocks(model, lambda: _forward(model, images, layers))


def _row(table, name, model, frames, size, layers, deepest, repeats, matmul=None):
    """Time one configuration. With ``matmul=None`` (the vggt-1b rows) the matmul rate is
    sampled between the forward's layers (:class:`InterleavedMatmul`); the best of
    ``repeats`` forwards is reported with the rate sampled around that one."""
    images = torch.rand(1, frames, 3, size, size)
    _forward(model, images, "1")  # warm-up (allocator, kernels)
    if matmul is None:
        probes = [InterleavedMatmul() for _ in range(repeats)]
        base = _rss_mb("VmRSS")
        can_reset = _reset_peak_rss()
        seconds, matmul = min(probe.time_forward(model, images, layers) for probe in probes)
        peak = _rss_mb("VmHWM") - base if can_reset else float("nan")
    else:
        seconds, peak = _best_time(lambda: _forward(model, images, layers), repeats)
    flops = aggregator_flops(model, frames, size, size, deepest)
    rate = flops / seconds / 1e9
    table.append(
        (
            name,
            f"{size}",
            str(frames),
            layers,
            f"{seconds:.3f}",
            f"{peak:.0f}",
            f"{flops / 1e9:.1f}",
            f"{rate:.1f}",
            f"{matmul:.1f}",
            f"{100 * rate / matmul:.0f}%",
        )
    )
    # seconds x matmul rate: a time in "matmul FLOPs", which the machine's drift cancels from
    return seconds * matmul


# ------------------------------------------------------------- bf16 vs fp32
# Attention kernels measured inside the real forward (they replace blocks.attend, which
# takes and returns [B, H, N, D] views of [B, N, H, D] tensors).
def _sdpa_views(q, k, v):
    return F.scaled_dot_product_attention(q, k, v)


def _sdpa_contiguous(q, k, v):
    """Heads-major contiguous copies first (what oneDNN / the flash kernel prefer)."""
    return F.scaled_dot_product_attention(q.contiguous(), k.contiguous(), v.contiguous())


def _bmm_heads(q, k, v, heads_per_chunk: int = 4):
    """bf16 bmm -> fp32 softmax -> bf16 bmm, a few heads at a time (bounded score memory)."""
    out = q.new_empty(q.shape[0], q.shape[2], q.shape[1], q.shape[3])  # [B, N, H, D]
    scale = q.shape[-1] ** -0.5
    for h in range(0, q.shape[1], heads_per_chunk):
        heads = slice(h, h + heads_per_chunk)
        scores = torch.matmul(q[:, heads] * scale, k[:, heads].transpose(-2, -1))
        probs = torch.softmax(scores, dim=-1, dtype=torch.float32).to(q.dtype)
        out[:, :, heads] = torch.matmul(probs, v[:, heads]).transpose(1, 2)
    return out.transpose(1, 2)


def _sdpa_query_chunks(q, k, v, chunk: int = 512, contiguous: bool = False):
    """SDPA over blocks of queries (keys/values whole): smaller working set per call."""
    if contiguous:
        q, k, v = q.contiguous(), k.contiguous(), v.contiguous()
    out = q.new_empty(q.shape[0], q.shape[2], q.shape[1], q.shape[3])  # [B, N, H, D]
    for start in range(0, q.shape[2], chunk):
        rows = slice(start, start + chunk)
        out[:, rows] = F.scaled_dot_product_attention(q[:, :, rows], k, v).transpose(1, 2)
    return out.transpose(1, 2)


ATTENTION_VARIANTS = {
    "sdpa, [B,H,N,D] views (library)": _sdpa_views,
    "sdpa, contiguous heads-major": _sdpa_contiguous,
    "bmm 4 heads, fp32 softmax": _bmm_heads,
    "sdpa, 512-query chunks": _sdpa_query_chunks,
    "sdpa, 512-query chunks, contiguous": lambda q, k, v: _sdpa_query_chunks(q, k, v, contiguous=True),
}


class AttentionTimer:
    """Time spent inside ``blocks.attend`` during a forward (its share of the forward)."""

    def __init__(self, kernel=None) -> None:
        self.kernel = kernel or blocks.attend
        self.seconds = 0.0

    @contextlib.contextmanager
    def installed(self):
        original = blocks.attend

        def timed(q, k, v):
            start = time.perf_counter()
            out = self.kernel(q, k, v)
            self.seconds += time.perf_counter() - start
            return out

        blocks.attend = timed
        try:
            yield self
        finally:
            blocks.attend = original


@contextlib.contextmanager
def fused_linears(enabled: bool = True):
    """With ``enabled`` False, ``blocks.linear`` takes its own F.linear + GELU path (what the
    bf16 projections were before the oneDNN post-op fusion) for the duration."""
    original = blocks._ONEDNN_LINEAR
    if not enabled:
        blocks._ONEDNN_LINEAR = None
    try:
        yield
    finally:
        blocks._ONEDNN_LINEAR = original


def layer_errors(model32, model16, images) -> list[float]:
    """Per-layer ||bf16 - fp32|| / ||fp32|| of all layers, both forwards in lockstep (two
    layers in memory at a time, not 2 x 24)."""
    errors = []
    with torch.inference_mode():
        for (_, ref), (_, out) in zip(model32.iter_layers(images, "all"), model16.iter_layers(images, "all")):
            errors.append(float((out.double() - ref.double()).norm() / ref.double().norm()))
    return errors


@dataclass
class Timed:
    seconds: float
    matmul: float  # GFLOP/s of the same-dtype matmul sampled between the blocks
    attention: float  # seconds inside attention
    peak: float  # MB of resident-set growth over the call


def timed_forward(model, images, dtype, kernel=None, fused=True) -> Timed:
    probe = InterleavedMatmul(2048, every_s=1.0, dtype=dtype)
    probe.sample()  # warm the probe's own kernel
    timer = AttentionTimer(kernel)
    _trim_heap()
    base = _rss_mb("VmRSS")
    can_reset = _reset_peak_rss()
    with timer.installed(), fused_linears(fused):
        seconds, matmul = probe.time_forward(model, images, "all")
    peak = _rss_mb("VmHWM") - base if can_reset else float("nan")
    return Timed(seconds, matmul, timer.seconds, peak)


UNFUSED = "bf16, unfused linears"


def precision_rows(model32, model16, sizes, repeats, frames=2):
    """fp32 and bf16 forwards of the same weights, alternated (fp32, bf16, bf16 without the
    oneDNN bias/GELU post-ops, fp32, ...) so the machine's drift hits all alike; best of
    ``repeats`` each."""
    rows, ratios = [], {}
    variants = (
        ("fp32", model32, torch.float32, True),
        ("bf16", model16, torch.bfloat16, True),
        (UNFUSED, model16, torch.bfloat16, False),
    )
    for size in sizes:
        images = torch.rand(1, frames, 3, size, size)
        for model in (model32, model16):  # warm-up (allocator, oneDNN kernel selection)
            _forward(model, images, "1")
        best: dict[str, Timed] = {}
        for _ in range(repeats):
            for name, model, dtype, fused in variants:
                result = timed_forward(model, images, dtype, fused=fused)
                if name not in best or result.seconds < best[name].seconds:
                    best[name] = result
        flops = aggregator_flops(model32, frames, size, size, model32.depth)
        attn_flops = aggregator_attention_flops(model32, frames, size, size, model32.depth)
        ratios[size] = best["bf16"].seconds / best["fp32"].seconds
        for name, *_ in variants:
            r = best[name]
            rate = flops / r.seconds / 1e9
            rows.append(
                (
                    "vggt-1b",
                    name,
                    str(size),
                    str(frames),
                    f"{r.seconds:.2f}",
                    f"{r.peak:.0f}",
                    f"{flops / 1e9:.0f}",
                    f"{rate:.0f}",
                    f"{r.matmul:.0f}",
                    f"{100 * rate / r.matmul:.0f}%",
                    f"{100 * r.attention / r.seconds:.0f}% ({100 * attn_flops / flops:.0f}% of FLOPs)",
                    f"{r.seconds / best['fp32'].seconds:.2f}x",
                )
            )
    return rows, ratios


def attention_variant_rows(model32, model16, size, rounds, error_size=224, frames=2):
    """Each attention kernel inside the whole bf16 forward at ``size`` px, ``rounds``
    interleaved rounds (best kept), plus its worst per-layer error vs fp32 at ``error_size``."""
    images = torch.rand(1, frames, 3, size, size)
    small = torch.rand(1, frames, 3, error_size, error_size)
    best: dict[str, Timed] = {}
    for _ in range(rounds):
        for name, kernel in ATTENTION_VARIANTS.items():
            result = timed_forward(model16, images, torch.bfloat16, kernel)
            if name not in best or result.seconds < best[name].seconds:
                best[name] = result
    attn_flops = aggregator_attention_flops(model32, frames, size, size, model32.depth)
    rows = []
    base = best[next(iter(ATTENTION_VARIANTS))].seconds
    for name, kernel in ATTENTION_VARIANTS.items():
        r = best[name]
        original = blocks.attend
        blocks.attend = kernel
        try:
            worst = max(layer_errors(model32, model16, small))
        finally:
            blocks.attend = original
        rows.append(
            (
                name,
                f"{r.seconds:.2f}",
                f"{r.seconds / base:.2f}x",
                f"{r.attention:.2f}",
                f"{100 * r.attention / r.seconds:.0f}%",
                f"{attn_flops / r.attention / 1e9:.0f}",
                f"{r.matmul:.0f}",
                f"{worst:.1e}",
            )
        )
    return rows


def _print_table(title, header, rows):
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    print(f"\n## {title}")
    print("| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for row in rows:
        print("| " + " | ".join(str(x).ljust(w) for x, w in zip(row, widths)) + " |")


def reuse_sweep(model, views_list, size, repeats, chunk_size=8):
    """Reuse vs naive scoring of all pairs of N views with vggt-1b at a small size (its
    real GEMM shapes, so the patch stage and the blocks run at their real relative
    efficiency). Both batch `chunk_size` pairs per call, so the ratio isolates the reuse
    of the patch stage (not batching effects). Ratios compare drift-free costs."""
    rows = []
    probe = InterleavedMatmul(2048, every_s=0.5)
    for n in views_list:
        views = torch.rand(n, 3, size, size)
        pairs = torch.tensor(list(itertools.combinations(range(n), 2)))

        def naive(views=views, pairs=pairs):
            with torch.inference_mode():
                for begin in range(0, len(pairs), chunk_size):
                    images = views[pairs[begin : begin + chunk_size]]  # [p, 2, 3, H, W]
                    for _ in model.iter_layers(images, "all"):
                        pass

        def reuse(views=views, pairs=pairs):
            with torch.inference_mode():
                for _ in model.iter_pair_layers(views, pairs, "all", chunk_size=chunk_size):
                    pass

        if n == views_list[0]:
            naive(), reuse()  # warm-up: first-call allocations would bill the first row
        t_naive = t_reuse = cost_naive = cost_reuse = float("inf")
        for _ in range(repeats):  # alternate the two
            seconds, rate = probe.time_blocks(model, naive)
            t_naive, cost_naive = min(t_naive, seconds), min(cost_naive, seconds * rate)
            seconds, rate = probe.time_blocks(model, reuse)
            t_reuse, cost_reuse = min(t_reuse, seconds), min(cost_reuse, seconds * rate)
        n_pairs = len(pairs)
        rows.append(
            (
                str(n),
                str(n_pairs),
                f"{t_naive:.1f}",
                f"{t_reuse:.1f}",
                f"{cost_reuse / cost_naive:.2f}x",
                f"{reuse_flop_ratio(model, n, n_pairs, size):.2f}x",
            )
        )
    return rows


def reuse_flop_ratio(model, n_views, n_pairs, size):
    """FLOPs(reuse) / FLOPs(naive) for all pairs of n_views views."""
    patch = aggregator_flops(model, 1, size, size, 0)
    rest = aggregator_flops(model, 2, size, size, model.depth, patch_stage=False)
    return (n_views * patch + n_pairs * rest) / (n_pairs * (2 * patch + rest))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=1, help="best-of repeats for the vggt-1b rows")
    parser.add_argument("--skip-1b", action="store_true", help="skip the vggt-1b forward rows (minutes)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[224, 518])
    parser.add_argument("--skip-early-exit", action="store_true", help="skip the fp32 layers 1-12 row")
    parser.add_argument("--skip-attention", action="store_true", help="skip the bf16 attention-kernel sweep")
    parser.add_argument(
        "--skip-precision", action="store_true", help="skip the fp32 vs bf16 rows and their per-layer errors"
    )
    parser.add_argument("--attention-rounds", type=int, default=1, help="interleaved rounds of the kernel sweep")
    parser.add_argument("--skip-reuse", action="store_true", help="skip the reuse-vs-naive sweep")
    parser.add_argument("--reuse-views", type=int, nargs="+", default=[4, 8, 16])
    parser.add_argument("--reuse-size", type=int, default=112)
    parser.add_argument("--reuse-repeats", type=int, default=1)
    args = parser.parse_args()

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, cpu count {os.cpu_count()}, "
        f"load average {os.getloadavg()[0]:.1f} (other processes skew every figure)"
    )
    matmul = matmul_gflops()
    bf16_probe = InterleavedMatmul(dtype=torch.bfloat16)
    bf16_probe.sample()
    print(
        f"4096^3 matmul: fp32 {matmul:.1f} GFLOP/s, bf16 {max(bf16_probe.sample() for _ in range(3)) / 1e9:.1f} GFLOP/s"
    )
    header = (
        "model",
        "px",
        "frames",
        "layers",
        "seconds",
        "peak MB",
        "GFLOP",
        "GFLOP/s",
        "matmul GFLOP/s",
        "of matmul",
    )
    rows = []
    for preset in ("tiny", "tiny-dinov2"):
        torch.manual_seed(0)
        model = build_aggregator(preset).eval()
        _row(rows, preset, model, 2, 56, "all", model.depth, 20, matmul)
    _print_table("forward cost, tiny presets (B = 1, fp32)", header, rows)

    if args.skip_1b and args.skip_reuse:
        return
    torch.manual_seed(0)
    start = time.perf_counter()
    model = realistic_scales(build_aggregator("vggt-1b").freeze())
    print(f"vggt-1b built with random weights (realistic LayerScale) in {time.perf_counter() - start:.1f} s")
    if not args.skip_1b:
        model16 = copy.deepcopy(model).set_precision("bf16")
        big = max(args.sizes)
        if not args.skip_precision:
            prec_rows, ratios = precision_rows(model, model16, args.sizes, args.repeats)
            _print_table(
                "vggt-1b fp32 vs bf16 (B = 1, random weights; alternated in this run)",
                (
                    "model",
                    "precision",
                    "px",
                    "frames",
                    "seconds",
                    "peak MB",
                    "GFLOP",
                    "GFLOP/s",
                    "same-dtype matmul GFLOP/s",
                    "of matmul",
                    "attention share of time",
                    "time vs fp32",
                ),
                prec_rows,
            )
            print(f"\nbf16 / fp32 time at {big} px: {ratios[big]:.2f}x (target <= 0.25x)")
            for size in args.sizes:
                errors = layer_errors(model, model16, torch.rand(1, 2, 3, size, size))
                print(
                    f"per-layer rel err bf16 vs fp32 at {size} px: max {max(errors):.2e} (layer "
                    f"{errors.index(max(errors)) + 1}), min {min(errors):.2e}; all: "
                    + " ".join(f"{e:.1e}" for e in errors)
                    + f" -> {'PASS' if max(errors) <= 1e-2 else 'FAIL'} (<= 1e-2)"
                )
            weights32 = sum(p.numel() * p.element_size() for p in model.parameters()) / 2**20
            weights16 = sum(p.numel() * p.element_size() for p in model16.parameters()) / 2**20
            print(f"weights: fp32 {weights32:.0f} MB, bf16 backbone {weights16:.0f} MB")
        if not args.skip_attention:
            variant_rows = attention_variant_rows(model, model16, big, args.attention_rounds)
            _print_table(
                f"bf16 attention kernels inside the vggt-1b forward at {big} px (2 frames)",
                (
                    "kernel",
                    "forward s",
                    "vs library",
                    "attention s",
                    "attention share",
                    "attention GFLOP/s",
                    "bf16 matmul GFLOP/s",
                    "max layer err vs fp32 (224 px)",
                ),
                variant_rows,
            )
        del model16
        if not args.skip_early_exit:
            early_rows = []
            full = _row(early_rows, "vggt-1b", model, 2, big, "all", 24, args.repeats)
            early = _row(early_rows, "vggt-1b", model, 2, big, "1-12", 12, args.repeats)
            _print_table("fp32 early exit (B = 1)", header, early_rows)
            flop_ratio = aggregator_flops(model, 2, big, big, 12) / aggregator_flops(model, 2, big, big, 24)
            print(
                f"\nearly exit at layer 12 / all at {big} px: {early / full:.2f}x cost (drift-corrected) "
                f"({flop_ratio:.2f}x FLOPs; target <= 0.70x)"
            )
        share = 1 - aggregator_flops(model, 2, big, big, 24, patch_stage=False) / aggregator_flops(
            model, 2, big, big, 24
        )
        print(f"patch (DINOv2) stage share of the vggt-1b FLOPs at {big} px: {100 * share:.0f}%")
        print(
            f"vggt-1b reuse FLOP ratio at {big} px: "
            + ", ".join(f"N={n}: {reuse_flop_ratio(model, n, n * (n - 1) // 2, big):.2f}x" for n in args.reuse_views)
        )
    if not args.skip_reuse:
        reuse_rows = reuse_sweep(model, args.reuse_views, args.reuse_size, args.reuse_repeats)
        _print_table(
            f"pair scoring, all pairs of N views, vggt-1b at {args.reuse_size} px, 8 pairs per call",
            ("N", "pairs", "naive s", "reuse s", "reuse/naive (drift-corrected)", "FLOP ratio"),
            reuse_rows,
        )
        print("target: reuse/naive <= 0.75x at N = 8")


if __name__ == "__main__":
    main()
