"""Collect per-pair outputs during evaluation / predict and write them to disk.

- ``PredictionCollector``: validate/test rows -> ``RUN_DIR/{stage}/predictions.npz`` (the analysis
  package's format, ``covis_lightning.analysis.predictions``), written through ``io.staged_dir``.
- ``GraphScoreCollector``: predict rows -> per graph folder ``scores.npy`` (N x N),
  ``edges.csv`` and ``pairs.txt`` (pair selection from ``covis_lightning.pairs``).
- ``PredictScoreWriter``: the Lightning prediction-writer callback that owns predict's output
  folder (``model.predict_dir``, default ``<run dir>/predictions``). ``predict_step`` hands it
  each batch's rows; under DDP each finished batch is gathered on rank 0 (which journals it),
  and at the end of the epoch rank 0 writes the whole folder complete-or-nothing through
  ``io.staged_dir``: the graph folders,
  ``predict.json`` (policy, budget, wall time, per graph views / pairs scored / pairs selected,
  and the model that scored them) and ``MANIFEST.json``. A kill mid-write leaves the previous
  complete folder; no file of an earlier predict survives beside new ones. A ``predict_dir``
  that exists, is not empty and is not a predict output (no ``MANIFEST.json``) is refused
  before any inference, so a user folder is never replaced.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import shutil
import time
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import torch
from lightning.pytorch.callbacks import BasePredictionWriter

from covis_lightning.analysis.pair_graph import write_pair_graph
from covis_lightning.data.batch import Batch
from covis_lightning.errors import ConfigError
from covis_lightning.io import MANIFEST_NAME, atomic_save_npy, atomic_write_json, atomic_write_text, staged_dir
from covis_lightning.pairs import select_pairs, select_scored_pairs, write_index_pairs
from covis_lightning.run_folder import run_dir

log = logging.getLogger(__name__)


def pair_rows(batch: Batch, out: Any, layers: list[int]) -> dict[str, np.ndarray]:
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


def window_keys(batch: Batch) -> np.ndarray:
    """Per pair, the window it was scored in: its sample's photo indices, "0,1,4,5" (multiview windows)."""
    views = batch.view_index.detach().cpu()
    keys = [",".join(str(int(v)) for v in sorted(row.tolist()) if v >= 0) for row in views]
    return np.asarray([keys[b] for b in batch.pairs[:, 0].tolist()], dtype=str)


class PredictionCollector:
    """Accumulates per-pair rows on one rank; ``gather`` joins ranks, ``write`` saves the npz."""

    def __init__(self) -> None:
        self.chunks: list[dict[str, np.ndarray]] = []

    def add(self, batch: Batch, out: Any, layers: list[int]) -> None:
        self.chunks.append(pair_rows(batch, out, layers))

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


PREDICT_SUMMARY = "predict.json"


