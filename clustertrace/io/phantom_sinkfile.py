"""Phantom's sink time series (``<prefix>NN.sink`` text files).

Phantom (2024 onwards) writes one text file per run segment with one row per
sink and sample time (several samples per dump interval)::

    To extract one file per sink: make sinks; ./phantomsinks
    # [01        time]   [02           x]   ...   [19     sink ID]   [20     nptmass]
       1.796578875E+00   -2.187360980E-01   ...                  1                  1

Columns are located by their header names (``time x y z mass vx vy vz spinx
spiny spinz macc ... sink ID nptmass``), not by position.  Values are in the
run's code units; Phantom's ``sink ID`` is the sink's position in the sink
array (1-based), which is persistent in runs without mergers.

A restarted run writes a new file (``cluster02.sink``, ``cluster03.sink``)
that starts at the restart dump, while the earlier file may run past it: the
files are merged with **the later file winning** from its start time onwards
(the restart time: from ``restart_times=``, else the first time of the
companion ``.ev`` file, else the first sample of the later file).  Rows
written twice at one time (Phantom writes the sinks again in the step that
creates a new one) keep the last.

Units: from a Phantom dump header (``dump=`` a path or a `Snapshot` read by
`clustertrace.io.phantom`), from ``units=`` (as for the readers), or, when
neither is given, from the first Phantom dump found next to the first file.
"""
from __future__ import annotations

import os
import re

import numpy as np
import pandas as pd

from ..core.errors import SnapshotError
from ..core.hermite import sample_track
from .fortran import CGSUnits

SINK_TRACK_COLUMNS = ["sink_id", "time", "x", "y", "z", "vx", "vy", "vz", "mass",
                      "accreted_mass"]
_REQUIRED = {"time": "time", "x": "x", "y": "y", "z": "z", "mass": "mass",
             "vx": "vx", "vy": "vy", "vz": "vz", "sink id": "sink_id"}
_OPTIONAL = {"macc": "accreted_mass", "nptmass": "nptmass"}
_HEADER_RE = re.compile(r"\[\s*(\d+)\s+([^\]]*?)\s*\]")


def _parse_header(path, lineno, line):
    cols = _HEADER_RE.findall(line)
    if not cols:
        raise SnapshotError(path, f"line {lineno}", "a column header like "
                            f"'# [01 time] [02 x] ...'; found {line.strip()[:80]!r}")
    names = {}
    for k, (num, name) in enumerate(cols, start=1):
        if int(num) != k:
            raise SnapshotError(path, f"line {lineno}", f"column numbers 1, 2, 3, ... in "
                                f"the header; column {k} is numbered {num}")
        names[name.strip().lower()] = k - 1
    missing = [n for n in _REQUIRED if n not in names]
    if missing:
        raise SnapshotError(path, f"line {lineno}", f"header columns {list(_REQUIRED)}; "
                            f"missing {missing} (found {list(names)})")
    return names, len(cols)


