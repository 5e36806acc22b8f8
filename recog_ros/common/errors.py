"""
Error types that name the file, place and value at fault.

Every user-facing failure in the core raises a subclass of :class:`RecogError`; the CLI prints
its message and exits non-zero, the node logs it and carries on with the other vehicles.
"""
from __future__ import annotations


class RecogError(Exception):
    """Base class: an error whose message is fit to show a user as is."""


class InputFileError(RecogError):
    """A problem in an input file, located by path, line and column where known."""

    def __init__(self, path, reason: str, line: int | None = None, column: str | None = None,
                 value: object = None):
        self.path = str(path)
        self.line = line
        self.column = column
        self.value = value
        self.reason = reason
        where = self.path
        if line is not None:
            where += f":{line}"
        if column is not None:
            where += f", column '{column}'"
        text = f"{where}: {reason}"
        if value is not None:
            text += f" (value {value!r})"
        super().__init__(text)


class TrackFileError(InputFileError):
    """A malformed INTERACTION track CSV."""


class MapFileError(InputFileError):
    """A malformed Lanelet2 OSM map."""


class BagError(InputFileError):
    """A missing, corrupt or unexpected rosbag2 bag."""


class CheckpointError(InputFileError):
    """A missing, corrupt or mismatched model checkpoint."""
