"""Predict on a CPU with the real backbone: a time estimate, moving progress, sane batches.

VGGT-1B on a CPU takes seconds to a minute per pair, so a batch of 32 pairs kept the progress
bar at 0.00 it/s and no ETA for many minutes. :class:`PredictProgress`

- picks the eval batch size on a CPU when ``data.eval_batch_size`` is not set: as many pairs
  as the calibrated cost model says fit in ``target_batch_s`` (10 s), at most the configured
  batch size (predict, validate and test loaders). 10 s, not more: vggt-1b in bf16 at 518 px
  ran 6.35-6.85 s per pair in batches of 1 but 7.4-8.4 s in batches of 3 on a 2-core AMX CPU,
  while at 224 px batches of 8 were 7 % faster per pair than batches of 1
  (benchmarks/RESULTS.md);
- logs, before the first predict batch, the whole run's estimated time from the cost model
  (matmul FLOPs of covis_lightning.backbone.cost, patch stage counted once per view as the
  patch-stage reuse runs it, at a calibrated rate: a short matmul probe in the backbone's
  precision x the efficiency a forward reaches);
- after every batch logs done / total pairs, the measured seconds per pair and the ETA from
  the measured FLOP rate (so the first batches, which run the patch stage of new views, do
  not inflate the estimate of the rest).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Hashable

import lightning as L
import torch

from covis_lightning.backbone.cost import aggregator_flops, patch_stage_flops
from covis_lightning.data.batch import Batch
from covis_lightning.data.datasets import FolderDataset
from covis_lightning.durations import format_duration

log = logging.getLogger(__name__)

# Share of the matmul rate a whole forward reaches (benchmarks/RESULTS.md: fp32 ~0.74 at
# 518 px; bf16 runs its GEMMs 4-5x faster but its element-wise work no faster, ~0.4).
FORWARD_EFFICIENCY = {torch.float32: 0.7, torch.bfloat16: 0.4}


def matmul_rate(dtype: torch.dtype, n: int = 2048, repeats: int = 3) -> float:
    """FLOP/s of an n^3 matmul in ``dtype`` on this CPU: the median of ``repeats`` (0.1-1 s in
    all). Not the best: a short bf16 burst on AMX reads several times the sustained rate."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    torch.matmul(a, b)  # warm-up
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        torch.matmul(a, b)
        seconds.append(time.perf_counter() - start)
    return 2 * n**3 / sorted(seconds)[len(seconds) // 2]


class PredictProgress(L.Callback):
    """Time estimate, per-batch progress and a CPU eval batch size (see the module doc)."""

    def __init__(self, target_batch_s: float = 10.0) -> None:
        if target_batch_s <= 0:
            raise ValueError(f"target_batch_s must be > 0, got {target_batch_s}")
        self.target_batch_s = target_batch_s
        self._reset()

    def _reset(self) -> None:
        self.total_pairs = 0
        self.total_flops = math.nan
        self.done_pairs = 0
        self.done_flops = 0.0
        self.seconds = 0.0
        self._seen: set[Hashable] = set()
        self._batch_start = math.nan
        self._rate = math.nan  # calibrated FLOP/s
        self._active = False  # on_predict_start saw a CoVisModel

    # ------------------------------------------------------------------ cost model
    def _geometry(self, pl_module) -> tuple[int, int, int]:
        """(height, width, deepest layer) of the backbone as the model runs it."""
        size = pl_module.hparams.get("image_size") or pl_module.backbone.img_size
        return size, size, max(pl_module.layers)

    def pair_seconds(self, pl_module, frames: int = 2) -> float:
        """Calibrated seconds for one sequence of ``frames`` views (patch stage included)."""
        h, w, deepest = self._geometry(pl_module)
        return aggregator_flops(pl_module.backbone, frames, h, w, deepest) / self._calibrated_rate(pl_module)

    def _calibrated_rate(self, pl_module) -> float:
        if not math.isfinite(self._rate):
            dtype = next(pl_module.backbone.frame_blocks[0].attn.qkv.parameters()).dtype
            self._rate = matmul_rate(dtype) * FORWARD_EFFICIENCY.get(dtype, 0.5)
        return self._rate

    def _batch_flops(self, pl_module, batch: Batch) -> float:
        """FLOPs this batch costs: patch stage for views not seen before (pairwise reuse),
        the frame/global blocks for every sequence."""
        images = batch.images
        b, s, _, h, w = images.shape
        _, _, deepest = self._geometry(pl_module)
        backbone = pl_module.backbone
        if s != 2:  # multiview: one whole forward per graph, no reuse
            return b * aggregator_flops(backbone, s, h, w, deepest)
        names, views = batch.graph_name, batch.view_index
        new = {(names[i], int(v)) for i in range(b) for v in views[i] if int(v) >= 0} - self._seen
        self._seen |= new
        return len(new) * patch_stage_flops(backbone, 1, h, w) + b * aggregator_flops(
            backbone, 2, h, w, deepest, patch_stage=False
        )

    def _dataset_flops(self, pl_module, dataset) -> tuple[int, float]:
        """(pairs, FLOPs) of a predict dataset, from its length and one sample's shape."""
        if len(dataset) == 0:
            return 0, 0.0
        sample = dataset[0]
        s, _, h, w = sample["images"].shape
        _, _, deepest = self._geometry(pl_module)
        backbone = pl_module.backbone
        if s != 2:
            return len(dataset) * int(sample["pairs"].shape[0]), len(dataset) * aggregator_flops(
                backbone, s, h, w, deepest
            )
        files = getattr(dataset, "files", None)
        graphs = getattr(dataset, "graphs", None)
        if files is not None:
            views = len(files)
        elif graphs is not None:
            views = sum(g.num_views for g in graphs)
        else:
            views = 2 * len(dataset)  # no reuse known: an upper bound
        flops = views * patch_stage_flops(backbone, 1, h, w) + len(dataset) * aggregator_flops(
            backbone, 2, h, w, deepest, patch_stage=False
        )
        return len(dataset), flops

    # ------------------------------------------------------------------ batch size
    def setup(self, trainer, pl_module, stage: str) -> None:
        if stage not in ("predict", "validate", "test") or trainer.strategy.root_device.type != "cpu":
            return
        datamodule = getattr(trainer, "datamodule", None)
        if datamodule is None or datamodule.hparams.get("eval_batch_size") is not None:
            return  # an explicit eval batch size is the user's choice
        if not hasattr(pl_module, "apply_backbone_precision"):
            return  # not a CoVisModel: no cost model
        pl_module.apply_backbone_precision(trainer.strategy.root_device)  # the rate depends on it
        per_pair = self.pair_seconds(pl_module)
        chosen = max(1, min(int(datamodule.batch_size), int(self.target_batch_s // per_pair)))
        if chosen != datamodule.eval_batch_size:
            log.info(
                "eval batch size %d on this CPU (calibrated ~%s per pair; progress every ~%s; "
                "set data.eval_batch_size to override)",
                chosen,
                format_duration(per_pair),
                format_duration(chosen * per_pair),
            )
            datamodule.eval_batch_size = chosen

    # ------------------------------------------------------------------ predict
    def on_predict_start(self, trainer, pl_module) -> None:
        self._reset()
        # under DDP rank 0 speaks for every rank: the ranks run equal shares (data.samplers.predict_sampler)
        self._active = hasattr(pl_module, "backbone") and hasattr(pl_module, "layers") and trainer.is_global_zero
        if not self._active:
            return
        loaders = trainer.predict_dataloaders
        loaders = loaders if isinstance(loaders, (list, tuple)) else [loaders]
        if all(isinstance(loader.dataset, FolderDataset) and loader.dataset.replay_only for loader in loaders):
            self._active = False  # no estimate or ETA of one replayed pair ("predict: 1 pairs")
            log.info("predict: every pair is scored already (planning stage or journal); writing the outputs")
            return
        for loader in loaders:
            pairs, flops = self._dataset_flops(pl_module, loader.dataset)
            # this rank's part under DDP: the padded sampler gives each rank ceil(n / ranks) samples
            share = math.ceil(len(loader.dataset) / trainer.world_size) / max(len(loader.dataset), 1)
            self.total_pairs += round(pairs * share)
            self.total_flops = (0.0 if math.isnan(self.total_flops) else self.total_flops) + flops * share
        estimate = self.total_flops / self._calibrated_rate(pl_module)
        log.info(
            "predict: %d pairs%s, estimated %s (calibrated: %.1f TFLOP at ~%.0f GFLOP/s, backbone %s)",
            self.total_pairs,
            f" on each of {trainer.world_size} ranks" if trainer.world_size > 1 else "",
            format_duration(estimate),
            self.total_flops / 1e12,
            self._rate / 1e9,
            pl_module.backbone.precision,
        )

    def on_predict_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0) -> None:
        self._batch_start = time.perf_counter()

    def on_predict_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if not self._active:
            return
        seconds = time.perf_counter() - self._batch_start
        self.seconds += seconds
        self.done_flops += self._batch_flops(pl_module, batch)
        self.done_pairs += batch.num_pairs
        first = self.done_pairs == batch.num_pairs
        log.info(
            "predict: %s%d/%d pairs in %s (%.1f s/pair), ETA %s",
            "first batch: " if first else "",
            self.done_pairs,
            self.total_pairs,
            format_duration(self.seconds),
            self.seconds / max(self.done_pairs, 1),
            format_duration(self.eta_seconds),
        )

    @property
    def eta_seconds(self) -> float:
        """Remaining seconds from the measured FLOP rate (NaN before the first batch)."""
        if self.done_flops == 0:
            return math.nan
        return max(self.total_flops - self.done_flops, 0.0) * self.seconds / self.done_flops


__all__ = ["FORWARD_EFFICIENCY", "PredictProgress", "matmul_rate"]
