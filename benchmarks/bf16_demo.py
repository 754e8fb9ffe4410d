"""Accuracy gate of the bf16 backbone on the demo (a script, not a test: minutes).

    python benchmarks/bf16_demo.py [--epochs 8] [--workdir DIR]

Trains the demo head (experiments/demo.yaml, fp32 backbone) in a scratch folder, then
validates the best checkpoint twice on the same validation pairs: backbone fp32 and bf16.
Gates: val IoU* and AUC (per graph) within 0.005, pair scores within 0.01 mean absolute
difference. Exit code 0 when every gate holds, 1 otherwise.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from covis_lightning.analysis import load_predictions

DEMO = Path(__file__).resolve().parents[1] / "experiments" / "demo.yaml"
QUIET = ["--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false"]
METRICS = ("val/iou_star_per_graph", "val/auc_per_graph")


def _last_run(root: Path) -> Path:
    return sorted((root / "runs" / "demo").glob("version_*"), key=lambda p: int(p.name.split("_")[1]))[-1]


def _cli(args: list[str]) -> None:
    """One CLI command in its own process (a second LightningCLI in one process after a fit
    failed building its parser: jsonargparse state carried over)."""
    subprocess.run([sys.executable, "-m", "covis_lightning", *args], check=True)


def _validate(precision: str, ckpt: Path, root: Path) -> tuple[dict, object, float]:
    start = time.perf_counter()
    _cli(["validate", "-c", "demo.yaml", "--ckpt_path", str(ckpt), f"--model.backbone_precision={precision}", *QUIET])
    seconds = time.perf_counter() - start
    run = _last_run(root)
    with open(run / "metrics.csv") as handle:
        rows = [r for r in csv.DictReader(handle) if r.get(METRICS[0])]
    return {key: float(rows[-1][key]) for key in METRICS}, load_predictions(run / "val" / "predictions.npz"), seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--workdir", type=Path, default=None, help="scratch folder (default: a temporary one)")
    parser.add_argument("--ckpt", type=Path, default=None, help="skip the fit: validate this demo head checkpoint")
    parser.add_argument(
        "--limit-train-batches", type=int, default=None, help="train batches per epoch (a shorter fit on a busy host)"
    )
    args = parser.parse_args()
    root = args.workdir or Path(tempfile.mkdtemp(prefix="bf16_demo_"))
    root.mkdir(parents=True, exist_ok=True)
    shutil.copy(DEMO, root / "demo.yaml")
    os.chdir(root)
    print(f"scratch folder {root}; load average {os.getloadavg()[0]:.1f}")
    if args.ckpt is None:
        limit = (
            [] if args.limit_train_batches is None else [f"--trainer.limit_train_batches={args.limit_train_batches}"]
        )
        _cli(
            [
                "fit",
                "-c",
                "demo.yaml",
                f"--trainer.max_epochs={args.epochs}",
                "--model.backbone_precision=fp32",
                *limit,
                *QUIET,
            ]
        )
        ckpts = sorted((_last_run(root) / "checkpoints").glob("best-*.ckpt"))
        if not ckpts:
            print("no best checkpoint written", file=sys.stderr)
            return 1
        ckpt = ckpts[-1]
    else:
        ckpt = args.ckpt.resolve()
    fp32, pred32, t32 = _validate("fp32", ckpt, root)
    bf16, pred16, t16 = _validate("bf16", ckpt, root)
    order32 = np.lexsort((pred32.view_j, pred32.view_i, pred32.graph))
    order16 = np.lexsort((pred16.view_j, pred16.view_i, pred16.graph))
    same_pairs = all(
        np.array_equal(getattr(pred32, name)[order32], getattr(pred16, name)[order16])
        for name in ("graph", "view_i", "view_j")
    )
    if not same_pairs:
        print("the two validations scored different pairs", file=sys.stderr)
        return 1
    diff = np.abs(pred32.probs[order32] - pred16.probs[order16])
    print(f"\ncheckpoint {ckpt.name}; {pred32.num_pairs} validation pairs in {pred32.num_graphs} graphs")
    print("| metric | fp32 backbone | bf16 backbone | abs diff | gate |")
    print("|---|---|---|---|---|")
    ok = True
    for key in METRICS:
        delta = abs(bf16[key] - fp32[key])
        ok &= delta <= 0.005
        print(f"| {key} | {fp32[key]:.4f} | {bf16[key]:.4f} | {delta:.4f} | <= 0.005 |")
    ok &= float(diff.mean()) <= 0.01
    print(f"| pair scores mean abs diff | | | {diff.mean():.5f} (max {diff.max():.4f}) | <= 0.01 |")
    print(f"validate wall time: fp32 {t32:.1f} s, bf16 {t16:.1f} s")
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
