"""Resumable predict: the scored pairs of a photo folder, journaled as their batches finish.

A predict of thousands of pairs that is killed must not restart from zero. Beside the output
folder ``PREDICT_DIR`` (never inside it: the output folder is replaced whole, complete or
nothing) lives ``PREDICT_DIR.journal/``:

- ``key.json``: what the scores depend on: the model (head checkpoint file's sha256, backbone
  weights fingerprint, architecture, backbone precision, image preprocessing), the candidate
  settings, and every photo's sha256 (``io.file_sha256``, the hash sfm ``--resume`` keys on);
- ``scored.jsonl``: one line per scored pair (graph, i, j, names, probability, top layer),
  appended and fsynced when its batch finishes. A line torn by a kill is ignored.

On the next predict into the same ``PREDICT_DIR`` the journal is read: a changed model or
candidate setting discards it (the log names the fields), a changed, added or removed photo
discards only the pairs that touch it (the log names the photos), and every other journaled
pair is reused without running the head; the log says how many. The final outputs appear only
when every pair is scored (``PredictScoreWriter`` through ``io.staged_dir``); the journal is
removed once they are written. Under DDP rank 0 alone opens, appends to and removes the
journal: ``PredictScoreWriter`` gathers every rank's finished batch there.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from covis_lightning.io import atomic_write_json, atomic_write_text

log = logging.getLogger(__name__)

KEY_NAME, ROWS_NAME = "key.json", "scored.jsonl"
JOURNAL_VERSION = 1

PairKey = tuple[str, int, int]  # (graph, i, j)


def journal_dir(predict_root: Path) -> Path:
    """``PREDICT_DIR.journal`` beside ``PREDICT_DIR``."""
    return predict_root.with_name(predict_root.name + ".journal")


def _row_line(row: dict[str, Any]) -> str:
    return json.dumps(row, sort_keys=True) + "\n"


class PredictJournal:
    """The journal of one predict (see the module doc). ``rows`` holds the reusable pairs."""

    def __init__(self, folder: Path, model_key: dict[str, Any], photos: dict[str, str]) -> None:
        self.folder = folder
        self.model_key = model_key
        self.photos = photos
        self.rows: dict[PairKey, dict[str, Any]] = {}
        self.resumed: set[PairKey] = set()  # the rows kept from the predict this one resumes

    # ------------------------------------------------------------------ open / resume
    @classmethod
    def open(
        cls,
        folder: Path,
        model_key: dict[str, Any],
        photos: dict[str, str],
        graph: str,
        names: list[str],
        pairs: list[tuple[int, int]] | None,
    ) -> PredictJournal:
        """Read what an earlier, unfinished predict of folder ``graph`` left in ``folder``; keep
        what is still valid among this run's ``pairs`` (None: any pair; the candidate expansion
        knows its pairs only as it scores them) (photos found by name: an added photo shifts the
        indices of the others) and start this run's journal with it (written back before any pair
        is scored)."""
        journal = cls(folder, json.loads(json.dumps(model_key, default=str)), photos)
        earlier = journal._read_earlier()
        if earlier is not None:
            index = {name: k for k, name in enumerate(names)}
            wanted = None if pairs is None else set(pairs)
            for row in journal._still_valid(*earlier).values():
                i, j = sorted((index.get(row["name_i"], -1), index.get(row["name_j"], -1)))
                if row["graph"] == graph and i >= 0 and (wanted is None or (i, j) in wanted):
                    journal.rows[(graph, i, j)] = {**row, "i": i, "j": j, "name_i": names[i], "name_j": names[j]}
        journal.resumed = set(journal.rows)
        journal._start()
        return journal

    def _read_earlier(self) -> tuple[dict, list[dict]] | None:
        try:
            key = json.loads((self.folder / KEY_NAME).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        rows = []
        try:
            lines = (self.folder / ROWS_NAME).read_text(encoding="utf-8").splitlines()
        except OSError:
            lines = []
        for line in lines:
            try:
                rows.append(json.loads(line))
            except ValueError:  # the line a kill tore in half: its pair is scored again
                continue
        return key, rows

    def _still_valid(self, key: dict, rows: list[dict]) -> dict[PairKey, dict[str, Any]]:
        if not rows:
            return {}
        earlier_model = key.get("model") if key.get("version") == JOURNAL_VERSION else None
        if earlier_model != self.model_key:
            changed = sorted(
                k
                for k in set(self.model_key) | set(earlier_model or {})
                if (earlier_model or {}).get(k) != self.model_key.get(k)
            )
            log.warning(
                "predict journal %s: %d scored pair(s) discarded, the input changed: %s",
                self.folder,
                len(rows),
                ", ".join(changed) or "journal version",
            )
            return {}
        earlier_photos = key.get("photos") or {}
        changed_photos = sorted(
            name for name in set(earlier_photos) | set(self.photos) if earlier_photos.get(name) != self.photos.get(name)
        )
        valid: dict[PairKey, dict[str, Any]] = {}
        dropped = 0
        for row in rows:
            if row["name_i"] in changed_photos or row["name_j"] in changed_photos:
                dropped += 1
                continue
            valid[(row["graph"], int(row["i"]), int(row["j"]))] = row
        if changed_photos:
            log.warning(
                "predict journal %s: photo(s) changed, added or removed since it was written: %s; their %d journaled "
                "pair(s) are scored again",
                self.folder,
                ", ".join(changed_photos[:10]) + (", ..." if len(changed_photos) > 10 else ""),
                dropped,
            )
        return valid

    def _start(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.folder / ROWS_NAME, "".join(_row_line(r) for r in self.rows.values()))
        atomic_write_json(
            self.folder / KEY_NAME, {"version": JOURNAL_VERSION, "model": self.model_key, "photos": self.photos}
        )

    # ------------------------------------------------------------------ use
    def done(self, graph: str) -> set[tuple[int, int]]:
        """The journaled pairs (i, j) of ``graph``."""
        return {(i, j) for g, i, j in self.rows if g == graph}

    def keep_only(self, graph: str, pairs: list[tuple[int, int]]) -> None:
        """Forget the rows of ``graph`` outside ``pairs`` (an expansion resumed on changed photos may
        have journaled pairs this plan no longer holds: they must not reach the outputs)."""
        wanted = {(graph, i, j) for i, j in pairs}
        for key in [k for k in self.rows if k[0] == graph and k not in wanted]:
            del self.rows[key]
        self.resumed &= set(self.rows)

    def as_columns(self, keys: list[PairKey] | None = None) -> dict[str, np.ndarray]:
        """Journaled rows in ``pair_rows`` columns (what ``GraphScoreCollector.add_rows`` reads)."""
        rows = list(self.rows.values()) if keys is None else [self.rows[k] for k in keys]
        return {
            "graph_name": np.asarray([r["graph"] for r in rows], dtype=str),
            "i": np.asarray([r["i"] for r in rows], dtype=np.int64),
            "j": np.asarray([r["j"] for r in rows], dtype=np.int64),
            "name_i": np.asarray([r["name_i"] for r in rows], dtype=str),
            "name_j": np.asarray([r["name_j"] for r in rows], dtype=str),
            "prob": np.asarray([r["prob"] for r in rows], dtype=np.float32),
            "top_layer": np.asarray([r["top_layer"] for r in rows], dtype=np.int64),
        }

    def append(self, rows: dict[str, np.ndarray], uniform_top: bool) -> None:
        """Journal one finished batch (``pair_rows`` columns), durably, before the next one runs."""
        lines = []
        for k in range(len(rows["prob"])):
            if (str(rows["graph_name"][k]), int(rows["i"][k]), int(rows["j"][k])) in self.rows:
                continue  # journaled already (a pair the DDP sampler's padding repeated)
            row: dict[str, Any] = {
                "graph": str(rows["graph_name"][k]),
                "i": int(rows["i"][k]),
                "j": int(rows["j"][k]),
                "name_i": str(rows["name_i"][k]),
                "name_j": str(rows["name_j"][k]),
                "prob": float(rows["prob"][k]),  # a float32 widened exactly; json round-trips it
                "top_layer": -1 if uniform_top else int(rows["top_layer"][k]),
            }
            self.rows[(row["graph"], row["i"], row["j"])] = row
            lines.append(_row_line(row))
        with open(self.folder / ROWS_NAME, "a", encoding="utf-8") as handle:
            handle.write("".join(lines))
            handle.flush()
            os.fsync(handle.fileno())

    def remove(self) -> None:
        """The outputs are complete: the journal has served."""
        shutil.rmtree(self.folder, ignore_errors=True)


__all__ = ["PredictJournal", "journal_dir"]
