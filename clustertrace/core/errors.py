"""Exception types of clustertrace.

Every reader and checker raises one of these, so that a caller can tell bad
input from a bug.  Messages always name the file, the field (dataset, record
or attribute) and what was expected.
"""
from __future__ import annotations


class ClustertraceError(Exception):
    """Base class of every error clustertrace raises on purpose."""


class SnapshotError(ClustertraceError, ValueError):
    """A snapshot file, or a field in it, is not what was expected.

    Parameters
    ----------
    path : str
        The file (or ``"<memory>"``).
    field : str
        The dataset, record, attribute or column concerned.
    expected : str
        What was expected, and what was found.
    """

    def __init__(self, path, field, expected):
        self.path, self.field, self.expected = str(path), str(field), str(expected)
        super().__init__(f"{self.path}: {self.field}: expected {self.expected}")


class FormatError(SnapshotError):
    """The file is not of the format asked for (or of any known format)."""
