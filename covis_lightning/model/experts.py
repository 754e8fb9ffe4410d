"""The trained heads' networks (experts, gate, regression branch) on per-layer pair features
[L, P, F]; model/head.py wraps one in a ``Head`` with its spec and loss.

- "moe": ONE expert MLP shared across layers gives a logit per layer; a gate MLP on the
  same normalised feature gives a softmax over the selected layers; z = sum_l alpha_l z_l.
- "standard": the same expert, layer logits averaged (alpha uniform, no gate).
- "single": exactly one layer, its expert logit is the output.
An optional regression branch (supplement) predicts a strength logit per layer and mixes
it with the same alpha.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import torch
from torch import nn

HeadKind = Literal["moe", "standard", "single"]
HEAD_KINDS: tuple[str, ...] = get_args(HeadKind)  # the trained head types (model/head.py adds zero-shot)


@dataclass
class HeadOutput:
    """logit [P]; alpha [L, P] (mixture weights, sum to 1 over L); layer_logits [L, P];
    strength_logit [P] or None when the regression branch is off."""

    logit: torch.Tensor
    alpha: torch.Tensor
    layer_logits: torch.Tensor
    strength_logit: torch.Tensor | None = None


class HeadDropout(nn.Dropout):
    """nn.Dropout whose mask is drawn from ``generator`` when one is set: a head's own random
    stream (model/head.py), so its masks do not depend on what else draws random numbers.
    Without a generator it is plain nn.Dropout."""

    def __init__(self, p: float) -> None:
        super().__init__(p)
        self.generator: torch.Generator | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0 or self.generator is None:
            return super().forward(x)
        if self.p >= 1.0:
            return x * 0.0
        keep = torch.rand(x.shape, generator=self.generator, device=x.device, dtype=x.dtype) >= self.p
        return x * keep / (1.0 - self.p)


def _mlp(in_dim: int, hidden: tuple[int, ...], dropout: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.GELU(), HeadDropout(dropout)]
        in_dim = width
    layers.append(nn.Linear(in_dim, 1))
    return nn.Sequential(*layers)


class CoVisHead(nn.Module):
    """Pair features [L, P, F] -> HeadOutput (see module docstring)."""

    def __init__(
        self,
        feature_dim: int,
        num_layers: int,
        kind: HeadKind = "moe",
        regression: bool = False,
        expert_hidden: tuple[int, ...] = (512, 256),
        gate_hidden: int = 256,
        dropout: float = 0.2,
    ) -> None:
        super().__init__()
        if kind not in HEAD_KINDS:
            raise ValueError(f"head must be one of {', '.join(HEAD_KINDS)}, got {kind!r}")
        if kind == "single" and num_layers != 1:
            raise ValueError(f"head='single' needs exactly one layer, got {num_layers} layers")
        self.kind, self.num_layers = kind, num_layers
        self.norm = nn.LayerNorm(feature_dim)  # shared by expert, gate and regression branch
        self.expert = _mlp(feature_dim, expert_hidden, dropout)
        # The gate has no dropout: its softmax weights are read as an interpretation signal.
        self.gate = (
            nn.Sequential(nn.Linear(feature_dim, gate_hidden), nn.GELU(), nn.Linear(gate_hidden, 1))
            if kind == "moe"
            else None
        )
        self.regressor = _mlp(feature_dim, expert_hidden, dropout) if regression else None

    def forward(self, features: torch.Tensor) -> HeadOutput:
        """features [L, P, F] -> HeadOutput with logit [P] and alpha [L, P]."""
        if features.dim() != 3 or features.shape[0] != self.num_layers:
            raise ValueError(f"head expects features [L={self.num_layers}, P, F], got {tuple(features.shape)}")
        x = self.norm(features)
        layer_logits = self.expert(x).squeeze(-1)  # [L, P]
        if self.gate is not None:
            alpha = torch.softmax(self.gate(x).squeeze(-1), dim=0)
        else:
            alpha = torch.full_like(layer_logits, 1.0 / self.num_layers)
        logit = (alpha * layer_logits).sum(0)
        strength = None
        if self.regressor is not None:
            strength = (alpha * self.regressor(x).squeeze(-1)).sum(0)
        return HeadOutput(logit=logit, alpha=alpha, layer_logits=layer_logits, strength_logit=strength)
