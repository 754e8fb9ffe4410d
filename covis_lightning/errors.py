"""The input errors of covis_lightning, in one place.

Each is bad user input, never a bug: the message names the file (or config field) and the
problem, and ``python -m covis_lightning`` prints it as one ``error:`` line (exit status 2; set
``COVIS_DEBUG=1`` for the traceback). All derive from :class:`InputError`, a ``ValueError``, so
a caller catches every kind at once with ``except InputError`` and existing ``except
ValueError`` code keeps working. ``OutputWriteError`` (a full disk, no permission) is the
environment's fault, not the input's, but is reported the same way (``USER_ERRORS``). The
modules that raise these re-export the ones their callers use
(``covis_lightning.data.DataFormatError``, ``covis_lightning.backbone.ImageLoadError``, ...).

Not here: ``backbone.parity.ParityError`` (a developer tool cannot compare against the released
code) and plain ``ValueError`` from functions called with wrong arguments (a programming error).
"""

from __future__ import annotations

import math


class InputError(ValueError):
    """Bad user input: a config, data, image, weights, checkpoint or predictions file problem."""


class ConfigError(InputError):
    """A configuration problem (unknown/invalid value, conflicting fields, missing config file)."""


class DataFormatError(InputError):
    """A dataset file or folder is malformed; the message names the file and the problem."""


class ImageLoadError(InputError):
    """An image file is missing, unreadable, truncated or of an unsupported kind."""


class WeightLoadError(InputError):
    """A weights file does not fit the module (missing / unexpected / mis-shaped keys)."""


class UnsafeCheckpointError(InputError):
    """A checkpoint / weights file holds pickled objects that could execute code; it was not loaded."""


class CheckpointError(InputError):
    """A checkpoint is damaged or does not fit this run (other shapes, other backbone weights or
    image size than it was trained with)."""


class UnreadableCheckpointError(CheckpointError):
    """torch cannot read a checkpoint / weights file at all (empty, truncated, not a torch file).
    ``reason`` is the short why; callers say what the file was for."""

    def __init__(self, path, reason: str):
        super().__init__(f"{path}: not a readable torch file ({reason})")
        self.path, self.reason = path, reason


class NonFiniteModelError(CheckpointError):
    """A head's weights or outputs hold NaN/inf (a diverged training, a damaged file, an overflow):
    it scores nothing meaningful, so the stage stops before writing anything. ``every_rank``: raised
    on every DDP rank at once, after they agreed (``model.finite.stop_on_any_rank``)."""

    every_rank = False


class PredictionsFormatError(InputError):
    """A predictions file (or the arrays given to its writer) does not follow the format."""


class IncompleteOutputError(InputError):
    """An output folder read back is not one complete set (no manifest; a file missing, changed
    or not listed): an interrupted writer or files mixed from two runs."""


class OutputWriteError(OSError):
    """An output could not be written (disk full, quota, read-only, no permission); names the path.

    Not bad input but the environment; still one line for the user, like the input errors."""


def check_number(
    key: str,
    value: object,
    *,
    low: float,
    integer: bool = False,
    strict: bool = False,
    high: float | None = None,
    none_ok: bool = False,
    meaning: str = "",
) -> None:
    """A numeric setting that cannot give a meaningful run is one ``ConfigError`` naming its key:
    ``model.lr must be a finite number > 0, got -0.01``. ``strict``: ``low`` itself is refused;
    ``high``: an exclusive upper bound; NaN / inf are refused always (they compare false)."""
    if value is None and none_ok:
        return
    kind = "an integer" if integer else "a finite number"
    bound = f"{'>' if strict else '>='} {low}" + (f" and < {high}" if high is not None else "")
    inside = False
    if isinstance(value, (int, float)) and not isinstance(value, bool) and not (integer and isinstance(value, float)):
        number = float(value)
        inside = math.isfinite(number) and (number > low if strict else number >= low)
        inside = inside and (high is None or number < high)
    if not inside:
        raise ConfigError(f"{key} must be {kind} {bound}{meaning}, got {value!r}")


# What ``python -m covis_lightning`` reports as one ``error:`` line instead of a traceback.
USER_ERRORS: tuple[type[Exception], ...] = (InputError, OutputWriteError)


__all__ = [
    "InputError",
    "ConfigError",
    "DataFormatError",
    "ImageLoadError",
    "WeightLoadError",
    "UnsafeCheckpointError",
    "CheckpointError",
    "UnreadableCheckpointError",
    "NonFiniteModelError",
    "PredictionsFormatError",
    "IncompleteOutputError",
    "OutputWriteError",
    "USER_ERRORS",
    "check_number",
]
