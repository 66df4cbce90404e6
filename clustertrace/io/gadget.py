"""GADGET-2/3/4, GIZMO (incl. STARFORGE) and AREPO HDF5 snapshots.

Groups ``/Header`` (attributes) and ``/PartType0`` (gas) ... ``/PartType5``.
Sinks are read from ``PartType5`` by default (GIZMO/STARFORGE sinks, GADGET
black holes); pass ``sink_type=4`` to take stars instead.

Units
-----
Taken from, in this order: the ``units=`` argument; the Header attributes
``UnitLength_In_CGS``, ``UnitMass_In_CGS``, ``UnitVelocity_In_CGS`` (GIZMO);
a ``/Units`` group (``UnitLength_in_cm``, ``UnitMass_in_g``,
``UnitVelocity_in_cm_per_s``; OWLS/EAGLE); the ``/Parameters`` group (same
names; GADGET-4, AREPO).  The time unit is length/velocity.  **When none is
present the reader raises** `SnapshotError` instead of assuming yt's and
pynbody's default (kpc/h, 1e10 Msun/h, km/s), which misreads STARFORGE files
(pc, Msun, m/s) by a factor of 1000 in length.

Cosmology and HubbleParam: comoving runs (``ComovingIntegrationOn`` = 1, or
``Time`` equal to ``1/(1+Redshift)`` with Redshift > 0) are refused, because
``Time`` is then a scale factor and star-cluster analysis needs physical
times.  In non-cosmological runs no factor of ``a`` is applied; the units
are taken as physical.  If such a run declares ``HubbleParam`` other than
1, the reader refuses unless ``hubble_scaling=`` says what to do: ``True``
divides lengths, masses and times by h (the GADGET "/h" convention; what the
STARFORGE loader does for masses), ``False`` ignores h.

Columns (code units pc, Msun, Myr)
----------------------------------
gas: ``id`` (ParticleIDs; with GIZMO ``ParticleChildIDsNumber`` present,
``ParticleIDs + ChildIDsNumber * 2**32`` so that split particles stay
distinct), ``pos``, ``vel``, ``mass`` (Masses or MassTable), ``h`` =
SmoothingLength / 2 (GADGET's SmoothingLength is the kernel support radius;
our h has support 2h), ``rho`` (Density), ``u`` (InternalEnergy), ``poten``
(Potential); AREPO cells have no SmoothingLength: ``h = 1.2 (m/rho)^(1/3)``
(Phantom's h-rho relation with hfact 1.2) -- document your analysis choice.
Other datasets are ``raw_<name>`` in file units.

sinks: ``id``, ``pos``, ``vel``, ``mass`` (Masses: STARFORGE sink + reservoir),
``r_acc`` (SinkRadius), ``t_form`` (ProtoStellarAge for STARFORGE sinks, else
StellarFormationTime), ``mass_star`` (BH_Mass), ``mass_reservoir``
(BH_Mass_AlphaDisk), ``mdot`` (BH_Mdot, Msun/Myr), ``r_search``
(BH_AccretionLength), ``spin_specific`` (BH_Specific_AngMom, pc^2/Myr).
"""
from __future__ import annotations

import os
import re
from contextlib import nullcontext

import h5py
from h5py import h5d, h5o
import numpy as np

from ..core.errors import FormatError, SnapshotError
from ..core.snapshot import ParticleSet, SeriesEntry, Snapshot
from .fortran import CGSUnits
from .hdf5_header import check_types, guarded, guarded_loader, starts_like_hdf5
from . import hdf5_header as h5h
from .registry import Format, open_hdf5, register
from .names import check_names

FORMAT_NAME = "gadget-hdf5"

_GAS = {"pos": ("Coordinates", "length"), "vel": ("Velocities", "velocity"),
        "rho": ("Density", "density"), "u": ("InternalEnergy", "energy_per_mass"),
        "poten": ("Potential", "energy_per_mass")}
