"""Reuse of finished SfM stages under ``--resume``, keyed on each stage's inputs.

A stage (feature extraction of a scene, matching + mapping of one pair list) writes a JSON
record ``{"inputs": {...}, ...results}`` when it finishes. Resuming reuses the record only
when the stage's inputs now are EXACTLY the recorded ones (image names, stored sizes, file
sizes and content hashes, camera and feature options for extraction; the feature key, the pair list,
policy, budget and matching options for matching + mapping). Anything else recomputes the
stage, and the log says which inputs changed (naming the image files that changed, were added
or removed), so a changed ``--budget`` or ``--policy`` never hands back the old rows.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any

from covis_lightning.io import atomic_write_json

log = logging.getLogger(__name__)


def canonical(obj: Any) -> Any:
    """``obj`` as JSON would give it back (tuples -> lists, keys as strings), for comparing."""
    return json.loads(json.dumps(obj, sort_keys=True))


def digest(obj: Any) -> str:
    """A short stable hash of a JSON-able value."""
    return hashlib.sha256(json.dumps(canonical(obj), sort_keys=True).encode()).hexdigest()[:16]


def reusable(record_path: Path, inputs: dict, what: str) -> dict | None:
    """The stage record at ``record_path`` when its inputs equal ``inputs``; else None (logged)."""
    if not record_path.is_file():
        return None
    try:
        record = json.loads(record_path.read_text(encoding="utf-8"))
        old = record["inputs"]
    except (OSError, ValueError, KeyError, TypeError):
        log.info("%s: recomputing, %s is unreadable or from an older version", what, record_path)
        return None
    new = canonical(inputs)
    if old == new:
        log.info("%s: reused %s (inputs unchanged)", what, record_path)
        return record
    changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    described = [describe_change(k, old.get(k), new.get(k)) for k in changed]
    log.info("%s: recomputing, changed since %s: %s", what, record_path, ", ".join(described))
    return None


def _names(names: list[str], most: int = 10) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def describe_change(key: str, old: Any, new: Any) -> str:
    """``key``, and for a list of per-file records (dicts with a ``name``, e.g. the images of the
    feature key) which files changed, were added or were removed: ``images (changed f.jpg)``."""
    records = (old if isinstance(old, list) else []) + (new if isinstance(new, list) else [])
    if not records or not all(isinstance(r, dict) and "name" in r for r in records):
        return key
    before = {r["name"]: r for r in old or []}
    after = {r["name"]: r for r in new or []}
    parts = [
        f"{label} {_names(names)}"
        for label, names in (
            ("changed", [n for n in after if n in before and before[n] != after[n]]),
            ("added", [n for n in after if n not in before]),
            ("removed", [n for n in before if n not in after]),
        )
        if names
    ]
    return f"{key} ({'; '.join(parts) or 'same files, another order'})"


def forget(record_path: Path) -> None:
    """Remove a stage's record BEFORE the stage starts rewriting its outputs. A kill mid-stage
    (SIGKILL, OOM, power) then leaves no record beside half-written outputs, and the next
    --resume recomputes the stage instead of reusing, e.g., an empty features.db under the
    previous run's record."""
    record_path.unlink(missing_ok=True)


def save_record(record_path: Path, inputs: dict, results: dict) -> dict:
    """Write the stage record (atomically) and return it."""
    record = {"inputs": canonical(inputs), **canonical(results)}
    atomic_write_json(record_path, record)
    return record
