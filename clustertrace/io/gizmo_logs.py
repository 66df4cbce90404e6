"""GIZMO / STARFORGE accretion logs (``bhswallow`` text files).

With ``OUTPUT_SINK_ACCRETION_HIST`` (older GIZMO: ``BH_OUTPUT_GASSWALLOW``)
every MPI task appends one line per swallowed gas cell to
``blackhole_details/bhswallow_<task>.txt``.  The layouts (STARFORGE
documentation "ASCII output file formats"; GIZMO
``blackhole_swallow_and_kick.c``), whitespace separated, code units:

* **19 columns** (before 2024-03-20): ``Time, ID, sink mass, X, Y, Z,
  accreta ID, accreta mass, dx, dy, dz, dvx, dvy, dvz, u, Bx, By, Bz,
  density``;
* **18 columns**: the same without the density (older GIZMO);
* **23 columns** (from 2024-03-20): ``Time, accretor ID, accretor child ID,
  accretor generation, sink mass, X, Y, Z, accreta ID, accreta child ID,
  accreta generation, accreta mass, dx, dy, dz, dvx, dvy, dvz, u, Bx, By,
  Bz, density``.

``X, Y, Z`` is the sink's position; ``dx = x_gas - X`` and ``dv = v_gas -
v_sink`` (GIZMO writes ``P[j].Pos - local.Pos``).  The gas position is thus
``X + dx``; the gas velocity needs the sink's, which the log lacks, so
``vx, vy, vz`` are NaN (the relative velocity is kept as ``dvx, dvy, dvz``
when ``extra=True``).  Ids with child numbers become ``ID + child * 2**32``,
as `clustertrace.io.gadget` does for ``ParticleChildIDsNumber``.

Units are never assumed: pass ``units={"length": ..., "mass": ...,
"velocity": ...}`` or ``snapshot=`` a GIZMO HDF5 snapshot of the run (its
``UnitLength_In_CGS`` etc.).  STARFORGE runs use pc, Msun and m/s.
"""
from __future__ import annotations

import io
import os

import numpy as np
import pandas as pd

from ..core.errors import SnapshotError
from ..core.snapshot import ACCRETION_COLUMNS
from .fortran import CGSUnits

#: column layouts by number of fields: name -> column index
LAYOUTS = {
    19: {"time": 0, "sink_id": 1, "sink_mass": 2, "X": 3, "Y": 4, "Z": 5, "gas_id": 6,
         "mass": 7, "dx": 8, "dy": 9, "dz": 10, "dvx": 11, "dvy": 12, "dvz": 13,
         "u": 14, "density": 18},
    18: {"time": 0, "sink_id": 1, "sink_mass": 2, "X": 3, "Y": 4, "Z": 5, "gas_id": 6,
         "mass": 7, "dx": 8, "dy": 9, "dz": 10, "dvx": 11, "dvy": 12, "dvz": 13,
         "u": 14},
    23: {"time": 0, "sink_id": 1, "sink_child": 2, "sink_mass": 4, "X": 5, "Y": 6,
         "Z": 7, "gas_id": 8, "gas_child": 9, "mass": 11, "dx": 12, "dy": 13, "dz": 14,
         "dvx": 15, "dvy": 16, "dvz": 17, "u": 18, "density": 22},
}
_INT_FIELDS = ("sink_id", "sink_child", "gas_id", "gas_child")
_CHILD_SHIFT = 2**32


def _units(units, snapshot, source):
    if units is not None:
        if isinstance(units, CGSUnits):
            return units
        return CGSUnits.from_user(units, source)
    if snapshot is not None:
        import h5py
        from .gadget import units_from_file
        with h5py.File(os.fspath(snapshot), "r") as f:
            U = units_from_file(f, os.fspath(snapshot))
        if U is None:
            raise SnapshotError(os.fspath(snapshot), "/Header", "UnitLength_In_CGS, "
                                "UnitMass_In_CGS, UnitVelocity_In_CGS for the log's units")
        return U
    raise SnapshotError(source, "units", "the run's code units: pass units={'length': "
                        "..., 'mass': ..., 'velocity': ...} or snapshot='snapshot_000.hdf5'"
                        " (GIZMO logs carry no units; STARFORGE: pc, Msun, m/s)")