_SINK = {"pos": ("Coordinates", "length"), "vel": ("Velocities", "velocity"),
         "r_acc": ("SinkRadius", "length"), "mass_star": ("BH_Mass", "mass"),
         "mass_reservoir": ("BH_Mass_AlphaDisk", "mass"), "mdot": ("BH_Mdot", "mdot"),
         "r_search": ("BH_AccretionLength", "length"),
         "spin_specific": ("BH_Specific_AngMom", "specific_angmom"),
         "poten": ("Potential", "energy_per_mass")}

#: Dataset names the reader maps (a name one bit away from one of them, or
#: not printable, is damage: `names.check_names`)
KNOWN_NAMES = ({ds for ds, _ in _GAS.values()} | {ds for ds, _ in _SINK.values()}
               | {"Masses", "ParticleIDs", "ParticleChildIDsNumber", "SmoothingLength",
                  "ProtoStellarAge", "StellarFormationTime"})


def _attr(obj, name, default=None):
    if name not in obj.attrs:
        return default
    v = obj.attrs[name]
    if isinstance(v, bytes):
        return v.decode("ascii", "replace")
    if isinstance(v, np.ndarray) and v.dtype.kind == "S":
        return v.reshape(-1)[0].decode("ascii", "replace") if v.size else ""
    return v


def is_swift(f):
    """True when the open HDF5 file ``f`` says it was written by SWIFT
    (``Header`` or ``Code`` attribute ``Code``); `swift` takes those files."""
    hd = f.get("Header")
    code = _attr(hd, "Code", "") if isinstance(hd, h5py.Group) else ""
    if "SWIFT" in str(code):
        return True
    g = f.get("Code")
    return isinstance(g, h5py.Group) and "SWIFT" in str(_attr(g, "Code", ""))


_PART = re.compile(r"^(.*)\.(\d+)\.hdf5$")


def sniff(path) -> bool:
    """HDF5 with a GADGET-style ``/Header`` (NumPart_ThisFile), not SWIFT.

    Of a multi-file snapshot only part 0 is recognised (it opens all parts).
    """
    if not starts_like_hdf5(path):
        return False
    try:
        with h5py.File(path, "r") as f:
            hd = f.get("Header")
            if not isinstance(hd, h5py.Group) or "NumPart_ThisFile" not in hd.attrs:
                return False
            if is_swift(f) or "format" in f.attrs:
                return False
            nfiles = int(np.asarray(_attr(hd, "NumFilesPerSnapshot", 1)).reshape(-1)[0])
            if nfiles > 1:
                m = _PART.match(os.path.basename(path))
                return bool(m) and int(m.group(2)) == 0
            return True
    except Exception:  # a sniffer never raises: corrupt HDF5 is "not mine"
        return False


class _Attrs:
    """Attributes of the groups /Header, /Units and /Parameters, through h5py
    (``has(group, name)``, ``get(group, name, default)``; a group that is
    absent or not a group has no attributes)."""

    def __init__(self, f):
        self.f, self._groups = f, {}

    def _group(self, where):
        if where not in self._groups:
            g = self.f.get(where)
            self._groups[where] = g if isinstance(g, h5py.Group) else None
        return self._groups[where]

    def has(self, where, name):
        g = self._group(where)
        return g is not None and name in g.attrs

    def get(self, where, name, default=None):
        g = self._group(where)
        return default if g is None else _attr(g, name, default)

    def raw(self, where, name):
        return self._group(where).attrs[name]


class _FastAttrs(_Attrs):
    """The same through `hdf5_header` (numeric attributes only; anything else
    raises `hdf5_header.Unsupported`), for `index`."""

    def __init__(self, root, header):
        self.root, self._groups = root, {"Header": header}

    def _group(self, where):
        if where not in self._groups:
            self._groups[where] = h5h.group(self.root, where)
        return self._groups[where]

    def has(self, where, name):
        g = self._group(where)
        return g is not None and h5h.has_attr(g, name)

    def get(self, where, name, default=None):
        g = self._group(where)
        return default if g is None else h5h.number(g, name, default)

    def raw(self, where, name):
        return h5h.number(self._group(where), name)


_UNIT_SOURCES = (("Header", ("UnitLength_In_CGS", "UnitMass_In_CGS", "UnitVelocity_In_CGS")),
                 ("Units", ("UnitLength_in_cm", "UnitMass_in_g", "UnitVelocity_in_cm_per_s")),
                 ("Parameters", ("UnitLength_in_cm", "UnitMass_in_g",
                                 "UnitVelocity_in_cm_per_s")))