def _read_one(path):
    """Raw table of one .sink file in code units of the run (DataFrame)."""
    path = os.fspath(path)
    with open(path, "r", encoding="ascii", errors="replace") as fh:
        lines = fh.read().splitlines()
    names = ncol = None
    rows, linenos = [], []
    for lineno, line in enumerate(lines, start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            if "[" in s:
                new, n = _parse_header(path, lineno, s)
                if names is not None and (new != names or n != ncol):
                    raise SnapshotError(path, f"line {lineno}", "the same column header "
                                        "as earlier in the file")
                names, ncol = new, n
            continue
        if names is None:
            if s.lower().startswith("to extract"):     # Phantom's first line
                continue
            raise SnapshotError(path, f"line {lineno}", "the column header "
                                "'# [01 time] ...' before the first data row; found "
                                f"{s[:80]!r}")
        fields = s.split()
        if len(fields) != ncol:
            raise SnapshotError(path, f"line {lineno}", f"{ncol} numbers as in the "
                                f"header; found {len(fields)}")
        try:
            vals = [float(f.replace("D", "E").replace("d", "e")) for f in fields]
        except ValueError as exc:
            raise SnapshotError(path, f"line {lineno}", f"numbers only; {exc}") from None
        rows.append(vals)
        linenos.append(lineno)
    if names is None:
        raise SnapshotError(path, "line 1", "a Phantom .sink file with a column header "
                            "'# [01 time] [02 x] ...'; none found")
    arr = np.array(rows, dtype=float).reshape(-1, ncol)
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise SnapshotError(path, f"line {linenos[r]}", f"finite numbers; column {c + 1} "
                            f"is {arr[r, c]}")
    out = {new: arr[:, names[old]] for old, new in _REQUIRED.items()}
    for old, new in _OPTIONAL.items():
        out[new] = arr[:, names[old]] if old in names else np.full(len(arr), np.nan)
    df = pd.DataFrame(out)
    sid = df["sink_id"].to_numpy()
    if len(df) and (np.any(sid != np.rint(sid)) or np.any(sid < 1)):
        i = int(np.nonzero((sid != np.rint(sid)) | (sid < 1))[0][0])
        raise SnapshotError(path, f"line {linenos[i]}", f"a positive integer sink ID; "
                            f"found {sid[i]}")
    t = df["time"].to_numpy()
    back = np.nonzero(np.diff(t) < 0)[0]
    if len(back):
        i = int(back[0]) + 1
        raise SnapshotError(path, f"line {linenos[i]}", f"times that do not decrease; "
                            f"t = {t[i]} after {t[i - 1]}")
    df["sink_id"] = sid.astype(np.int64)
    df["line"] = np.asarray(linenos, dtype=np.int64)
    return df


def _ev_start(path):
    """First time in the companion ``.ev`` file, or None."""
    ev = os.path.splitext(os.fspath(path))[0] + ".ev"
    if not os.path.exists(ev):
        return None
    with open(ev, "r", encoding="ascii", errors="replace") as fh:
        for line in fh:
            s = line.strip()
            if s and not s.startswith("#"):
                try:
                    return float(s.split()[0].replace("D", "E"))
                except ValueError:
                    return None
    return None


def _find_dump(folder):
    from .fortran import peek_dump
    for name in sorted(os.listdir(folder or ".")):
        p = os.path.join(folder, name)
        if os.path.isfile(p) and not name.endswith((".sink", ".ev", ".txt", ".in")):
            try:
                info = peek_dump(p)
            except Exception:                    # noqa: BLE001 - any unreadable file
                continue
            if info and "Phantom" in info.get("fileident", ""):
                return p
    return None


def _units(paths, dump, units):
    if units is not None:
        if isinstance(units, CGSUnits):
            return units
        return CGSUnits.from_user(units, paths[0])
    if dump is None:
        dump = _find_dump(os.path.dirname(os.path.abspath(paths[0])))
        if dump is None:
            raise SnapshotError(paths[0], "units", "a Phantom dump of the run to take "
                                "udist/umass/utime from (none found next to the file): "
                                "pass dump='run/name_00000' or units={'length': ..., "
                                "'mass': ..., 'time': ...}")
    if isinstance(dump, (str, os.PathLike)):
        from .phantom import read_phantom
        dump = read_phantom(dump)
    h = dump.meta.get("header", {})
    missing = [k for k in ("udist", "umass", "utime") if k not in h]
    if missing:
        raise SnapshotError(dump.path or "<dump>", "header", f"udist, umass, utime; "
                            f"missing {missing}")
    return CGSUnits(float(h["udist"]), float(h["umass"]), float(h["utime"]),
                    f"header of {dump.path}").check(dump.path, "header udist/umass/utime")


def read_phantom_sinkfile(paths, *, dump=None, units=None, restart_times=None):
    """Read and merge Phantom ``.sink`` files into one tidy table (code units).

    Parameters
    ----------
    paths : str or sequence of str
        ``.sink`` files of one run, in the order the run wrote them.
    dump : str or Snapshot, optional
        A Phantom dump of the run whose header gives udist, umass, utime.
    units : dict or CGSUnits, optional
        ``{"length": Quantity, "mass": Quantity, "time": Quantity}`` instead.
    restart_times : sequence of float, optional
        Start time of each file in the run's code units (the restart dump's
        time); default: the companion ``.ev`` file's first time, else the
        file's first sample.

    Returns
    -------
    pandas.DataFrame
        Columns `SINK_TRACK_COLUMNS`: ``sink_id`` (Phantom's sink ID), ``time``
        [Myr], ``x, y, z`` [pc], ``vx, vy, vz`` [pc/Myr], ``mass``,
        ``accreted_mass`` [Msun] (NaN when the file has no ``macc``), sorted by
        sink and time.  ``attrs["units"]`` names the units and their source,
        ``attrs["files"]`` the files and the time range each contributed.

    Raises
    ------
    SnapshotError
        Naming the file and line: missing header, wrong number of columns, a
        field that is not a number, decreasing time, bad sink ID.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise ValueError("read_phantom_sinkfile needs at least one file")
    if restart_times is not None and len(restart_times) != len(paths):
        raise ValueError(f"restart_times needs one value per file ({len(paths)})")
    U = _units(paths, dump, units)
    parts, starts = [], []
    for k, p in enumerate(paths):
        df = _read_one(p)
        if restart_times is not None:
            t0 = float(restart_times[k])
        else:
            t0 = _ev_start(p)
            if t0 is None:
                t0 = float(df["time"].iloc[0]) if len(df) else np.inf
        df["file"] = k
        parts.append(df)
        starts.append(t0)
    info = []
    kept = []
    for k, df in enumerate(parts):
        later = [s for s in starts[k + 1:] if np.isfinite(s)]
        t_end = min(later) if later else np.inf
        # the later file wins from its start on; a sample exactly at the
        # restart time is kept here unless the later file repeats it
        keep = df[df["time"] <= t_end]
        kept.append(keep)
        info.append({"file": paths[k], "start": starts[k], "rows": len(df),
                     "rows_kept": len(keep)})
    df = pd.concat(kept, ignore_index=True)
    df = df.sort_values(["time", "file", "line"], kind="stable")
    df = df.drop_duplicates(["time", "sink_id"], keep="last")
    out = pd.DataFrame({
        "sink_id": df["sink_id"].to_numpy(np.int64),
        "time": df["time"].to_numpy() * U.time,
        "x": df["x"].to_numpy() * U.length, "y": df["y"].to_numpy() * U.length,
        "z": df["z"].to_numpy() * U.length,
        "vx": df["vx"].to_numpy() * U.velocity, "vy": df["vy"].to_numpy() * U.velocity,
        "vz": df["vz"].to_numpy() * U.velocity,
        "mass": df["mass"].to_numpy() * U.mass,
        "accreted_mass": df["accreted_mass"].to_numpy() * U.mass})
    out = out.sort_values(["sink_id", "time"], kind="stable").reset_index(drop=True)
    out.attrs["units"] = {"time": "Myr", "x": "pc", "y": "pc", "z": "pc",
                          "vx": "pc/Myr", "vy": "pc/Myr", "vz": "pc/Myr",
                          "mass": "solMass", "accreted_mass": "solMass",
                          "source": U.source, "udist_cm": U.length_cm,
                          "umass_g": U.mass_g, "utime_s": U.time_s}
    out.attrs["files"] = info
    return out


def interpolate_tracks(tracks, sink_id, times):
    """Positions of one sink at ``times`` [Myr] from a sink table: (K, 3).

    Cubic Hermite between consecutive samples (positions and velocities);
    held at the first/last sample outside the sampled range.
    """
    tr = tracks[tracks["sink_id"] == sink_id]
    t = tr["time"].to_numpy()
    p = tr[["x", "y", "z"]].to_numpy()
    v = tr[["vx", "vy", "vz"]].to_numpy()
    if len(t) == 0:
        raise ValueError(f"no samples of sink {sink_id}")
    return sample_track(t, p, v, times)
