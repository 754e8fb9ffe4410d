"""CoVisModel: the one LightningModule behind every Co-VGGT variant.

frozen (or partly fine-tuned) VGGT aggregator -> per-layer tokens -> ViewEmbedder (shared
across layers) -> pair features [L, P, F] -> MoE / standard / single head -> logit [P].
The zero-shot head replaces embedder + head with a parameter-free pooled-cosine scorer.

Checkpoints hold only trained tensors (+ hyper-parameters); the frozen backbone is rebuilt
from ``backbone`` / ``weights`` when a checkpoint is loaded.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Literal

import lightning as L
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from covis_lightning.backbone import PRESETS, PatchTokenCache, build_aggregator, parse_layers
from covis_lightning.backbone.precision import check_precision, describe_choice, resolve_precision
from covis_lightning.data.batch import Batch
from covis_lightning.metrics.collection import build_eval_metrics
from covis_lightning.model.embedder import ViewEmbedder
from covis_lightning.model.heads import CoVisHead
from covis_lightning.model.pair_features import gather_pair_features, pair_feature_dim
from covis_lightning.model.predict_writer import PredictionCollector, PredictScoreWriter, pair_rows
from covis_lightning.model.zero_shot import pair_cosine, pool_tokens, zero_shot_probability
from covis_lightning.notices import silence_lightning_notices

log = logging.getLogger(__name__)

silence_lightning_notices()  # e.g. "modules in eval mode" about the frozen backbone

# Hyper-parameters that define the trained tensors: a checkpoint must agree on them.
ARCHITECTURE_FIELDS = (
    "backbone",
    "layers",
    "head",
    "pair_features",
    "proj_dim",
    "num_queries",
    "summary_heads",
    "drop_special_tokens",
    "zero_shot_pooling",
    "finetune_blocks",
)
# A random backbone (weights=None) is drawn from this seed, independent of the global seed,
# so a head checkpoint reloads against exactly the backbone it was trained on.
RANDOM_BACKBONE_SEED = 0
LOGIT_EPS = 1e-6


@dataclass
class CoVisOutput:
    """logit [P], prob [P], alpha [L, P] (layer weights), layer_scores [L, P] (per-layer logit,
    or cosine for zero-shot), strength [P] (sigmoid of the regression branch) or None."""

    logit: torch.Tensor
    prob: torch.Tensor
    alpha: torch.Tensor
    layer_scores: torch.Tensor
    strength: torch.Tensor | None = None
    zero_shot: bool = False

    @property
    def layer_probs(self) -> torch.Tensor:
        """[L, P] per-layer probability: sigmoid of the layer logit, (cos + 1) / 2 for zero-shot."""
        return (self.layer_scores + 1.0) / 2.0 if self.zero_shot else torch.sigmoid(self.layer_scores)


class CoVisModel(L.LightningModule):
    """Co-VGGT co-visibility model (pairwise and multiview, trained heads and zero-shot).

    Args:
        mode: "pairwise" | "multiview"; linked from ``data.mode`` by the CLI. The network is the
            same in both (pairwise is multiview with S = 2); the mode names the run and its logs.
        backbone: aggregator preset ("vggt-1b", "tiny", "tiny-dinov2").
        weights: local .safetensors / .pt or a hub id; None = random init (fine for tiny
            presets and tests; a loud warning for vggt-1b).
        image_size: input size the data delivers (linked from ``data.image_size`` by the CLI);
            batches of another size are an error. None = no check.
        layers: 1-based inclusive layer spec ("1-24", "14-24", "24", "all").
        head: "moe" | "standard" | "single" (exactly one layer) | "zero_shot" (no parameters).
        pair_features: "full" | "simple" | "product" | "absolute".
        proj_dim, num_queries, summary_heads: ViewEmbedder sizes (256, 8, 4 in the paper).
        drop_special_tokens: drop the 5 camera/register tokens before embedding.
        regression_weight: > 0 adds the strength regression branch with this MSE weight.
        zero_shot_pooling: "mean" | "mean_max" token pooling of the zero-shot scorer.
        finetune_blocks: 0 = frozen backbone; k = train the last k blocks; "all" = everything.
        gradient_checkpointing: recompute backbone blocks / embedder in backward (saves memory).
        backbone_precision: "auto" | "fp32" | "bf16": the frozen backbone's arithmetic
            (covis_lightning.backbone.precision; auto = bf16 on CUDA and on CPUs with AMX /
            AVX-512 BF16, else fp32; applied when the trainer sets up, logged once). Heads,
            their weights and the loss stay fp32 either way.
        lr, weight_decay: AdamW settings (paper: 1e-4 / 1e-4; fine-tuning: 1e-5 / 1e-5).
        scheduler: "none" | "plateau" (ReduceLROnPlateau on val/auc_per_graph).
        predict_policy, predict_budget: pair selection for pairs.txt (covis_lightning.sfm).
        predict_dir: where predict writes; None = <logger dir>/predictions.
        save_predictions: write predictions.npz at the end of validate / test.
    """

    def __init__(
        self,
        mode: Literal["pairwise", "multiview"] = "pairwise",
        backbone: str = "vggt-1b",
        weights: str | None = None,
        image_size: int | None = None,
        layers: str = "1-24",
        head: Literal["moe", "standard", "single", "zero_shot"] = "moe",
        pair_features: Literal["full", "simple", "product", "absolute"] = "full",
        proj_dim: int = 256,
        num_queries: int = 8,
        summary_heads: int = 4,
        drop_special_tokens: bool = False,
        regression_weight: float = 0.0,
        zero_shot_pooling: Literal["mean", "mean_max"] = "mean",
        finetune_blocks: int | Literal["all"] = 0,
        gradient_checkpointing: bool = True,
        backbone_precision: Literal["auto", "fp32", "bf16"] = "auto",
        lr: float = 1e-4,
        weight_decay: float = 1e-4,
        scheduler: Literal["none", "plateau"] = "none",
        plateau_patience: int = 3,
        plateau_factor: float = 0.5,
        predict_policy: str = "topk_percent",
        predict_budget: float = 0.3,
        predict_dir: str | None = None,
        save_predictions: bool = True,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        if mode not in ("pairwise", "multiview"):
            raise ValueError(f"model.mode must be 'pairwise' or 'multiview', got {mode!r}")
        if head not in ("moe", "standard", "single", "zero_shot"):
            raise ValueError(f"model.head must be 'moe', 'standard', 'single' or 'zero_shot', got {head!r}")
        if scheduler not in ("none", "plateau"):
            raise ValueError(f"model.scheduler must be 'none' or 'plateau', got {scheduler!r}")
        if regression_weight < 0:
            raise ValueError(f"model.regression_weight must be >= 0, got {regression_weight}")
        if head == "zero_shot" and (regression_weight > 0 or finetune_blocks not in (0, "0")):
            raise ValueError(
                "model.head='zero_shot' has no parameters: regression_weight and finetune_blocks must be 0"
            )

        self.backbone = self._build_backbone(backbone, weights)
        try:
            self.layers = parse_layers(layers, self.backbone.depth)
        except ValueError as err:
            raise ValueError(f"model.layers: {err}") from None
        if head == "single" and len(self.layers) != 1:
            raise ValueError(
                f"model.head='single' needs exactly one layer, model.layers={layers!r} selects {len(self.layers)}"
            )
        self.finetune_blocks = self._configure_finetuning(finetune_blocks, gradient_checkpointing)
        check_precision(backbone_precision, "model.backbone_precision")
        try:  # bf16 + fine-tuned blocks is refused now, not when the trainer starts
            resolve_precision(backbone_precision, "cpu", trainable=not self.backbone_frozen)
        except ValueError as err:
            raise ValueError(f"model.{err}") from None

        self.zero_shot = head == "zero_shot"
        if self.zero_shot:
            self.embedder = None
            self.head = None
        else:
            self.embedder = ViewEmbedder(self.backbone.out_dim, proj_dim, num_queries, summary_heads)
            self.head = CoVisHead(
                pair_feature_dim(pair_features, self.embedder.out_dim),
                num_layers=len(self.layers),
                kind=head,
                regression=regression_weight > 0,
            )
        self.val_metrics = build_eval_metrics("val")
        self.test_metrics = build_eval_metrics("test")
        self._gate_stats: torch.Tensor | None = None
        self._eval_rows = PredictionCollector()
        self._patch_cache = PatchTokenCache(self.backbone)

    # ----------------------------------------------------------------- construction
    @staticmethod
    def _build_backbone(preset: str, weights: str | None) -> nn.Module:
        # The backbone is always built at its preset size (the released pos_embed shape) and
        # interpolates to other inputs; image_size only checks what the data delivers.
        if weights is None:
            if not preset.startswith("tiny"):
                log.warning(
                    "model.weights is None: the %s backbone is RANDOMLY initialised. Co-visibility from a "
                    "random VGGT is meaningless; set model.weights to a .safetensors/.pt file or a hub id "
                    "(facebook/VGGT-1B).",
                    preset,
                )
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(RANDOM_BACKBONE_SEED)
                module = build_aggregator(preset)
        else:  # built on the meta device and filled by the load: no 1B-parameter random init first
            module = build_aggregator(preset, weights=weights)
        return module

    def _configure_finetuning(self, finetune_blocks: int | str, gradient_checkpointing: bool) -> int:
        """Freeze the backbone, then unfreeze the last k blocks; returns k (depth for "all")."""
        depth = self.backbone.depth
        if finetune_blocks == "all":
            k = depth
        else:
            try:
                k = int(finetune_blocks)
            except (TypeError, ValueError):
                raise ValueError(f"model.finetune_blocks must be an int or 'all', got {finetune_blocks!r}") from None
            if not 0 <= k <= depth:
                raise ValueError(
                    f"model.finetune_blocks={k} is outside 0..{depth} for backbone {self.hparams.backbone!r}"
                )
        self.backbone.freeze()
        if k:
            self.backbone.set_trainable_blocks("all" if finetune_blocks == "all" else k)
        self.backbone.gradient_checkpointing = bool(gradient_checkpointing and k)
        return k

    @property
    def backbone_frozen(self) -> bool:
        return self.finetune_blocks == 0

    def setup(self, stage: str) -> None:
        self.apply_backbone_precision(self.trainer.strategy.root_device)

    def apply_backbone_precision(self, device: torch.device | str) -> str:
        """Resolve ``backbone_precision`` for ``device`` and cast the backbone if that changes
        it; logs the choice once per model. Returns "fp32" or "bf16"."""
        setting = self.hparams.get("backbone_precision", "auto")
        resolved = resolve_precision(setting, device, trainable=not self.backbone_frozen)
        if resolved != self.backbone.precision:
            self.backbone.set_precision(resolved)
        if not getattr(self, "_precision_logged", False):
            log.info(describe_choice(setting, resolved, device, trainable=not self.backbone_frozen))
            self._precision_logged = True
        return resolved

    # ----------------------------------------------------------------- forward
    def forward(
        self,
        images: torch.Tensor,
        pairs: torch.Tensor,
        patch_tokens: torch.Tensor | None = None,
    ) -> CoVisOutput:
        """images [B, S, 3, H, W] in [0, 1], pairs [P, 3] (b, i, j) -> CoVisOutput over the P pairs.

        ``patch_tokens``: optional output of ``backbone.embed_patches(images)`` to skip the
        per-view patch stage (scene scoring reuses it across pairs).
        """
        layer_values = []  # per layer: pair features [P, F] or cosines [P]
        grad = torch.enable_grad() if (torch.is_grad_enabled() and not self.backbone_frozen) else torch.no_grad()
        iterator = self._iter_layers(images, patch_tokens)
        while True:
            with grad:
                item = next(iterator, None)
            if item is None:
                break
            _, tokens = item
            if self.zero_shot:
                layer_values.append(pair_cosine(pool_tokens(tokens, self.hparams.zero_shot_pooling), pairs))
                continue
            embeddings = self._embed(tokens)
            layer_values.append(gather_pair_features(embeddings, pairs, self.hparams.pair_features))
        if len(layer_values) != len(self.layers):
            raise RuntimeError(f"backbone yielded {len(layer_values)} layers, expected {len(self.layers)}")
        stacked = torch.stack(layer_values)
        if self.zero_shot:
            prob = zero_shot_probability(stacked)
            logit = torch.logit(prob, eps=LOGIT_EPS)
            alpha = torch.full_like(stacked, 1.0 / len(self.layers))
            return CoVisOutput(logit=logit, prob=prob, alpha=alpha, layer_scores=stacked, zero_shot=True)
        out = self.head(stacked)
        strength = None if out.strength_logit is None else torch.sigmoid(out.strength_logit)
        return CoVisOutput(
            logit=out.logit,
            prob=torch.sigmoid(out.logit),
            alpha=out.alpha,
            layer_scores=out.layer_logits,
            strength=strength,
        )

    def _iter_layers(self, images: torch.Tensor, patch_tokens: torch.Tensor | None):
        kwargs: dict[str, Any] = {"drop_special_tokens": self.hparams.drop_special_tokens}
        if patch_tokens is not None:
            kwargs["patch_tokens"] = patch_tokens
        return iter(self.backbone.iter_layers(images, self.layers, **kwargs))

    def _embed(self, tokens: torch.Tensor) -> torch.Tensor:
        """tokens [B, S, P_tok, C] -> [B, S, D]; recomputed in backward when checkpointing."""
        tokens = tokens.to(self.embedder.projector[0].weight.dtype)
        if self.hparams.gradient_checkpointing and self.training and torch.is_grad_enabled():
            return checkpoint(self.embedder, tokens, use_reentrant=False)
        return self.embedder(tokens)

    # ----------------------------------------------------------------- losses
    def _losses(self, out: CoVisOutput, batch: Batch) -> dict[str, torch.Tensor]:
        label = batch.label.to(out.logit.dtype)
        labelled = torch.isfinite(label)
        if not labelled.any():
            zero = out.logit.sum() * 0.0
            return {"loss": zero, "bce": zero}
        bce = F.binary_cross_entropy_with_logits(out.logit[labelled], label[labelled])
        losses = {"bce": bce, "loss": bce}
        if out.strength is not None:
            strength = batch.strength
            target = torch.where(torch.isfinite(strength), strength.to(label.dtype), label)
            mse = F.mse_loss(out.strength[labelled], target[labelled])
            losses["mse"] = mse
            losses["loss"] = bce + self.hparams.regression_weight * mse
        return losses

    def forward_batch(self, batch: Batch, patch_tokens: torch.Tensor | None = None) -> CoVisOutput:
        """A contract batch -> CoVisOutput in the order of ``batch.pairs``.

        Graphs padded with dummy views (multiview, ``view_valid`` False) are run one graph at
        a time on their real views only: global attention spans every view of a sequence, so
        padding views would otherwise change the real views' tokens.
        """
        images, pairs = batch.images, batch.pairs
        size = self.hparams.image_size
        if size is not None and max(images.shape[-2:]) != size:  # every preprocess mode gives max(H, W) = size
            raise ValueError(f"batch images are {tuple(images.shape[-2:])} but model.image_size={size}")
        valid = batch.view_valid
        if bool(valid.all()) or patch_tokens is not None:
            return self(images, pairs, patch_tokens=patch_tokens)
        outputs, order = [], []
        for b in range(images.shape[0]):
            selected = torch.nonzero(pairs[:, 0] == b).flatten()
            if selected.numel() == 0:
                continue
            n = int(valid[b].sum())
            local = pairs[selected].clone()
            local[:, 0] = 0
            outputs.append(self(images[b : b + 1, :n], local))
            order.append(selected)
        index = torch.cat(order)
        inverse = torch.empty_like(index)
        inverse[index] = torch.arange(index.numel(), device=index.device)

        def join(name: str, dim: int = 0):
            values = [getattr(o, name) for o in outputs]
            if values[0] is None:
                return None
            return torch.cat(values, dim=dim).index_select(dim, inverse)

        return CoVisOutput(
            logit=join("logit"),
            prob=join("prob"),
            alpha=join("alpha", 1),
            layer_scores=join("layer_scores", 1),
            strength=join("strength"),
            zero_shot=self.zero_shot,
        )

    def _step(self, batch: Batch, stage: str) -> tuple[CoVisOutput, dict[str, torch.Tensor]]:
        out = self.forward_batch(batch)
        losses = self._losses(out, batch)
        n_pairs = batch.num_pairs
        for name, value in losses.items():
            self.log(
                f"{stage}/{name}",
                value,
                batch_size=max(n_pairs, 1),
                sync_dist=stage != "train",
                on_step=stage == "train",
                on_epoch=True,
                prog_bar=name == "loss",
            )
        return out, losses

    # ----------------------------------------------------------------- fit
    def on_fit_start(self) -> None:
        if self.zero_shot:
            raise ValueError("model.head='zero_shot' has no trainable parameters: use validate/test/predict, not fit")

    def training_step(self, batch: Batch, batch_idx: int) -> torch.Tensor:
        _, losses = self._step(batch, "train")
        return losses["loss"]

    def configure_optimizers(self):
        params = [p for p in self.parameters() if p.requires_grad]
        if not params:
            raise ValueError("model has no trainable parameters (zero-shot head?); nothing to optimise")
        optimizer = torch.optim.AdamW(params, lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        if self.hparams.scheduler == "none":
            return optimizer
        scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimizer,
            mode="max",
            patience=self.hparams.plateau_patience,
            factor=self.hparams.plateau_factor,
        )
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "monitor": "val/auc_per_graph"}}

    # ----------------------------------------------------------------- validate / test
    def on_validation_epoch_start(self) -> None:
        self._start_eval()

    def on_test_epoch_start(self) -> None:
        self._start_eval()

    def _start_eval(self) -> None:
        self._gate_stats = torch.zeros(2, len(self.layers) + 1, dtype=torch.float64, device=self.device)
        self._eval_rows = PredictionCollector()

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        self._eval_step(batch, "val", self.val_metrics)

    def test_step(self, batch: Batch, batch_idx: int) -> None:
        self._eval_step(batch, "test", self.test_metrics)

    def _eval_step(self, batch: Batch, stage: str, metrics: nn.Module) -> None:
        out, _ = self._step(batch, stage)
        prob, label = out.prob.detach().float(), batch.label.float()
        metrics.update(prob, label, batch.graph, batch.overlap)
        if self._gate_stats is None:
            self._start_eval()
        for row, selected in enumerate((label > 0.5, label < 0.5)):  # row 0 positives, 1 negatives
            if selected.any():
                self._gate_stats[row, :-1] += out.alpha[:, selected].detach().double().sum(1)
                self._gate_stats[row, -1] += selected.sum()
        if self._keeps_eval_predictions():
            self._eval_rows.add(batch, out, self.layers)

    def on_validation_epoch_end(self) -> None:
        self._end_eval("val", self.val_metrics)

    def on_test_epoch_end(self) -> None:
        self._end_eval("test", self.test_metrics)

    def _end_eval(self, stage: str, metrics: nn.Module) -> None:
        # compute() is already synced across ranks (torchmetrics states), so no sync_dist here.
        for key, value in metrics.compute().items():
            if math.isfinite(value):
                self.log(key, value, prog_bar=key.endswith(("auc_per_graph", "iou_star_per_graph")))
        metrics.reset()
        self._log_gate_stats(stage)
        if self.hparams.save_predictions and self.trainer.fast_dev_run:
            log.info("fast_dev_run: %s predictions not written (fast_dev_run writes no outputs)", stage)
        if self._keeps_eval_predictions():
            rows = self._eval_rows.gather(self.trainer.strategy)
            root = self._output_root()  # collective (broadcast): every rank calls it
            if self.trainer.is_global_zero and rows:
                gated = self.head is not None and self.head.gate is not None
                meta = {
                    "stage": stage,
                    **{k: self.hparams[k] for k in ("mode", "backbone", "head", "layers", "pair_features")},
                }
                path = self._eval_rows.write(root, stage, rows, layers=self.layers, gated=gated, meta=meta)
                log.info("wrote %s", path)
        self._eval_rows = PredictionCollector()

    def _keeps_eval_predictions(self) -> bool:
        """save_predictions, except in the sanity check and under fast_dev_run: as with
        Lightning's logs and checkpoints, a smoke run writes nothing (its run folder would
        be the working directory)."""
        trainer = self.trainer
        return bool(self.hparams.save_predictions) and not trainer.sanity_checking and not trainer.fast_dev_run

    def _log_gate_stats(self, stage: str) -> None:
        """Mean gate weight per layer for positive and negative pairs (summed over ranks)."""
        if self._gate_stats is None:
            return
        stats = self.trainer.strategy.reduce(self._gate_stats.clone(), reduce_op="sum")
        for row, kind in enumerate(("pos", "neg")):
            count = float(stats[row, -1])
            if count == 0:
                continue
            for k, layer in enumerate(self.layers):
                self.log(f"{stage}/gate_{kind}/L{layer:02d}", float(stats[row, k]) / count, sync_dist=False)
        self._gate_stats = None

    # ----------------------------------------------------------------- predict
    def configure_callbacks(self) -> list:
        # predict's files are written by their own callback (model.predict_writer), whatever Trainer runs this
        return [PredictScoreWriter()]

    def on_predict_epoch_start(self) -> None:
        self._patch_cache.clear()

    def predict_step(self, batch: Batch, batch_idx: int, dataloader_idx: int = 0) -> dict:
        """The batch's per-pair rows, for ``PredictScoreWriter`` (which writes the files)."""
        # Patch-stage reuse pays off across pairs (pairwise); a multiview batch already sees each view once.
        patch_tokens = self._cached_patch_tokens(batch) if batch.num_views == 2 else None
        out = self.forward_batch(batch, patch_tokens=patch_tokens)
        gated = self.head is not None and self.head.gate is not None
        return {"rows": pair_rows(batch, out, self.layers), "uniform_top": not gated and len(self.layers) > 1}

    def _cached_patch_tokens(self, batch: Batch) -> torch.Tensor:
        """Reuse the per-view patch stage across the pairs of one scene (PatchTokenCache,
        keyed by (graph, view); padding views, index -1, get zeros)."""
        names = batch.graph_name
        keys = [[(names[bi], int(v)) if int(v) >= 0 else None for v in row] for bi, row in enumerate(batch.view_index)]
        return self._patch_cache.tokens(batch.images, keys)

    def on_predict_epoch_end(self) -> None:
        self._patch_cache.clear()

    def _output_root(self) -> str:
        """The run's log dir (versioned for CSV / TensorBoard), else the trainer's root dir."""
        return self.trainer.log_dir or self.trainer.default_root_dir

    # ----------------------------------------------------------------- checkpoints
    def _frozen_backbone_keys(self) -> set[str]:
        """State-dict keys of the backbone that training never changes."""
        trainable = {f"backbone.{n}" for n, p in self.backbone.named_parameters() if p.requires_grad}
        return {k for k in self.state_dict() if k.startswith("backbone.") and k not in trainable}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        frozen = self._frozen_backbone_keys()
        state = checkpoint["state_dict"]
        for key in [k for k in state if k in frozen]:
            del state[key]
        checkpoint["covis_frozen_backbone"] = {
            "backbone": self.hparams.backbone,
            "weights": self.hparams.weights,
            "num_keys": len(frozen),
        }

    def _same_setting(self, field: str, saved: Any) -> bool:
        return same_hparam(field, saved, self.hparams.get(field), self.hparams.backbone)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        if self._trainer is not None and self.trainer.state.fn != "fit":
            # validate / test / predict restore the model only: the training callbacks' states would
            # just make ModelCheckpoint warn that its "dirpath has changed" (it saves nothing here)
            checkpoint.pop("callbacks", None)
        saved = checkpoint.get("hyper_parameters", {}) or {}
        for field in ARCHITECTURE_FIELDS:
            if field in saved and not self._same_setting(field, saved[field]):
                raise ValueError(
                    f"checkpoint was trained with model.{field}={saved[field]!r} but the config says "
                    f"model.{field}={self.hparams.get(field)!r}; use the checkpoint's value or another checkpoint"
                )
        if bool(saved.get("regression_weight", 0) > 0) != bool(self.hparams.regression_weight > 0):
            raise ValueError(
                f"checkpoint has model.regression_weight={saved.get('regression_weight')!r} and the config "
                f"{self.hparams.regression_weight!r}: the regression branch must be on (or off) in both"
            )
        state = checkpoint["state_dict"]
        own = self.state_dict()
        missing = [k for k in own if k not in state]
        not_backbone = [k for k in missing if not k.startswith("backbone.")]
        if not_backbone:
            raise ValueError(f"checkpoint lacks trained tensors {not_backbone[:5]} (of {len(not_backbone)})")
        # Frozen backbone tensors were left out on save: take them from the rebuilt backbone.
        for key in missing:
            state[key] = own[key]
        if missing:
            log.info(
                "checkpoint: %d frozen backbone tensors taken from %s (weights=%s)",
                len(missing),
                self.hparams.backbone,
                self.hparams.weights,
            )


def same_hparam(field: str, a: Any, b: Any, backbone: str) -> bool:
    """Whether two values of hyper-parameter ``field`` mean the same model.

    Layer specs compare as layer lists ("all" == "1-4" on a depth-4 backbone), numbers and
    digit strings alike (finetune_blocks 2 == "2").
    """
    if _normalise(a) == _normalise(b):
        return True
    if field == "layers":
        depth = PRESETS.get(backbone, {}).get("depth")
        if depth is not None:
            try:
                return parse_layers(a, depth) == parse_layers(b, depth)
            except ValueError:
                return False
    return False


def _normalise(value: Any) -> Any:
    """Compare hparams the way a config author means them ("1-24" == "1-24", 0 == "0")."""
    if isinstance(value, str) and value.isdigit():
        return int(value)
    if isinstance(value, (list, tuple)):
        return [_normalise(v) for v in value]
    return value


__all__ = ["CoVisModel", "CoVisOutput", "ARCHITECTURE_FIELDS", "same_hparam"]
