"""Collect per-pair outputs during evaluation / predict and write them to disk.

- ``PredictionCollector``: validate/test rows -> ``RUN_DIR/{stage}/predictions.npz`` (the analysis
  package's format, ``covis_lightning.analysis.predictions``).
- ``GraphScoreCollector``: predict -> one folder per graph with ``scores.npy`` (N x N),
  ``edges.csv`` and ``pairs.txt`` (pair selection and file format from ``covis_lightning.pairs``).
  All writes are atomic.
"""

from __future__ import annotations

import csv
import io
import logging
import os
import shutil
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import torch

from covis_lightning.data.batch import Batch
from covis_lightning.io import atomic_save_npy, atomic_write_text, staged_dir
from covis_lightning.pairs import select_pairs, write_index_pairs

log = logging.getLogger(__name__)


def _pair_rows(batch: Batch, out: Any, layers: list[int]) -> dict[str, np.ndarray]:
    """Per-pair numpy columns of one batch (pairs [P, 3] -> view indices inside each graph)."""
    pairs = batch.pairs.detach().cpu()
    b, i, j = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    view_index = batch.view_index.detach().cpu()
    gi, gj = view_index[b, i], view_index[b, j]
    bl = b.tolist()
    name_i = [batch.view_names[x][y] for x, y in zip(bl, i.tolist())]
    name_j = [batch.view_names[x][y] for x, y in zip(bl, j.tolist())]

    def path_of(x: int, y: int) -> str:  # "" when the sample carried no image paths
        row = batch.view_paths[x]
        return os.path.abspath(row[y]) if y < len(row) and row[y] else ""

    path_i = [path_of(x, y) for x, y in zip(bl, i.tolist())]
    path_j = [path_of(x, y) for x, y in zip(bl, j.tolist())]
    alpha = out.alpha.detach().float().cpu().T.numpy()  # [P, L]
    layer_ids = np.asarray(layers, dtype=np.int64)
    p = int(pairs.shape[0])

    def column(value: torch.Tensor) -> np.ndarray:
        return value.detach().float().cpu().numpy()

    rows = {
        "graph": batch.graph.detach().cpu().numpy().astype(np.int64),
        "graph_name": np.asarray([batch.graph_name[x] for x in bl], dtype=str),
        "i": gi.numpy().astype(np.int64),
        "j": gj.numpy().astype(np.int64),
        "name_i": np.asarray(name_i, dtype=str),
        "name_j": np.asarray(name_j, dtype=str),
        "path_i": np.asarray(path_i, dtype=str),
        "path_j": np.asarray(path_j, dtype=str),
        "prob": out.prob.detach().float().cpu().numpy(),
        "logit": out.logit.detach().float().cpu().numpy(),
        "label": column(batch.label),
        "strength": column(batch.strength),
        "overlap": column(batch.overlap),
        "alpha": alpha,
        "layer_probs": out.layer_probs.detach().float().cpu().T.numpy(),
        "top_layer": layer_ids[alpha.argmax(1)] if alpha.size else np.zeros(p, np.int64),
    }
    if out.strength is not None:
        rows["strength_pred"] = out.strength.detach().float().cpu().numpy()
    return rows


class PredictionCollector:
    """Accumulates per-pair rows on one rank; ``gather`` joins ranks, ``write`` saves the npz."""

    def __init__(self) -> None:
        self.chunks: list[dict[str, np.ndarray]] = []

    def add(self, batch: Batch, out: Any, layers: list[int]) -> None:
        self.chunks.append(_pair_rows(batch, out, layers))

    def gather(self, strategy: Any) -> dict[str, np.ndarray]:
        chunks = self.chunks
        if torch.distributed.is_available() and torch.distributed.is_initialized() and strategy.world_size > 1:
            everything: list[Any] = [None] * torch.distributed.get_world_size()
            torch.distributed.all_gather_object(everything, chunks)
            chunks = [c for rank_chunks in everything for c in rank_chunks]
        if not chunks:
            return {}
        keys = [k for k in chunks[0] if all(k in c for c in chunks)]
        return {k: np.concatenate([c[k] for c in chunks]) for k in keys}

    @staticmethod
    def write(
        run_dir: str | Path, stage: str, rows: dict[str, np.ndarray], layers: list[int], gated: bool, meta: dict
    ) -> Path:
        """Save rows as ``RUN_DIR/{stage}/predictions.npz`` with the analysis package's writer.

        Complete or nothing: the stage folder is built beside the old one and swapped in whole
        (`covis_lightning.io.staged_dir`, MANIFEST.json naming the file, its sha256 and the
        model), and an analysis of the run's earlier predictions is removed, never left beside new ones.
        """
        from covis_lightning.analysis.predictions import predictions_path, save_predictions

        final = predictions_path(run_dir, stage)
        names = {int(g): str(n) for g, n in zip(rows["graph"], rows["graph_name"])}
        with staged_dir(final.parent, metadata={"kind": "eval predictions", "stage": stage, "model": meta}) as out:
            save_predictions(
                out / final.name,
                probs=rows["prob"],
                labels=rows["label"],
                graph=rows["graph"],
                view_i=rows["i"],
                view_j=rows["j"],
                graph_names=names,
                gate=rows["alpha"] if gated else None,
                layers=layers,
                overlap=rows["overlap"],
                layer_probs=rows["layer_probs"],
                view_paths=_view_path_table(rows, sorted(names)),
                meta=meta,
            )
        stale = Path(run_dir) / "analysis"
        if stale.is_dir():
            shutil.rmtree(stale)
            log.info("removed %s: it analysed the predictions just replaced", stale)
        return final


