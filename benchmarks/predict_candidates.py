"""Predict's candidate stage against scoring every pair, on synthetic photo folders with known
co-visibility (a script, not a timed test).

    python benchmarks/predict_candidates.py [--views 24 48 96] [--ckpt DEMO_HEAD.ckpt] [--per-photo 10] [--expand 4]

For each N: one synthetic house (covis_lightning.data.synthetic: make_floor + render_graph, the
demo's renderer, exact ray-cast co-visibility labels) rendered as N photos into a folder; then
predict on it twice in this process, ``model.predict_candidates=all`` and ``=retrieval``, with
the tiny backbone and an MoE head (the demo head of ``fit -c experiments/demo.yaml`` with
``--ckpt``, else a randomly initialised one of the same size: the cost is the same, the scores
are not). Both select ``mst_budget`` pairs at the SAME budget, 5 pairs per photo (fraction
5N / M). Printed per N: wall time of each predict (trainer.predict, the candidate stage
included), the ratio, head-scored pairs, the share of the pairs ``all`` selects that
``retrieval`` also selects, the recall / precision of truly co-visible pairs (benchmark label)
of each selection and whether its pair graph is connected. Also: this CPU's fp32 and bf16
matmul GFLOP/s (measured in the same run), and the cost model's estimate (backbone/cost.py)
for vggt-1b at 518 px, N = 100 and 1000, on this CPU in fp32 and bf16 and on an H100
(calibrated on the released VGGT's published 0.05 s per 2 frames). ``--cost-only``: just those.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import lightning as L
import numpy as np
import torch
from PIL import Image

from covis_lightning.backbone import build_aggregator
from covis_lightning.backbone.cost import aggregator_flops, patch_stage_flops
from covis_lightning.data.datamodule import CoVisionDataModule
from covis_lightning.data.synthetic import SyntheticConfig, make_floor, render_graph
from covis_lightning.model.module import CoVisModel
from covis_lightning.model.predict_progress import FORWARD_EFFICIENCY, matmul_rate
from covis_lightning.pairs import is_connected, read_pairs

PER_PHOTO_BUDGET = 5  # pairs per photo selected for matching, for both modes


def render_folder(folder: Path, n: int, seed: int) -> set[tuple[int, int]]:
    """N photos of one house into ``folder``; returns the truly co-visible pairs (i < j)."""
    rng = np.random.default_rng(seed)
    scene = make_floor(rng)
    config = SyntheticConfig(min_views=n, max_views=n, width=64, height=64)
    graph = render_graph(scene, rng, config)
    folder.mkdir(parents=True)
    for k, rgb in enumerate(graph.rgb):
        Image.fromarray(rgb).save(folder / f"view_{k:03d}.png")
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    return {pair for pair, label in zip(pairs, graph.labels) if label == 1}


def run_predict(
    folder: Path, out: Path, candidates: str, per_photo: int, expand: int, budget: float, ckpt: str | None
) -> dict:
    model = CoVisModel(
        backbone="tiny",
        layers="all",
        head="moe",
        proj_dim=64,
        num_queries=4,
        summary_heads=4,
        image_size=56,
        gradient_checkpointing=False,
        predict_dir=str(out),
        predict_policy="mst_budget",
        predict_budget=budget,
        predict_candidates=candidates,
        predict_candidates_per_photo=per_photo,
        predict_candidates_expand=expand,
    )
    calls = {"pairs": 0}
    forward_batch = model.forward_batch

    def counting(batch, patch_tokens=None):
        calls["pairs"] += batch.num_pairs
        return forward_batch(batch, patch_tokens=patch_tokens)

    model.forward_batch = counting  # type: ignore[method-assign]
    data = CoVisionDataModule(predict_folder=str(folder), image_size=56, eval_batch_size=32, num_workers=0)
    trainer = L.Trainer(
        accelerator="cpu", devices=1, logger=False, enable_progress_bar=False, enable_checkpointing=False
    )
    start = time.perf_counter()
    trainer.predict(model, datamodule=data, ckpt_path=ckpt, return_predictions=False)
    seconds = time.perf_counter() - start
    names = sorted(p.name for p in folder.iterdir())
    index = {name: k for k, name in enumerate(names)}
    selected = {tuple(sorted((index[a], index[b]))) for a, b in read_pairs(out / folder.name / "pairs.txt")}
    return {"seconds": seconds, "head_pairs": calls["pairs"], "selected": selected, "n": len(names)}


# The released VGGT README's H100 figure: 0.05 s for the whole model on 2 frames at 518 px. The
# aggregator is most of that model's FLOPs, so the rate it implies is a lower bound of the
# aggregator's own H100 rate: a calibration from a published measurement, not one of ours.
H100_SECONDS_PER_2_FRAMES = 0.05


def bf16_matmul_rate() -> tuple[float, int]:
    """bf16 matmul FLOP/s and the size measured. Without AVX-512 BF16 / AMX oneDNN emulates bf16
    and one 4096^3 product takes ~20 min, so such a CPU is probed at 1024^3 (its rate does not
    grow with size: it is element-wise emulation, not a blocked kernel)."""
    native = torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()
    n = 4096 if native else 1024
    return matmul_rate(torch.bfloat16, n=n, repeats=1), n


def cost_model(rate_fp32: float, rate_bf16: float, per_photo: int, expand: int) -> list[str]:
    """vggt-1b at 518 px: all pairs vs the retrieval candidates (upper bound N*k + N - 1 shortlist
    pairs + expand*N expanded ones), in
    hours on this CPU (fp32 and bf16, each measured matmul rate x FORWARD_EFFICIENCY) and in
    minutes on an H100 (bf16, calibrated on H100_SECONDS_PER_2_FRAMES)."""
    with torch.device("meta"):
        model = build_aggregator("vggt-1b")
    size, deepest = 518, model.depth
    patch = patch_stage_flops(model, 1, size, size)
    pair_blocks = aggregator_flops(model, 2, size, size, deepest, patch_stage=False)
    single = aggregator_flops(model, 1, size, size, deepest, patch_stage=False)
    h100_rate = aggregator_flops(model, 2, size, size, deepest) / H100_SECONDS_PER_2_FRAMES
    rates = {
        "this CPU fp32": rate_fp32 * FORWARD_EFFICIENCY[torch.float32] * 3600,
        "this CPU bf16": rate_bf16 * FORWARD_EFFICIENCY[torch.bfloat16] * 3600,
    }
    rows = [
        f"(H100 rate implied by {H100_SECONDS_PER_2_FRAMES} s per 2 frames: {h100_rate / 1e12:.0f} TFLOP/s)",
        "",
        "| N | candidates | pairs | PFLOP | this CPU fp32 | this CPU bf16 | H100 bf16 | retrieval / all |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n in (100, 1000):
        m = n * (n - 1) // 2
        shortlist = min(m, n * per_photo + n - 1 + n * expand)
        all_flops = n * patch + m * pair_blocks
        retrieval_flops = n * patch + n * single + shortlist * pair_blocks
        for mode, pairs, flops in (("all", m, all_flops), ("retrieval", shortlist, retrieval_flops)):
            cpu = " | ".join(f"{flops / per_hour:,.1f} h" for per_hour in rates.values())
            ratio = f"{retrieval_flops / all_flops:.3f}x" if mode == "retrieval" else ""
            rows.append(
                f"| {n} | {mode} | {pairs}{' (<=)' if mode == 'retrieval' else ''} | {flops / 1e15:.2f} | {cpu} | "
                f"{flops / h100_rate / 60:.1f} min | {ratio} |"
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--views", type=int, nargs="+", default=[24, 48, 96])
    parser.add_argument("--per-photo", type=int, default=10)
    parser.add_argument("--expand", type=int, default=4, help="model.predict_candidates_expand (the default)")
    parser.add_argument("--ckpt", default=None, help="a demo head checkpoint (fit -c experiments/demo.yaml)")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--cost-only", action="store_true", help="only the matmul rates and the cost model")
    args = parser.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    print(f"load average {os.getloadavg()[0]:.1f}; torch {torch.__version__}, {torch.get_num_threads()} threads")
    with open("/proc/cpuinfo") as handle:
        model_name = next((line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")), "?")
    rates = {"float32": matmul_rate(torch.float32, n=4096, repeats=1)}
    print(f"CPU {model_name}; 4096^3 matmul fp32 {rates['float32'] / 1e9:.1f} GFLOP/s (bf16 at the end)", flush=True)
    if args.cost_only:
        print_cost_model(model_name, rates["float32"], args.per_photo, args.expand)
        return
    head = f"demo head {args.ckpt}" if args.ckpt else "randomly initialised MoE head (demo size)"
    print(f"tiny backbone, 56 px, {head}; budget {PER_PHOTO_BUDGET} pairs per photo (mst_budget)")
    print(f"retrieval: k = {args.per_photo} nearest per photo + spanning tree, then {args.expand} x N pairs by score")
    table = [
        "| N | pairs | all s | retrieval s | ratio | head pairs all / retrieval | all's selection kept | "
        "recall all / retrieval | precision all / retrieval | connected all / retrieval |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.views:
            folder = Path(tmp) / f"house_{n}"
            truth = render_folder(folder, n, args.seed + n)
            m = n * (n - 1) // 2
            budget = min(1.0, PER_PHOTO_BUDGET * n / m)
            runs = {
                mode: run_predict(
                    folder, Path(tmp) / f"pred_{mode}_{n}", mode, args.per_photo, args.expand, budget, args.ckpt
                )
                for mode in ("all", "retrieval")
            }
            a, r = runs["all"], runs["retrieval"]
            kept = len(a["selected"] & r["selected"]) / max(len(a["selected"]), 1)

            def recall(sel: set, truth: set = truth) -> float:
                return len(sel & truth) / max(len(truth), 1)

            def precision(sel: set, truth: set = truth) -> float:
                return len(sel & truth) / max(len(sel), 1)

            row = {
                "n": n,
                "pairs": m,
                "positives": len(truth),
                "all_s": a["seconds"],
                "retrieval_s": r["seconds"],
                "ratio": r["seconds"] / a["seconds"],
                "head_pairs": [a["head_pairs"], r["head_pairs"]],
                "kept": kept,
                "recall": [recall(a["selected"]), recall(r["selected"])],
                "precision": [precision(a["selected"]), precision(r["selected"])],
                "connected": [is_connected(n, sorted(a["selected"])), is_connected(n, sorted(r["selected"]))],
            }
            results.append(row)
            table.append(
                f"| {n} | {m} ({len(truth)} co-visible) | {a['seconds']:.1f} | {r['seconds']:.1f} | "
                f"{row['ratio']:.2f}x | {a['head_pairs']} / {r['head_pairs']} | {kept:.0%} | "
                f"{row['recall'][0]:.0%} / {row['recall'][1]:.0%} | {row['precision'][0]:.0%} / "
                f"{row['precision'][1]:.0%} | {'yes' if row['connected'][0] else 'NO'} / "
                f"{'yes' if row['connected'][1] else 'NO'} |"
            )
            print(table[-1], flush=True)
    print("\n".join(table))
    print(json.dumps(results, default=float), flush=True)
    print_cost_model(model_name, rates["float32"], args.per_photo, args.expand)


def print_cost_model(model_name: str, rate_fp32: float, per_photo: int, expand: int) -> None:
    # bf16 last: on a CPU without bf16 kernels even the probe takes a while
    rate_bf16, n = bf16_matmul_rate()
    fp32, bf16 = f"{rate_fp32 / 1e9:.1f}", f"{rate_bf16 / 1e9:.2f}"
    print(f"CPU {model_name}; 4096^3 matmul fp32 {fp32} GFLOP/s, {n}^3 bf16 {bf16} GFLOP/s")
    efficiency = {str(dtype).removeprefix("torch."): share for dtype, share in FORWARD_EFFICIENCY.items()}
    print(f"\ncost model (backbone/cost.py), vggt-1b at 518 px, k = {per_photo}, expand = {expand}, x {efficiency}:")
    print("\n".join(cost_model(rate_fp32, rate_bf16, per_photo, expand)))


if __name__ == "__main__":
    main()