class GraphScoreCollector:
    """Fills one N x N score matrix per graph from predicted pairs; writes them per folder."""

    def __init__(self) -> None:
        self.graphs: dict[str, dict[str, Any]] = {}

    def add_rows(self, rows: dict[str, np.ndarray], uniform_top: bool) -> None:
        """Rows of one batch (``pair_rows``). ``uniform_top``: the head's "top layer" means nothing
        (``Head.uniform_top``: an ungated mixture of several layers), written as -1. A pair already
        held keeps its first row; with a ``window`` column (multiview windows) a pair gets the mean over its windows."""
        windows = rows.get("window")
        for k in range(len(rows["prob"])):
            graph = self.graphs.setdefault(str(rows["graph_name"][k]), {"names": {}, "edges": {}})
            i, j = int(rows["i"][k]), int(rows["j"][k])
            graph["names"][i] = str(rows["name_i"][k])
            graph["names"][j] = str(rows["name_j"][k])
            top = -1 if uniform_top else int(rows["top_layer"][k])
            pair, value = (min(i, j), max(i, j)), (float(rows["prob"][k]), top)
            if windows is None:
                # keyed by the pair: a pair seen again (DDP padding, a replayed journaled batch) keeps its first row
                graph["edges"].setdefault(pair, value)
                continue
            # multiview windows (model/predict_windows.py): the mean over the DISTINCT windows holding
            # the pair (a window repeated by DDP padding counts once), summed in sorted window order
            seen = graph.setdefault("windows", {}).setdefault(pair, {})
            seen.setdefault(str(windows[k]), value)
            ordered = [seen[key] for key in sorted(seen)]
            graph["edges"][pair] = (math.fsum(p for p, _ in ordered) / len(ordered), ordered[0][1])
            if "path_i" in rows:  # for the contact sheet (graph.png)
                paths = graph.setdefault("paths", {})
                paths[i], paths[j] = str(rows["path_i"][k]), str(rows["path_j"][k])

    def write(self, root: Path, policy: str, budget: float, plans: dict[str, Any] | None = None) -> dict[str, dict]:
        """Write every graph's files under ``root``; returns per graph views / pairs / folder.

        ``plans``: graph name -> ``FolderPlan`` of predict's candidate stage. A planned graph's
        unscored pairs are absent (NaN in scores.npy, no edges.csv row) and pairs.txt is
        selected among the scored pairs; a graph without a plan must have every pair scored.
        """
        written: dict[str, dict] = {}
        plans = plans or {}
        for name, graph in sorted(self.graphs.items()):
            folder = graph_folder(Path(root), name)
            plan = plans.get(name)
            n = len(plan.names) if plan is not None else max(graph["names"]) + 1
            names = list(plan.names) if plan is not None else [graph["names"].get(v, f"view_{v}") for v in range(n)]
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
            selected = None
            chosen: list[tuple[int, int]] | None = None
            planned = set(plan.pairs) if plan is not None else None
            if planned is not None and planned <= set(graph["edges"]):
                chosen = select_scored_pairs(scores, policy, budget)
            elif planned is None and np.isfinite(scores).all():
                chosen = select_pairs(scores, policy, budget)
            if chosen is not None:
                selected = write_index_pairs(folder / "pairs.txt", chosen, names)
                known = graph.get("paths", {})
                paths = list(plan.files) if plan is not None else [known.get(v, "") for v in range(n)]
                edges = {pair: prob for pair, (prob, _) in graph["edges"].items()}
                write_pair_graph(folder, name, names, paths, edges, chosen, policy, budget)
            else:
                expected = len(planned) if planned is not None else n * (n - 1) // 2
                log.warning(
                    "graph %s: %d of %d pairs to score were not scored; pairs.txt not written",
                    name,
                    expected - len(set(graph["edges"]) & (planned or set(graph["edges"]))),
                    expected,
                )
            written[name] = {
                "folder": folder.relative_to(root).as_posix(),
                "views": n,
                "pairs_scored": len(graph["edges"]),
                "pairs_selected": selected,
            }
            if plan is not None:
                written[name]["candidates"] = plan.summary()
        return written


def _distributed(trainer: Any) -> bool:
    return torch.distributed.is_available() and torch.distributed.is_initialized() and trainer.world_size > 1


def predict_root(pl_module: Any) -> Path:
    """Where ``pl_module``'s predict writes (``output_root``)."""
    return output_root(pl_module.hparams.get("predict_dir"), pl_module.trainer)


def output_root(predict_dir: str | None, trainer: Any) -> Path:
    """Where predict writes: ``model.predict_dir``, else ``<run dir>/predictions`` (``run_folder.run_dir``)."""
    if predict_dir:
        return Path(predict_dir).expanduser()  # "~/out" must not make a folder named "~"
    return run_dir(trainer) / "predictions"


def _earlier_graphs(root: Path) -> list[str]:
    """Graph names of the predict output already in ``root`` (none when unreadable or absent)."""
    try:
        return list(json.loads((root / PREDICT_SUMMARY).read_text(encoding="utf-8")).get("graphs", {}))
    except (OSError, ValueError, AttributeError):
        return []


def check_predict_dir(root: Path) -> None:
    """Refuse a folder that ``staged_dir`` would replace but that no predict wrote."""
    if root.exists() and not root.is_dir():
        raise ConfigError(f"model.predict_dir {root} is a file, not a folder")
    if root.is_dir() and any(root.iterdir()) and not (root / MANIFEST_NAME).is_file():
        raise ConfigError(
            f"model.predict_dir {root} holds files that no predict wrote (no {MANIFEST_NAME}); predict replaces "
            "its whole output folder, so give a new or empty folder (or an earlier predict's output)"
        )