def _view_path_table(rows: dict[str, np.ndarray], graph_ids: list[int]) -> list[list[str]] | None:
    """view_paths [G, V] for save_predictions (graphs in sorted id order); None without paths."""
    if "path_i" not in rows or not (np.char.str_len(rows["path_i"]) > 0).any():
        return None
    table: dict[int, dict[int, str]] = {g: {} for g in graph_ids}
    for key_view, key_path in (("i", "path_i"), ("j", "path_j")):
        for g, view, path in zip(rows["graph"].tolist(), rows[key_view].tolist(), rows[key_path].tolist()):
            if path:
                table[int(g)][int(view)] = path
    return [[views.get(v, "") for v in range(max(views, default=-1) + 1)] for views in (table[g] for g in graph_ids)]


def graph_folder(root: Path, graph_name: str) -> Path:
    """``root / "Adrian-1" / "0"`` for graph "Adrian-1/0"; refuses names that climb out of root."""
    parts = [p for p in PurePosixPath(graph_name.replace("\\", "/")).parts if p not in ("", ".", "/")]
    if not parts or ".." in parts:
        raise ValueError(f"graph name {graph_name!r} cannot be used as a folder under {root}")
    return root.joinpath(*parts)


class GraphScoreCollector:
    """Fills one N x N score matrix per graph from predicted pairs; writes them per folder."""

    def __init__(self) -> None:
        self.graphs: dict[str, dict[str, Any]] = {}

    def add(self, batch: Batch, out: Any, layers: list[int], gated: bool) -> None:
        rows = _pair_rows(batch, out, layers)
        for k in range(len(rows["prob"])):
            graph = self.graphs.setdefault(str(rows["graph_name"][k]), {"names": {}, "edges": {}})
            i, j = int(rows["i"][k]), int(rows["j"][k])
            graph["names"][i] = str(rows["name_i"][k])
            graph["names"][j] = str(rows["name_j"][k])
            # Without a gate the mixture is uniform: the "top layer" is the single layer or none.
            top = int(rows["top_layer"][k]) if gated or len(layers) == 1 else -1
            graph["edges"][(min(i, j), max(i, j))] = (float(rows["prob"][k]), top)

    def write(self, root: Path, policy: str, budget: float, rank: int | None = None) -> int:
        for name, graph in sorted(self.graphs.items()):
            folder = graph_folder(Path(root), name)
            if rank is not None:  # DDP predict: each rank scores its own graphs; keep files apart
                folder = folder / f"rank{rank}"
            n = max(graph["names"]) + 1
            names = [graph["names"].get(v, f"view_{v}") for v in range(n)]
            scores = np.full((n, n), np.nan, dtype=np.float32)
            np.fill_diagonal(scores, 1.0)
            buffer = io.StringIO()
            writer = csv.writer(buffer, lineterminator="\n")
            writer.writerow(["i", "j", "name_i", "name_j", "probability", "top_layer"])
            for (i, j), (prob, top) in sorted(graph["edges"].items()):
                scores[i, j] = scores[j, i] = prob
                writer.writerow([i, j, names[i], names[j], f"{prob:.6f}", top])
            atomic_save_npy(folder / "scores.npy", scores)
            atomic_write_text(folder / "edges.csv", buffer.getvalue())
            if np.isfinite(scores).all():
                selected = select_pairs(scores, policy, budget)
                write_index_pairs(folder / "pairs.txt", selected, names)
            else:
                missing = int((~np.isfinite(scores)).sum() // 2)
                log.warning(
                    "graph %s: %d of %d pairs were not scored; pairs.txt not written", name, missing, n * (n - 1) // 2
                )
        return len(self.graphs)
