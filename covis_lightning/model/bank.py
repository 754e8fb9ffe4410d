"""A head bank: N independent heads fed by ONE pass of the frozen backbone per batch.

With VGGT-1B the frozen backbone is ~94 % of a training step and its output is the same for
every head that reads it, so a whole ablation table (layer ranges, aggregators, zero-shot layer
ranges, regression weights) can be trained from one backbone pass per batch.

- The backbone runs once, up to the deepest layer any head needs (early exit), and is consumed
  layer by layer: each layer's tokens go to every head that reads that layer and are dropped
  before the next layer runs. No head holds more than its own per-layer pair features.
- Special tokens are dropped in the backbone when every head drops them; otherwise the heads
  that drop them slice them off the shared tokens (a view, no copy).
- Heads are independent (model/head.py): own initialisation and dropout streams seeded from
  the run seed and the head name, own loss; nothing in the forward couples them.

``resolve_bank`` turns the ``model.bank`` config into named ``HeadSpec`` s; the single-head
config is the bank of one ``{"main": <the model.* head keys>}``.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from covis_lightning.errors import ConfigError
from covis_lightning.model.head import HEAD_FIELDS, CoVisOutput, Head, HeadSpec, head_seed

SINGLE_HEAD = "main"  # the name of the single-head config's one head
# Matched with fullmatch: "$" alone also matches before a final newline, so "a\n" passed and made
# folders and metric columns with a newline in their name.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")
# A bank head writes RUN_DIR/<head>/<stage>/ and logs <stage>/<head>/...: these would collide.
RESERVED = ("train", "val", "test", "predict", "checkpoints", "analysis", "predictions")


def resolve_bank(bank: Mapping[str, Any] | list[Any] | None, defaults: Mapping[str, Any]) -> dict[str, HeadSpec]:
    """``model.bank`` -> {name: HeadSpec}; keys a head omits take the single-head values ``defaults``.

    ``bank`` is ``{name: {layers: "14-24", ...}}`` or a list of ``{name: ..., layers: ...}``
    entries (the list form lets a duplicated name be caught; YAML mappings drop duplicates).
    None means the single-head config: ``{"main": HeadSpec(**defaults)}``.
    """
    base = {k: defaults[k] for k in HEAD_FIELDS if k in defaults}
    if bank is None:
        spec = HeadSpec(**base)
        spec.check("model")
        return {SINGLE_HEAD: spec}
    entries: list[tuple[str, Any]] = []
    if isinstance(bank, Mapping):
        entries = [(_head_name(name, f"model.bank key {name!r}"), entry) for name, entry in bank.items()]
    elif isinstance(bank, (list, tuple)):
        for k, entry in enumerate(bank):
            if not isinstance(entry, Mapping) or "name" not in entry:
                raise ValueError(f"model.bank[{k}]: a list entry must be a mapping with a 'name', got {entry!r}")
            name = _head_name(entry["name"], f"model.bank[{k}].name")
            entries.append((name, {key: v for key, v in entry.items() if key != "name"}))
    else:
        raise ValueError(f"model.bank must be a mapping {{name: {{layers: ...}}}} or a list, got {bank!r}")
    if not entries:
        raise ValueError("model.bank is empty: give at least one head, e.g. {l1_24: {layers: '1-24'}}")
    specs: dict[str, HeadSpec] = {}
    seen: dict[str, str] = {}
    for name, entry in entries:
        where = f"model.bank.{name}"
        if not _NAME.fullmatch(name):
            raise ValueError(
                f"model.bank key {name!r}: a head name must be letters, digits, '_' or '-' "
                f"(it names log keys and files), got {name!r}"
            )
        if name.lower() in RESERVED:
            raise ValueError(f"{where}: {name!r} names a run folder or stage; pick another head name")
        # Names equal up to case would share a checkpoint folder on a case-insensitive file system.
        if name.lower() in seen:
            raise ValueError(f"{where}: head name {name!r} appears twice in model.bank (as {seen[name.lower()]!r})")
        seen[name.lower()] = name
        entry = {} if entry is None else entry
        if not isinstance(entry, Mapping):
            raise ValueError(f"{where} must be a mapping of head keys ({', '.join(HEAD_FIELDS)}), got {entry!r}")
        unknown = sorted(set(entry) - set(HEAD_FIELDS))
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {unknown}; a head takes {', '.join(HEAD_FIELDS)}")
        specs[name] = HeadSpec(**{**base, **dict(entry)})
        specs[name].check(where)
    return specs


# --------------------------------------------------------------------------- what a run may do
# Each refusal is defined here once; the CLI asks before the (minutes-long) weights load, the model
# asks again where an API user reaches the same point (construction, fit start, predict start).
def check_trains_something(specs: Mapping[str, HeadSpec], single: bool) -> None:
    """A fit needs a head with parameters: one line when every head is zero-shot."""
    if not all(spec.zero_shot for spec in specs.values()):
        return
    if single:
        raise ConfigError("model.head=zero_shot has no trainable parameters: run validate/test/predict, not fit")
    raise ConfigError("model.bank has only zero-shot heads (nothing to train): run validate or test, not fit")


def check_bank_limits(
    stage: str | None = None, finetune_blocks: int | str = 0, early_stopping_patience: int | None = None
) -> None:
    """What a head bank cannot do, one line each: predict (it scores one head), fine-tune the shared
    backbone, stop early (the heads share every epoch). Called for bank runs only."""
    if stage == "predict":
        raise ConfigError(
            "model.bank: predict scores one head; run predict with the head's row config and "
            "--ckpt_path <run>/checkpoints/heads/<name>/best.ckpt"
        )
    if finetune_blocks not in (0, "0"):
        raise ConfigError(
            f"model.bank shares one frozen backbone pass between its heads; model.finetune_blocks="
            f"{finetune_blocks!r} would train the backbone for all of them. Run fine-tuning rows one at a time."
        )
    if early_stopping_patience is not None:
        raise ConfigError(
            "early_stopping.patience with model.bank: the heads share every epoch, so one head cannot stop "
            "early; each head's best epoch is kept (checkpoints/heads/<name>/best.ckpt). Drop early_stopping."
        )


def _head_name(name: Any, where: str) -> str:
    """A head name is a string as written. YAML reads an unquoted 1, 01, 1.0 or yes as a number or a
    boolean, and 1 and 01 are then the SAME key: one head silently disappears. So a key that is not
    a string is refused (quoting it keeps it, and '1' and '01' stay two heads)."""
    if not isinstance(name, str):
        raise ValueError(
            f"{where}: a head name must be a string, got the {type(name).__name__} {name!r} (YAML reads an unquoted "
            f"1, 01, 1.0 or yes as a number or a boolean, so two heads can collapse into one); quote it: '{name}'"
        )
    return name


class HeadBank(nn.Module):
    """Named heads over one backbone (see module docstring). ``heads`` is an nn.ModuleDict."""

    def __init__(
        self,
        specs: Mapping[str, HeadSpec],
        depth: int,
        token_dim: int,
        num_special_tokens: int,
        run_seed: int,
        single: bool = False,
    ) -> None:
        super().__init__()
        if not specs:
            raise ValueError("model.bank is empty: give at least one head")
        self.single = single  # the single-head config: errors say "model.<key>", not "model.bank.main.<key>"
        self.num_special_tokens = num_special_tokens
        self.heads = nn.ModuleDict(
            {
                name: Head(
                    name,
                    spec,
                    depth,
                    token_dim,
                    head_seed(run_seed, name),
                    where="model" if single else f"model.bank.{name}",
                )
                for name, spec in specs.items()
            }
        )
        self.layers = sorted({layer for head in self.values() for layer in head.layers})
        # Which heads read each layer (a layer may feed several heads or just one).
        self._readers = {layer: [h for h in self.values() if layer in h.layers] for layer in self.layers}
        self.drop_in_backbone = all(h.spec.drop_special_tokens for h in self.values())

    # Typed access (ModuleDict values are nn.Module to the type checker).
    def values(self) -> list[Head]:
        return [h for h in self.heads.values() if isinstance(h, Head)]

    def names(self) -> list[str]:
        return list(self.heads.keys())

    def specs(self) -> dict[str, HeadSpec]:
        return {head.name: head.spec for head in self.values()}

    def __getitem__(self, name: str) -> Head:
        head = self.heads[name]
        assert isinstance(head, Head)
        return head

    def __len__(self) -> int:
        return len(self.heads)

    def forward(
        self,
        backbone: Any,
        images: torch.Tensor | None,
        pairs: torch.Tensor,
        patch_tokens: torch.Tensor | None = None,
        backbone_grad: bool = False,
        checkpointing: bool = False,
    ) -> dict[str, CoVisOutput]:
        """One backbone pass -> {head name: CoVisOutput over the P pairs}.

        ``backbone``: the aggregator (anything with ``iter_layers(images, layers, drop_special_tokens,
        patch_tokens=...)`` yielding ``(layer, tokens)`` in layer order).

        ``backbone_grad``: record the backbone's graph (fine-tuning; a bank of one only).
        ``checkpointing``: recompute each embedder in backward (saves memory).
        """
        kwargs: dict[str, Any] = {"drop_special_tokens": self.drop_in_backbone}
        if patch_tokens is not None:
            kwargs["patch_tokens"] = patch_tokens
        special = 0 if self.drop_in_backbone else self.num_special_tokens
        values: dict[str, list[torch.Tensor]] = {name: [] for name in self.names()}
        for head in self.values():
            head.forward_seconds = 0.0
        grad = torch.enable_grad() if (backbone_grad and torch.is_grad_enabled()) else torch.no_grad()
        device = (images if images is not None else patch_tokens).device  # type: ignore[union-attr]
        frozen_precision = contextlib.nullcontext() if backbone_grad else torch.autocast(device.type, enabled=False)
        iterator = iter(backbone.iter_layers(images, self.layers, **kwargs))
        while True:
            # Only the backbone's own step runs under no_grad (the heads keep autograd). A FROZEN backbone's
            # step runs with autocast off: its arithmetic is model.backbone_precision alone, whatever
            # trainer.precision autocasts the trained parts to (backbone/precision.py, check_trainer_precision).
            with grad, frozen_precision:
                item = next(iterator, None)
            if item is None:
                break
            layer, tokens = item
            for head in self._readers[layer]:
                values[head.name].append(head.layer_value(tokens, pairs, special, checkpointing))
            del item, tokens  # this layer's tokens are done: the next layer never sees them alive
        missing = [name for name, v in values.items() if len(v) != len(self[name].layers)]
        if missing:
            raise RuntimeError(f"backbone stopped before the layers of head(s) {missing}")
        return {name: self[name].output(values[name]) for name in self.names()}


__all__ = ["HeadBank", "resolve_bank", "check_bank_limits", "check_trains_something", "SINGLE_HEAD"]
