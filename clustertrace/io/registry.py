"""Format registry: which reader opens which file.

Each reader module registers a `Format`: a name, a ``sniff(path) -> bool``
that looks at the file's own bytes (never its name alone), and an
``open(path, **kwargs) -> Snapshot``.  `open_snapshot` tries the sniffers in
registration order unless ``format=`` names one.

Two optional parts serve `open_series` on long series (docs/formats.md,
"Opening a series"): ``index(path, **kwargs)`` returns a
`~clustertrace.core.snapshot.SeriesEntry` (time, particle counts) from one cheap
open, or None whenever it cannot (not this format, damaged, an unusual
layout), and the caller then uses ``sniff`` and ``open``; ``exclusive`` says
that the sniffer accepts no file that another exclusive format's sniffer
accepts, so that a format found for one file of a folder can be confirmed
for the next file by its own sniffer (or ``index``) without trying the
others first.  The built-in formats are exclusive (tests/test_open_many.py
checks it on the sample files).
"""
from __future__ import annotations

import importlib
import os
from dataclasses import dataclass
from typing import Callable

from ..core.errors import FormatError, SnapshotError

# Reader modules, imported on first use.  A module that is listed here but
# missing is an installation error and raises.
_READER_MODULES = [
    "clustertrace.io.ctformat",
    "clustertrace.io.phantom",
    "clustertrace.io.sphng",
    "clustertrace.io.phantom_hdf5",
    "clustertrace.io.swift",
    "clustertrace.io.gadget",
]


@dataclass(frozen=True)
class Format:
    """A snapshot format: ``name``, ``sniff(path)`` and ``open(path, **kw)``.

    ``index(path, **kw)`` (optional) returns a `~clustertrace.core.snapshot.SeriesEntry`
    or None and must never raise; ``exclusive``: see the module docstring;
    ``container``: "hdf5" or "binary" (Fortran records), the kind of file
    the format is (used to explain a file that no sniffer accepts);
    ``columns``: our columns the reader gives, per particle kind, as
    ``{"gas": (required, optional), "sinks": (required, optional)}`` (see
    `absent_columns`).
    """

    name: str
    sniff: Callable[[str], bool]
    open: Callable[..., object]
    description: str = ""
    index: Callable[..., object] | None = None
    exclusive: bool = False
    #: "hdf5" or "binary": which files the reader could be meant for, so that
    #: a file no sniffer accepts is explained by the readers of its kind
    container: str = ""
    #: kind -> (required columns, optional columns), in our column names
    columns: dict | None = None


_FORMATS: dict[str, Format] = {}
_loaded = False


def register(fmt: Format) -> Format:
    """Add a format to the registry (a later registration replaces one of the same name)."""
    _FORMATS[fmt.name] = fmt
    return fmt


def formats() -> dict[str, Format]:
    """All registered formats, by name."""
    _load()
    return dict(_FORMATS)


def _load():
    global _loaded
    if not _loaded:
        for mod in _READER_MODULES:
            importlib.import_module(mod)
        _loaded = True


def detect_format(path) -> str | None:
    """Name of the first registered format whose sniffer accepts ``path``, or None."""
    _load()
    for fmt in _FORMATS.values():
        try:
            if fmt.sniff(str(path)):
                return fmt.name
        except OSError:
            continue
    return None


def claims_first(name) -> bool:
    """True when a file that format ``name``'s sniffer accepts is one that
    `detect_format` would give to ``name``: ``name`` and every format
    registered before it are exclusive (see the module docstring)."""
    _load()
    for fmt in _FORMATS.values():
        if not fmt.exclusive:
            return False
        if fmt.name == name:
            return True
    return False


def absent_columns(snap) -> dict:
    """The columns of its format that a snapshot lacks, per particle kind.

    Parameters
    ----------
    snap : Snapshot
        Opened by a registered reader (``snap.format``).

    Returns
    -------
    dict
        ``{kind: (required, optional)}``: the format's required and optional
        columns (`Format.columns`) absent from ``snap``, for each kind that
        has particles; ``{}`` for a format without a declaration.  The
        readers refuse a file without a required column, except ours, whose
        required columns (``id``, ``pos``, ``mass``) are those the analysis
        needs (docs/format.md), checked where they are used.
    """
    _load()
    fmt = _FORMATS.get(snap.format)
    if fmt is None or not fmt.columns:
        return {}
    out = {}
    for kind, (required, optional) in fmt.columns.items():
        pset = getattr(snap, kind)
        if len(pset):
            out[kind] = ([c for c in required if c not in pset],
                         [c for c in optional if c not in pset])
    return out


def open_hdf5(path):
    """Open ``path`` read-only with h5py, or raise `FormatError` naming it.

    The one place where readers turn "not an HDF5 file" into our error type.
    """
    import h5py
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise FormatError(path, "file", f"an HDF5 file ({exc})") from exc


def open_snapshot(path, format=None, **kwargs):
    """Open one snapshot file lazily.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    format : str, optional
        A registered format name; detected from the file's content if omitted.
    **kwargs
        Passed to the reader (e.g. ``units=`` for files that declare none).

    Returns
    -------
    Snapshot
        With only the header read.
    """
    _load()
    path = os.fspath(path)
    if not os.path.exists(path):
        raise SnapshotError(path, "file", "an existing file; it does not exist")
    if os.path.isdir(path):
        raise SnapshotError(path, "file", "a snapshot file, found a directory "
                            "(use open_series for a folder)")
    if not os.access(path, os.R_OK):
        raise SnapshotError(path, "file", "read permission; permission denied")
    if format is None:
        format = detect_format(path)
        if format is None:
            raise FormatError(path, "format", "a snapshot of a known format ("
                              + ", ".join(_FORMATS) + "); none recognised it"
                              + _refusals(path, kwargs))
    if format not in _FORMATS:
        raise FormatError(path, "format", f"one of {', '.join(_FORMATS)}; "
                          f"got format={format!r}")
    try:
        return _FORMATS[format].open(path, **kwargs)
    except PermissionError as exc:
        raise SnapshotError(path, "file", f"read permission; {exc}") from exc


def _refusals(path, kwargs):
    """Why the readers of the file's kind (HDF5 or binary) refuse it: the
    reader's own first words, for an error that says more than "none
    recognised it" (issue 17: a damaged HDF5 file and its real reason)."""
    from .hdf5_header import starts_like_hdf5
    kind = "hdf5" if starts_like_hdf5(path) else "binary"
    reasons = []
    for fmt in _FORMATS.values():
        if fmt.container != kind:
            continue
        try:
            fmt.open(path, **kwargs)
        except SnapshotError as exc:
            reasons.append(f"{fmt.name}: {exc.field}: expected {exc.expected}")
        except Exception as exc:   # an explanation only: never raise from here
            reasons.append(f"{fmt.name}: {type(exc).__name__}: {exc}")
        else:
            reasons.append(f"{fmt.name}: opens, though its sniffer refused it")
    if not reasons:
        return ""
    what = "an HDF5 file" if kind == "hdf5" else "not an HDF5 file"
    return f" ({what}; " + "; ".join(r[:200] for r in reasons) + ")"
