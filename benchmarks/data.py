"""Data pipeline speed: index build vs cached load, and loader throughput at 518 px.

    python benchmarks/data.py [--graphs 24] [--workers 0 1 2] [--batches 6]

1. Index: a synthetic Gibson-like root (``--graphs`` graphs of 8 views at 256x144) is
   indexed from scratch (with and without overlap by reprojection) and then loaded from the
   JSON cache; the per-graph cost is extrapolated to HM3D (755 scenes, ~1,400 graphs).
2. Loader: graphs of 8 views at the real 512x288 PNG size, preprocessed to 518 px
   ("square"), pairwise batches of 32 pairs and multiview batches of 1 graph, with 0, 1
   and 2 workers. The last column says how long a training step may take before the
   loader, not the model, sets the pace.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from covis_lightning.data import CoVisionDataModule
from covis_lightning.data import synthetic as syn
from covis_lightning.data.reader import OverlapSettings, fingerprint, load_index


def _write_graphs(root: Path, graphs: int, views: int, width: int, height: int, labels: bool) -> None:
    """Render graphs with the package's generator; exact labels (slow at 512 px) only when `labels`."""
    config = syn.SyntheticConfig(width=width, height=height, min_views=views, max_views=views)
    for g in range(graphs):
        scene = syn.make_floor(np.random.default_rng(g))
        rel = f"./temp/More_vis/Bench{g:03d}-1/0/saved_obs"
        graph = syn.render_graph(scene, np.random.default_rng(1000 + g), config, exact_labels=labels)
        syn.write_graph(root / rel, rel, graph)


def _timed(fn, repeat: int = 1) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_index(tmp: Path, graphs: int) -> None:
    root = tmp / "index_root"
    _write_graphs(root, graphs, 8, 256, 144, labels=True)
    cache = tmp / "cache"
    rows = [
        ("fingerprint only (stat calls)", _timed(lambda: fingerprint(root, OverlapSettings()), 3)),
        (
            "build, no overlap",
            _timed(lambda: load_index([root], cache, OverlapSettings(compute=False), use_cache=False)),
        ),
        (
            "build, overlap stride 2",
            _timed(lambda: load_index([root], cache, OverlapSettings(stride=2), use_cache=False)),
        ),
        (
            "build, overlap stride 4",
            _timed(lambda: load_index([root], cache, OverlapSettings(stride=4), use_cache=False)),
        ),
    ]
    load_index([root], cache, OverlapSettings(stride=2))  # write the cache
    rows.append(
        ("cached load (fingerprint + JSON)", _timed(lambda: load_index([root], cache, OverlapSettings(stride=2)), 3))
    )
    print(f"\n## Index: {graphs} graphs x 8 views, depth 256x144\n")
    print("| step | total s | ms / graph | HM3D (~1,400 graphs) est. s |\n|---|---:|---:|---:|")
    for name, sec in rows:
        print(f"| {name} | {sec:.3f} | {1000 * sec / graphs:.2f} | {1400 * sec / graphs:.1f} |")
    cached = rows[-1][1]
    print(f"\ncached load is {rows[2][1] / cached:.0f}x faster than a stride-2 rebuild")


def bench_loader(tmp: Path, workers: list[int], batches: int) -> None:
    root = tmp / "loader_root"
    _write_graphs(root, 10, 8, 512, 288, labels=False)
    print("\n## Loader: 512x288 PNG -> 518x518 ('square'), CPU, this machine\n")
    print("| mode | batch | workers | samples/s | batch s | views/s |\n|---|---:|---:|---:|---:|---:|")
    for mode, batch_size in (("pairwise", 32), ("multiview", 1)):
        for nw in workers:
            dm = CoVisionDataModule(
                mode=mode,
                train_roots=[str(root)],
                image_size=518,
                batch_size=batch_size,
                num_workers=nw,
                cache_dir=str(tmp / "cache2"),
                compute_overlap=False,
                seed=0,
                train_ratio=0.8,
            )
            dm.setup("fit")
            loader = dm.train_dataloader()
            count = min(batches, len(loader) - 1)
            it = iter(loader)
            next(it)  # worker start-up and first batch are not throughput
            t = time.perf_counter()
            n = 0
            for _ in range(count):
                b = next(it)
                n += b.batch_size
            sec = time.perf_counter() - t
            views = n * (2 if mode == "pairwise" else 8)
            print(f"| {mode} | {batch_size} | {nw} | {n / sec:.1f} | {sec / count:.3f} | {views / sec:.1f} |")
            del it
    print(
        "\nA training step consumes one batch: the loader keeps up while the step takes longer than "
        "'batch s' (e.g. pairwise B=32 at a 0.5 s step needs 64 samples/s)."
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--graphs", type=int, default=24)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--batches", type=int, default=6)
    args = parser.parse_args(argv)
    print(f"cpu cores: {os.cpu_count()}")
    with tempfile.TemporaryDirectory() as tmp:
        bench_index(Path(tmp), args.graphs)
        bench_loader(Path(tmp), args.workers, args.batches)
    return 0


if __name__ == "__main__":
    sys.exit(main())
