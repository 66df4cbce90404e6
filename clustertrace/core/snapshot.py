"""The snapshot model: `Snapshot`, `ParticleSet`, `EventLog` and `SnapshotSeries`.

A `Snapshot` is one moment of a simulation: a time, a set of gas particles and
a set of sink particles, the units its file declared, free-form metadata and
(for our own format) the event logs of what happened since the previous
snapshot.  Columns are read lazily and one at a time: a reader hands each
`ParticleSet` a *loader* (a callable ``loader(name) -> ndarray`` already in
code units) and nothing is read until a column is asked for.  This keeps a
series of 10^7-particle snapshots cheap to open and scan.

All arrays are in the code units of :mod:`clustertrace.core.units` (pc, Msun, Myr);
``ParticleSet.quantity`` attaches astropy units.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
import pandas as pd
import astropy.units as u

from . import units as cu
from .errors import SnapshotError

# name -> (kind, trailing shape, code unit).  kind: "i" integer, "f" float.
GAS_COLUMNS: dict[str, tuple[str, tuple, u.UnitBase | None]] = {
    "id": ("i", (), None),
    "pos": ("f", (3,), cu.LENGTH),
    "vel": ("f", (3,), cu.VELOCITY),
    "mass": ("f", (), cu.MASS),
    "h": ("f", (), cu.LENGTH),
    "u": ("f", (), cu.ENERGY_PER_MASS),
    "rho": ("f", (), cu.DENSITY),
}
SINK_COLUMNS: dict[str, tuple[str, tuple, u.UnitBase | None]] = {
    "id": ("i", (), None),
    "pos": ("f", (3,), cu.LENGTH),
    "vel": ("f", (3,), cu.VELOCITY),
    "mass": ("f", (), cu.MASS),
    "t_form": ("f", (), cu.TIME),
    "r_acc": ("f", (), cu.LENGTH),
    "r_in": ("f", (), cu.LENGTH),
    "spin": ("f", (3,), cu.ANGMOM),
}
SCHEMAS = {"gas": GAS_COLUMNS, "sinks": SINK_COLUMNS}

Loader = Callable[[str], np.ndarray]


class ParticleSet:
    """A lazily loaded table of particles of one kind (``"gas"`` or ``"sinks"``).

    Parameters
    ----------
    kind : {"gas", "sinks"}
        Which schema the standard columns follow.
    n : int
        Number of particles.
    columns : iterable of str
        Names of the columns the source can provide.
    loader : callable, optional
        ``loader(name)`` returns that column in code units.  Not needed when
        ``data`` holds every column.
    data : mapping, optional
        Columns already in memory: arrays in code units, or Quantities in any
        compatible unit for the schema's columns (converted; a Quantity for a
        column without a code unit raises `~astropy.units.UnitConversionError`).
    source : str
        File name (or other label) used in error messages.

    Notes
    -----
    ``pset[name]`` returns the column as a numpy array, reading and checking it
    on first use: shape ``(n,)`` or ``(n, 3)``, finite floats (columns listed
    in ``allow_nonfinite`` excepted), unique ids.  ``pset.loaded`` names the
    columns read so far; ``pset.release(name)`` drops one that can be read again.
    """

    def __init__(self, kind, n, columns=(), loader: Loader | None = None,
                 data: Mapping[str, np.ndarray] | None = None, source="<memory>",
                 allow_nonfinite=()):
        if kind not in SCHEMAS:
            raise ValueError(f"kind must be 'gas' or 'sinks', not {kind!r}")
        self.kind = kind
        self.n = int(n)
        self.source = str(source)
        self._loader = loader
        self._cache: dict[str, np.ndarray] = {}
        self._given: set[str] = set()      # columns handed in as data (not re-readable)
        self._allow_nonfinite = set(allow_nonfinite)
        names = list(columns)
        schema = SCHEMAS[kind]
        for name, arr in (data or {}).items():
            if isinstance(arr, u.Quantity):
                # given columns in any compatible unit (the schema's code unit)
                unit = schema[name][2] if name in schema else None
                if unit is None:
                    raise u.UnitConversionError(
                        f"{kind}/{name}: a Quantity, but the column has no code unit")
                arr = cu.to_code(arr, unit, name=f"{kind}/{name}")
            self._cache[name] = self._check(name, np.asarray(arr))
            self._given.add(name)
            if name not in names:
                names.append(name)
        self._columns = tuple(names)

    # -- container protocol -------------------------------------------------
    def __len__(self):
        return self.n

    def __contains__(self, name):
        return name in self._columns

    def __getitem__(self, name) -> np.ndarray:
        if name in self._cache:
            return self._cache[name]
        if name not in self._columns or self._loader is None:
            raise SnapshotError(self.source, f"/{self.kind}/{name}",
                                f"a column named {name!r}; present: "
                                f"{', '.join(self._columns) or 'none'}")
        arr = self._check(name, np.asarray(self._loader(name)))
        self._cache[name] = arr
        return arr

    def __repr__(self):
        return (f"<ParticleSet {self.kind}: {self.n} particles, columns "
                f"{list(self._columns)}, loaded {sorted(self._cache)}>")

    @property
    def columns(self) -> tuple[str, ...]:
        """Names of the columns available (loaded or not)."""
        return self._columns

    @property
    def loaded(self) -> set[str]:
        """Names of the columns held in memory."""
        return set(self._cache)

    def release(self, name=None):
        """Forget one column (or all, if ``name`` is None) that can be read again.

        Columns read through the loader are dropped from memory and read
        anew on next use; columns handed in as ``data`` (all columns of an
        in-memory set) are kept, since nothing could give them back.
        """
        if self._loader is None:
            return
        for key in ([name] if name is not None else list(self._cache)):
            if key not in self._given:
                self._cache.pop(key, None)

    def get(self, name, default=None):
        """Return column ``name`` or ``default`` when the source lacks it."""
        return self[name] if name in self._columns else default

    def quantity(self, name) -> u.Quantity:
        """Column ``name`` as an astropy Quantity in code units."""
        unit = SCHEMAS[self.kind].get(name, (None, None, None))[2]
        arr = self[name]
        return arr * unit if unit is not None else arr * u.dimensionless_unscaled

    # -- checks -------------------------------------------------------------
    def _check(self, name, arr):
        field_ = f"/{self.kind}/{name}"
        spec = SCHEMAS[self.kind].get(name)
        if arr.ndim == 0 or arr.shape[0] != self.n:
            raise SnapshotError(self.source, field_,
                                f"{self.n} rows, found shape {arr.shape}")
        if spec is not None:
            kind, trail, _ = spec
            if arr.shape[1:] != trail:
                raise SnapshotError(self.source, field_,
                                    f"shape ({self.n}, {', '.join(map(str, trail))})"
                                    f" found {arr.shape}".replace(", )", ")"))
            if kind == "i" and not np.issubdtype(arr.dtype, np.integer):
                raise SnapshotError(self.source, field_,
                                    f"integer values, found dtype {arr.dtype}")
            if kind == "f" and not np.issubdtype(arr.dtype, np.number):
                raise SnapshotError(self.source, field_,
                                    f"numeric values, found dtype {arr.dtype}")
        if (np.issubdtype(arr.dtype, np.floating)
                and name not in self._allow_nonfinite):
            bad = ~np.isfinite(arr)
            if bad.any():
                first = int(np.argwhere(bad)[0][0])
                raise SnapshotError(self.source, field_,
                                    f"finite values; {int(bad.sum())} non-finite,"
                                    f" first at row {first}")
        if name == "id" and self.n and not _strictly_increasing(arr):
            # ids that increase along the arrays (our format's, most dumps')
            # are unique: checked without np.unique's sorted copy and counts
            uniq, counts = np.unique(arr, return_counts=True)
            if len(uniq) != self.n:
                dup = uniq[counts > 1]
                raise SnapshotError(self.source, field_,
                                    f"unique particle ids; {len(dup)} repeated,"
                                    f" e.g. {dup[:5].tolist()}")
        return arr


def _strictly_increasing(arr, block=1 << 20):
    """True when the 1-d array increases strictly (checked in blocks: no full-size
    temporary)."""
    if arr.ndim != 1:
        return False
    for a in range(0, len(arr) - 1, block):
        b = min(a + block, len(arr) - 1)
        if not np.all(arr[a + 1:b + 1] > arr[a:b]):
            return False
    return True


ACCRETION_COLUMNS = ["gas_id", "sink_id", "time", "x", "y", "z",
                     "vx", "vy", "vz", "mass"]
CREATION_COLUMNS = ["sink_id", "protosink_id", "time", "n_members"]
MEMBER_COLUMNS = ["sink_id", "gas_id"]


def _empty(cols, ints=("gas_id", "sink_id", "protosink_id", "n_members")):
    return pd.DataFrame({c: pd.Series(dtype="int64" if c in ints else "float64")
                         for c in cols})


@dataclass
class EventLog:
    """What the solver logged between two snapshots (code units).

    Attributes
    ----------
    accretion : pandas.DataFrame
        One row per accreted gas particle: ``gas_id``, ``sink_id``, ``time``
        [Myr], position ``x, y, z`` [pc] and velocity ``vx, vy, vz`` [pc/Myr]
        just before accretion, and ``mass`` [Msun].
    creation : pandas.DataFrame
        One row per sink created: ``sink_id``, ``protosink_id`` (the gas id of
        the densest particle), ``time`` [Myr], ``n_members``.
    creation_members : pandas.DataFrame
        One row per gas particle that went into a new sink: ``sink_id``,
        ``gas_id`` (the protosink included).
    t_start, t_end : float
        The interval (t_start, t_end] the log covers [Myr]; ``t_start`` is
        ``-inf`` for a log that starts with the run.
    """

    accretion: pd.DataFrame = field(default_factory=lambda: _empty(ACCRETION_COLUMNS))
    creation: pd.DataFrame = field(default_factory=lambda: _empty(CREATION_COLUMNS))
    creation_members: pd.DataFrame = field(default_factory=lambda: _empty(MEMBER_COLUMNS))
    t_start: float = -np.inf
    t_end: float = np.inf

    @classmethod
    def concat(cls, logs: Sequence["EventLog"], *, source="<series>") -> "EventLog":
        """Join consecutive logs, checking that their intervals tile time."""
        logs = list(logs)
        if not logs:
            return cls()
        for a, b in zip(logs[:-1], logs[1:]):
            if not np.isclose(b.t_start, a.t_end, rtol=1e-12, atol=0.0):
                raise SnapshotError(source, "/events",
                                    f"event logs that follow each other; one ends at"
                                    f" t={a.t_end} Myr, the next starts at"
                                    f" t={b.t_start} Myr (a snapshot is missing?)")
        return cls(
            accretion=pd.concat([l.accretion for l in logs], ignore_index=True),
            creation=pd.concat([l.creation for l in logs], ignore_index=True),
            creation_members=pd.concat([l.creation_members for l in logs],
                                       ignore_index=True),
            t_start=logs[0].t_start, t_end=logs[-1].t_end)


class Snapshot:
    """One snapshot: time, gas, sinks, units, metadata and optional event logs.

    Parameters
    ----------
    time : float or Quantity
        Simulation time [Myr].
    gas, sinks : ParticleSet or mapping of column -> array, optional
        Particles; a mapping is wrapped in an in-memory `ParticleSet`.
    units : dict, optional
        The units the file declared, e.g. ``{"length": "pc"}`` (for display).
    meta : dict, optional
        Free-form metadata (code name, parameters, ...).
    events : EventLog or callable, optional
        The event log, or a callable returning it (read lazily).
    path, format : str, optional
        Where the snapshot came from.
    """

    def __init__(self, time, gas=None, sinks=None, *, units=None, meta=None,
                 events=None, path=None, format=None):
        self.time = float(cu.to_code(time, cu.TIME, name="time"))
        self.path = None if path is None else str(path)
        src = self.path or "<memory>"
        self.gas = _as_pset("gas", gas, src)
        self.sinks = _as_pset("sinks", sinks, src)
        self.units = dict(units or {"length": "pc", "mass": "solMass", "time": "Myr"})
        self.meta = dict(meta or {})
        self.format = format
        self._events = events

    @property
    def time_quantity(self) -> u.Quantity:
        """Simulation time as a Quantity in Myr."""
        return self.time * cu.TIME

    @property
    def has_events(self) -> bool:
        """True when the snapshot carries event logs."""
        return self._events is not None

    @property
    def events(self) -> EventLog | None:
        """The event log since the previous snapshot, or None."""
        if callable(self._events):
            self._events = self._events()
        return self._events

    def with_particles(self, gas=None, sinks=None) -> "Snapshot":
        """A snapshot of the same time, file, units, metadata and (still
        unread, if so) event log, with ``gas`` and/or ``sinks`` replaced."""
        return Snapshot(self.time, self.gas if gas is None else gas,
                        self.sinks if sinks is None else sinks, units=self.units,
                        meta=self.meta, events=self._events, path=self.path,
                        format=self.format)

    def __repr__(self):
        return (f"<Snapshot t={self.time:.6g} Myr: {len(self.gas)} gas, "
                f"{len(self.sinks)} sinks, format={self.format}, path={self.path}>")


def _as_pset(kind, obj, source):
    if obj is None:
        return ParticleSet(kind, 0, source=source)
    if isinstance(obj, ParticleSet):
        return obj
    data = {k: v if isinstance(v, u.Quantity) else np.asarray(v) for k, v in dict(obj).items()}
    n = len(next(iter(data.values()))) if data else 0
    return ParticleSet(kind, n, data=data, source=source)


@dataclass(frozen=True)
class SeriesEntry:
    """What `clustertrace.open_series` read of one file of a series.

    Enough to order the series and count its particles, without opening the
    snapshot again.  ``n_gas``, ``n_sinks`` and ``has_events`` are None when
    unknown (a series built from paths and times only).

    Attributes
    ----------
    path : str
    time : float
        [Myr], as ``open_snapshot(path).time``.
    format : str or None
        The registered format the file is opened with.
    n_gas, n_sinks : int or None
        ``len(snap.gas)``, ``len(snap.sinks)``.
    has_events : bool or None
        ``snap.has_events``.
    """

    path: str
    time: float
    format: str | None = None
    n_gas: int | None = None
    n_sinks: int | None = None
    has_events: bool | None = None


class SnapshotSeries(Sequence):
    """Snapshots ordered by time, opened one at a time on demand.

    Build it with :func:`clustertrace.open_series`.  Indexing opens the file
    anew (only its header); columns load when asked for, so iterating over a
    long series holds at most one snapshot's requested columns at a time.

    Parameters
    ----------
    paths : sequence of str
        Snapshot files.
    opener : callable
        ``opener(path) -> Snapshot``.
    times : sequence of float
        Time of each file [Myr], already read; the series is sorted by it and
        must be strictly increasing.
    entries : sequence of SeriesEntry, optional
        What was read of each file (same order as ``paths``); by default only
        path and time are known.  ``series.entries[i]`` describes
        ``series[i]`` without opening it.
    skipped : sequence of (str, str), optional
        Files that looked like members of the series but could not be read,
        with the reason, when the caller asked to skip them
        (``open_series(..., skip_damaged=True)``); reported by summaries.
    """

    def __init__(self, paths, opener, times, entries=None, skipped=()):
        order = np.argsort(np.asarray(times, dtype=float), kind="stable")
        self.paths = [str(paths[i]) for i in order]
        self.times = np.asarray(times, dtype=float)[order]
        if entries is None:
            self.entries = [SeriesEntry(p, float(t)) for p, t in zip(self.paths, self.times)]
        else:
            if len(entries) != len(self.paths):
                raise ValueError(f"{len(entries)} entries for {len(self.paths)} paths")
            self.entries = [entries[i] for i in order]
        self._opener = opener
        self.skipped = [(str(f), str(r)) for f, r in skipped]
        same = np.nonzero(np.diff(self.times) <= 0)[0]
        if len(same):
            i = int(same[0])
            raise SnapshotError(self.paths[i + 1], "time",
                                f"times that increase along the series; "
                                f"{self.paths[i]} and {self.paths[i + 1]} both have "
                                f"t={self.times[i]} Myr")

    def __len__(self):
        return len(self.paths)

    def __getitem__(self, i):
        if isinstance(i, slice):
            idx = range(len(self))[i]
            return SnapshotSeries([self.paths[j] for j in idx], self._opener,
                                  [self.times[j] for j in idx],
                                  [self.entries[j] for j in idx], self.skipped)
        return self._opener(self.paths[i])

    def __repr__(self):
        if not len(self):
            return "<SnapshotSeries: empty>"
        return (f"<SnapshotSeries: {len(self)} snapshots, t={self.times[0]:.6g}"
                f"..{self.times[-1]:.6g} Myr>")

    @property
    def times_quantity(self) -> u.Quantity:
        """Times of the snapshots as a Quantity in Myr."""
        return self.times * cu.TIME

    def events(self) -> EventLog | None:
        """All event logs of the series joined, or None if the files have none.

        Raises `SnapshotError` when some files have logs and others do not, or
        when the logs leave a gap in time.
        """
        logs, missing = [], []
        for path in self.paths:
            snap = self._opener(path)
            if snap.has_events:
                logs.append(snap.events)
            else:
                missing.append(path)
        if not logs:
            return None
        if missing:
            raise SnapshotError(missing[0], "/events",
                                "event logs in every snapshot of the series "
                                f"({len(missing)} of {len(self)} have none)")
        return EventLog.concat(logs, source=self.paths[0])
