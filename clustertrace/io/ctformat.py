"""Our own snapshot format (HDF5), version 1.  Specification: docs/format.md.

One file per snapshot::

    /                       attrs: format="clustertrace", format_version=1,
                                   time, time_unit, events_since, meta_json
    /gas/<column>           one dataset per column, attr "unit"
    /sinks/<column>         likewise
    /events/accretion/...   gas_id, sink_id, time, pos, vel, mass
    /events/sink_creation/  sink_id, protosink_id, time, member_offsets, member_ids

Files are written to a temporary name in the target folder and renamed when
complete, so an interrupted write never leaves a half-written snapshot under
the final name.  Strings are fixed-length attributes (no global heap) in
HDF5 1.8 object headers (checksummed metadata); older files' variable-length
strings are read after a check of their heap (`hdf5_vlen`).
"""
from __future__ import annotations

import functools
import json
import os

import h5py
from h5py import h5d
import numpy as np
import pandas as pd
import astropy.units as u

from ..core import units as cu
from ..core.atomic import atomic_hdf5
from ..core.errors import FormatError, SnapshotError
from ..core.snapshot import (ACCRETION_COLUMNS, SCHEMAS, EventLog, ParticleSet,
                        SeriesEntry, Snapshot)
from . import hdf5_header as h5h
from .names import check_names
from .registry import Format, open_hdf5, register

FORMAT_NAME = "clustertrace"
FORMAT_VERSION = 1

#: Columns the analysis needs of each kind with particles (docs/format.md);
#: a file may lack them (ours is also a container for other codes' data,
#: e.g. sinks without ids), and `clustertrace info` says so.
NEEDED = ("id", "pos", "mass")

_EVENT_UNITS = {"time": cu.TIME, "pos": cu.LENGTH, "vel": cu.VELOCITY,
                "mass": cu.MASS}

#: HDF5 file-format bounds of the files we write: the 1.8 object headers,
#: which carry a checksum (a flipped metadata bit is an error, not a changed
#: value), and no limit on an attribute's size (``meta_json``).  Readable by
#: HDF5 1.8 and later.
LIBVER = ("v108", "latest")


def _set_str(obj, name, text):
    """Write ``text`` as a scalar fixed-length UTF-8 string attribute.

    Fixed-length strings are stored in the attribute itself; a
    variable-length one lives in a global heap, on whose damage HDF5 can
    hang (issue 17, `clustertrace.io.hdf5_vlen`).
    """
    data = text.encode("utf-8", "surrogateescape")
    obj.attrs.create(name, np.array(data, dtype=h5py.string_dtype("utf-8",
                                                                 max(len(data), 1))))


def _unit_string(unit):
    return "" if unit is None else unit.to_string()


@functools.lru_cache(maxsize=512)
def _unit_factor(unit_str, code_unit):
    # parsing a unit string costs astropy ~1 ms; a series repeats the same few
    return float(u.Unit(unit_str).to(code_unit))


def _factor(path, field, unit_str, code_unit):
    """Conversion factor from the unit stored in the file to the code unit."""
    if code_unit is None:
        return 1.0
    try:
        try:
            return _unit_factor(unit_str, code_unit)
        except TypeError:  # an unhashable attribute value: not cached
            return float(u.Unit(unit_str).to(code_unit))
    except (ValueError, u.UnitsError) as exc:
        raise SnapshotError(path, field, f"a unit convertible to {code_unit}; "
                            f"found {unit_str!r}") from exc