def _units_from_attrs(attrs, path):
    for grp, keys in _UNIT_SOURCES:
        where = "/" + grp
        if all(attrs.has(grp, k) for k in keys):
            L, M, V = (float(np.asarray(attrs.raw(grp, k)).reshape(-1)[0]) for k in keys)
            return CGSUnits(L, M, L / V if V else float("nan"),
                            source=f"{where} {', '.join(keys)}").check(path, where + " units")
    return None


def units_from_file(f, path):
    """The `CGSUnits` an open GADGET-family HDF5 file ``f`` declares, or None
    (``path`` names it in errors); also read by `gizmo_logs`."""
    return _units_from_attrs(_Attrs(f), path)


def _units_and_time(attrs, path, units, hubble_scaling):
    """The file's units (after any HubbleParam scaling) and its time [Myr].

    Shared by `read_gadget` and `index` (which read the attributes in
    different ways), so that both give the same time.
    """
    U = CGSUnits.from_user(units, path) if units is not None else _units_from_attrs(attrs, path)
    if U is None:
        raise SnapshotError(path, "/Header.attrs['UnitLength_In_CGS'] (or /Units, "
                            "/Parameters UnitLength_in_cm ...)",
                            "unit information (length, mass, velocity in cgs); the file"
                            " declares none. Pass units={'length': 1*u.kpc, 'mass': "
                            "1e10*u.Msun, 'velocity': 1*u.km/u.s} (or whatever the run "
                            "used); the suite never assumes kpc")
    comoving = attrs.get("Header", "ComovingIntegrationOn")
    if comoving is None:
        comoving = attrs.get("Parameters", "ComovingIntegrationOn")
    time_raw = float(np.asarray(attrs.get("Header", "Time", np.nan)).reshape(-1)[0])
    z = float(np.asarray(attrs.get("Header", "Redshift", 0.0)).reshape(-1)[0])
    if comoving is not None:
        cosmo = bool(int(np.asarray(comoving).reshape(-1)[0]))
    else:
        cosmo = z > 0 and abs(time_raw * (1 + z) - 1) < 1e-6
    if cosmo:
        raise SnapshotError(path, "/Header.attrs['ComovingIntegrationOn'/'Time']",
                            "a non-cosmological run (physical units, Time a time); "
                            "this file is comoving (Time is the scale factor), which "
                            "the suite does not support")
    if not np.isfinite(time_raw):
        raise SnapshotError(path, "/Header.attrs['Time']", "the simulation time; missing")
    hub = float(np.asarray(attrs.get("Header", "HubbleParam", 1.0)).reshape(-1)[0])
    hfac = 1.0
    if hub not in (0.0, 1.0):
        if hubble_scaling is None:
            raise SnapshotError(path, "/Header.attrs['HubbleParam']",
                                f"HubbleParam = 1 in a non-cosmological run; found "
                                f"{hub}. Pass hubble_scaling=True to divide lengths, "
                                "masses and times by it, or False to ignore it")
        if hubble_scaling:
            hfac = hub
    if hfac != 1.0:
        U = CGSUnits(U.length_cm / hfac, U.mass_g / hfac, U.time_s / hfac,
                     source=U.source + f", divided by HubbleParam={hfac}")
    return U, time_raw * U.time


