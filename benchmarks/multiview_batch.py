"""Multiview effective batch 32: real batches of 32 graphs vs 1 graph x 32 accumulated steps.

    python benchmarks/multiview_batch.py                  # tiny preset, 8-view and 4-8-view graphs
    python benchmarks/multiview_batch.py --batches 1 --image-size 28

Both give one AdamW step per 32 graphs (the paper's batch 32). Measured through the public API
only (CoVisionDataModule + CoVisModel + Trainer.fit) on a synthetic Co-VisiON root written to a
temporary folder; reports seconds per effective batch of 32 graphs, then the analytic memory
estimate of one multiview graph at 518 px. Ratios come from one run on one machine.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import lightning as L

from covis_lightning.data import CoVisionDataModule
from covis_lightning.data.synthetic import SyntheticConfig, generate_dataset
from covis_lightning.model import CoVisModel

EFFECTIVE = 32


def run(root: Path, split: Path, batch_size: int, accumulate: int, batches: int, size: int, cache: Path) -> float:
    """Seconds per effective batch (EFFECTIVE graphs, one optimizer step) over `batches` steps."""
    L.seed_everything(0, verbose=False)
    data = CoVisionDataModule(
        mode="multiview",
        train_roots=[str(root)],
        split_file=str(split),
        image_size=size,
        batch_size=batch_size,
        cache_dir=str(cache),
        compute_overlap=False,  # not needed for training; keeps the benchmark about the step
    )
    model = CoVisModel(  # the demo's head size: the comparison is about batching, not head width
        mode="multiview",
        backbone="tiny",
        image_size=size,
        layers="all",
        proj_dim=64,
        num_queries=4,
        save_predictions=False,
    )
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        max_epochs=1,
        limit_train_batches=batches * accumulate,
        limit_val_batches=0,
        accumulate_grad_batches=accumulate,
        enable_checkpointing=False,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    start = time.perf_counter()
    trainer.fit(model, datamodule=data)
    elapsed = time.perf_counter() - start
    assert trainer.global_step == batches, (trainer.global_step, batches)  # one optimizer step per 32 graphs
    return elapsed / batches


def memory_per_graph_gb(views: int = 8, size: int = 518, layers: int = 24, channels: int = 2048) -> float:
    """Tokens the trained embedder keeps for backward: [S, P_tok, C] per layer, fp32."""
    tokens = (size // 14) ** 2 + 5  # patches + camera/register tokens
    return views * tokens * channels * 4 * layers / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=1, help="effective batches (optimizer steps) timed")
    parser.add_argument("--image-size", type=int, default=28)
    args = parser.parse_args()
    logging.getLogger("lightning").setLevel(logging.ERROR)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, views in (("8 views each", (8, 8)), ("4-8 views", (4, 8))):
            config = SyntheticConfig(
                gibson_scenes=24,
                gibson_versions=2,
                max_floors=1,
                min_views=views[0],
                max_views=views[1],
                width=32,
                height=32,
                write_hm3d=False,
            )
            out = Path(tmp) / name.replace(" ", "_")
            dataset = generate_dataset(out, config)
            for label, batch, accumulate in (("real batch 32", EFFECTIVE, 1), ("1 x 32 accumulated", 1, EFFECTIVE)):
                warm = run(dataset.gibson_root, dataset.gibson_split, batch, accumulate, 1, args.image_size, out / "c")
                seconds = run(
                    dataset.gibson_root,
                    dataset.gibson_split,
                    batch,
                    accumulate,
                    args.batches,
                    args.image_size,
                    out / "c",
                )
                rows.append((name, label, warm, seconds))
    print(f"| graphs | batching | warm-up s | s per 32 graphs ({args.image_size} px, tiny) |")
    print("|---|---|---|---|")
    for name, label, warm, seconds in rows:
        print(f"| {name} | {label} | {warm:.2f} | {seconds:.2f} |")
    one = memory_per_graph_gb()
    print(
        f"\n518 px, 8 views, 24 layers of VGGT-1B tokens kept for the head's backward: {one:.1f} GB per graph "
        f"in fp32 ({one / 2:.1f} GB bf16); a real batch of 32 graphs holds {32 * one:.0f} GB, "
        f"accumulation one graph at a time."
    )


if __name__ == "__main__":
    main()
