"""The predictions file: one ``predictions.npz`` per run and stage, written atomically.

Layout (version 1; documented in docs/metrics.md)::

    version      ()      int64    format version (1)
    probs        [P]     float32  co-visibility probability of each pair
    labels       [P]     float32  {0, 1}; nan when unknown
    graph        [P]     int64    index into graph_names (0 .. G-1)
    view_i       [P]     int64    view index inside the graph, view_i < view_j
    view_j       [P]     int64
    gate         [P, L]  float32  MoE gate weights per layer; [P, 0] when there is no gate
    layers       [L]     int64    1-based layer ids of the gate / layer_probs columns
    overlap      [P]     float32  co-visible fraction; nan when unknown
    graph_names  [G]     str      e.g. "Adrian-1/0"
    layer_probs  [P, L]  float32  optional: per-layer probabilities
    view_paths   [G, V]  str      optional: image path of view v of graph g ("" = none)
    meta         ()      str      optional: JSON object (dataset, mode, stage, ...)

No pickles: every array is numeric or a fixed-width unicode array.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from covis_lightning.errors import PredictionsFormatError
from covis_lightning.io import MANIFEST_NAME, IncompleteOutputError, atomic_save_npz, check_manifest

PREDICTIONS_VERSION = 1
PREDICTIONS_FILENAME = "predictions.npz"
REQUIRED_KEYS = ("version", "probs", "labels", "graph", "view_i", "view_j", "gate", "layers", "overlap", "graph_names")
OPTIONAL_KEYS = ("layer_probs", "view_paths", "meta")


def predictions_path(run_dir: str | os.PathLike, stage: str) -> Path:
    """Where a run's predictions for a stage live: ``RUN_DIR/{stage}/predictions.npz``."""
    return Path(run_dir) / stage / PREDICTIONS_FILENAME


@dataclass
class Predictions:
    """In-memory predictions (numpy arrays with the dtypes of the file format)."""

    probs: np.ndarray
    labels: np.ndarray
    graph: np.ndarray
    view_i: np.ndarray
    view_j: np.ndarray
    gate: np.ndarray
    layers: np.ndarray
    overlap: np.ndarray
    graph_names: np.ndarray
    layer_probs: np.ndarray | None = None
    view_paths: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"

    @property
    def num_pairs(self) -> int:
        return int(self.probs.shape[0])

    @property
    def num_graphs(self) -> int:
        return int(self.graph_names.shape[0])

    @property
    def has_gate(self) -> bool:
        return self.gate.shape[1] > 0

    def graph_index(self, name_or_index: str | int) -> int:
        """Graph index from its name ("Adrian-1/0") or index; KeyError names the choices."""
        if isinstance(name_or_index, (int, np.integer)):
            if not 0 <= int(name_or_index) < self.num_graphs:
                raise KeyError(f"{self.source}: graph index {name_or_index} outside 0..{self.num_graphs - 1}")
            return int(name_or_index)
        matches = np.flatnonzero(self.graph_names == name_or_index)
        if matches.size == 0:
            raise KeyError(f"{self.source}: no graph named {name_or_index!r} (have e.g. {list(self.graph_names[:5])})")
        return int(matches[0])

    def graph_matrices(self, graph: str | int) -> tuple[np.ndarray, np.ndarray]:
        """(ground truth [N, N] float with nan unknown, probabilities [N, N]) of one graph.

        N = 1 + the largest view index seen; diagonal and unseen pairs are nan; symmetric.
        """
        index = self.graph_index(graph)
        mask = self.graph == index
        i, j = self.view_i[mask], self.view_j[mask]
        size = int(max(i.max(initial=-1), j.max(initial=-1))) + 1
        truth = np.full((size, size), np.nan, dtype=np.float32)
        probs = np.full((size, size), np.nan, dtype=np.float32)
        for matrix, values in ((truth, self.labels[mask]), (probs, self.probs[mask])):
            matrix[i, j] = values
            matrix[j, i] = values
        return truth, probs

    def view_paths_of(self, graph: str | int) -> list[str]:
        """Image paths of a graph's views ("" where unknown); empty list without view_paths."""
        if self.view_paths is None:
            return []
        return [str(path) for path in self.view_paths[self.graph_index(graph)]]


