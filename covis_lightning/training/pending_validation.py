"""A validation is part of what a resume restores: a checkpoint saved after an epoch's training but
before its validation completed makes the resumed fit run that validation first.

Lightning 2.6 resumes such a checkpoint past the validation for good. A step save at the epoch's
last batch (``every_n_train_steps``; the state a SIGKILL during the validation leaves) is resumed as
a finished epoch; a save during the validation (``SaveOnSignal`` on a SIGTERM) as a validation that
already ran. Either way metrics.csv lost that epoch's val row, and the per-head best files, plateau
steps and W&B history that epoch's validation would have written.

So every fit checkpoint records ``covis_validation_pending`` (``validation_pending``: was a
validation due and not completed when it was saved?), and loading a pending one rewrites its loop
state into the state Lightning's own loops resume as "restarted in the middle of a validation"
(``rerun_validation_first``): the epoch's batches all done, the validation started and no batch of
it finished. Lightning then runs that validation from its first batch before training on; the
metrics a validation accumulates are not in any checkpoint, so the whole of it runs again.

See docs/reliability.md ("Resume after a crash").
"""

from __future__ import annotations

from typing import Any

from lightning.pytorch import Trainer
from lightning.pytorch.trainer.states import TrainerFn

PENDING_KEY = "covis_validation_pending"


def validation_pending(trainer: Trainer, validating: bool) -> bool:
    """Whether a fit checkpoint saved now must re-run a validation on resume.

    ``validating``: a fit validation has started and not ended (its ``on_validation_end`` not yet
    reached; checkpoint callbacks, which Lightning always calls last, save after the others' end).
    Otherwise a save from ``on_train_batch_end`` (the batch processed, not yet completed) is pending
    when Lightning is about to validate after this batch: its own decision, asked the same way.
    """
    if trainer.state.fn != TrainerFn.FITTING or trainer.sanity_checking:
        return False
    if validating:
        return True
    epoch_loop = trainer.fit_loop.epoch_loop
    progress: Any = epoch_loop.batch_progress.current  # a _ProcessedTracker in fit (declared as its base)
    if progress.completed != progress.processed - 1:  # not saved from inside on_train_batch_end
        return False
    fetcher = trainer.fit_loop._data_fetcher
    return fetcher is not None and bool(epoch_loop._should_check_val_fx(fetcher))


def rerun_validation_first(loops: dict[str, Any]) -> bool:
    """Rewrite a checkpoint's ``loops`` so that Lightning resumes it inside the pending validation.

    The training batches: all completed (a save from ``on_train_batch_end`` recorded the last one as
    processed only, which Lightning resumes as a finished epoch). The validation: 1 batch started,
    0 finished (``RESTARTED_MID_EVALUATION``, which Lightning re-runs; its current counters are 0, so
    it starts at the first batch). False when the state is not laid out as Lightning 2.5/2.6 do.
    """
    fit = loops.get("fit_loop")
    if not isinstance(fit, dict):
        return False
    batches = fit.get("epoch_loop.batch_progress")
    val = fit.get("epoch_loop.val_loop.batch_progress")
    if not isinstance(batches, dict) or not isinstance(val, dict):
        return False
    try:
        for part in ("total", "current"):
            batches[part]["completed"] = batches[part]["processed"]
            val[part] = {"ready": 1, "started": 1, "processed": 0, "completed": 0}
    except (KeyError, TypeError):
        return False
    val["is_last_batch"] = False
    return True


__all__ = ["PENDING_KEY", "rerun_validation_first", "validation_pending"]