def _parse(text, source):
    """Rows of one log as dict of arrays (raw code units), with line numbers."""
    ncol = None
    rows, lines = [], []
    for lineno, line in enumerate(io.StringIO(text), start=1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        fields = s.split()
        if ncol is None:
            if len(fields) not in LAYOUTS:
                raise SnapshotError(source, f"line {lineno}", "a bhswallow row of 18, 19 "
                                    f"or 23 numbers; found {len(fields)}")
            ncol = len(fields)
        elif len(fields) != ncol:
            raise SnapshotError(source, f"line {lineno}", f"{ncol} numbers, as in the "
                                f"first row (line {lines[0]}); found {len(fields)}"
                                + (" (truncated line?)" if len(fields) < ncol else ""))
        try:
            vals = [float(f) for f in fields]
        except ValueError as exc:
            raise SnapshotError(source, f"line {lineno}", f"numbers only; {exc}") from None
        rows.append(vals)
        lines.append(lineno)
    if ncol is None:
        return None, np.zeros((0, 19)), []
    arr = np.array(rows, dtype=float)
    lay = LAYOUTS[ncol]
    bad = ~np.isfinite(arr[:, [lay[k] for k in ("time", "mass", "X", "Y", "Z", "dx", "dy",
                                                 "dz")]])
    if bad.any():
        r = int(np.argwhere(bad)[0][0])
        raise SnapshotError(source, f"line {lines[r]}", "finite time, mass and positions")
    for k in _INT_FIELDS:
        if k in lay:
            v = arr[:, lay[k]]
            wrong = (v != np.rint(v)) | (v < 0)
            if wrong.any():
                r = int(np.nonzero(wrong)[0][0])
                raise SnapshotError(source, f"line {lines[r]}", f"a non-negative integer "
                                    f"{k.replace('_', ' ')} in column {lay[k] + 1}; "
                                    f"found {float(v[r])!r}")
    m = arr[:, lay["mass"]]
    if np.any(m <= 0):
        r = int(np.nonzero(m <= 0)[0][0])
        raise SnapshotError(source, f"line {lines[r]}", f"a positive accreta mass in "
                            f"column {lay['mass'] + 1}; found {m[r]}")
    return ncol, arr, lines


def _ids(lay, arr, key, child_key):
    # ids are parsed as float: exact below 2**53, which GIZMO ids (uint32 /
    # uint64 below 2**53 in practice) satisfy
    ids = np.rint(arr[:, lay[key]]).astype(np.int64)
    if child_key in lay:
        ids = ids + np.rint(arr[:, lay[child_key]]).astype(np.int64) * _CHILD_SHIFT
    return ids


def read_bhswallow(sources, *, units=None, snapshot=None, extra=False,
                   drop_duplicates=True):
    """Read GIZMO ``bhswallow`` accretion logs into an accretion table.

    Parameters
    ----------
    sources : str, path, or sequence of them; or ``(name, text)`` pairs
        Log files (e.g. every ``bhswallow_*.txt`` of a run; a folder is
        expanded to its ``bhswallow*`` files), or in-memory text with a name
        for messages.  Files may hold several logs concatenated (comments
        with ``#`` and blank lines are skipped) but one layout per file.
    units : dict or CGSUnits, optional
        ``{"length": Q, "mass": Q, "velocity": Q}`` (or ``"time"``).
    snapshot : path, optional
        A GIZMO HDF5 snapshot whose header declares the units.
    extra : bool
        Also return ``dvx, dvy, dvz`` (gas minus sink velocity), ``sink_x..z``
        and ``sink_mass`` (after accretion step), ``u``, ``density``.
    drop_duplicates : bool
        Drop repeated (gas_id, sink_id, time) rows (a log written twice after a
        restart from an earlier snapshot keeps the later copy).

    Returns
    -------
    pandas.DataFrame
        Columns of `clustertrace.core.snapshot.ACCRETION_COLUMNS` (``gas_id,
        sink_id, time, x, y, z, vx, vy, vz, mass``; velocities NaN), in code
        units (pc, Msun, Myr), sorted by time; ``attrs["units"]``,
        ``attrs["files"]`` (rows per file, layout).

    Raises
    ------
    SnapshotError
        Naming the file and line: wrong number of columns, non-numbers,
        non-integer ids, non-positive mass; missing units.
    """
    items = _sources(sources)
    if not items:
        raise ValueError("read_bhswallow needs at least one log")
    U = _units(units, snapshot, items[0][0])
    parts, info = [], []
    for k, (name, text) in enumerate(items):
        ncol, arr, lines = _parse(text, name)
        info.append({"file": name, "rows": len(arr), "columns": ncol})
        if ncol is None:
            continue
        lay = LAYOUTS[ncol]
        X = arr[:, [lay["X"], lay["Y"], lay["Z"]]]
        D = arr[:, [lay["dx"], lay["dy"], lay["dz"]]]
        df = pd.DataFrame({
            "gas_id": _ids(lay, arr, "gas_id", "gas_child"),
            "sink_id": _ids(lay, arr, "sink_id", "sink_child"),
            "time": arr[:, lay["time"]] * U.time,
            "x": (X[:, 0] + D[:, 0]) * U.length, "y": (X[:, 1] + D[:, 1]) * U.length,
            "z": (X[:, 2] + D[:, 2]) * U.length,
            "vx": np.nan, "vy": np.nan, "vz": np.nan,
            "mass": arr[:, lay["mass"]] * U.mass})
        if extra:
            for c, key in (("dvx", "dvx"), ("dvy", "dvy"), ("dvz", "dvz")):
                df[c] = arr[:, lay[key]] * U.velocity
            for c, j in (("sink_x", 0), ("sink_y", 1), ("sink_z", 2)):
                df[c] = X[:, j] * U.length
            df["sink_mass"] = arr[:, lay["sink_mass"]] * U.mass
            df["u"] = arr[:, lay["u"]] * U.energy_per_mass
            df["density"] = (arr[:, lay["density"]] * U.density if "density" in lay
                             else np.nan)
        df["_file"] = k
        df["_line"] = lines
        parts.append(df)
    if parts:
        df = pd.concat(parts, ignore_index=True)
    else:
        df = pd.DataFrame({c: pd.Series(dtype="int64" if c in ("gas_id", "sink_id")
                                        else "float64") for c in ACCRETION_COLUMNS})
        df["_file"] = pd.Series(dtype="int64")
        df["_line"] = pd.Series(dtype="int64")
    df = df.sort_values(["time", "_file", "_line"], kind="stable")
    if drop_duplicates:
        df = df.drop_duplicates(["gas_id", "sink_id", "time"], keep="last")
    cols = list(ACCRETION_COLUMNS)
    if extra:
        cols += ["dvx", "dvy", "dvz", "sink_x", "sink_y", "sink_z", "sink_mass", "u",
                 "density"]
    out = df[cols].reset_index(drop=True)
    out["gas_id"] = out["gas_id"].astype(np.int64)
    out["sink_id"] = out["sink_id"].astype(np.int64)
    out.attrs["units"] = {"time": "Myr", "x": "pc", "y": "pc", "z": "pc", "mass": "solMass",
                          "vx": "pc/Myr", "source": U.source, "length_cm": U.length_cm,
                          "mass_g": U.mass_g, "time_s": U.time_s}
    out.attrs["files"] = info
    return out


def _sources(sources):
    if isinstance(sources, (str, os.PathLike)) or (
            isinstance(sources, tuple) and len(sources) == 2 and isinstance(sources[1], str)
            and "\n" in sources[1]):
        sources = [sources]
    items = []
    for s in sources:
        if isinstance(s, tuple):
            items.append((str(s[0]), str(s[1])))
            continue
        p = os.fspath(s)
        if os.path.isdir(p):
            names = sorted(n for n in os.listdir(p) if n.startswith("bhswallow"))
            for n in names:
                items.extend(_sources([os.path.join(p, n)]))
            continue
        try:
            with open(p, "r", encoding="ascii", errors="replace") as fh:
                items.append((p, fh.read()))
        except OSError as exc:
            raise SnapshotError(p, "file", f"a readable bhswallow log; {exc}") from None
    return items