# --------------------------------------------------------------------- write
def write_snapshot(path, snapshot: Snapshot, *, events: EventLog | None = None,
                   events_since=None, compression=None):
    """Write a snapshot in our format, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target file; it is replaced only once the new file is complete.
    snapshot : Snapshot
        Its loaded or loadable columns are written in code units.
    events : EventLog, optional
        Event log to store; defaults to ``snapshot.events`` when present.
    events_since : float, optional
        Start of the interval the log covers [Myr]; defaults to the log's
        ``t_start``.
    compression : str, optional
        h5py compression filter for particle datasets (e.g. ``"gzip"``).

    Returns
    -------
    str
        The path written.

    Raises
    ------
    OSError
        A write failed (disk full); the target is untouched.
    """
    path = os.fspath(path)
    if events is None and snapshot.has_events:
        events = snapshot.events
    with atomic_hdf5(path, libver=LIBVER) as f:
        _set_str(f, "format", FORMAT_NAME)
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["time"] = snapshot.time
        _set_str(f, "time_unit", _unit_string(cu.TIME))
        _set_str(f, "meta_json", json.dumps(snapshot.meta, default=str))
        for kind in ("gas", "sinks"):
            pset = getattr(snapshot, kind)
            grp = f.create_group(kind)
            grp.attrs["count"] = len(pset)
            for name in pset.columns:
                arr = np.asarray(pset[name])
                ds = grp.create_dataset(name, data=arr, compression=compression)
                spec = SCHEMAS[kind].get(name)
                _set_str(ds, "unit", _unit_string(spec[2] if spec else None))
        if events is not None:
            since = events.t_start if events_since is None else events_since
            f.attrs["events_since"] = float(since)
            _write_events(f.create_group("events"), events)
    return path


def _write_events(grp, ev: EventLog):
    acc = grp.create_group("accretion")
    a = ev.accretion
    acc.create_dataset("gas_id", data=a["gas_id"].to_numpy(np.int64))
    acc.create_dataset("sink_id", data=a["sink_id"].to_numpy(np.int64))
    for name, cols in (("time", ["time"]), ("pos", ["x", "y", "z"]),
                       ("vel", ["vx", "vy", "vz"]), ("mass", ["mass"])):
        data = a[cols].to_numpy(np.float64)
        ds = acc.create_dataset(name, data=data[:, 0] if len(cols) == 1 else data)
        _set_str(ds, "unit", _unit_string(_EVENT_UNITS[name]))
    cre = grp.create_group("sink_creation")
    c = ev.creation.sort_values("sink_id", kind="stable")
    members = ev.creation_members
    cre.create_dataset("sink_id", data=c["sink_id"].to_numpy(np.int64))
    cre.create_dataset("protosink_id", data=c["protosink_id"].to_numpy(np.int64))
    ds = cre.create_dataset("time", data=c["time"].to_numpy(np.float64))
    _set_str(ds, "unit", _unit_string(cu.TIME))
    ids, offsets = [], [0]
    for sid in c["sink_id"]:
        m = members.loc[members["sink_id"] == sid, "gas_id"].to_numpy(np.int64)
        ids.append(m)
        offsets.append(offsets[-1] + len(m))
    cre.create_dataset("member_offsets", data=np.asarray(offsets, dtype=np.int64))
    cre.create_dataset("member_ids", data=np.concatenate(ids) if ids
                       else np.zeros(0, np.int64))


# ---------------------------------------------------------------------- read
def sniff(path) -> bool:
    """True if ``path`` is an HDF5 file carrying our format attribute.

    The attribute is read through `hdf5_header.string` (a variable-length
    one of an older file only once its global heap has been checked).
    """
    def read(root):
        return h5h.string(root, "format") == FORMAT_NAME

    try:
        return bool(h5h.read_index(path, read))
    except Exception:  # a sniffer never raises: a corrupt file is simply not ours
        return False


def index(path, **kwargs) -> SeriesEntry | None:
    """Time, particle counts and presence of event logs, for `open_series`.

    One open and six attribute reads (format, format_version, time,
    time_unit, the two group counts); the columns are not looked at (that is
    `read_snapshot`'s job, when the snapshot is opened).  None whenever the
    file is not plainly one of ours -- what `sniff` rejects, or anything
    `read_snapshot` would treat differently (a missing count, another version,
    another attribute type) -- so that the caller falls back to sniffing and
    reading it.  Never raises.
    """
    path = os.fspath(path)

    def read(root):
        if h5h.string(root, "format") != FORMAT_NAME:
            return None
        if int(h5h.scalar(root, "format_version")) != FORMAT_VERSION:
            return None
        time = float(h5h.scalar(root, "time")) * _unit_factor(
            h5h.string(root, "time_unit"), cu.TIME)
        counts = []
        for kind in ("gas", "sinks"):
            grp = h5h.group(root, kind)
            if grp is None:          # not plainly ours: the reader says why
                return None
            counts.append(int(h5h.scalar(grp, "count")))
        return SeriesEntry(path, time, FORMAT_NAME, counts[0], counts[1],
                           h5h.has_link(root, "events"))

    return h5h.read_index(path, read)


