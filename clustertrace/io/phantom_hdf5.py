"""Phantom HDF5 snapshots (``/header``, ``/particles``, ``/sinks``).

Two layouts are read: Phantom's built-in HDF5 writer (v1.4.0, 2020, to
v2025; arrays ``xyz``, ``vxyz``, ``h``...) and the ``phantom2hdf5`` converter
(v2026; int64 datasets carry an ``_i8`` suffix, e.g. ``iorig_i8``,
``nparttot_i8``).  Fortran (3, N) arrays appear as (N, 3).

Mapping (code units pc, Msun, Myr): as for native dumps
(:mod:`clustertrace.io.phantom`): ``id`` from ``iorig``; ``mass`` from
``massoftype[abs(itype)-1]`` (Phantom never stores per-particle masses);
``h = |h|`` with ``accreted = h < 0`` and ``dead = h == 0``; ``rho`` is
``mass * (hfact/|h|)**3`` unless a density dataset is stored; extra datasets
``poten``, ``dt``, ``divv`` are converted, all others are exposed as
``raw_<name>`` in file units.  Sinks: ``pos``, ``vel``, ``mass`` (m),
``r_acc`` (h), ``h_soft``, ``mass_accreted``, ``spin``, ``t_form`` (tbirth).
"""
from __future__ import annotations

import os

import h5py
import numpy as np

from ..core.errors import FormatError, SnapshotError
from ..core.snapshot import ParticleSet, Snapshot
from .fortran import CGSUnits
from .hdf5_header import (check_members, check_storage, check_types, dataset_types, guarded,
                          guarded_loader, read_all, starts_like_hdf5)
from .names import check_names
from .registry import Format, open_hdf5, register

FORMAT_NAME = "phantom-hdf5"

_GAS = {"pos": ("xyz", "length"), "vel": ("vxyz", "velocity"),
        "u": ("u", "energy_per_mass"), "poten": ("poten", "energy_per_mass"),
        "dt": ("dt", "time"), "divv": ("divv", "rate"), "alpha": ("alpha", ""),
        "temperature": ("temperature", "")}
_SINKS = {"pos": ("xyz", "length"), "vel": ("vxyz", "velocity"), "mass": ("m", "mass"),
          "r_acc": ("h", "length"), "h_soft": ("hsoft", "length"),
          "mass_accreted": ("maccreted", "mass"), "spin": ("spinxyz", "angmom"),
          "t_last": ("tlast", "time"), "t_form": ("tbirth", "time")}

#: Names the reader maps (a name one bit away from one of them, or not
#: printable, is damage: `names.check_names`)
GAS_NAMES = {ds for ds, _ in _GAS.values()} | {"h", "itype", "iorig", "iorig_i8", "rho",
                                                "density"}
HEADER_NAMES = {"udist", "umass", "utime", "time", "ntypes", "massoftype", "hfact",
                "nparttot", "nptmass", "fileident"}


def sniff(path) -> bool:
    """HDF5 with ``/header`` and ``/particles`` groups and Phantom unit values."""
    if not starts_like_hdf5(path):
        return False
    try:
        with h5py.File(path, "r") as f:
            if not ("header" in f and "particles" in f):
                return False
            hd = f["header"]
            return isinstance(hd, h5py.Group) and ("udist" in hd or "fileident" in hd
                                                   or "massoftype" in hd)
    except Exception:  # a sniffer never raises: corrupt HDF5 is "not mine"
        return False


def _dset(grp, name):
    """Dataset ``name`` or its ``_i8`` variant (phantom2hdf5), else None."""
    for n in (name, name + "_i8"):
        if n in grp and isinstance(grp[n], h5py.Dataset):
            return grp[n]
    return None


def _scalar(path, hd, name, what, required=True):
    ds = _dset(hd, name)
    if ds is None:
        if required:
            raise SnapshotError(path, f"/header/{name}", f"{what}; missing")
        return None
    v = ds[()]
    return v


