"""The three Lightning notices the suite silences, and nothing else."""

from __future__ import annotations

import logging
import warnings

import lightning as L
from lightning.pytorch.loggers import CSVLogger
from torch.utils import _pytree

from covis_lightning import notices
from covis_lightning.notices import silence_lightning_notices


def test_eval_mode_and_leafspec_warnings_are_silenced_but_others_are_not():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        silence_lightning_notices()
        warnings.warn("Found 629 module(s) in eval mode at the start of training. This may lead to ...", stacklevel=2)
        _pytree.LeafSpec()  # torch's own FutureWarning, raised from Lightning's loop code on every fit
        # not the filtered text:
        warnings.warn("Found 3 module(s) in eval mode at the start of validation", stacklevel=2)
        warnings.warn("`isinstance(treespec, LeafSpec)` is deprecated", UserWarning, stacklevel=2)  # other category
    messages = [str(w.message) for w in caught]
    assert messages == [
        "Found 3 module(s) in eval mode at the start of validation",
        "`isinstance(treespec, LeafSpec)` is deprecated",
    ]


def test_torch_really_warns_on_leafspec_without_the_filter():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _pytree.LeafSpec()
    assert len(caught) == 1 and caught[0].category is FutureWarning  # the warning exists unfiltered


def _tip_lines(caplog, tmp_path) -> list[str]:
    caplog.clear()
    with caplog.at_level(logging.INFO):
        L.Trainer(logger=CSVLogger(tmp_path), enable_progress_bar=False, enable_model_summary=False)
    return [r.getMessage() for r in caplog.records if notices.LITLOGGER_TIP in r.getMessage()]


def test_litlogger_tip_is_dropped_other_info_lines_kept(caplog, tmp_path):
    silence_lightning_notices()
    silence_lightning_notices()  # idempotent: one filter per logger
    for name in notices.RANK_ZERO_LOGGERS:
        assert logging.getLogger(name).filters.count(notices._TIP_FILTER) == 1
    assert _tip_lines(caplog, tmp_path) == []
    assert any("GPU available" in r.getMessage() for r in caplog.records)  # other info still logged


def test_without_the_filter_trainer_prints_the_tip(caplog, tmp_path, monkeypatch):
    for name in notices.RANK_ZERO_LOGGERS:
        monkeypatch.setattr(logging.getLogger(name), "filters", [])
    # if this fails, Lightning dropped the tip: drop LITLOGGER_TIP from covis_lightning.notices
    assert _tip_lines(caplog, tmp_path)
