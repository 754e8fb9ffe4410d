"""Non-finite models are an error, not a result.

A head whose weights hold NaN/inf (a diverged training, a damaged file), or whose outputs turn
NaN/inf on some input (an overflow), scores nothing meaningful: predict would write a complete,
manifested set of NaN probabilities, and the metrics would fail deep inside (or, worse, come out
as numbers). So ``CoVisModel`` checks the trained tensors when a checkpoint is loaded
(``check_finite_state``) and every head's outputs per evaluated / predicted batch
(``non_finite_outputs``); either stops the stage with one ``NonFiniteModelError`` naming the
checkpoint and the first bad tensor, before anything is written.

Under DDP an input may overflow on one rank's pairs only: a rank that raised alone would leave the
others waiting in their next collective. So the outputs check only finds the problem, and
``stop_on_any_rank`` (itself a collective) raises the first rank's message on every rank, at a
point every rank reaches: predict per batch, validate / test at epoch end.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import torch
from torch import nn

from covis_lightning.errors import NonFiniteModelError


def _kind(value: torch.Tensor) -> str:
    """'NaN', 'inf' or 'NaN and inf', and how many of the values."""
    nan = int(torch.isnan(value).sum())
    inf = int(torch.isinf(value).sum())
    kind = " and ".join(name for name, count in (("NaN", nan), ("inf", inf)) if count)
    return f"{kind} ({nan + inf} of {value.numel()} values)"


def _is_finite(value: torch.Tensor) -> bool:
    return not value.is_floating_point() or bool(torch.isfinite(value).all())


def check_finite_state(state: Mapping[str, Any], source: str) -> None:
    """The first floating tensor of ``state`` (in its order) holding NaN/inf: one error naming it."""
    for key, value in state.items():
        if isinstance(value, torch.Tensor) and not _is_finite(value):
            raise NonFiniteModelError(
                f"{source}: tensor {key} holds {_kind(value)}: the training diverged or the file is damaged; "
                "use an earlier checkpoint (nothing was evaluated or written)"
            )


def _tensors(value: Any) -> Iterator[torch.Tensor]:
    """Every tensor in a module output (a tensor, a tuple / list / dict of them, a dataclass)."""
    if isinstance(value, torch.Tensor):
        yield value
    elif isinstance(value, (tuple, list)):
        for item in value:
            yield from _tensors(item)
    elif isinstance(value, dict):
        for item in value.values():
            yield from _tensors(item)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for field in dataclasses.fields(value):
            yield from _tensors(getattr(value, field.name))


def first_non_finite_module(modules: Mapping[str, nn.Module], run: Callable[[], Any]) -> str | None:
    """Run ``run()`` once more with a forward hook on every submodule: the first module (in the
    order they finish, so the innermost earliest one) whose output holds NaN/inf, as
    ``"output of <name> (NaN (3 of 8 values))"``; None when every output is finite."""
    found: list[str] = []
    handles = []

    def hook_for(name: str):
        def hook(module, inputs, output) -> None:
            if found:
                return
            bad = next((t for t in _tensors(output) if not _is_finite(t)), None)
            if bad is not None:
                found.append(f"output of {name} ({_kind(bad)})")

        return hook

    for prefix, root in modules.items():
        for name, module in root.named_modules(prefix=prefix):
            handles.append(module.register_forward_hook(hook_for(name)))
    try:
        with torch.no_grad():
            run()
    finally:
        for handle in handles:
            handle.remove()
    return found[0] if found else None


def non_finite_outputs(
    outputs: Mapping[str, Any],
    images: torch.Tensor,
    graph_names: list[str],
    source: str,
    locate: Callable[[], str | None],
) -> str | None:
    """The error message when a head's ``prob`` / ``logit`` holds NaN/inf (naming the head, the batch's
    graphs and the first bad tensor: the input images, else ``locate()``, the first module output);
    None when every output is finite."""
    for name, out in outputs.items():
        for field in ("logit", "prob"):
            value = getattr(out, field)
            if value is None or _is_finite(value):
                continue
            graphs = ", ".join(sorted(set(graph_names))[:3]) or "?"
            first = "the input images" if not _is_finite(images) else (locate() or f"head {name!r} {field}")
            return (
                f"{source} gives non-finite scores: head {name!r} {field} holds {_kind(value)} on graph(s) "
                f"{graphs}; first non-finite tensor: {first}; nothing was written"
            )
    return None


def stop_on_any_rank(problem: str | None, strategy: Any) -> None:
    """Raise ``NonFiniteModelError`` on every rank when any rank found a problem (the lowest such
    rank's message), else return. A collective under DDP: every rank calls it at the same point."""
    distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
    agreed = distributed and strategy.world_size > 1
    if agreed and strategy.reduce_boolean_decision(problem is not None, all=False):
        found: list[str | None] = [None] * strategy.world_size
        torch.distributed.all_gather_object(found, problem)
        problem = next(message for message in found if message is not None)
    if problem is not None:
        error = NonFiniteModelError(problem)
        error.every_rank = agreed  # the CLI lets every rank print it before any exits (cli.main)
        raise error


__all__ = ["check_finite_state", "first_non_finite_module", "non_finite_outputs", "stop_on_any_rank"]