def index(path, *, units=None, sink_type=5, hubble_scaling=None) -> SeriesEntry | None:
    """Time and particle counts of a single-file snapshot, for `open_series`.

    One open and the header attributes that give the time (units, cosmology
    flags, HubbleParam, Time) and the counts (NumPart_ThisFile; 0 for a type
    whose PartType group is absent, as `read_gadget` reads it).  The datasets
    are not looked at.  None whenever the file is not plainly a single-file
    GADGET-style snapshot that `sniff` accepts, or anything in the header
    needs `read_gadget`'s handling (a multi-file snapshot, a SWIFT or
    ``Code`` marker, a non-numeric attribute, an error to report): the caller
    then sniffs and reads it.  Never raises.
    """
    path = os.fspath(path)

    def read(root):
        hd = h5h.group(root, "Header")
        if hd is None or h5h.has_attr(root, "format") or h5h.has_link(root, "Code") \
                or h5h.has_attr(hd, "Code"):
            return None   # not GADGET (or SWIFT, or ours): sniff and read_gadget decide
        numpart = h5h.number(hd, "NumPart_ThisFile").reshape(-1)
        nfiles = int(np.asarray(h5h.number(hd, "NumFilesPerSnapshot", 1)).reshape(-1)[0])
        if nfiles > 1:
            return None
        _, time = _units_and_time(_FastAttrs(root, hd), path, units, hubble_scaling)
        counts = []
        for t in (0, sink_type):
            present = h5h.group(root, f"PartType{t}") is not None
            counts.append(int(numpart[t]) if present and t < numpart.size else 0)
        return SeriesEntry(path, time, FORMAT_NAME, counts[0], counts[1], False)

    return h5h.read_index(path, read)


def _count(hd, name, t):
    v = np.asarray(_attr(hd, name, np.zeros(6))).reshape(-1)
    return int(v[t]) if t < v.size else 0


@guarded
def read_gadget(path, *, units=None, sink_type=5, hubble_scaling=None) -> Snapshot:
    """Open a GADGET/GIZMO/AREPO HDF5 snapshot lazily.

    Parameters
    ----------
    path : str or os.PathLike
        The file, or any part of a multi-file snapshot (``name.N.hdf5``).
    units : dict, optional
        ``{"length", "mass", "time"|"velocity"}`` Quantities; required when
        the file declares no units, and overriding them otherwise.
    sink_type : int
        Particle type read as sinks (5: GIZMO/STARFORGE sinks; 4: stars).
    hubble_scaling : bool, optional
        Needed when a non-cosmological file has HubbleParam != 1 (see module doc).

    Returns
    -------
    Snapshot
    """
    path = os.fspath(path)
    files = [path]
    f = open_hdf5(path)
    with f:
        if "Header" not in f or "NumPart_ThisFile" not in f["Header"].attrs:
            raise FormatError(path, "/Header.attrs['NumPart_ThisFile']",
                              "a GADGET-style header; missing")
        hd = f["Header"]
        nfiles = int(np.asarray(_attr(hd, "NumFilesPerSnapshot", 1)).reshape(-1)[0])
        if nfiles > 1:
            m = _PART.match(path)
            if not m:
                raise SnapshotError(path, "/Header.attrs['NumFilesPerSnapshot']",
                                    f"a file named <name>.<i>.hdf5 (the snapshot has "
                                    f"{nfiles} parts)")
            files = [f"{m.group(1)}.{i}.hdf5" for i in range(nfiles)]
            missing = [p for p in files if not os.path.exists(p)]
            if missing:
                raise SnapshotError(missing[0], "file", f"part of a {nfiles}-file snapshot"
                                    f" (NumFilesPerSnapshot of {path}); missing")
        U, time = _units_and_time(_Attrs(f), path, units, hubble_scaling)
        mtab = np.asarray(_attr(hd, "MassTable", np.zeros(6)), dtype=float).reshape(-1)
        code = ("GIZMO" if "GIZMO_version" in hd.attrs else
                "AREPO" if isinstance(f.get("Config"), h5py.Group) and
                "VORONOI" in f["Config"].attrs else "GADGET")
        meta = {"code": code, "header": _header_dict(hd),
                "files": files, "sink_type": sink_type,
                "h_convention": "h = SmoothingLength/2 (GADGET SmoothingLength is the "
                                "kernel support radius)"}
        for p in files:             # once per file: every member opens, all data stored
            with (nullcontext(f) if p == path else h5py.File(p, "r")) as fp:
                h5h.check_members(p, fp)
                h5h.check_storage(p, fp)
        sets = {}
        for kind, t in (("gas", 0), ("sinks", sink_type)):
            sets[kind] = _open_type(files, U, kind, t, mtab, meta, opened={path: f})
    return Snapshot(time, sets["gas"], sets["sinks"], units=U.describe(), meta=meta,
                    path=path, format=FORMAT_NAME)


