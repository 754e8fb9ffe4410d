"""Predict's score-guided candidate expansion: the retrieval shortlist, grown by the head's own scores.

A global descriptor misses pairs the head would choose (benchmarks/RESULTS.md: a k = 10
shortlist kept 41 % of every-pair predict's selection at N = 96). After the shortlist is scored,
``model.predict_candidates_expand`` E adds E x N more pairs, in rounds of ceil(N / 4): each round
scores the unscored pairs with the best two-hop path through already-scored pairs
(``pairs.transitive_candidates``: two photos that both overlap a third likely overlap each
other), and its scores steer the next round. Small rounds beat one large one (4 rounds per
pair-per-photo, measured offline on the demo houses).

The rounds run in predict's planning stage (``CoVisModel.plan_predict``), through the predict loader and
``predict_step`` (so the same batches, precision and patch-stage reuse as the loop): under DDP
each rank scores its share of a round, every rank receives all the round's scores (each computes
the same next round), and rank 0 journals them (model/predict_journal.py), so a killed predict
resumes without scoring a pair twice. The predict loop then finds every candidate journaled.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator

import numpy as np
import torch

from covis_lightning.model.predict_candidates import FolderPlan
from covis_lightning.model.predict_journal import PredictJournal
from covis_lightning.pairs import num_pairs, transitive_candidates

log = logging.getLogger(__name__)

Pair = tuple[int, int]
# ``predict_step`` outputs of this rank's batches for the given pairs, one by one as they finish
# (the planning-stage head passes; under DDP every rank yields as many: the padded predict sampler)
RowScorer = Callable[[list[Pair]], Iterator[dict]]

ROUNDS_PER_PAIR_PER_PHOTO = 4
# The planning stage's head passes have no progress bar (they run before the predict loop): a
# log line at most this often says how far they are.
PROGRESS_EVERY_S = 10.0


def check_expand_setting(expand: object) -> None:
    if isinstance(expand, bool) or not isinstance(expand, int) or expand < 0:
        raise ValueError(f"model.predict_candidates_expand must be an integer >= 0, got {expand!r}")


def _all_ranks(local: dict, strategy) -> list[dict]:
    """Every rank's ``local`` batch output, in rank order, on every rank."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized() and strategy.world_size > 1):
        return [local]
    gathered: list = [None] * strategy.world_size
    torch.distributed.all_gather_object(gathered, local)
    return gathered


def expand_candidates(
    plan: FolderPlan, expand: int, score_rows: RowScorer, strategy, journal: PredictJournal | None
) -> None:
    """Score ``plan.pairs`` (the shortlist) and add ``expand`` x N score-guided pairs to it, every
    pair scored once (a pair the journal holds is not scored again). Every rank calls this."""
    n = len(plan.names)
    known: dict[Pair, float] = {}  # probability of every pair scored by this predict or the one it resumes
    if journal is not None:
        known = {(i, j): float(row["prob"]) for (g, i, j), row in journal.rows.items() if g == plan.graph}
    known = strategy.broadcast(known, src=0)

    start = last_report = time.perf_counter()
    planned = list(plan.pairs)
    shortlist = len(planned)
    target = min(shortlist + expand * n, num_pairs(n))

    def score(pairs: list[Pair]) -> None:
        nonlocal last_report
        todo = [pair for pair in pairs if pair not in known]
        if not todo:
            return
        for local in score_rows(todo):
            for batch in _all_ranks(local, strategy):
                rows = batch["rows"]
                if journal is not None:  # durably, before the next batch runs (a kill loses none)
                    journal.append(rows, batch["uniform_top"])  # skips a pair the DDP padding repeated
                for i, j, prob in zip(rows["i"].tolist(), rows["j"].tolist(), rows["prob"].tolist()):
                    known.setdefault((int(i), int(j)), float(prob))
            now = time.perf_counter()
            if now - last_report >= PROGRESS_EVERY_S:
                done = sum(pair in known for pair in set(planned).union(pairs))
                log.info("predict candidates: %d of ~%d pairs scored (%.0f s)", done, target, now - start)
                last_report = now

    log.info(
        "predict candidates: scoring the %d-pair shortlist, then up to %d pair(s) chosen by its scores "
        "(~%d pairs in all, before the predict loop)",
        shortlist,
        target - shortlist,
        target,
    )
    score(planned)
    step = max(1, math.ceil(n / ROUNDS_PER_PAIR_PER_PHOTO))
    rounds = 0
    while len(planned) < target:
        # only this plan's pairs steer it (a resumed journal may hold later rounds' pairs too)
        scores = np.full((n, n), np.nan)
        for i, j in planned:
            scores[i, j] = scores[j, i] = known[(i, j)]
        new = transitive_candidates(scores, min(step, target - len(planned)))
        if not new:
            break
        score(new)
        planned.extend(new)
        rounds += 1
    plan.pairs = sorted(planned)
    plan.expanded = len(planned) - shortlist
    plan.expand_s = time.perf_counter() - start
    log.info(
        "predict candidates: scored the %d-pair shortlist and %d pair(s) added by their scores "
        "(model.predict_candidates_expand=%d, %d round(s) of <= %d) in %.1f s -> %d of %d pairs scored",
        shortlist,
        plan.expanded,
        expand,
        rounds,
        step,
        plan.expand_s,
        len(plan.pairs),
        num_pairs(n),
    )


__all__ = ["ROUNDS_PER_PAIR_PER_PHOTO", "check_expand_setting", "expand_candidates"]
