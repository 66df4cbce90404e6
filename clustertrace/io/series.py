"""Open a snapshot series from a folder, a glob pattern or a list of files.

Of each file only what orders the series and counts its particles is read (a
`~clustertrace.core.snapshot.SeriesEntry`), with one open of the file where the
format has an ``index`` (our format, GADGET/GIZMO HDF5), and the format found
for one file is tried first on the next.  docs/formats.md, "Opening a series".
"""
from __future__ import annotations

import glob
import os

from ..core.errors import SnapshotError
from ..core.snapshot import SeriesEntry, SnapshotSeries
from .registry import claims_first, detect_format, formats, open_snapshot


def open_series(path, format=None, **kwargs) -> SnapshotSeries:
    """Open a time-ordered series of snapshots, lazily.

    Parameters
    ----------
    path : str, os.PathLike or sequence of them
        A folder (every file in it that a reader recognises; other files such
        as logs are passed over), a glob pattern, or an explicit list of files
        (each of which must be a snapshot).
    format : str, optional
        Format name for every file; detected per file if omitted.
    **kwargs
        Passed to the reader.

    Returns
    -------
    SnapshotSeries
        Sorted by time.  Of each file, only the header values that give its
        time and particle counts have been read (``series.entries``); the
        snapshot itself is opened by ``series[i]``, which is where a damaged
        column or unit attribute of that file raises.

    Raises
    ------
    SnapshotError
        If no snapshot is found, a listed file is not a snapshot, a file's
        time cannot be read, or two files have the same time.
    """
    folder = False
    if isinstance(path, (str, os.PathLike)):
        spath = os.fspath(path)
        if os.path.isdir(spath):
            folder = True
            names = sorted(os.path.join(spath, f) for f in os.listdir(spath))
            names = [f for f in names if os.path.isfile(f)]
        elif any(ch in spath for ch in "*?["):
            names = sorted(glob.glob(spath))
            if not names:
                raise SnapshotError(spath, "pattern", "files matching the pattern;"
                                    " none match")
        else:
            names = [spath]
    else:
        names = [os.fspath(p) for p in path]
        if not names:
            raise SnapshotError("<list>", "paths", "at least one file")
    # in a folder, files that no reader recognises are passed over (unless
    # format= is given: then every file must be of that format)
    entries = _index(names, format, kwargs, skip_unknown=folder and format is None)
    if folder and not entries:
        raise SnapshotError(spath, "folder", "at least one snapshot file "
                            "of a known format; found none")
    opener = _Opener({e.path: e.format for e in entries}, format, kwargs)
    return SnapshotSeries([e.path for e in entries], opener, [e.time for e in entries],
                          entries)


def _index(names, format, kwargs, *, skip_unknown):
    """One `SeriesEntry` per snapshot file of ``names`` (in order).

    The format of the previous file (or ``format=``) is tried first: its
    ``index`` (one cheap open) or, for formats without one, its sniffer and
    reader.  Anything that path does not settle -- another format, a file
    that is not a snapshot, a damaged one -- goes the way every file went
    before: `detect_format` and `open_snapshot`, with their errors.
    """
    fmts = formats()
    trusted = {}   # format name -> may its own sniffer / index decide for a file?
    guess = format
    out = []
    for name in names:
        entry = None
        fmt = fmts.get(guess) if guess is not None else None
        if fmt is not None and guess not in trusted:
            trusted[guess] = format is not None or claims_first(guess)
        if fmt is not None and trusted[guess]:
            if fmt.index is not None:
                try:
                    entry = fmt.index(name, **kwargs)
                except Exception:  # an index never decides a failure: the reader does
                    entry = None
            elif format is None and _sniff(fmt, name):
                entry = _entry(name, guess, open_snapshot(name, format=guess, **kwargs))
        if entry is None:
            entry = _slow_entry(name, format, kwargs, skip_unknown)
            if entry is None:
                continue
        out.append(entry)
        if format is None:
            guess = entry.format
    return out


def _sniff(fmt, name):
    try:
        return bool(fmt.sniff(name))
    except OSError:  # as detect_format: an unreadable file is not this format
        return False


def _slow_entry(name, format, kwargs, skip_unknown):
    """Detect (unless ``format``), open the snapshot and describe it; None for a
    file no reader recognises when ``skip_unknown``."""
    fmt = format
    if fmt is None:
        fmt = detect_format(name)
        if fmt is None and skip_unknown:
            return None
    # with fmt None (not recognised, in a list or pattern), open_snapshot
    # raises its error: missing file, a directory, or no known format
    return _entry(name, fmt, open_snapshot(name, format=fmt, **kwargs))


def _entry(name, fmt, snap):
    return SeriesEntry(name, snap.time, fmt, len(snap.gas), len(snap.sinks),
                       snap.has_events)


class _Opener:
    """``open_snapshot`` with the format found for each file (picklable)."""

    def __init__(self, per_file, format, kwargs):
        self.per_file, self.format, self.kwargs = per_file, format, dict(kwargs)

    def __call__(self, path):
        return open_snapshot(path, format=self.per_file.get(str(path), self.format),
                             **self.kwargs)