def _header_dict(hd):
    """Every attribute of /Header as plain Python values (``meta["header"]``);
    numeric ones through `hdf5_header` (the same values, at half the cost:
    a STARFORGE header has about 60)."""
    out = {}
    for k in hd.attrs:
        try:
            v = h5h.number(hd.id, k)
        except Exception:  # not numeric (or anything odd): as h5py reads it
            v = hd.attrs[k]
        out[k] = v.tolist() if isinstance(v, np.ndarray) else (
            v.item() if hasattr(v, "item") else v)
    return out


def _dataset_shapes(g, path):
    """Name -> shape (None for an empty dataspace) of the datasets among the
    members of group ``g``, opening each member once (their datatypes must be
    plain numbers: `hdf5_header.check_types`).  A member that cannot
    be opened is an error naming it (it might be a column: never dropped
    silently); a member that is a group is not a column and is passed over."""
    out, types = {}, []
    for k in g:
        try:
            oid = h5o.open(g.id, k.encode("utf-8", "surrogateescape"))
        except (KeyError, RuntimeError, OSError, ValueError) as exc:
            raise SnapshotError(path, f"{g.name}/{k}", f"a readable dataset; the "
                                f"object cannot be opened ({exc})") from exc
        if isinstance(oid, h5d.DatasetID):
            out[k] = oid.shape
            types.append((k, oid.get_type()))
    check_types(path, g.name, types)
    return out


#: Datasets every particle type of a GADGET-family file must have (masses:
#: ``Masses`` or a non-zero ``MassTable`` entry, checked separately).
REQUIRED = ("Coordinates", "Velocities")


def _open_type(files, U, kind, t, mtab, meta, opened=None):
    grp = f"PartType{t}"
    counts, present, names = [], [], None
    declared_total = 0
    opened = opened or {}
    for p in files:
        with (nullcontext(opened[p]) if p in opened else h5py.File(p, "r")) as f:
            hd = f["Header"]
            n_here = _count(hd, "NumPart_ThisFile", t)
            if p == files[0]:
                declared_total = (_count(hd, "NumPart_Total", t)
                                  + (_count(hd, "NumPart_Total_HighWord", t) << 32))
            g = f.get(grp)
            if not isinstance(g, h5py.Group):
                counts.append(0)
                present.append(False)
                if n_here:
                    meta.setdefault("notes", []).append(
                        f"{p}: header counts {n_here} particles of type {t} but there is "
                        f"no /{grp} group (removed from the file); read as 0")
                continue
            check_names(p, f"/{grp}", list(g), KNOWN_NAMES)
            shapes = _dataset_shapes(g, p)
            ds_names = list(shapes)
            for req in REQUIRED:
                if req not in ds_names:
                    what = "a group, not a dataset" if req in g else "missing"
                    raise SnapshotError(p, f"/{grp}/{req}", f"particle "
                                        f"{'positions' if req == 'Coordinates' else 'velocities'}"
                                        f" (a required dataset); {what}")
            n = shapes["Coordinates"][0]
            if n != n_here:
                raise SnapshotError(p, f"/{grp}/Coordinates", f"{n_here} rows "
                                    f"(NumPart_ThisFile[{t}]); found {n}")
            for k in ds_names:
                if not shapes[k] or shapes[k][0] != n:
                    raise SnapshotError(p, f"/{grp}/{k}", f"{n} rows (as Coordinates); "
                                        f"found shape {shapes[k]}")
            if "Masses" not in ds_names and not (t < len(mtab) and mtab[t] > 0):
                raise SnapshotError(p, f"/{grp}/Masses", "per-particle masses, or a "
                                    f"non-zero MassTable[{t}]; neither present")
            counts.append(n)
            present.append(True)
            names = ds_names if names is None else [k for k in names if k in ds_names]
    n_total = sum(counts)
    if any(present) and len(files) > 1 and n_total != declared_total:
        raise SnapshotError(files[0], f"/Header.attrs['NumPart_Total'][{t}]",
                            f"{declared_total} particles over {len(files)} files; found "
                            f"{n_total}")
    if not any(present):
        return ParticleSet(kind, 0, source=files[0])
    plan = {}
    table = _GAS if kind == "gas" else _SINK
    used = {"Coordinates", "Masses", "ParticleIDs", "SmoothingLength"}
    if "ParticleIDs" in names:
        plan["id"] = ("id", "ParticleChildIDsNumber" in names and kind == "gas")
    for name, (ds, dim) in table.items():
        if ds in names:
            plan[name] = ("scaled", ds, dim)
            used.add(ds)
    plan["mass"] = ("mass",)
    if kind == "gas":
        if "SmoothingLength" in names:
            plan["h"] = ("scaled_half", "SmoothingLength")
        elif "Density" in names:
            plan["h"] = ("h_from_rho",)
    else:
        if "ProtoStellarAge" in names:
            plan["t_form"] = ("scaled", "ProtoStellarAge", "time")
            used.add("ProtoStellarAge")
        elif "StellarFormationTime" in names:
            plan["t_form"] = ("scaled", "StellarFormationTime", "time")
            used.add("StellarFormationTime")
    for k in names:
        if k not in used:
            plan["raw_" + k] = ("raw", k)
    ctx = {"files": [p for p, ok in zip(files, present) if ok], "group": grp, "U": U,
           "mtab": float(mtab[t]) if t < len(mtab) else 0.0}
    return ParticleSet(kind, n_total, list(plan), loader=_Loader(ctx, plan),
                       source=files[0])


