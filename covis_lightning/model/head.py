"""One Co-VGGT head: its description (``HeadSpec``) and its module (``Head``).

A head is everything that reads the frozen backbone's layer tokens and turns them into a
co-visibility logit: its layer range, the view embedder, the pair feature set, the head type
(MoE / standard / single, or the parameter-free zero-shot scorer) and its loss (BCE plus the
optional strength regression with its weight). ``HeadSpec`` is the ONE way to describe a head;
the single-head model (``CoVisModel`` without ``model.bank``) is a bank of one built from the same
spec (model/bank.py).

Independence: a head draws its initialisation and its dropout masks from its own random stream,
seeded from the run seed and the head's name (``head_seed``), never from the global generator. So
a head's weights and scores do not depend on which other heads are built or trained beside it.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, get_args

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from covis_lightning.backbone import parse_layers
from covis_lightning.errors import ConfigError, check_number
from covis_lightning.model.embedder import ViewEmbedder
from covis_lightning.model.experts import CoVisHead, HeadDropout, HeadKind
from covis_lightning.model.pair_features import gather_pair_features, pair_feature_dim
from covis_lightning.model.zero_shot import pair_cosine, pool_tokens, zero_shot_probability

LOGIT_EPS = 1e-6
HeadType = Literal[HeadKind, "zero_shot"]  # the trained kinds (model/experts.py) and the parameter-free scorer
HEAD_TYPES: tuple[str, ...] = get_args(HeadType)
PairFeatures = Literal["full", "simple", "product", "absolute"]  # model/pair_features.py
ZeroShotPooling = Literal["mean", "mean_max"]  # model/zero_shot.py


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


@dataclass(frozen=True)
class HeadSpec:
    """What one head is, and the ONE default of every head setting. The field names are the
    single-head ``model.*`` keys (``CoVisModel`` takes its defaults from here) and the keys of a
    ``model.bank`` entry (omitted ones take the single-head values)."""

    # The backbone layers the head reads, a 1-based inclusive spec: "1-24", "14-24", "24", "all".
    layers: str = "1-24"
    # "moe": a gate mixes the layers; "standard": layer logits averaged; "single": exactly one layer;
    # "zero_shot": the parameter-free pooled-cosine scorer (validate / test / predict only).
    head: HeadType = "moe"
    # How two view embeddings become a pair feature: "full" | "simple" | "product" | "absolute".
    pair_features: PairFeatures = "full"
    # ViewEmbedder width (divisible by summary_heads; paper 256).
    proj_dim: int = 256
    # ViewEmbedder learned queries per view (paper 8).
    num_queries: int = 8
    # ViewEmbedder attention heads (paper 4).
    summary_heads: int = 4
    # Drop the backbone's 5 camera / register tokens before embedding.
    drop_special_tokens: bool = False
    # > 0 adds the strength regression branch with this MSE weight (0 for zero-shot).
    regression_weight: float = 0.0
    # Token pooling of the zero-shot scorer: "mean" | "mean_max".
    zero_shot_pooling: ZeroShotPooling = "mean"

    @property
    def zero_shot(self) -> bool:
        return self.head == "zero_shot"

    def check(self, where: str) -> None:
        """The head settings that cannot give a meaningful head, one ``ConfigError`` naming the key
        (``where`` is ``model`` or ``model.bank.<name>``). A 0-dimensional view embedding
        (num_queries or proj_dim 0) trained with rc 0 and gave every pair the same probability."""
        if self.head not in HEAD_TYPES:
            raise ConfigError(f"{where}.head must be one of {', '.join(HEAD_TYPES)}, got {self.head!r}")
        check_number(f"{where}.regression_weight", self.regression_weight, low=0)
        if self.zero_shot and self.regression_weight > 0:
            raise ConfigError(f"{where}.head='zero_shot' has no parameters: regression_weight must be 0")
        for key in ("proj_dim", "num_queries", "summary_heads"):
            check_number(f"{where}.{key}", getattr(self, key), low=1, integer=True)
        if self.proj_dim % self.summary_heads:
            raise ConfigError(
                f"{where}.proj_dim={self.proj_dim} must be divisible by {where}.summary_heads={self.summary_heads} "
                "(each attention head gets proj_dim / summary_heads channels)"
            )

    def as_hparams(self) -> dict[str, Any]:
        return asdict(self)


HEAD_FIELDS = tuple(f.name for f in fields(HeadSpec))


def head_seed(run_seed: int, name: str) -> int:
    """A head's own seed: a hash of (run seed, head name), so it is the same in any bank."""
    digest = hashlib.sha256(f"{int(run_seed)}:{name}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & (2**63 - 1)


class Head(nn.Module):
    """One head built from a ``HeadSpec`` (see module docstring).

    ``where`` names the head in error messages (e.g. ``model.bank.l14_24``, or ``model`` for the
    single-head config), so a bad field points at the config entry that set it.
    """

    def __init__(self, name: str, spec: HeadSpec, depth: int, token_dim: int, seed: int, where: str) -> None:
        super().__init__()
        self.name, self.spec, self.where, self.seed = name, spec, where, int(seed)
        spec.check(where)
        try:
            self.layers = parse_layers(spec.layers, depth)
        except ValueError as err:
            raise ValueError(f"{where}.layers: {err}") from None
        if spec.head == "single" and len(self.layers) != 1:
            raise ValueError(
                f"{where}.head='single' needs exactly one layer, {where}.layers={spec.layers!r} "
                f"selects {len(self.layers)}"
            )
        if spec.zero_shot:
            pool_tokens(torch.zeros(1, 1, 1, 1), spec.zero_shot_pooling)  # names a bad pooling now, not mid-run
            self.embedder: ViewEmbedder | None = None
            self.head: CoVisHead | None = None
        else:
            pair_feature_dim(spec.pair_features, 1)  # a bad feature name fails here, before any weights
            # Initialisation from the head's own seed: the global generator is left untouched.
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self.seed)
                self.embedder = ViewEmbedder(token_dim, spec.proj_dim, spec.num_queries, spec.summary_heads)
                self.head = CoVisHead(
                    pair_feature_dim(spec.pair_features, self.embedder.out_dim),
                    num_layers=len(self.layers),
                    kind=spec.head,  # type: ignore[arg-type]
                    regression=spec.regression_weight > 0,
                )
        self._generators: dict[str, torch.Generator] = {}
        self.forward_seconds = 0.0  # wall time of this head's part of the last forward (no backward)

    # ----------------------------------------------------------------- properties
    @property
    def zero_shot(self) -> bool:
        return self.spec.zero_shot

    @property
    def gated(self) -> bool:
        return self.head is not None and self.head.gate is not None

    @property
    def uniform_top(self) -> bool:
        """An ungated mixture of several layers: its "top layer" means nothing (predict writes -1)."""
        return not self.gated and len(self.layers) > 1

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    # ----------------------------------------------------------------- randomness
    def generator(self, device: torch.device) -> torch.Generator:
        """The head's dropout stream on ``device`` (created from the head seed on first use)."""
        key = str(device)
        if key not in self._generators:
            self._generators[key] = torch.Generator(device=device).manual_seed(self.seed)
        return self._generators[key]

    def rng_state(self) -> dict[str, torch.Tensor]:
        return {key: g.get_state() for key, g in self._generators.items()}

    def set_rng_state(self, states: dict[str, torch.Tensor]) -> None:
        for key, state in states.items():
            self.generator(torch.device(key)).set_state(state)

    # ----------------------------------------------------------------- forward
    def layer_value(
        self, tokens: torch.Tensor, pairs: torch.Tensor, special_tokens: int, checkpointing: bool = False
    ) -> torch.Tensor:
        """One layer's tokens [B, S, P_tok, C] -> pair features [P, F] (cosines [P] for zero-shot).

        ``special_tokens``: how many camera/register tokens ``tokens`` still carries (0 when the
        backbone already dropped them for every head).
        """
        start = time.perf_counter()
        if self.spec.drop_special_tokens and special_tokens:
            tokens = tokens[:, :, special_tokens:]
        if self.embedder is None:
            value = pair_cosine(pool_tokens(tokens, self.spec.zero_shot_pooling), pairs)
        else:
            tokens = tokens.to(self.embedder.queries.dtype)  # bf16 backbone tokens -> the head's fp32
            if checkpointing and self.training and torch.is_grad_enabled():
                embeddings = checkpoint(self.embedder, tokens, use_reentrant=False)
            else:
                embeddings = self.embedder(tokens)
            value = gather_pair_features(embeddings, pairs, self.spec.pair_features)
        self.forward_seconds += time.perf_counter() - start
        return value

    def output(self, values: Sequence[torch.Tensor]) -> CoVisOutput:
        """The per-layer values of ``layer_value`` (in layer order) -> CoVisOutput."""
        if len(values) != len(self.layers):
            raise RuntimeError(f"head {self.name!r} got {len(values)} layers, expected {len(self.layers)}")
        start = time.perf_counter()
        stacked = torch.stack(list(values))
        if self.head is None:
            prob = zero_shot_probability(stacked)
            logit = torch.logit(prob, eps=LOGIT_EPS)
            alpha = torch.full_like(stacked, 1.0 / len(self.layers))
            result = CoVisOutput(logit=logit, prob=prob, alpha=alpha, layer_scores=stacked, zero_shot=True)
        else:
            dropouts = [m for m in self.head.modules() if isinstance(m, HeadDropout)]
            generator = self.generator(stacked.device) if self.training else None
            for module in dropouts:
                module.generator = generator
            try:
                out = self.head(stacked)
            finally:  # the module keeps no generator between calls (deep copies, pickling)
                for module in dropouts:
                    module.generator = None
            strength = None if out.strength_logit is None else torch.sigmoid(out.strength_logit)
            result = CoVisOutput(
                logit=out.logit,
                prob=torch.sigmoid(out.logit),
                alpha=out.alpha,
                layer_scores=out.layer_logits,
                strength=strength,
            )
        self.forward_seconds += time.perf_counter() - start
        return result

    # ----------------------------------------------------------------- loss
    def losses(
        self, out: CoVisOutput, label: torch.Tensor, strength: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """BCE over the labelled pairs (+ regression_weight * MSE of the strength branch)."""
        label = label.to(out.logit.dtype)
        labelled = torch.isfinite(label)
        if not labelled.any():
            zero = out.logit.sum() * 0.0
            return {"loss": zero, "bce": zero}
        bce = F.binary_cross_entropy_with_logits(out.logit[labelled], label[labelled])
        losses = {"bce": bce, "loss": bce}
        if out.strength is not None:
            target = (
                label.clone()
                if strength is None
                else torch.where(torch.isfinite(strength), strength.to(label.dtype), label)
            )
            mse = F.mse_loss(out.strength[labelled], target[labelled])
            losses["mse"] = mse
            losses["loss"] = bce + self.spec.regression_weight * mse
        return losses


__all__ = [
    "CoVisOutput",
    "Head",
    "HeadSpec",
    "HeadType",
    "PairFeatures",
    "ZeroShotPooling",
    "HEAD_FIELDS",
    "HEAD_TYPES",
    "head_seed",
    "LOGIT_EPS",
]