def _fail(source: str, message: str) -> None:
    raise PredictionsFormatError(f"{source}: {message}")


def _as(source: str, name: str, value: Any, dtype: Any, ndim: int) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != ndim:
        _fail(source, f"{name} must be {ndim}-D, got shape {array.shape}")
    if dtype is str:
        if array.dtype.kind not in "U":
            _fail(source, f"{name} must be a unicode string array, got dtype {array.dtype}")
        return array
    if np.issubdtype(dtype, np.integer) and array.size and array.dtype.kind not in "iu":
        _fail(source, f"{name} must hold integers, got dtype {array.dtype}")
    return array.astype(dtype, copy=False)


def validate(arrays: Mapping[str, Any], source: str) -> Predictions:
    """Check keys, dtypes and shapes; return Predictions. One PredictionsFormatError per problem."""
    missing = [key for key in REQUIRED_KEYS if key not in arrays]
    if missing:
        _fail(source, f"missing keys {missing} (format version {PREDICTIONS_VERSION} needs {list(REQUIRED_KEYS)})")
    version = int(np.asarray(arrays["version"]))
    if version != PREDICTIONS_VERSION:
        _fail(source, f"unsupported version {version} (this code reads version {PREDICTIONS_VERSION})")
    probs = _as(source, "probs", arrays["probs"], np.float32, 1)
    count = probs.shape[0]
    out: dict[str, Any] = {"probs": probs}
    for name, dtype in (
        ("labels", np.float32),
        ("graph", np.int64),
        ("view_i", np.int64),
        ("view_j", np.int64),
        ("overlap", np.float32),
    ):
        out[name] = _as(source, name, arrays[name], dtype, 1)
        if out[name].shape[0] != count:
            _fail(source, f"{name} has {out[name].shape[0]} entries, probs has {count}")
    out["layers"] = _as(source, "layers", arrays["layers"], np.int64, 1)
    out["gate"] = _as(source, "gate", arrays["gate"], np.float32, 2)
    num_layers = out["layers"].shape[0]
    if out["gate"].shape[0] != count or out["gate"].shape[1] not in (0, num_layers):
        _fail(source, f"gate must be [{count}, {num_layers}] or [{count}, 0], got {out['gate'].shape}")
    out["graph_names"] = _as(source, "graph_names", arrays["graph_names"], str, 1)
    num_graphs = out["graph_names"].shape[0]
    if count and (out["graph"].min() < 0 or out["graph"].max() >= num_graphs):
        _fail(
            source,
            f"graph ids must index graph_names (0..{num_graphs - 1}), "
            f"got range {out['graph'].min()}..{out['graph'].max()}",
        )
    if count and ((out["view_i"] < 0).any() or (out["view_i"] >= out["view_j"]).any()):
        _fail(source, "view_i must satisfy 0 <= view_i < view_j for every pair")
    if count and not np.isfinite(probs).all():
        _fail(source, "probs contain nan or inf")
    labels = out["labels"]
    known = np.isfinite(labels)
    if not np.isin(labels[known], (0.0, 1.0)).all():
        _fail(source, "labels must be 0, 1 or nan")
    if arrays.get("layer_probs") is not None:
        out["layer_probs"] = _as(source, "layer_probs", arrays["layer_probs"], np.float32, 2)
        if out["layer_probs"].shape != (count, num_layers):
            _fail(source, f"layer_probs must be [{count}, {num_layers}], got {out['layer_probs'].shape}")
    if arrays.get("view_paths") is not None:
        out["view_paths"] = _as(source, "view_paths", arrays["view_paths"], str, 2)
        if out["view_paths"].shape[0] != num_graphs:
            _fail(source, f"view_paths must have {num_graphs} rows (one per graph), got {out['view_paths'].shape[0]}")
    meta = arrays.get("meta")
    if meta is not None and not isinstance(meta, dict):
        try:
            meta = json.loads(str(np.asarray(meta)))
        except json.JSONDecodeError as err:
            _fail(source, f"meta is not valid JSON ({err})")
    if meta is not None and not isinstance(meta, dict):
        _fail(source, "meta must be a JSON object")
    out["meta"] = dict(meta or {})
    return Predictions(**out, source=source)