@guarded
def read_phantom_hdf5(path, *, units=None) -> Snapshot:
    """Open a Phantom HDF5 snapshot lazily (header only).

    Parameters
    ----------
    path : str or os.PathLike
    units : dict, optional
        ``{"length", "mass", "time"|"velocity"}`` Quantities replacing the
        header's udist/umass/utime.

    Returns
    -------
    Snapshot
    """
    path = os.fspath(path)
    f = open_hdf5(path)
    with f:
        check_members(path, f)
        check_storage(path, f)
        for g in ("header", "particles"):
            if g not in f or not isinstance(f[g], h5py.Group):
                raise FormatError(path, f"/{g}", "the group of a Phantom HDF5 file; missing")
        hd, pg = f["header"], f["particles"]
        check_names(path, "/header", list(hd), HEADER_NAMES)
        check_names(path, "/particles", list(pg), GAS_NAMES)
        check_members(path, hd)
        check_members(path, pg)
        check_types(path, "/particles", dataset_types(pg))
        if units is not None:
            U = CGSUnits.from_user(units, path)
        else:
            vals = []
            for k in ("udist", "umass", "utime"):
                v = _scalar(path, hd, k, "a unit value in cgs (or pass units=)")
                vals.append(float(np.asarray(v).reshape(-1)[0]))
            U = CGSUnits(*vals, source="/header udist/umass/utime").check(
                path, "/header udist/umass/utime")
        time = float(np.asarray(_scalar(path, hd, "time", "the simulation time"))) * U.time
        ntypes = int(np.asarray(_scalar(path, hd, "ntypes", "the number of particle types")))
        mot = np.asarray(_scalar(path, hd, "massoftype", "the particle mass of each type"),
                         dtype=np.float64).reshape(-1)
        if ntypes < 1 or mot.size < ntypes:
            raise SnapshotError(path, "/header/massoftype",
                                f"at least ntypes={ntypes} values; found {mot.size}")
        mot = mot[:ntypes]
        hfact = _scalar(path, hd, "hfact", "", required=False)
        nparttot = _scalar(path, hd, "nparttot", "", required=False)
        fileident = _scalar(path, hd, "fileident", "", required=False)
        if isinstance(fileident, bytes):
            fileident = fileident.decode("ascii", "replace").rstrip(" \x00")

        hds = _dset(pg, "h")
        xyz = _dset(pg, "xyz")
        if xyz is None:
            raise SnapshotError(path, "/particles/xyz", "particle positions (N, 3); missing")
        n = xyz.shape[0]
        full = _full_dump(fileident)
        if n:
            _require(path, pg, "/particles", ("h",) + (("vxyz",) if full else ()),
                     "gas (smoothing lengths; velocities in full dumps)")
        if nparttot is not None and int(np.asarray(nparttot)) != n:
            raise SnapshotError(path, "/particles/xyz",
                                f"{int(np.asarray(nparttot))} rows (header nparttot); "
                                f"found {n}")
        gplan = {}
        if _dset(pg, "iorig") is not None:
            gplan["id"] = ("id", _dset(pg, "iorig").name)
        gplan["mass"] = ("mass",)
        if hds is not None:
            gplan["h"] = ("h",)
            gplan["accreted"] = ("accreted",)
            gplan["dead"] = ("dead",)
        dens = _dset(pg, "rho")
        if dens is None:
            dens = _dset(pg, "density")
        if dens is not None:
            gplan["rho"] = ("scaled", dens.name, "density")
        elif hds is not None and hfact is not None:
            gplan["rho"] = ("rho",)
        if _dset(pg, "itype") is not None:
            gplan["itype"] = ("itype",)
        used = {"xyz", "h", "itype", "iorig", "rho", "density"}
        for name, (ds, dim) in _GAS.items():
            d = _dset(pg, ds)
            if d is not None:
                gplan[name] = ("scaled", d.name, dim)
                used.add(ds)
        for key in pg:
            if key.removesuffix("_i8") in used or not isinstance(pg[key], h5py.Dataset):
                continue
            gplan["raw_" + key.removesuffix("_i8")] = ("raw", pg[key].name)
        for name, ds in gplan.items():
            if ds[0] in ("scaled", "raw", "id"):
                d = f[ds[1]]
                if d.ndim == 0 or d.shape[0] != n:
                    raise SnapshotError(path, d.name, f"{n} rows (as /particles/xyz); "
                                        f"found shape {d.shape}")
        if hds is not None and hds.shape != (n,):
            raise SnapshotError(path, "/particles/h", f"shape ({n},); found {hds.shape}")

        splan, ns = {}, 0
        sg = f["sinks"] if "sinks" in f and isinstance(f["sinks"], h5py.Group) else None
        if sg is not None and len(sg):
            check_names(path, "/sinks", list(sg), {ds for ds, _ in _SINKS.values()})
            check_members(path, sg)
            check_types(path, "/sinks", dataset_types(sg))
            sx = _dset(sg, "xyz")
            if sx is None:
                raise SnapshotError(path, "/sinks/xyz", "sink positions; missing "
                                    f"(present: {list(sg)})")
            ns = sx.shape[0]
            if ns:
                _require(path, sg, "/sinks", ("m",) + (("vxyz",) if full else ()),
                         "sinks (masses; velocities in full dumps)")
            used = set()
            for name, (ds, dim) in _SINKS.items():
                d = _dset(sg, ds)
                if d is not None:
                    splan[name] = ("scaled", d.name, dim)
                    used.add(ds)
            if "mass" in splan:
                splan["merged"] = ("merged",)
            for key in sg:
                if key not in used and isinstance(sg[key], h5py.Dataset):
                    splan["raw_" + key] = ("raw", sg[key].name)
            for name, ds in splan.items():
                if ds[0] in ("scaled", "raw"):
                    d = f[ds[1]]
                    if d.ndim == 0 or d.shape[0] != ns:
                        raise SnapshotError(path, d.name, f"{ns} rows (as /sinks/xyz); "
                                            f"found shape {d.shape}")
        nptmass = _scalar(path, hd, "nptmass", "", required=False)
        if nptmass is not None and int(np.asarray(nptmass)) != ns:
            raise SnapshotError(path, "/sinks", f"{int(np.asarray(nptmass))} sinks "
                                f"(header nptmass); found {ns}")
        header = {k: (hd[k][()].tolist() if hasattr(hd[k][()], "tolist") else hd[k][()])
                  for k in hd if isinstance(hd[k], h5py.Dataset)}
    for k, v in list(header.items()):
        if isinstance(v, bytes):
            header[k] = v.decode("ascii", "replace").rstrip(" \x00")
    meta = {"code": "Phantom", "fileident": fileident, "header": header,
            "hfact": None if hfact is None else float(np.asarray(hfact)),
            "h_convention": "h as in Phantom: kernel support 2h (cubic spline)"}
    if U.length_cm == U.mass_g == U.time_s == 1.0:
        meta["units_note"] = ("udist = umass = utime = 1: the file's units are cgs "
                              "(Phantom's default when no units were set)")
    ctx = {"path": path, "U": U, "mot": mot, "n": n,
           "hfact": None if hfact is None else float(np.asarray(hfact))}
    gas = ParticleSet("gas", n, list(gplan), loader=_Loader(ctx, gplan), source=path,
                      allow_nonfinite=("rho",))
    sinks = ParticleSet("sinks", ns, list(splan), loader=_Loader(ctx, splan), source=path)
    return Snapshot(time, gas, sinks, units=U.describe(), meta=meta, path=path,
                    format=FORMAT_NAME)


