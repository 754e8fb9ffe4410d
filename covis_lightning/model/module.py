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
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal, cast

import lightning as L
import torch
from lightning.fabric.utilities.data import AttributeDict
from lightning.pytorch.trainer.states import TrainerFn
from torch import nn

from covis_lightning.backbone import Aggregator, PatchTokenCache, build_aggregator
from covis_lightning.backbone.precision import (
    check_precision,
    check_trainer_precision,
    describe_choice,
    describe_heads,
    resolve_precision,
)
from covis_lightning.checkpoints import load_lightning_checkpoint
from covis_lightning.data.batch import Batch
from covis_lightning.data.datasets import FolderDataset
from covis_lightning.errors import CheckpointError, ConfigError, check_number
from covis_lightning.identity import ARCHITECTURE_FIELDS, CHECKPOINT_FIELDS, contradicts_checkpoint
from covis_lightning.metrics.collection import MONITORED_METRIC, EvalMetrics, build_eval_metrics
from covis_lightning.model.bank import SINGLE_HEAD, HeadBank, check_bank_limits, check_trains_something, resolve_bank
from covis_lightning.model.bank_outputs import BankRecorder
from covis_lightning.model.checkpoint_fit import (
    INIT_KEY,
    check_backbone_identity,
    check_init_checkpoint,
    check_state_fits,
    checked_state,
    random_backbone_fingerprint,
)
from covis_lightning.model.finite import (
    check_finite_state,
    first_non_finite_module,
    non_finite_outputs,
    stop_on_any_rank,
)
from covis_lightning.model.head import CoVisOutput, Head, HeadSpec, HeadType, PairFeatures, ZeroShotPooling
from covis_lightning.model.predict_candidates import DescriptorSource, FolderPlan, check_candidate_settings
from covis_lightning.model.predict_expansion import check_expand_setting
from covis_lightning.model.predict_journal import PredictJournal
from covis_lightning.model.predict_plan import PredictModel, PredictSettings, plan_predict
from covis_lightning.model.predict_windows import check_window_setting
from covis_lightning.model.predict_writer import (
    PredictionCollector,
    PredictScoreWriter,
    pair_rows,
    window_keys,
)
from covis_lightning.notices import silence_lightning_notices
from covis_lightning.pairs import check_policy
from covis_lightning.run_folder import is_fast_dev_run, run_dir
from covis_lightning.training.plateau import Plateau

log = logging.getLogger(__name__)

silence_lightning_notices()  # e.g. "modules in eval mode" about the frozen backbone

# A random backbone (weights=None) is drawn from this seed, independent of the global seed,
# so a head checkpoint reloads against exactly the backbone it was trained on.
RANDOM_BACKBONE_SEED = 0


def check_optimizer_settings(
    lr: float, weight_decay: float, scheduler: str, plateau_patience: int, plateau_factor: float
) -> None:
    """The optimiser / scheduler settings (``model.*``) that cannot train a meaningful head: one line
    naming the key (torch's AdamW raised "Invalid learning rate" as a traceback; lr 0 trained nothing)."""
    check_number("model.lr", lr, low=0, strict=True)
    check_number("model.weight_decay", weight_decay, low=0)
    if scheduler not in ("none", "plateau"):
        raise ValueError(f"model.scheduler must be 'none' or 'plateau', got {scheduler!r}")
    check_number("model.plateau_patience", plateau_patience, low=0, integer=True)
    check_number(
        "model.plateau_factor", plateau_factor, low=0, strict=True, high=1, meaning=" (the lr is multiplied by it)"
    )