def save_predictions(
    path: str | os.PathLike,
    *,
    probs: Any,
    labels: Any,
    graph: Any,
    view_i: Any,
    view_j: Any,
    graph_names: Sequence[str] | Mapping[int, str],
    gate: Any | None = None,
    layers: Sequence[int] | None = None,
    overlap: Any | None = None,
    layer_probs: Any | None = None,
    view_paths: Sequence[Sequence[str]] | None = None,
    meta: Mapping[str, Any] | None = None,
) -> Predictions:
    """Validate and write a predictions file atomically. Accepts numpy arrays or torch tensors.

    graph_names may be a mapping {global graph id: name}: ids are then renumbered 0..G-1 in
    sorted id order (so callers can pass dataset-wide ids). gate None -> [P, 0]; overlap None
    -> nan. Returns what was written.
    """
    arrays: dict[str, Any] = {
        key: _numpy(value)
        for key, value in {"probs": probs, "labels": labels, "graph": graph, "view_i": view_i, "view_j": view_j}.items()
    }
    count = np.asarray(arrays["probs"]).reshape(-1).shape[0]
    if isinstance(graph_names, Mapping):
        ids = sorted(int(key) for key in graph_names)
        lookup = {graph_id: index for index, graph_id in enumerate(ids)}
        try:
            arrays["graph"] = np.asarray(
                [lookup[int(g)] for g in np.asarray(arrays["graph"]).reshape(-1)], dtype=np.int64
            )
        except KeyError as err:
            _fail(str(path), f"graph id {err.args[0]} has no entry in graph_names")
        graph_names = [graph_names[graph_id] for graph_id in ids]
    arrays["graph_names"] = np.asarray(list(graph_names), dtype=str).reshape(-1)
    arrays["layers"] = np.asarray(list(layers or []), dtype=np.int64)
    arrays["gate"] = np.zeros((count, 0), np.float32) if gate is None else _numpy(gate)
    arrays["overlap"] = np.full(count, np.nan, np.float32) if overlap is None else _numpy(overlap)
    arrays["version"] = np.asarray(PREDICTIONS_VERSION, dtype=np.int64)
    if layer_probs is not None:
        arrays["layer_probs"] = _numpy(layer_probs)
    if view_paths is not None:
        width = max((len(row) for row in view_paths), default=0)
        arrays["view_paths"] = np.asarray(
            [list(map(str, row)) + [""] * (width - len(row)) for row in view_paths], dtype=str
        ).reshape(len(view_paths), width)
    arrays["meta"] = dict(meta or {})
    predictions = validate(arrays, str(path))
    on_disk = {key: getattr(predictions, key) for key in REQUIRED_KEYS if key != "version"}
    on_disk["version"] = np.asarray(PREDICTIONS_VERSION, dtype=np.int64)
    for key in ("layer_probs", "view_paths"):
        if getattr(predictions, key) is not None:
            on_disk[key] = getattr(predictions, key)
    on_disk["meta"] = np.asarray(json.dumps(predictions.meta, sort_keys=True))
    atomic_save_npz(path, **on_disk)
    predictions.source = str(path)
    return predictions


def load_predictions(path: str | os.PathLike) -> Predictions:
    """Read and validate a predictions file; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: predictions file not found")
    if (path.parent / MANIFEST_NAME).is_file():  # written by a run: it must be the set its manifest lists
        try:
            check_manifest(path.parent)
        except IncompleteOutputError as err:
            raise PredictionsFormatError(str(err)) from None
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:  # not a zip / truncated / pickled object arrays
        raise PredictionsFormatError(f"{path}: not a readable predictions .npz ({err})") from err
    return validate(arrays, str(path))


def find_predictions(run_dir: str | os.PathLike) -> list[Path]:
    """All predictions files under a run folder, sorted (e.g. val/ and test/)."""
    run_dir = Path(run_dir)
    # hidden folders are staging copies of an unfinished (or killed) writer (covis_lightning.io.staged_dir)
    return sorted(
        p
        for p in run_dir.rglob(PREDICTIONS_FILENAME)
        if not any(part.startswith(".") for part in p.relative_to(run_dir).parts)
    )


def _numpy(value: Any) -> np.ndarray:
    if hasattr(value, "detach"):  # torch tensor, without importing torch here
        value = value.detach().cpu().numpy()
    return np.asarray(value)
