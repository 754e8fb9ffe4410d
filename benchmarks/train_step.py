"""Training-step throughput (pairs/s) and its split between the frozen backbone and the head.

    python benchmarks/train_step.py                     # tiny (56 px) and vggt-1b (224 px)
    python benchmarks/train_step.py --presets tiny --pairs 32 --repeats 5

One pairwise training step = ``CoVisModel.forward`` (backbone without grad, all selected layers,
ViewEmbedder, pair features, MoE head), BCE, backward and AdamW step; the backbone alone is timed
through ``backbone.iter_layers`` and the head is the difference (public API only). Backbone
weights are random (speed does not depend on their values); nothing is downloaded. Prints a table;
ratios come from one run.
"""

from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F

from covis_lightning.model.module import CoVisModel

SIZES = {"tiny": 56, "tiny-dinov2": 56, "vggt-1b": 224}


def _timed(fn, repeats: int) -> tuple[float, object]:
    result = fn()  # warm-up (allocations, kernel choice)
    start = time.perf_counter()
    for _ in range(repeats):
        result = fn()
    return (time.perf_counter() - start) / repeats, result


def bench(preset: str, n_pairs: int, repeats: int, layers: str) -> dict:
    size = SIZES.get(preset, 56)
    torch.manual_seed(0)
    model = CoVisModel(backbone=preset, image_size=size, layers=layers, gradient_checkpointing=False).train()
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    images = torch.rand(n_pairs, 2, 3, size, size)
    pairs = torch.stack(
        [torch.arange(n_pairs), torch.zeros(n_pairs, dtype=torch.long), torch.ones(n_pairs, dtype=torch.long)], dim=1
    )
    labels = (torch.rand(n_pairs) > 0.5).float()

    def backbone_only():
        with torch.no_grad():
            return [t for _, t in model.backbone.iter_layers(images, model.layers)]

    t_backbone, _ = _timed(backbone_only, repeats)

    def train_step():
        # the module's public forward (frozen backbone under no_grad, embedder, pair features,
        # MoE head), then BCE, backward and the AdamW step
        out = model(images, pairs)
        loss = F.binary_cross_entropy_with_logits(out.logit, labels)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return loss

    t_step, _ = _timed(train_step, repeats)
    return {
        "preset": preset,
        "px": size,
        "layers": len(model.layers),
        "pairs": n_pairs,
        "backbone_s": t_backbone,
        # the head's share: the whole step minus the backbone pass it contains
        "head_s": max(t_step - t_backbone, 0.0),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["tiny", "vggt-1b"])
    parser.add_argument("--pairs", type=int, default=None, help="pairs per step (default: 32 tiny, 2 vggt-1b)")
    parser.add_argument("--repeats", type=int, default=None, help="timed steps (default: 5 tiny, 1 vggt-1b)")
    parser.add_argument("--layers", default="all")
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = []
    for preset in args.presets:
        big = preset == "vggt-1b"
        rows.append(bench(preset, args.pairs or (2 if big else 32), args.repeats or (1 if big else 5), args.layers))
    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads, pairwise (S=2), fp32, MoE head")
    header = (
        f"{'preset':<12}{'px':>5}{'L':>4}{'pairs':>7}{'backbone s':>12}"
        f"{'head s':>9}{'step s':>9}{'pairs/s':>9}{'backbone %':>12}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        step = r["backbone_s"] + r["head_s"]
        print(
            f"{r['preset']:<12}{r['px']:>5}{r['layers']:>4}{r['pairs']:>7}{r['backbone_s']:>12.3f}{r['head_s']:>9.3f}"
            f"{step:>9.3f}{r['pairs'] / step:>9.2f}{100 * r['backbone_s'] / step:>11.1f}%"
        )


if __name__ == "__main__":
    main()