class CoVisModel(L.LightningModule):
    """Co-VGGT co-visibility model (pairwise and multiview, trained heads and zero-shot).

    Args:
        mode: "pairwise" | "multiview"; linked from ``data.mode`` by the CLI. The network is the
            same in both (pairwise is multiview with S = 2); the mode names the run and its logs.
        backbone: aggregator preset ("vggt-1b", "tiny", "tiny-dinov2", "tiny-24"; backbone.PRESETS).
        weights: local .safetensors / .pt or a hub id; None = random init (fine for tiny
            presets and tests; a loud warning for vggt-1b).
        image_size: input size the data delivers (linked from ``data.image_size`` by the CLI);
            batches of another size are an error. None = no check.
        layers, head, pair_features, proj_dim, num_queries, summary_heads, drop_special_tokens,
            regression_weight, zero_shot_pooling: the single head's settings; the meaning and the
            default of each are in ``HeadSpec`` (model/head.py), the one place they are written.
        finetune_blocks: 0 = frozen backbone; k = train the last k blocks; "all" = everything.
        gradient_checkpointing: recompute backbone blocks / embedder in backward (saves memory).
        backbone_precision: "auto" | "fp32" | "bf16": the frozen backbone's arithmetic
            (covis_lightning.backbone.precision; auto = bf16 on CUDA and on CPUs with AMX /
            AVX-512 BF16, else fp32; applied when the trainer sets up, logged once). It runs with
            autocast off, so ``trainer.precision`` never changes it: that one sets what is trained,
            the heads and any fine-tuned blocks (32-true, the default: fp32; bf16-mixed / 16-mixed:
            under autocast, the loss fp32; ``*-true`` is refused). The log line states both.
        lr, weight_decay: AdamW settings (paper: 1e-4 / 1e-4; fine-tuning: 1e-5 / 1e-5).
        scheduler: "none" | "plateau" (the ReduceLROnPlateau rule on val/auc_per_graph; in a bank each
            head on its own val/<head>/auc_per_graph, lowering only its own lr).
        predict_policy, predict_budget: pair selection for pairs.txt (covis_lightning.pairs). The
            default ``mst_budget`` keeps the maximum spanning tree first, so the pair graph is
            connected and every photo has a pair (plain top-k can split a folder in two).
        predict_dir: where predict writes; None = <logger dir>/predictions.
        predict_candidates: which pairs of a ``data.predict_folder`` the head scores: "all",
            "retrieval" (a shortlist from one single-image backbone pass per photo: each photo's
            ``predict_candidates_per_photo`` nearest + the descriptor graph's spanning tree) or
            "auto" (all up to 32 photos, retrieval above; model/predict_candidates.py).
        predict_candidates_per_photo: k, the retrieval shortlist's nearest photos per photo.
        predict_candidates_expand: retrieval only: after the shortlist is scored, this many more
            pairs per photo, chosen by the head's own scores in rounds (the best two-hop path
            through scored pairs; model/predict_expansion.py); 0 = the shortlist alone.
        predict_window: multiview predict of a folder in windows of at most this many photos per
            backbone pass, every pair in at least one window, a pair in several getting the mean
            probability (model/predict_windows.py); None = all photos in one pass.
        save_predictions: write predictions.npz at the end of validate / test.
        allow_backbone_mismatch: load a head checkpoint trained on other backbone weights or at
            another image size (a WARNING instead of an error; covis_lightning.model.checkpoint_fit).
        init_head_from: fit only: start the heads from this file's weights (an exported head
            checkpoint such as ``checkpoints/heads/<name>/best.ckpt``, or any checkpoint of a run of
            this suite), with a fresh optimizer, schedule and epoch count: fine-tuning from weights.
            Only head tensors are taken (the backbone stays ``weights``'), the head settings must
            agree with the file (``identity.INIT_FIELDS``) and so must its backbone (as for any
            checkpoint load). A fit resumed with ``--ckpt_path`` does not read it: the checkpoint's
            weights, which started from it, win. None = randomly initialised heads.
        bank: a head bank over one frozen backbone pass, ``{name: {layers: "14-24", ...}}`` (or a
            list of ``{name: ..., layers: ...}``); each head takes the ``HeadSpec`` keys above,
            omitted keys default to the single-head values.
            None = the single-head config (a bank of one). Metrics are logged per head under
            ``{stage}/<name>/...``; see model/bank.py and docs/architecture.md.
    """

    def __init__(
        self,
        mode: Literal["pairwise", "multiview"] = "pairwise",
        backbone: str = "vggt-1b",
        weights: str | None = None,
        image_size: int | None = None,
        # the single head's settings: meaning and default of each in HeadSpec (model/head.py)
        layers: str = HeadSpec.layers,
        head: HeadType = HeadSpec.head,
        pair_features: PairFeatures = HeadSpec.pair_features,
        proj_dim: int = HeadSpec.proj_dim,
        num_queries: int = HeadSpec.num_queries,
        summary_heads: int = HeadSpec.summary_heads,
        drop_special_tokens: bool = HeadSpec.drop_special_tokens,
        regression_weight: float = HeadSpec.regression_weight,
        zero_shot_pooling: ZeroShotPooling = HeadSpec.zero_shot_pooling,
        finetune_blocks: int | Literal["all"] = 0,
        gradient_checkpointing: bool = True,
        backbone_precision: Literal["auto", "fp32", "bf16"] = "auto",
        lr: float = 1e-4,
        weight_decay: float = 1e-4,
        scheduler: Literal["none", "plateau"] = "none",
        plateau_patience: int = 3,
        plateau_factor: float = 0.5,
        predict_policy: str = "mst_budget",
        predict_budget: float = 0.3,
        predict_dir: str | None = None,
        predict_candidates: Literal["auto", "all", "retrieval"] = "auto",
        predict_candidates_per_photo: int = 10,
        predict_candidates_expand: int = 4,
        predict_window: int | None = None,
        save_predictions: bool = True,
        bank: dict[str, dict[str, Any] | None] | list[dict[str, Any]] | None = None,
        allow_backbone_mismatch: bool = False,
        init_head_from: str | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        # Heads draw their init / dropout streams from (run seed, head name); read the run seed
        # (seed_everything's, else the global generator's) before anything draws from it.
        run_seed = int(os.environ.get("PL_GLOBAL_SEED", torch.initial_seed()))
        # Built in the order torchgeo's Tasks use, each part from self.hparams: settings first (a bad
        # key fails before a 5 GB weights load), then the backbone, the heads that read it, the metrics.
        specs = self.configure_settings()
        self.configure_backbone()
        self.configure_heads(specs, run_seed)
        self.configure_metrics()
        self.configure_run_state()

    # ----------------------------------------------------------------- heads
    def _prefix(self, stage: str, name: str) -> str:
        """Log prefix of a head: ``stage`` for the single-head config, ``stage/<name>`` in a bank."""
        return f"{stage}/{name}" if self.is_bank else stage

    def _single(self) -> Head:
        if len(self.bank) != 1:
            raise AttributeError(
                f"model.bank has {len(self.bank)} heads ({', '.join(self.bank.names())}): name one (model.bank[name])"
            )
        return self.bank.values()[0]

    @property
    def embedder(self):
        """The view embedder of the one head (single-head config or a bank of one)."""
        return self._single().embedder

    @property
    def hparams(self) -> AttributeDict:
        """The saved hyper-parameters (``save_hyperparameters`` stores an AttributeDict: ``hparams.lr``)."""
        return cast(AttributeDict, super().hparams)

    @property
    def head(self):
        """The CoVisHead of the one head (None for zero-shot)."""
        return self._single().head

    # ----------------------------------------------------------------- construction
    def configure_settings(self) -> dict[str, HeadSpec]:
        """The settings that cannot give a meaningful run, one line naming the key, before anything
        is built; returns the heads' specs (model/bank.py: the single-head config is a bank of one)."""
        hp = self.hparams
        if hp.mode not in ("pairwise", "multiview"):
            raise ValueError(f"model.mode must be 'pairwise' or 'multiview', got {hp.mode!r}")
        check_optimizer_settings(hp.lr, hp.weight_decay, hp.scheduler, hp.plateau_patience, hp.plateau_factor)
        self.is_bank = hp.bank is not None
        specs = resolve_bank(hp.bank, hp)  # each head's settings checked (HeadSpec.check)
        if self.is_bank:
            check_bank_limits(finetune_blocks=hp.finetune_blocks)
        elif specs[SINGLE_HEAD].zero_shot and hp.finetune_blocks not in (0, "0"):
            raise ConfigError("model.head='zero_shot' has no parameters: finetune_blocks must be 0")
        check_precision(hp.backbone_precision, "model.backbone_precision")
        check_policy(hp.predict_policy, hp.predict_budget, "model.predict_policy", "model.predict_budget")
        check_candidate_settings(hp.predict_candidates, hp.predict_candidates_per_photo)
        check_expand_setting(hp.predict_candidates_expand)
        check_window_setting(hp.predict_window)
        return specs

    def configure_backbone(self) -> None:
        """The aggregator, the fingerprint a head checkpoint records, and which of its blocks train."""
        hp = self.hparams
        self.backbone = self._build_backbone(hp.backbone, hp.weights)
        # what a head checkpoint records and is checked against (covis_lightning.model.checkpoint_fit)
        self.weights_fingerprint = (
            random_backbone_fingerprint(hp.backbone, RANDOM_BACKBONE_SEED)
            if hp.weights is None
            else getattr(self.backbone, "weights_report", {}).get("fingerprint")
        )
        self.finetune_blocks = self._configure_finetuning(hp.finetune_blocks, hp.gradient_checkpointing)
        try:  # bf16 + fine-tuned blocks is refused now, not when the trainer starts
            resolve_precision(hp.backbone_precision, "cpu", trainable=not self.backbone_frozen)
        except ValueError as err:
            raise ValueError(f"model.{err}") from None
        self._patch_cache = PatchTokenCache(self.backbone)

    def configure_heads(self, specs: dict[str, HeadSpec], run_seed: int) -> None:
        """The head bank over the backbone, each head's plateau schedule, and (a bank only) the
        recorder of its per-head best epochs, exported checkpoints and summary."""
        self.bank = HeadBank(
            specs,
            depth=self.backbone.depth,
            token_dim=self.backbone.out_dim,
            num_special_tokens=self.backbone.num_special_tokens,
            run_seed=run_seed,
            single=not self.is_bank,
        )
        self.layers = self.bank.layers  # every layer some head reads (the single head's own)
        hp = self.hparams
        self.plateaus = {n: Plateau(hp.plateau_patience, hp.plateau_factor) for n in self.bank.names()}
        self.recorder = BankRecorder(self.bank) if self.is_bank else None

    def configure_metrics(self) -> None:
        """Each head's validation and test metrics (metrics/collection.py), logged under its prefix."""
        self.val_metrics = nn.ModuleDict({n: build_eval_metrics(self._prefix("val", n)) for n in self.bank.names()})
        self.test_metrics = nn.ModuleDict({n: build_eval_metrics(self._prefix("test", n)) for n in self.bank.names()})

    def configure_run_state(self) -> None:
        """What a stage accumulates and resets: gate statistics, prediction rows, head timings,
        predict's plan and journal."""
        self._gate_stats: dict[str, torch.Tensor] = {}
        self._eval_rows = {n: PredictionCollector() for n in self.bank.names()}
        self._head_seconds: dict[str, float] = {}
        self.predict_plans: dict[str, FolderPlan] = {}  # graph name -> what predict scores there
        self.predict_journal: PredictJournal | None = None  # a photo folder's scored pairs, for a resume
        self._predict_windows = False  # a multiview folder in several windows: they share photos' patch stage
        self._non_finite: str | None = None  # this rank's first non-finite eval batch, until the epoch end

    @staticmethod
    def _build_backbone(preset: str, weights: str | None) -> Aggregator:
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
        try:
            self._heads_precision = check_trainer_precision(self.trainer.precision)
        except ValueError as err:
            raise ConfigError(str(err)) from None
        self.apply_backbone_precision(self.trainer.strategy.root_device)

    def plan_predict(self, dataset: object) -> None:
        """Predict's planning stage (model/predict_plan.py): restricts a photo folder's dataset to
        the pairs (or windows) the head will score. Called by ``CoVisionDataModule.predict_dataloader``,
        i.e. after Lightning restored ``--ckpt_path``: the candidate expansion scores pairs with the
        checkpoint's heads, and the journal is keyed on the checkpoint file."""
        self._patch_cache.clear()  # the candidate stage may fill it for the pair passes
        descriptors = DescriptorSource(self.backbone, max(self.layers), self._patch_cache)
        model = PredictModel.of(descriptors, self.weights_fingerprint, self.hparams, self._score_planned_pairs)
        self.predict_journal, self._predict_windows = None, False  # the planning stage's own head passes see neither
        plan = plan_predict(self.trainer, dataset, PredictSettings.from_hparams(self.hparams), model)
        # read by predict_step and by the writer (model/predict_writer.py)
        self.predict_plans, self.predict_journal, self._predict_windows = plan.folders, plan.journal, plan.windowed

    def _score_planned_pairs(self, dataset: FolderDataset, pairs: list[tuple[int, int]]) -> Iterator[dict]:
        """The planning stage's head passes (model/predict_expansion.py): this rank's share of
        ``pairs`` through the predict loader and ``predict_step``, as the predict loop runs them;
        yields each batch's output as it finishes (the caller journals it before the next runs)."""
        trainer = self.trainer
        self.eval()  # as the predict loop will (dropout off), which it does after building its loader
        dataset.set_pairs(pairs)
        for index, batch in enumerate(cast(Any, trainer).datamodule.predict_loader()):
            with torch.no_grad(), trainer.precision_plugin.forward_context():
                output = self.predict_step(trainer.strategy.batch_to_device(batch), index)
            yield output

    def apply_backbone_precision(self, device: torch.device | str) -> str:
        """Resolve ``backbone_precision`` for ``device`` and cast the backbone if that changes
        it; logs the choice once per model. Returns "fp32" or "bf16"."""
        setting = self.hparams.get("backbone_precision", "auto")
        resolved = resolve_precision(setting, device, trainable=not self.backbone_frozen)
        if resolved != self.backbone.precision:
            self.backbone.set_precision(resolved)
        if not getattr(self, "_precision_logged", False):
            heads = describe_heads(getattr(self, "_heads_precision", "32-true"), not self.backbone_frozen)
            log.info("%s; %s", describe_choice(setting, resolved, device, trainable=not self.backbone_frozen), heads)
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

        The one head's output (single-head config or a bank of one); ``forward_heads`` gives every
        head of a bank. ``patch_tokens``: optional output of ``backbone.embed_patches(images)`` to
        skip the per-view patch stage (scene scoring reuses it across pairs).
        """
        return self.forward_heads(images, pairs, patch_tokens)[self._single().name]

    def forward_heads(
        self,
        images: torch.Tensor,
        pairs: torch.Tensor,
        patch_tokens: torch.Tensor | None = None,
    ) -> dict[str, CoVisOutput]:
        """One backbone pass -> {head name: CoVisOutput over the P pairs} (model/bank.py)."""
        outs = self.bank(
            self.backbone,
            images,
            pairs,
            patch_tokens=patch_tokens,
            backbone_grad=not self.backbone_frozen,
            checkpointing=bool(self.hparams.gradient_checkpointing),
        )
        for head in self.bank.values():  # head-only time, summed over the calls of one step
            self._head_seconds[head.name] = self._head_seconds.get(head.name, 0.0) + head.forward_seconds
        return outs

    # ----------------------------------------------------------------- losses
    def _losses(self, out: CoVisOutput, batch: Batch, name: str | None = None) -> dict[str, torch.Tensor]:
        head = self._single() if name is None else self.bank[name]
        return head.losses(out, batch.label, batch.strength)

    def forward_batch(self, batch: Batch, patch_tokens: torch.Tensor | None = None) -> CoVisOutput:
        """A contract batch -> the one head's CoVisOutput (``forward_batch_heads`` for a bank)."""
        return self.forward_batch_heads(batch, patch_tokens)[self._single().name]

    def forward_batch_heads(self, batch: Batch, patch_tokens: torch.Tensor | None = None) -> dict[str, CoVisOutput]:
        """A contract batch -> {head name: CoVisOutput in the order of ``batch.pairs``}.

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
            return self.forward_heads(images, pairs, patch_tokens=patch_tokens)
        outputs, order = [], []
        for b in range(images.shape[0]):
            selected = torch.nonzero(pairs[:, 0] == b).flatten()
            if selected.numel() == 0:
                continue
            n = int(valid[b].sum())
            local = pairs[selected].clone()
            local[:, 0] = 0
            outputs.append(self.forward_heads(images[b : b + 1, :n], local))
            order.append(selected)
        index = torch.cat(order)
        inverse = torch.empty_like(index)
        inverse[index] = torch.arange(index.numel(), device=index.device)

        def join(head: str, field: str, dim: int = 0):
            values = [getattr(o[head], field) for o in outputs]
            if values[0] is None:
                return None
            return torch.cat(values, dim=dim).index_select(dim, inverse)

        return {
            name: CoVisOutput(
                logit=join(name, "logit"),
                prob=join(name, "prob"),
                alpha=join(name, "alpha", 1),
                layer_scores=join(name, "layer_scores", 1),
                strength=join(name, "strength"),
                zero_shot=self.bank[name].zero_shot,
            )
            for name in self.bank.names()
        }

    def _forward_step(self, batch: Batch) -> dict[str, CoVisOutput]:
        """Every head's output for one step (each head's forward time kept for the bank's summary)."""
        self._head_seconds = {}
        return self.forward_batch_heads(batch)

    def _step_loss(self, batch: Batch, stage: str, outs: dict[str, CoVisOutput]) -> torch.Tensor:
        """Every head's losses logged and the summed loss (heads share no parameter: the sum's
        gradient w.r.t. a head is that head's own loss gradient)."""
        n_pairs = batch.num_pairs
        total = None
        for name, out in outs.items():
            losses = self._losses(out, batch, name)
            if not self.bank[name].zero_shot:
                total = losses["loss"] if total is None else total + losses["loss"]
            elif stage == "train":
                continue  # a zero-shot head in a fit bank is scored in validation only
            for key, value in losses.items():
                self.log(
                    f"{self._prefix(stage, name)}/{key}",
                    value,
                    batch_size=max(n_pairs, 1),
                    sync_dist=stage != "train",
                    on_step=stage == "train",
                    on_epoch=True,
                    prog_bar=key == "loss" and not self.is_bank,
                )
        if self.recorder is not None:  # a bank's summary reports each head's own forward time
            self.recorder.add_step_time(stage, self._head_seconds)
        if total is None:  # only zero-shot heads: nothing to train
            total = next(iter(outs.values())).logit.sum() * 0.0
        return total

    # ----------------------------------------------------------------- fit
    def on_fit_start(self) -> None:
        check_trains_something(self.bank.specs(), single=not self.is_bank)
        path = self.hparams.get("init_head_from")
        if path and self.trainer.ckpt_path:  # (restored before this hook: the resumed weights are in place)
            log.info("model.init_head_from %s not read: the fit resumes from %s", path, self.trainer.ckpt_path)
        elif path:
            self.init_heads_from(path)

    def init_heads_from(self, path: str | os.PathLike) -> None:
        """Copy the head tensors of checkpoint ``path`` into this model's heads (``model.init_head_from``):
        checked like any checkpoint load (safe loading, the head settings and backbone it was trained
        with, finite tensors, names and shapes); each problem is one ``CheckpointError`` naming the
        key and the file. The backbone, the optimizer and every counter are left as they are."""
        path = str(Path(path).expanduser())
        checkpoint = load_lightning_checkpoint(path, INIT_KEY)
        allow = bool(self.hparams.get("allow_backbone_mismatch"))
        check_init_checkpoint(checkpoint, path, self.hparams, self.weights_fingerprint, self.hparams.image_size, allow)
        source = f"{INIT_KEY} {path}"
        heads = {k: v for k, v in self.state_dict().items() if not k.startswith("backbone.")}
        state = checked_state(checkpoint, heads, source)
        prefix = self._single_prefix() or ""
        state = {prefix + k: v for k, v in state.items() if not k.startswith("backbone.")}  # the heads only
        check_finite_state(state, source)
        check_state_fits(heads, state, source)
        lacking = [k[len(prefix) :] for k in heads if k not in state]
        if lacking:
            raise CheckpointError(f"{source} lacks head tensors {lacking[:5]} (of {len(lacking)})")
        self.load_state_dict(state, strict=False)  # (strict would ask for the backbone's tensors too)
        log.info(
            "%s: %d head tensors loaded (epoch %s of that run); optimizer, schedule and epoch count start fresh",
            source,
            len(state),
            checkpoint.get("epoch"),
        )

    def training_step(self, batch: Batch, batch_idx: int) -> torch.Tensor:
        return self._step_loss(batch, "train", self._forward_step(batch))

    def configure_optimizers(self):
        # One AdamW with one parameter group per head: AdamW updates every tensor from its own
        # gradient and state, so the heads stay independent; the groups let each head's plateau
        # scheduler lower only its own learning rate.
        check_trains_something(self.bank.specs(), single=not self.is_bank)  # Lightning asks before on_fit_start
        groups = []
        for head in self.bank.values():
            params = [p for p in head.parameters() if p.requires_grad]
            if params:
                groups.append({"params": params, "name": head.name})
        backbone = [p for p in self.backbone.parameters() if p.requires_grad]
        if backbone:  # fine-tuning (single-head config only): the backbone shares the head's schedule
            groups.append({"params": backbone, "name": "backbone"})
        return torch.optim.AdamW(groups, lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)

    def configure_gradient_clipping(self, optimizer, gradient_clip_val=None, gradient_clip_algorithm=None) -> None:
        """Clip each head's gradients on its own: a global norm across heads would couple them."""
        if len(self.bank) == 1 or gradient_clip_val is None or gradient_clip_val <= 0:
            return super().configure_gradient_clipping(optimizer, gradient_clip_val, gradient_clip_algorithm)
        for head in self.bank.values():
            params = [p for p in head.parameters() if p.grad is not None]
            if not params:
                continue
            if gradient_clip_algorithm == "value":
                torch.nn.utils.clip_grad_value_(params, gradient_clip_val)
            else:
                torch.nn.utils.clip_grad_norm_(params, gradient_clip_val)

    def _step_plateaus(self, metrics: dict[str, dict[str, float]]) -> None:
        """ReduceLROnPlateau per head on its own val auc_per_graph (only its own lr group)."""
        if self.hparams.scheduler != "plateau" or not self.fitting:
            return
        optimizer = self.trainer.optimizers[0] if self.trainer.optimizers else None
        if optimizer is None:
            return
        for name, values in metrics.items():
            value = values.get(f"{self._prefix('val', name)}/{MONITORED_METRIC}")
            if value is None or not math.isfinite(value) or self.bank[name].zero_shot:
                continue
            # The single-head config lowers every group (head and any fine-tuned backbone).
            groups = [g for g in optimizer.param_groups if not self.is_bank or g.get("name") == name]
            self.plateaus[name].step(value, groups)

    @property
    def monitors(self) -> dict[str, str]:
        """{metric: mode} each head is ranked by: its own ``val[/<head>]/auc_per_graph``, higher is
        better (the bank's best epochs and plateaus; W&B summaries, ``training.WandbBestSummary``)."""
        return {f"{self._prefix('val', name)}/{MONITORED_METRIC}": "max" for name in self.bank.names()}

    @property
    def fitting(self) -> bool:
        """Inside ``trainer.fit`` (its validation epochs included), not validate / test."""
        return self._trainer is not None and self.trainer.state.fn == TrainerFn.FITTING

    # ----------------------------------------------------------------- validate / test
    def on_validation_epoch_start(self) -> None:
        self._start_eval()

    def on_test_epoch_start(self) -> None:
        self._start_eval()

    def _start_eval(self) -> None:
        self._gate_stats = {
            name: torch.zeros(2, len(head.layers) + 1, dtype=torch.float64, device=self.device)
            for name, head in zip(self.bank.names(), self.bank.values())
        }
        self._eval_rows = {n: PredictionCollector() for n in self.bank.names()}
        self._non_finite = None

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        self._eval_step(batch, "val", self.val_metrics)

    def test_step(self, batch: Batch, batch_idx: int) -> None:
        self._eval_step(batch, "test", self.test_metrics)

    def _eval_step(self, batch: Batch, stage: str, metrics: nn.ModuleDict) -> None:
        if self._non_finite is not None:
            return  # this rank's model went non-finite in this epoch: its end stops every rank
        outs = self._forward_step(batch)
        # Logged even when non-finite: at the epoch end Lightning syncs every logged key across ranks
        # before any hook runs, so every rank must have logged the same keys (never written: _end_eval
        # stops first).
        self._step_loss(batch, stage, outs)
        self._non_finite = self._non_finite_problem(batch, outs)
        if self._non_finite is not None:
            if self.trainer.world_size == 1:
                stop_on_any_rank(self._non_finite, self.trainer.strategy)  # no rank to wait for: stop now
            # Under DDP this rank cannot stop alone (the others would wait for it at the epoch end's
            # syncs) and a per-batch collective could hang: the eval sampler does not pad, so a rank may
            # run one batch fewer. _end_eval, which every rank reaches, stops them all.
            return
        if not self._gate_stats:
            self._start_eval()
        label = batch.label.float()
        for name, out in outs.items():
            _eval_metrics(metrics, name).update(out.prob.detach().float(), label, batch.graph, batch.overlap)
            stats = self._gate_stats[name]
            for row, selected in enumerate((label > 0.5, label < 0.5)):  # row 0 positives, 1 negatives
                if selected.any():
                    stats[row, :-1] += out.alpha[:, selected].detach().double().sum(1)
                    stats[row, -1] += selected.sum()
            if self._keeps_eval_predictions():
                self._eval_rows[name].add(batch, out, self.bank[name].layers)

    def on_validation_epoch_end(self) -> None:
        self._end_eval("val", self.val_metrics)

    def on_test_epoch_end(self) -> None:
        self._end_eval("test", self.test_metrics)

    def _end_eval(self, stage: str, metrics: nn.ModuleDict) -> None:
        problem, self._non_finite = self._non_finite, None
        stop_on_any_rank(problem, self.trainer.strategy)  # before any metric is synced, logged or written
        computed: dict[str, dict[str, float]] = {}
        for name in self.bank.names():
            # compute() is already synced across ranks (torchmetrics states): every rank holds the same
            # value. sync_dist with max tells Lightning so (no "use sync_dist=True" warning per key under
            # DDP) and keeps the value exact (the max of equal values; a mean of 3 could round).
            values = {key: float(value) for key, value in _eval_metrics(metrics, name).compute().items()}
            computed[name] = values
            for key, value in values.items():
                if math.isfinite(value):
                    self.log(
                        key,
                        value,
                        prog_bar=not self.is_bank and key.endswith(("auc_per_graph", "iou_star_per_graph")),
                        sync_dist=True,
                        reduce_fx="max",
                    )
            _eval_metrics(metrics, name).reset()
            self._log_gate_stats(stage, name)
        if self.hparams.save_predictions and is_fast_dev_run(self.trainer):
            log.info("fast_dev_run: %s predictions not written (fast_dev_run writes no outputs)", stage)
        if self._keeps_eval_predictions():
            for name in self.bank.names():
                self._write_eval_predictions(stage, name)
        self._eval_rows = {n: PredictionCollector() for n in self.bank.names()}
        if self.trainer.sanity_checking:
            return
        self._step_plateaus(computed if stage == "val" else {})
        if self.recorder is not None:
            fit_epoch = int(self.current_epoch) if stage == "val" and self.fitting else None
            self.recorder.end_eval(self.trainer, stage, computed, fit_epoch, self.export_head_checkpoint)

    def _write_eval_predictions(self, stage: str, name: str) -> None:
        head = self.bank[name]
        rows = self._eval_rows[name].gather(self.trainer.strategy)
        root = run_dir(self.trainer)  # collective (broadcast): every rank calls it
        if self.is_bank:  # each head its own run-like folder: RUN_DIR/<head>/<stage>/predictions.npz
            root = root / name
        if self.trainer.is_global_zero and rows:
            meta = {
                "stage": stage,
                "mode": self.hparams.mode,
                "backbone": self.hparams.backbone,
                **{k: getattr(head.spec, k) for k in ("head", "layers", "pair_features")},
            }
            path = self._eval_rows[name].write(root, stage, rows, layers=head.layers, gated=head.gated, meta=meta)
            log.info("wrote %s", path)

    def _keeps_eval_predictions(self) -> bool:
        """save_predictions, except in the sanity check and under fast_dev_run: as with
        Lightning's logs and checkpoints, a smoke run writes nothing (its run folder would
        be the working directory)."""
        trainer = self.trainer
        return bool(self.hparams.save_predictions) and not trainer.sanity_checking and not is_fast_dev_run(trainer)

    def _log_gate_stats(self, stage: str, name: str) -> None:
        """Mean gate weight per layer for positive and negative pairs (summed over ranks)."""
        if name not in self._gate_stats:
            return
        stats = self.trainer.strategy.reduce(self._gate_stats.pop(name).clone(), reduce_op="sum")
        for row, kind in enumerate(("pos", "neg")):
            count = float(stats[row, -1])
            if count == 0:
                continue
            for k, layer in enumerate(self.bank[name].layers):
                self.log(
                    f"{self._prefix(stage, name)}/gate_{kind}/L{layer:02d}",
                    float(stats[row, k]) / count,
                    sync_dist=True,  # already summed over ranks: the same on each (see _end_eval)
                    reduce_fx="max",
                )

    def on_fit_end(self) -> None:
        if self.recorder is not None:
            self.recorder.end_fit(self.trainer)

    def _non_finite_problem(self, batch: Batch, outs: dict[str, CoVisOutput]) -> str | None:
        """The message that stops validate / test / predict when a score is NaN/inf (model/finite.py),
        naming the model and the first module whose output went non-finite (found by running the
        batch once more, hooked); None when every score is finite."""

        def locate() -> str | None:
            modules = {"backbone": self.backbone, "bank": self.bank}
            return first_non_finite_module(modules, lambda: self.forward_batch_heads(batch))

        return non_finite_outputs(outs, batch.images, list(batch.graph_name), self._model_source(), locate)

    def _model_source(self) -> str:
        """The model as the user knows it: the checkpoint it was loaded from, or its backbone weights."""
        if self._trainer is not None and self.fitting:
            return f"the model being trained (step {self.trainer.global_step})"
        ckpt = getattr(self._trainer, "ckpt_path", None) if self._trainer is not None else None
        return f"checkpoint {ckpt}" if ckpt else f"the model (model.weights={self.hparams.weights!r}, no checkpoint)"

    # ----------------------------------------------------------------- predict
    def configure_callbacks(self) -> list:
        # predict's files are written by their own callback (model.predict_writer), whatever Trainer runs this
        return [PredictScoreWriter()]

    def on_predict_epoch_start(self) -> None:
        if self.is_bank:
            check_bank_limits(stage="predict")
        # the patch cache is NOT cleared here: setup's candidate stage filled it (and cleared it first)

    def predict_step(self, batch: Batch, batch_idx: int, dataloader_idx: int = 0) -> dict:
        """The batch's per-pair rows, for ``PredictScoreWriter`` (which writes the files)."""
        journal = self.predict_journal
        if journal is not None and batch.num_views == 2:
            views = batch.view_index
            keys = [(batch.graph_name[b], int(views[b, i]), int(views[b, j])) for b, i, j in batch.pairs.tolist()]
            if all(key in journal.rows for key in keys):  # scored by the predict this one resumes
                stop_on_any_rank(None, self.trainer.strategy)  # the other ranks' check of this batch
                return {"rows": journal.as_columns(keys), "uniform_top": False, "reused": True}
        # Patch-stage reuse pays off across pairs and across multiview windows (a photo sits in several);
        # a one-pass multiview batch sees each view once.
        reuse = batch.num_views == 2 or self._predict_windows
        patch_tokens = self._cached_patch_tokens(batch) if reuse else None
        out = self.forward_batch(batch, patch_tokens=patch_tokens)
        # Every rank, every batch (the padded predict sampler gives each rank as many): a rank whose
        # pairs went non-finite stops them all here, before the writer gathers this batch on rank 0.
        stop_on_any_rank(self._non_finite_problem(batch, {self._single().name: out}), self.trainer.strategy)
        rows = pair_rows(batch, out, self.layers)
        if self.hparams.mode == "multiview":  # a pair may sit in several windows (model/predict_windows.py)
            rows["window"] = window_keys(batch)
        return {"rows": rows, "uniform_top": self._single().uniform_top}

    def _cached_patch_tokens(self, batch: Batch) -> torch.Tensor:
        """Reuse the per-view patch stage across the pairs of one scene (PatchTokenCache,
        keyed by (graph, view); padding views, index -1, get zeros)."""
        names = batch.graph_name
        keys = [[(names[bi], int(v)) if int(v) >= 0 else None for v in row] for bi, row in enumerate(batch.view_index)]
        return self._patch_cache.tokens(batch.images, keys)

    def on_predict_epoch_end(self) -> None:
        self._patch_cache.clear()

    # ----------------------------------------------------------------- checkpoints
    def _frozen_backbone_keys(self) -> set[str]:
        """State-dict keys of the backbone that training never changes."""
        trainable = {f"backbone.{n}" for n, p in self.backbone.named_parameters() if p.requires_grad}
        return {k for k in self.state_dict() if k.startswith("backbone.") and k not in trainable}

    # Checkpoint layout: the single-head config writes the ordinary head checkpoint, its head's
    # tensors as ``embedder.*`` / ``head.*`` (the layout before banks, and the layout of a bank
    # head's exported checkpoint); a bank writes ``bank.heads.<name>.*``.
    def _single_prefix(self) -> str | None:
        return None if self.is_bank else f"bank.heads.{SINGLE_HEAD}."

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        frozen = self._frozen_backbone_keys()
        state = checkpoint["state_dict"]
        for key in [k for k in state if k in frozen]:
            del state[key]
        prefix = self._single_prefix()
        if prefix:
            checkpoint["state_dict"] = {(k[len(prefix) :] if k.startswith(prefix) else k): v for k, v in state.items()}
        checkpoint["covis_frozen_backbone"] = {
            "backbone": self.hparams.backbone,
            "weights": self.hparams.weights,
            "weights_fingerprint": self.weights_fingerprint,
            "num_keys": len(frozen),
        }
        # Per-head random streams and schedulers: an exact resume continues each head's own.
        checkpoint["covis_heads"] = {
            name: {"rng": self.bank[name].rng_state(), "plateau": self.plateaus[name].state_dict()}
            for name in self.bank.names()
        }
        if self.recorder is not None:
            checkpoint["covis_bank_record"] = self.recorder.state_dict()

    def export_head_checkpoint(self, name: str) -> dict:
        """Bank head ``name`` as an ordinary head checkpoint: the single-head layout and hparams
        (``bank`` None, the head's own keys), loadable by ``test`` / ``predict`` with its row config."""
        head = self.bank[name]
        hparams = {k: v for k, v in dict(self.hparams).items() if not k.startswith("_")}
        hparams.update(head.spec.as_hparams())
        hparams["bank"] = None
        ckpt: dict[str, Any] = {
            "state_dict": {k: v.detach().cpu().clone() for k, v in head.state_dict().items()},
            "hyper_parameters": hparams,
            "epoch": int(self.current_epoch),
            "global_step": int(self.global_step),
            "pytorch-lightning_version": L.__version__,
        }
        self.on_save_checkpoint(ckpt)  # the same annotations as any checkpoint of this model
        ckpt.pop("covis_bank_record", None)
        ckpt["covis_heads"] = {SINGLE_HEAD: {"rng": head.rng_state(), "plateau": self.plateaus[name].state_dict()}}
        ckpt["covis_bank_head"] = name
        return ckpt

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        if self._trainer is not None and self.trainer.state.fn != "fit":
            # validate / test / predict restore the model only: the training callbacks' states would
            # just make ModelCheckpoint warn that its "dirpath has changed" (it saves nothing here)
            checkpoint.pop("callbacks", None)
        source = f"checkpoint {getattr(self._trainer, 'ckpt_path', None) or ''}".rstrip()
        check_backbone_identity(
            checkpoint,
            self.weights_fingerprint,
            self.hparams.image_size,
            bool(self.hparams.get("allow_backbone_mismatch")),
            source,
        )
        self._check_checkpoint_settings(checkpoint.get("hyper_parameters", {}) or {})
        self._complete_state(checkpoint, source)
        for name, extra in (checkpoint.get("covis_heads") or {}).items():
            if name in self.bank.heads:
                self.bank[name].set_rng_state(extra.get("rng") or {})
                self.plateaus[name].load_state_dict(extra.get("plateau") or {})
        if self.recorder is not None and checkpoint.get("covis_bank_record"):
            self.recorder.load_state_dict(checkpoint["covis_bank_record"])

    def _check_checkpoint_settings(self, saved: dict) -> None:
        """The checkpoint's hparams against this model's, by the one rule (identity.contradicts_checkpoint)."""
        for field in CHECKPOINT_FIELDS:
            current = self.hparams.get(field)
            if field in saved and contradicts_checkpoint(field, saved[field], current, self.hparams.backbone):
                raise CheckpointError(
                    f"checkpoint was trained with model.{field}={saved[field]!r} but the config says "
                    f"model.{field}={current!r}; use the checkpoint's value or another checkpoint"
                )

    def _complete_state(self, checkpoint: dict, source: str) -> None:
        """The checkpoint's trained tensors, checked, renamed to this model's keys and completed with
        the rebuilt backbone's frozen ones (in place: Lightning loads ``state_dict`` next)."""
        prefix = self._single_prefix()
        own = self.state_dict()
        state = checked_state(checkpoint, own, source)
        check_finite_state(state, source)
        if prefix:  # ordinary head checkpoint -> this model's keys (in place: Lightning loads it next)
            renamed = {(k if k.startswith("backbone.") else prefix + k): v for k, v in state.items()}
            state.clear()
            state.update(renamed)
        missing = [k for k in own if k not in state]
        not_backbone = [k[len(prefix) :] if prefix and k.startswith(prefix) else k for k in missing]
        not_backbone = [k for k in not_backbone if not k.startswith("backbone.")]
        if not_backbone:
            raise CheckpointError(f"{source} lacks trained tensors {not_backbone[:5]} (of {len(not_backbone)})")
        # Frozen backbone tensors were left out on save: take them from the rebuilt backbone.
        for key in missing:
            state[key] = own[key]
        check_state_fits(own, state, source)
        if missing:
            log.info(
                "checkpoint: %d frozen backbone tensors taken from %s (weights=%s)",
                len(missing),
                self.hparams.backbone,
                self.hparams.weights,
            )


def _eval_metrics(metrics: nn.ModuleDict, name: str) -> EvalMetrics:
    return cast(EvalMetrics, metrics[name])


__all__ = ["CoVisModel", "CoVisOutput", "ARCHITECTURE_FIELDS"]