@guarded_loader
class _Loader:
    """Reads one dataset over all files of the snapshot (picklable)."""

    def __init__(self, ctx, plan):
        self.c, self.plan = ctx, plan

    def _read(self, name):
        parts = []
        for p in self.c["files"]:
            with h5py.File(p, "r") as f:
                parts.append(h5h.read_all(p, f[self.c["group"]][name]))
        return np.concatenate(parts) if len(parts) > 1 else parts[0]

    def _has(self, name):
        with h5py.File(self.c["files"][0], "r") as f:
            return name in f[self.c["group"]]

    def _mass(self):
        U = self.c["U"]
        if self._has("Masses"):
            return self._read("Masses").astype(np.float64) * U.mass
        n = len(self._read("Coordinates"))
        return np.full(n, self.c["mtab"] * U.mass)

    def __call__(self, name):
        U = self.c["U"]
        spec = self.plan[name]
        op = spec[0]
        if op == "scaled":
            dim = spec[2]
            fac = (U.length * U.velocity) if dim == "specific_angmom" else U.factor(dim)
            return self._read(spec[1]).astype(np.float64) * fac
        if op == "scaled_half":
            return 0.5 * self._read(spec[1]).astype(np.float64) * U.length
        if op == "raw":
            return self._read(spec[1])
        if op == "mass":
            return self._mass()
        if op == "id":
            ids = self._read("ParticleIDs").astype(np.int64)
            if spec[1]:
                child = self._read("ParticleChildIDsNumber").astype(np.int64)
                if ids.size and (ids.max() >= 2**32 or child.max() >= 2**31):
                    raise SnapshotError(self.c["files"][0], f"/{self.c['group']}/ParticleIDs",
                                        "ParticleIDs < 2**32 and ParticleChildIDsNumber < "
                                        "2**31, to combine them into one id")
                ids = ids + (child << 32)
            return ids
        if op == "h_from_rho":
            rho = self._read("Density").astype(np.float64) * U.density
            with np.errstate(divide="ignore"):
                return 1.2 * (self._mass() / rho) ** (1.0 / 3.0)
        raise KeyError(name)


#: Our columns per kind (`registry.absent_columns`): required (Coordinates,
#: Velocities, Masses or MassTable) and optional.
COLUMNS = {"gas": (("pos", "vel", "mass"), ("id", "h", "rho", "u", "poten")),
           "sinks": (("pos", "vel", "mass"), ("id", "r_acc", "t_form", "mass_star",
                                              "mass_reservoir", "mdot", "r_search",
                                              "spin_specific", "poten"))}

register(Format(FORMAT_NAME, sniff, read_gadget,
                "GADGET-2/3/4, GIZMO (STARFORGE) and AREPO HDF5 snapshot", index=index,
                exclusive=True, container="hdf5", columns=COLUMNS))
