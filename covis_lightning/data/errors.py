"""The one error type of the data package."""

from __future__ import annotations


class DataFormatError(ValueError):
    """A dataset file or folder is malformed; the message names the file and the problem."""