def _full_dump(fileident):
    """False only when the file identifier says small dump (``ST:...`` or
    ``smalldump``): velocities are then not written."""
    if not isinstance(fileident, str):
        return True
    return not (fileident.startswith("ST") or fileident.lower().startswith("small"))


def _require(path, grp, where, names, what):
    missing = [n for n in names if _dset(grp, n) is None]
    if missing:
        raise SnapshotError(path, f"{where}/{missing[0]}", f"the datasets "
                            f"{', '.join(names)} of {what}; missing "
                            f"{', '.join(missing)} (present: {', '.join(grp) or 'none'};"
                            " a damaged name?)")


@guarded_loader
class _Loader:
    """Reads one dataset on demand, converting units (picklable)."""

    def __init__(self, ctx, plan):
        self.ctx, self.plan = ctx, plan

    def _read(self, f, name):
        ds = _dset(f["particles"], name)
        if ds is None:
            raise SnapshotError(self.ctx["path"], f"/particles/{name}", "the dataset; missing")
        return read_all(self.ctx["path"], ds)

    def __call__(self, name):
        c = self.ctx
        U = c["U"]
        spec = self.plan[name]
        path = c["path"]
        with h5py.File(path, "r") as f:
            op = spec[0]
            if op == "scaled":
                return read_all(path, f[spec[1]]).astype(np.float64) * U.factor(spec[2])
            if op == "raw":
                return read_all(path, f[spec[1]])
            if op == "id":
                return read_all(path, f[spec[1]]).astype(np.int64)
            if op == "h":
                return np.abs(self._read(f, "h").astype(np.float64)) * U.length
            if op == "accreted":
                return self._read(f, "h") < 0
            if op == "dead":
                return self._read(f, "h") == 0
            if op == "merged":
                return read_all(path, f["sinks"]["m"]) < 0
            if op == "itype":
                return np.abs(self._read(f, "itype").astype(np.int64))
            m = self._mass(f)
            if op == "mass":
                return m
            if op == "rho":
                h = np.abs(self._read(f, "h").astype(np.float64)) * U.length
                with np.errstate(divide="ignore", invalid="ignore"):
                    rho = m * (c["hfact"] / h) ** 3
                rho[h == 0] = np.nan
                return rho
        raise KeyError(name)

    def _mass(self, f):
        c = self.ctx
        mot, n = c["mot"], c["n"]
        it = (np.abs(self._read(f, "itype").astype(np.int64))
              if _dset(f["particles"], "itype") is not None else np.ones(n, np.int64))
        if n and (it.min() < 1 or it.max() > len(mot)):
            raise SnapshotError(c["path"], "/particles/itype",
                                f"types 1..{len(mot)}; found {int(it.min())}..{int(it.max())}")
        bad = [int(t) for t in np.unique(it) if mot[t - 1] <= 0]
        if bad:
            raise SnapshotError(c["path"], "/header/massoftype",
                                f"a positive mass for each type present; type(s) {bad} "
                                "have massoftype <= 0")
        m = mot[it - 1]
        if _dset(f["particles"], "apr_level") is not None:
            m = m / 2.0 ** (self._read(f, "apr_level").astype(np.int64) - 1)
        return m * c["U"].mass


#: Our columns per kind (`registry.absent_columns`): required (``vel`` too
#: in full dumps) and optional.
COLUMNS = {"gas": (("pos", "mass", "h"), ("id", "vel", "u", "rho", "poten", "dt",
                                          "divv", "alpha", "temperature")),
           "sinks": (("pos", "mass"), ("vel", "r_acc", "h_soft", "mass_accreted", "spin",
                                       "t_last", "t_form"))}

register(Format(FORMAT_NAME, sniff, read_phantom_hdf5,
                "Phantom HDF5 snapshot (/header, /particles, /sinks)",
                exclusive=True, container="hdf5", columns=COLUMNS))
