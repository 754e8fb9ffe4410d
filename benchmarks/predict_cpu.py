"""Wall time of pairwise predict on a photo folder on this CPU, fp32 vs bf16 backbone.

    python benchmarks/predict_cpu.py [--photos 10] [--size 518] [--precisions fp32 bf16]

Runs the real CLI (``predict``, vggt-1b with random weights, the zero-shot head over all
layers, patch-stage reuse on) on a folder of random photos, once per backbone precision,
and prints the wall time, the time estimate PredictProgress logged before the first batch
and the eval batch size it picked. With fewer photos than ``--extrapolate-to`` it also
extrapolates to that many with the cost model (views x patch stage + pairs x blocks, at the
FLOP rate measured in the run), labelled as such.
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

import torch
import yaml
from PIL import Image

from covis_lightning.backbone import build_aggregator
from covis_lightning.backbone.cost import aggregator_flops, patch_stage_flops
from covis_lightning.cli import main as cli


class _Capture(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def _photos(folder: Path, n: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    gen = torch.Generator().manual_seed(0)
    for k in range(n):
        pixels = (torch.rand(384, 512, 3, generator=gen) * 255).to(torch.uint8).numpy()
        Image.fromarray(pixels).save(folder / f"photo_{k:02d}.jpg")


def _flops(backbone: str, n_photos: int, size: int) -> float:
    with torch.device("meta"):
        model = build_aggregator(backbone)
    pairs = n_photos * (n_photos - 1) // 2
    return n_photos * patch_stage_flops(model, 1, size, size) + pairs * aggregator_flops(
        model, 2, size, size, model.depth, patch_stage=False
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--photos", type=int, default=10)
    parser.add_argument("--size", type=int, default=518)
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--extrapolate-to", type=int, default=10)
    parser.add_argument("--backbone", default="vggt-1b", help="preset (e.g. tiny with --size 56 for a smoke run)")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="predict_cpu_"))
    _photos(root / "photos", args.photos)
    os.chdir(root)  # the CLI writes its config copy into the working directory
    print(
        f"{args.photos} photos -> {args.photos * (args.photos - 1) // 2} pairs at {args.size} px; "
        f"load {os.getloadavg()[0]:.1f}"
    )
    capture = _Capture()
    logging.getLogger("covis_lightning").addHandler(capture)
    logging.getLogger("covis_lightning").setLevel(logging.INFO)
    rows = []
    for precision in args.precisions:
        config = {
            "trainer": {"accelerator": "cpu", "devices": 1, "logger": False, "enable_progress_bar": False},
            "model": {
                "backbone": args.backbone,
                "weights": None,
                "head": "zero_shot",
                "layers": "all",
                "backbone_precision": precision,
                "predict_dir": str(root / f"out_{precision}"),
            },
            "data": {"mode": "pairwise", "predict_folder": str(root / "photos"), "image_size": args.size},
        }
        path = root / f"predict_{precision}.yaml"
        path.write_text(yaml.safe_dump(config))
        capture.messages.clear()
        start = time.perf_counter()
        cli(["predict", "-c", str(path)])
        wall = time.perf_counter() - start
        estimate = next((m for m in capture.messages if m.startswith("predict: ") and "estimated" in m), "-")
        batch = next((m for m in capture.messages if m.startswith("eval batch size")), "eval batch size: configured")
        progress = [m for m in capture.messages if m.startswith("predict: ") and "ETA" in m]
        rows.append((precision, wall, estimate, batch, progress))
    flops = _flops(args.backbone, args.photos, args.size)
    target = _flops(args.backbone, args.extrapolate_to, args.size)
    print("\n| precision | wall s (build + predict) | estimate before batch 1 | batch size | progress lines |")
    print("|---|---|---|---|---|")
    for precision, wall, estimate, batch, progress in rows:
        print(f"| {precision} | {wall:.0f} | {estimate} | {batch.split(' (')[0]} | {len(progress)} |")
    for precision, _, _, _, progress in rows:
        for line in progress:
            print(f"  {precision}: {line}")
    walls = {precision: wall for precision, wall, *_ in rows}
    if {"fp32", "bf16"} <= walls.keys():  # by name: --precisions may list them in either order
        print(f"\nbf16 / fp32 wall time: {walls['bf16'] / walls['fp32']:.2f}x")
    if args.photos != args.extrapolate_to:
        for precision, wall, *_ in rows:
            print(
                f"EXTRAPOLATED (cost model, not measured) {args.extrapolate_to} photos, {precision}: "
                f"~{wall * target / flops / 60:.1f} min ({target / flops:.1f}x the FLOPs of this run)"
            )


if __name__ == "__main__":
    main()
