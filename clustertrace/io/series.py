"""Open a snapshot series from a folder, a glob pattern or a list of files.

Of each file only what orders the series and counts its particles is read (a
`~clustertrace.core.snapshot.SeriesEntry`), with one open of the file where the
format has an ``index`` (our format, GADGET/GIZMO HDF5), and the format found
for one file is tried first on the next.  docs/formats.md, "Opening a series".
"""
from __future__ import annotations

import glob
import os
import re

from ..core.errors import SnapshotError
from ..core.snapshot import SeriesEntry, SnapshotSeries
from .registry import claims_first, detect_format, formats, open_snapshot


#: How many damaged files an error message lists by name.
LIST_AT_MOST = 20


def open_series(path, format=None, *, skip_damaged=False, **kwargs) -> SnapshotSeries:
    """Open a time-ordered series of snapshots, lazily.

    Parameters
    ----------
    path : str, os.PathLike or sequence of them
        A folder (every file in it that a reader recognises; other files such
        as logs are passed over), a glob pattern, or an explicit list of files
        (each of which must be a snapshot).
    format : str, optional
        Format name for every file; detected per file if omitted.
    skip_damaged : bool
        Leave out the files that look like members of the series but cannot
        be read, and list them with their reasons in ``series.skipped``
        (default False: such files raise, see below).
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
        If no snapshot is found, or two files have the same time, or (unless
        ``skip_damaged``) any member cannot be read: one error that lists
        every such file with its reason.  Members are every file of a list
        or glob pattern and, in a folder, every file a reader recognises and
        every file whose name follows the pattern of the recognised ones
        (same prefix and extension around the dump number, e.g. a damaged
        ``cluster_00080.h5`` among ``cluster_000NN.h5``); other files in a
        folder (logs, parameter files) are passed over.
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
    entries, damaged, unknown = _index(names, format, kwargs,
                                       skip_unknown=folder and format is None)
    damaged += _pattern_members(unknown, entries, kwargs)
    damaged.sort()
    where = spath if folder or not isinstance(path, (list, tuple)) else "<list>"
    if damaged and not skip_damaged:
        raise SnapshotError(where, "snapshots", _damaged_message(damaged, len(entries)))
    if not entries:
        if folder:
            raise SnapshotError(spath, "folder", "at least one snapshot file "
                                "of a known format; found none")
        raise SnapshotError(where, "snapshots", "at least one readable snapshot; "
                            + _damaged_message(damaged, 0))
    opener = _Opener({e.path: e.format for e in entries}, format, kwargs)
    return SnapshotSeries([e.path for e in entries], opener, [e.time for e in entries],
                          entries, skipped=damaged)


def _damaged_message(damaged, n_ok):
    shown = "; ".join(f"{os.path.basename(f)}: {r}" for f, r in damaged[:LIST_AT_MOST])
    more = (f"; and {len(damaged) - LIST_AT_MOST} more" if len(damaged) > LIST_AT_MOST
            else "")
    return (f"every member readable; {len(damaged)} of {len(damaged) + n_ok} cannot be "
            f"read ({shown}{more}). Pass skip_damaged=True (--skip-damaged) to leave "
            "them out of the series and list them in its summary")


_NUMBERED = re.compile(r"^(.*?)(\d+)(\D*)$")


def _numbering(path):
    """(folder, prefix, suffix) around the dump number of a file name, or None
    (the extension is split off first: ``cluster_00080.h5`` -> ("cluster_", ".h5"))."""
    stem, ext = os.path.splitext(os.path.basename(path))
    m = _NUMBERED.match(stem)
    return (os.path.dirname(path), m.group(1), m.group(3) + ext) if m else None


def _pattern_members(unknown, entries, kwargs):
    """(path, reason) of the unrecognised files of a folder whose names follow
    the numbering of the recognised snapshots (same directory, prefix and
    suffix around the digits); the reason is what the siblings' reader says."""
    stems = {}
    for e in entries:
        key = _numbering(e.path)
        if key is not None:
            stems.setdefault(key, e.format)
    out = []
    for name in unknown:
        fmt = stems.get(_numbering(name))
        if fmt is None:
            continue
        out.append((name, _reason(name, fmt, kwargs)))
    return out


def _reason(name, fmt, kwargs):
    """Why ``name`` does not open as format ``fmt`` (the reader's own words)."""
    if not os.access(name, os.R_OK):
        return "permission denied (no read access)"
    if os.path.getsize(name) == 0:
        return "empty file (0 bytes)"
    try:
        open_snapshot(name, format=fmt, **kwargs)
    except SnapshotError as exc:
        return f"as {fmt}: {exc.field}: expected {exc.expected}"
    except OSError as exc:
        return f"as {fmt}: {exc}"
    return f"not recognised by any reader, though it opens as {fmt}"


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
    out, damaged, unknown = [], [], []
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
            try:
                entry = _slow_entry(name, format, kwargs, skip_unknown)
            except SnapshotError as exc:
                damaged.append((name, _short(name, exc)))
                continue
            except PermissionError:
                damaged.append((name, "permission denied (no read access)"))
                continue
            if entry is None:
                unknown.append(name)
                continue
        out.append(entry)
        if format is None:
            guess = entry.format
    return out, damaged, unknown


def _short(name, exc):
    """The reason of a SnapshotError without the file name it starts with."""
    msg = str(exc)
    prefix = f"{exc.path}: "
    return msg[len(prefix):] if exc.path == name and msg.startswith(prefix) else msg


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