def read_snapshot(path) -> Snapshot:
    """Open a snapshot of our format lazily (header only).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Snapshot
        Columns are read from the file on first access.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise SnapshotError(path, "file", "an existing file; it does not exist")
    f = open_hdf5(path)
    with f, h5h.hdf5_errors(path):
        root = f["/"].id
        fmt = _root_str(path, root, "format")
        if fmt != FORMAT_NAME:
            raise FormatError(path, "/.attrs['format']", f"{FORMAT_NAME!r}, found {fmt!r}")
        version = int(_root_number(path, root, "format_version"))
        if version != FORMAT_VERSION:
            raise FormatError(path, "/.attrs['format_version']",
                              f"{FORMAT_VERSION}, found {version}")
        h5h.check_storage(path, f)
        time = float(_root_number(path, root, "time")) * _factor(
            path, "/.attrs['time_unit']", _root_str(path, root, "time_unit"), cu.TIME)
        meta = {}
        if h5h.has_attr(root, "meta_json"):
            try:
                meta = json.loads(_root_str(path, root, "meta_json"))
            except ValueError as exc:
                raise SnapshotError(path, "/.attrs['meta_json']",
                                    f"a JSON object; {exc}") from exc
        psets = {}
        units = {}
        for kind in ("gas", "sinks"):
            if kind not in f:     # write_snapshot always writes both groups
                raise SnapshotError(path, f"/{kind}", "the group (written even when "
                                    "empty); missing")
            grp = f[kind]
            if not isinstance(grp, h5py.Group):
                raise SnapshotError(path, f"/{kind}", "a group of columns; found "
                                    f"{type(grp).__name__}")
            names = list(grp.keys())
            check_names(path, f"/{kind}", names, SCHEMAS[kind])
            fast = {name: _shape_and_unit(grp, name) for name in names}
            if h5h.has_attr(grp.id, "count"):
                try:
                    n = int(h5h.scalar(grp.id, "count"))
                except h5h.Unsupported:
                    raise SnapshotError(path, f"/{kind}.attrs['count']", "an integer "
                                        "scalar (the particle count)") from None
            else:
                n = next((su[0][0] for su in fast.values() if su and su[0]), 0)
            factors = {}
            for name in names:
                field = f"/{kind}/{name}"
                if fast[name] is None:
                    raise SnapshotError(path, *_why_not_column(grp, name, field))
                shape, unit = fast[name]
                if len(shape) == 0 or shape[0] != n:
                    raise SnapshotError(path, field, f"{n} rows (the group count),"
                                        f" found shape {shape}")
                spec = SCHEMAS[kind].get(name)
                factors[name] = _factor(path, field, unit, spec[2] if spec else None)
                if unit:
                    units[f"{kind}/{name}"] = unit
            psets[kind] = ParticleSet(kind, n, names, loader=_Loader(path, kind, factors),
                                      source=path)
        events = None
        if "events" in f:
            since = float(_root_number(path, root, "events_since", -np.inf))
            events = _EventReader(path, since, time)
    return Snapshot(time, psets["gas"], psets["sinks"], units=units, meta=meta,
                    events=events, path=path, format=FORMAT_NAME)


def _shape_and_unit(grp, name):
    """(shape, unit attribute) of dataset ``grp[name]`` through `hdf5_header`
    (a third of h5py's high-level cost), or None when it is not a dataset with
    a scalar string ``unit`` attribute.

    Only these low-level calls touch a column's metadata: h5py's high-level
    attribute read (``ds.attrs["unit"]``) can crash the interpreter on a
    damaged attribute (seen in the #17 fuzz campaign), so anything this does
    not read plainly is an error (`_why_not_column`), never a fallback.
    """
    try:
        ds = h5d.open(grp.id, name.encode("utf-8", "surrogateescape"))
        shape = ds.shape
        return None if shape is None else (shape, h5h.string(ds, "unit"))
    except Exception:
        return None


def _why_not_column(grp, name, field):
    """(field, expected) of what is wrong with member ``name`` of a column
    group, for the error."""
    try:
        ds = h5d.open(grp.id, name.encode("utf-8", "surrogateescape"))
    except Exception as exc:
        return field, f"a column dataset; cannot open it as a dataset ({exc})"
    if ds.shape is None:
        return field, "a column dataset; its dataspace is empty (no shape)"
    if not h5h.has_attr(ds, "unit"):
        return f"{field}.attrs['unit']", "a unit attribute; missing"
    try:
        h5h.string(ds, "unit")
    except h5h.Damaged as exc:
        return f"{field}.attrs['unit']", str(exc)
    except Exception:
        pass
    return f"{field}.attrs['unit']", "a scalar string; it is not"


def _root_str(path, root, name):
    try:
        return h5h.string(root, name)
    except h5h.Damaged as exc:
        raise FormatError(path, f"/.attrs['{name}']", str(exc)) from None
    except h5h.Unsupported:
        if not h5h.has_attr(root, name):
            raise SnapshotError(path, f"/.attrs['{name}']", "the attribute; missing") \
                from None
        raise SnapshotError(path, f"/.attrs['{name}']", "a scalar string") from None


_REQUIRED = object()


def _root_number(path, root, name, default=_REQUIRED):
    try:
        return h5h.scalar(root, name)
    except h5h.Unsupported:
        if not h5h.has_attr(root, name):
            if default is not _REQUIRED:
                return default
            raise SnapshotError(path, f"/.attrs['{name}']", "the attribute; missing") \
                from None
        raise SnapshotError(path, f"/.attrs['{name}']", "a numeric scalar") from None


@h5h.guarded_loader
class _Loader:
    """Reads one column of one group on demand (picklable, for dask)."""

    def __init__(self, path, kind, factors):
        self.path, self.kind, self.factors = path, kind, factors

    def __call__(self, name):
        with h5py.File(self.path, "r") as f:
            arr = h5h.read_all(self.path, f[self.kind][name])
        fac = self.factors.get(name, 1.0)
        if fac != 1.0:
            arr = arr * fac
        return arr


class _EventReader:
    def __init__(self, path, t_start, t_end):
        self.path, self.t_start, self.t_end = path, t_start, t_end

    def __call__(self) -> EventLog:
        path = self.path
        with h5h.hdf5_errors(path, "/events"), h5py.File(path, "r") as f:
            g = f["events"]
            for sub, names in (("accretion", ("gas_id", "sink_id", "time", "pos",
                                              "vel", "mass")),
                               ("sink_creation", ("sink_id", "protosink_id", "time",
                                                  "member_offsets", "member_ids"))):
                if sub not in g:
                    raise SnapshotError(path, f"/events/{sub}", "the group; missing")
                for name in names:
                    if name not in g[sub]:
                        raise SnapshotError(path, f"/events/{sub}/{name}",
                                            "the dataset; missing")
                    _check_event_shape(path, g[sub][name], f"/events/{sub}/{name}",
                                       2 if name in ("pos", "vel") else 1)
            a = g["accretion"]
            cols = {}
            for name in ("time", "pos", "vel", "mass"):
                ds = a[name]
                cols[name] = h5h.read_all(path, ds) * _factor(
                    path, f"/events/accretion/{name}",
                    _event_unit(path, ds, f"accretion/{name}"), _EVENT_UNITS[name])
            n = len(a["gas_id"])
            for name, arr in cols.items():
                if arr.shape[0] != n:
                    raise SnapshotError(path, f"/events/accretion/{name}",
                                        f"{n} rows, found {arr.shape[0]}")
            acc = pd.DataFrame({
                "gas_id": h5h.read_all(path, a["gas_id"]).astype(np.int64),
                "sink_id": h5h.read_all(path, a["sink_id"]).astype(np.int64),
                "time": cols["time"],
                "x": cols["pos"][:, 0], "y": cols["pos"][:, 1], "z": cols["pos"][:, 2],
                "vx": cols["vel"][:, 0], "vy": cols["vel"][:, 1],
                "vz": cols["vel"][:, 2], "mass": cols["mass"]})[ACCRETION_COLUMNS]
            c = g["sink_creation"]
            sid = h5h.read_all(path, c["sink_id"]).astype(np.int64)
            off = h5h.read_all(path, c["member_offsets"]).astype(np.int64)
            mids = h5h.read_all(path, c["member_ids"]).astype(np.int64)
            proto = h5h.read_all(path, c["protosink_id"]).astype(np.int64)
            if len(off) != len(sid) + 1 or off[0] != 0 or off[-1] != len(mids) \
                    or np.any(np.diff(off) < 0):
                raise SnapshotError(path, "/events/sink_creation/member_offsets",
                                    f"{len(sid) + 1} non-decreasing offsets from 0 to"
                                    f" {len(mids)}")
            ctime = h5h.read_all(path, c["time"]) * _factor(path, "/events/sink_creation/time",
                                             _event_unit(path, c["time"],
                                                         "sink_creation/time"), cu.TIME)
        counts = np.diff(off)
        creation = pd.DataFrame({"sink_id": sid,
                                 "protosink_id": _check_protosinks(path, sid, off,
                                                                   mids, proto),
                                 "time": ctime, "n_members": counts})
        members = pd.DataFrame({"sink_id": np.repeat(sid, counts), "gas_id": mids})
        return EventLog(acc, creation, members, t_start=self.t_start,
                        t_end=self.t_end)


def _check_event_shape(path, ds, field, ndim):
    """An event dataset must be a numeric array of ``ndim`` dimensions
    ((K,) or (K, 3))."""
    if not isinstance(ds, h5py.Dataset):
        raise SnapshotError(path, field, f"a dataset; found {type(ds).__name__}")
    shape = ds.shape
    if shape is None or len(shape) != ndim or (ndim == 2 and shape[1] != 3) \
            or ds.dtype.kind not in "iuf":
        want = "(K,)" if ndim == 1 else "(K, 3)"
        raise SnapshotError(path, field, f"a numeric array of shape {want}; found "
                            f"shape {shape}, dtype {ds.dtype}")


def _event_unit(path, ds, where):
    """The ``unit`` attribute of an event dataset ("" when absent), read with
    the low-level calls only (see `_shape_and_unit`)."""
    if not h5h.has_attr(ds.id, "unit"):
        return ""
    try:
        return h5h.string(ds.id, "unit")
    except h5h.Damaged as exc:
        raise SnapshotError(path, f"/events/{where}.attrs['unit']", str(exc)) from None
    except h5h.Unsupported:
        raise SnapshotError(path, f"/events/{where}.attrs['unit']",
                            "a scalar string") from None


def _check_protosinks(path, sid, off, mids, proto):
    """Check that each protosink is among its sink's members; return the ids."""
    if len(proto) != len(sid):
        raise SnapshotError(path, "/events/sink_creation/protosink_id",
                            f"{len(sid)} rows, found {len(proto)}")
    for k in range(len(sid)):
        if not np.any(mids[off[k]:off[k + 1]] == proto[k]):
            raise SnapshotError(path, "/events/sink_creation/member_ids",
                                f"the protosink {proto[k]} among the members of "
                                f"sink {sid[k]}")
    return proto


#: Columns per kind (`registry.absent_columns`): the ones the analysis
#: needs (`NEEDED`, not checked at open) and the optional ones of the spec.
COLUMNS = {"gas": (NEEDED, ("vel", "h", "u", "rho")),
           "sinks": (NEEDED, ("vel", "t_form", "r_acc", "r_in", "spin"))}

register(Format(FORMAT_NAME, sniff, lambda path, **kw: read_snapshot(path),
                "clustertrace HDF5 snapshot (docs/format.md)", index=index,
                exclusive=True, container="hdf5", columns=COLUMNS))
