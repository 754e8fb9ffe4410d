"""Reuse of finished SfM stages under ``--resume``, keyed on each stage's inputs.

A stage (feature extraction of a scene, matching + mapping of one pair list) writes a JSON
record ``{"inputs": {...}, ...results}`` when it finishes. Resuming reuses the record only
when the stage's inputs now are EXACTLY the recorded ones (image names, stored sizes, file
sizes and content hashes, camera and feature options for extraction; the feature key, the pair list,
policy, budget and matching options for matching + mapping). Anything else recomputes the
stage, and the log says which inputs changed, so a changed ``--budget`` or ``--policy``
never hands back the old rows.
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
    log.info("%s: recomputing, changed since %s: %s", what, record_path, ", ".join(changed))
    return None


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
