"""training/pending_validation.py: which fit checkpoints leave a validation pending, and the loop state
rewritten so that Lightning resumes such a checkpoint inside that validation (checked against the
installed Lightning; the killed runs that rely on it are in tests/reliability/test_resume_validation.py)."""

from __future__ import annotations

import copy
from types import SimpleNamespace

import pytest

from covis_lightning.training.pending_validation import rerun_validation_first, validation_pending


# ----------------------------------------------------------------------------- the rule and the loop state
def progress(ready: int, started: int, processed: int, completed: int) -> dict[str, int]:
    return {"ready": ready, "started": started, "processed": processed, "completed": completed}


def fresh_trainer():
    from lightning.pytorch import Trainer

    return Trainer(
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )


def saved_in_epoch_0(val_batches_done: int) -> dict:
    """A fit_loop state as Lightning 2.6 saves it in epoch 0 of 7 batches: from the last batch's
    on_train_batch_end (val_batches_done None) or during the validation after it."""
    state = fresh_trainer().fit_loop.state_dict()
    last_done = 6 if val_batches_done is None else 7
    state["epoch_loop.batch_progress"] = {
        "total": progress(7, 7, 7, last_done),
        "current": progress(7, 7, 7, last_done),
        "is_last_batch": True,
    }
    done = val_batches_done or 0
    state["epoch_loop.val_loop.batch_progress"] = {
        "total": progress(done, done, done, done),
        "current": progress(done, done, done, done),
        "is_last_batch": False,
    }
    state["epoch_progress"] = {"total": progress(1, 1, 0, 0), "current": progress(1, 1, 0, 0)}
    return state


def restart_stages(fit_state: dict) -> tuple[str, str, str]:
    fit_loop = fresh_trainer().fit_loop
    fit_loop.load_state_dict(fit_state)
    fit_loop.update_restart_stage()
    return fit_loop._restart_stage, fit_loop.epoch_loop._restart_stage, fit_loop.epoch_loop.val_loop._restart_stage


@pytest.mark.parametrize("val_batches_done", [None, 1, 3])
def test_a_pending_checkpoint_is_resumed_inside_its_validation(val_batches_done):
    state = saved_in_epoch_0(val_batches_done)
    # as saved, Lightning resumes past the validation: a finished epoch, or a validation that ran
    assert restart_stages(copy.deepcopy(state))[2] == "none"
    assert rerun_validation_first({"fit_loop": state})
    assert restart_stages(state) == ("restarted_mid_epoch", "restarted_on_last", "restarted_mid_evaluation")
    assert state["epoch_loop.val_loop.batch_progress"]["current"]["completed"] == 0  # from its first batch


def test_an_unknown_loop_layout_is_left_alone():
    assert rerun_validation_first({}) is False
    assert rerun_validation_first({"fit_loop": {"epoch_loop.batch_progress": {}}}) is False


def fake_trainer(*, fn="fit", sanity=False, processed=7, completed=6, val_due=True):
    epoch_loop = SimpleNamespace(
        batch_progress=SimpleNamespace(current=SimpleNamespace(processed=processed, completed=completed)),
        _should_check_val_fx=lambda fetcher: val_due,
    )
    return SimpleNamespace(
        state=SimpleNamespace(fn=fn),
        sanity_checking=sanity,
        fit_loop=SimpleNamespace(epoch_loop=epoch_loop, _data_fetcher=object()),
    )


def test_which_fit_checkpoints_leave_a_validation_pending():
    # saved during a fit validation (a signal there): its metrics are lost with the process
    assert validation_pending(fake_trainer(completed=7, val_due=False), validating=True)
    # saved from the last batch's on_train_batch_end, Lightning about to validate
    assert validation_pending(fake_trainer(), validating=False)
    # a mid-epoch step save: no validation due after this batch
    assert not validation_pending(fake_trainer(val_due=False), validating=False)
    # saved after the batch completed (an epoch-end save, after its validation) or outside a fit / in the sanity check
    assert not validation_pending(fake_trainer(completed=7), validating=False)
    assert not validation_pending(fake_trainer(fn="validate"), validating=True)
    assert not validation_pending(fake_trainer(sanity=True), validating=True)


# ----------------------------------------------------------------------------- exact rewrites and refusals
def test_the_rewritten_loop_state_in_full():
    batches = {"total": progress(20, 20, 20, 19), "current": progress(7, 7, 7, 6), "is_last_batch": True}
    val = {"total": progress(9, 9, 8, 8), "current": progress(2, 2, 1, 1), "is_last_batch": True, "other": 5}
    loops = {"fit_loop": {"epoch_loop.batch_progress": batches, "epoch_loop.val_loop.batch_progress": val}}
    assert rerun_validation_first(loops) is True
    assert batches == {"total": progress(20, 20, 20, 20), "current": progress(7, 7, 7, 7), "is_last_batch": True}
    assert val == {"total": progress(1, 1, 0, 0), "current": progress(1, 1, 0, 0), "is_last_batch": False, "other": 5}
    assert val["is_last_batch"] is False


@pytest.mark.parametrize(
    "fit",
    [
        None,
        [("epoch_loop.batch_progress", {})],  # not a dict
        {"epoch_loop.val_loop.batch_progress": {"total": {}, "current": {}}},  # no training progress
        {"epoch_loop.batch_progress": {"total": progress(7, 7, 7, 6), "current": progress(7, 7, 7, 6)}},  # no val
        {"epoch_loop.batch_progress": [1], "epoch_loop.val_loop.batch_progress": {}},
        {"epoch_loop.batch_progress": {}, "epoch_loop.val_loop.batch_progress": [1]},
        {"epoch_loop.batch_progress": {"current": progress(7, 7, 7, 6)}, "epoch_loop.val_loop.batch_progress": {}},
        {"epoch_loop.batch_progress": {"total": None}, "epoch_loop.val_loop.batch_progress": {}},  # TypeError
        {"epoch_loop.batch_progress": {"total": {"ready": 7}}, "epoch_loop.val_loop.batch_progress": {}},  # KeyError
    ],
)
def test_a_loop_layout_not_lightnings_is_refused(fit):
    loops = {"fit_loop": copy.deepcopy(fit)}
    assert rerun_validation_first(loops) is False
    assert loops == {"fit_loop": fit}  # left as it was: nothing half rewritten


def test_lightnings_decision_is_asked_about_the_fit_loops_fetcher():
    asked = []
    trainer = fake_trainer()
    trainer.fit_loop.epoch_loop._should_check_val_fx = lambda fetcher: asked.append(fetcher) or 1
    assert validation_pending(trainer, validating=False) is True
    assert asked == [trainer.fit_loop._data_fetcher]


def test_no_fetcher_no_pending_validation():
    trainer = fake_trainer()
    trainer.fit_loop._data_fetcher = None
    trainer.fit_loop.epoch_loop._should_check_val_fx = lambda fetcher: True
    assert validation_pending(trainer, validating=False) is False


def test_the_answers_are_booleans():
    assert validation_pending(fake_trainer(val_due=1), validating=False) is True
    assert validation_pending(fake_trainer(val_due=0), validating=False) is False
    assert validation_pending(fake_trainer(completed=7), validating=True) is True
    assert validation_pending(fake_trainer(processed=7, completed=5), validating=False) is False  # not from a batch end
