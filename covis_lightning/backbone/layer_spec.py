"""Layer specifications: the ONE place a user's layer spec becomes a list of layer numbers.

Layers are 1-based and inclusive, as in the Co-VGGT paper ("L17" is the 17th
aggregator layer, i.e. entry 16 of the released ``output_list``).
"""

from __future__ import annotations

from collections.abc import Iterable

LayerSpec = str | int | Iterable[int | str]


def _out_of_range(spec: object, depth: int) -> ValueError:
    kind = "layer range" if isinstance(spec, str) and "-" in spec else "layer"
    return ValueError(f"{kind} {spec!r} is outside 1..{depth} for this backbone")


def _parse_one(item: int | str, depth: int, whole_spec: object) -> list[int]:
    """Parse one element: an int, "7", or "3-9" (inclusive)."""
    if isinstance(item, bool):  # bool is an int subclass; True as "layer 1" is a bug upstream
        raise ValueError(f"layer spec {whole_spec!r}: {item!r} is not a layer number")
    if isinstance(item, int):
        if not 1 <= item <= depth:
            raise _out_of_range(item, depth)
        return [item]
    if not isinstance(item, str):
        raise ValueError(f"layer spec {whole_spec!r}: {item!r} is not an int or a string")
    text = item.strip()
    if text.lower() == "all":
        return list(range(1, depth + 1))
    if "-" in text[1:]:  # "14-24"; a leading '-' would be a negative number, rejected below
        lo_text, hi_text = text.split("-", 1)
        try:
            lo, hi = int(lo_text), int(hi_text)
        except ValueError:
            raise ValueError(f"layer spec {whole_spec!r}: {item!r} is not a range like '14-24'") from None
        if lo > hi:
            raise ValueError(f"layer spec {whole_spec!r}: range {item!r} is reversed (write '{hi}-{lo}')")
        if lo < 1 or hi > depth:
            raise _out_of_range(text, depth)
        return list(range(lo, hi + 1))
    try:
        value = int(text)
    except ValueError:
        raise ValueError(
            f"layer spec {whole_spec!r}: {item!r} is not 'all', a layer number or a range like '14-24'"
        ) from None
    if not 1 <= value <= depth:
        raise _out_of_range(text, depth)
    return [value]


def parse_layers(spec: LayerSpec, depth: int) -> list[int]:
    """Turn a layer spec into sorted unique 1-based layer numbers.

    Accepted: ``"all"``, ``"24"``, ``"14-24"``, comma lists ``"1,5,14-24"``, an int,
    or a list/tuple of ints and such strings. Raises ``ValueError`` naming the spec
    and the depth when a layer is outside ``1..depth`` or the spec is malformed.
    """
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
        raise ValueError(f"backbone depth must be a positive int, got {depth!r}")
    if isinstance(spec, str):
        items: list = [part for part in spec.split(",") if part.strip()]
    elif isinstance(spec, int):
        items = [spec]
    elif spec is None:
        raise ValueError(f"layer spec is None; use 'all' or e.g. '14-24' (depth {depth})")
    else:
        try:
            items = list(spec)
        except TypeError:
            raise ValueError(f"layer spec {spec!r} is not a string, an int or a list") from None
    if not items:
        raise ValueError(f"layer spec {spec!r} selects no layers (depth {depth})")
    layers: set[int] = set()
    for item in items:
        layers.update(_parse_one(item, depth, spec))
    return sorted(layers)
