"""Lightning notices that would mislead this suite's users, silenced in one place.

- "N module(s) in eval mode at the start of training": the frozen backbone is in eval mode
  on purpose (no dropout, fixed statistics).
- torch's FutureWarning "`isinstance(treespec, LeafSpec)` is deprecated": Lightning 2.6 builds
  a ``LeafSpec`` in its own loop code, so torch 2.13 warns on every fit; no user setting
  changes it.
- Lightning's "Tip: ... try installing litlogger" advert for a cloud logger, printed on every
  run (this suite logs to CSV or W&B).

Each filter matches one message exactly; every other warning and log line is untouched.
"""

from __future__ import annotations

import logging
import warnings

EVAL_MODE_WARNING = r".*module\(s\) in eval mode at the start of training.*"
LEAFSPEC_WARNING = r"`isinstance\(treespec, LeafSpec\)` is deprecated"
LITLOGGER_TIP = "try installing [litlogger]"
# rank_zero_info logs through these (whichever Lightning package imported last sets it)
RANK_ZERO_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero")


class _DropLitLoggerTip(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return LITLOGGER_TIP not in record.getMessage()


_TIP_FILTER = _DropLitLoggerTip()


def silence_lightning_notices() -> None:
    """Install the filters above (idempotent)."""
    warnings.filterwarnings("ignore", message=EVAL_MODE_WARNING)
    warnings.filterwarnings("ignore", message=LEAFSPEC_WARNING, category=FutureWarning)
    for name in RANK_ZERO_LOGGERS:
        logging.getLogger(name).addFilter(_TIP_FILTER)  # addFilter skips a filter already there