class PredictScoreWriter(BasePredictionWriter):
    """Owns predict's output folder (see the module docstring). Added by ``CoVisModel.configure_callbacks``.

    ``predict_step`` returns ``{"rows": pair_rows(...), "uniform_top": bool}`` per batch.
    """

    def __init__(self) -> None:
        super().__init__(write_interval="batch")
        self.collector = GraphScoreCollector()
        self._start = 0.0
        self.reused = 0  # pairs taken from a resumed predict's journal

    def setup(self, trainer: Any, pl_module: Any, stage: str) -> None:
        super().setup(trainer, pl_module, stage)
        if stage == "predict" and not (trainer.fast_dev_run and not pl_module.hparams.get("predict_dir")):
            check_predict_dir(predict_root(pl_module))  # before any inference

    def on_predict_epoch_start(self, trainer: Any, pl_module: Any) -> None:
        self.collector = GraphScoreCollector()
        self._start = time.perf_counter()
        journal = getattr(pl_module, "predict_journal", None)
        self.reused = 0
        if journal is not None and journal.rows:  # pairs an unfinished predict (or the planning stage) scored
            self.reused = len(journal.resumed)
            self.collector.add_rows(journal.as_columns(), uniform_top=False)

    def write_on_batch_end(self, trainer, pl_module, prediction, batch_indices, batch, batch_idx, dataloader_idx):
        """Keep (and journal) the batch's rows; under DDP every rank's batch, gathered on rank 0
        (``data.samplers.predict_sampler`` gives every rank as many batches, so each rank reaches
        this gather as often). Rank 0 takes them in rank order; a pair the sampler's padding
        repeated keeps its first copy in the collector and is journaled once."""
        predictions = [prediction]
        if _distributed(trainer):
            everything = [None] * trainer.world_size if trainer.is_global_zero else None
            torch.distributed.gather_object(prediction, everything, dst=0)
            if not trainer.is_global_zero:
                return  # rank 0 holds the rows and writes the journal and the outputs
            predictions = list(everything or [])
        journal = getattr(pl_module, "predict_journal", None)
        for rows in predictions:
            self.collector.add_rows(rows["rows"], rows["uniform_top"])
            if journal is not None and not rows.get("reused"):
                journal.append(rows["rows"], rows["uniform_top"])

    def on_predict_epoch_end(self, trainer: Any, pl_module: Any) -> None:
        seconds = time.perf_counter() - self._start  # every rank's rows reached rank 0 batch by batch
        if trainer.fast_dev_run and not pl_module.hparams.get("predict_dir"):
            log.info("fast_dev_run: predictions not written (set model.predict_dir to keep them)")
            return
        root = predict_root(pl_module)  # collective (run_dir broadcasts): every rank calls it
        if not trainer.is_global_zero:
            return
        hp = pl_module.hparams
        summary = {
            "policy": hp.predict_policy,
            "budget": hp.predict_budget,
            "candidates": hp.get("predict_candidates", "all"),
            "time_s": seconds,
            "reused_pairs": self.reused,
            "model": {
                "checkpoint": str(trainer.ckpt_path) if trainer.ckpt_path else None,
                **{k: hp.get(k) for k in ("backbone", "weights", "head", "layers", "mode", "image_size")},
            },
        }
        earlier = _earlier_graphs(root)
        with staged_dir(root, metadata={"kind": "predict scores", "model": summary["model"]}) as staging:
            plans = getattr(pl_module, "predict_plans", None)
            summary["graphs"] = self.collector.write(staging, hp.predict_policy, hp.predict_budget, plans)
            atomic_write_json(staging / PREDICT_SUMMARY, summary)
        journal = getattr(pl_module, "predict_journal", None)
        if journal is not None:
            journal.remove()  # the outputs are complete
        graphs = summary["graphs"]
        dropped = sorted(set(earlier) - set(graphs))
        if dropped:  # documented (docs/sfm.md), but a user predicting folder B after A must hear it
            log.warning(
                "predict: replaced the earlier predict in %s; %d graph(s) it held are not in this run and are "
                "gone: %s (give each run its own model.predict_dir to keep both)",
                root,
                len(dropped),
                ", ".join(dropped[:10]) + (", ..." if len(dropped) > 10 else ""),
            )
        scored = sum(g["pairs_scored"] for g in graphs.values())
        selected = sum(g["pairs_selected"] or 0 for g in graphs.values())
        log.info(
            "predict: wrote %d graph(s) under %s in %.1f s: %d pairs scored, %d selected for pairs.txt (%s, budget %g)",
            len(graphs),
            root,
            seconds,
            scored,
            selected,
            hp.predict_policy,
            hp.predict_budget,
        )
        first = next(iter(graphs.values()), None)
        if first is not None:
            log.info(
                "predict: files %s/{scores.npy,edges.csv,pairs.txt,graph.png,graph.md,graph.json}%s, %s, %s",
                root / first["folder"],
                f" (and {len(graphs) - 1} more graph folders)" if len(graphs) > 1 else "",
                root / PREDICT_SUMMARY,
                root / MANIFEST_NAME,
            )
