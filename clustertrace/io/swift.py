"""SWIFT HDF5 snapshots: gas (PartType0), sinks (PartType3), stars (PartType4).

Units come from each dataset's own attributes: the exponents ``U_M
exponent``, ``U_L exponent``, ``U_t exponent`` (and ``U_I``, ``U_T``) combined
with the ``/Units`` group (``Unit length in cgs (U_L)`` ...), cross-checked
against ``Conversion factor to CGS (not including cosmological
corrections)`` when written.  The header ``Time`` is in the units of
``/InternalCodeUnits`` (falling back to ``/Units``).  A file without a
``/Units`` group raises `SnapshotError` unless ``units=`` is given.

Numeric SWIFT attributes are 1-element arrays; element 0 is used.

Cosmological runs (``/Cosmology`` attribute ``Cosmological run`` = 1) are
refused: star-cluster analysis needs physical units.

Smoothing lengths: SWIFT's ``SmoothingLengths`` is the Dehnen & Aly h whose
kernel support is ``gamma * h`` (``/HydroScheme`` attribute ``Kernel gamma``;
1.825742 for the cubic spline in 3D).  Our h has support 2h, so
``h = gamma * h_SWIFT / 2``.  Without ``Kernel gamma`` the reader raises
unless ``kernel_gamma=`` is passed.

Columns: gas ``id pos vel mass h rho u poten``; sinks (``sink_type=3``, or
4 for stars) ``id pos vel mass`` (+ ``t_form`` from ``BirthTimes``), other
datasets as ``raw_<name>`` in file units.
"""
from __future__ import annotations

import os

import h5py
import numpy as np
import astropy.units as u

from ..core.errors import FormatError, SnapshotError
from ..core.snapshot import ParticleSet, Snapshot
from .fortran import CGSUnits
from .gadget import is_swift
from .hdf5_header import (check_members, check_storage, check_types, dataset_types, guarded,
                          guarded_loader, read_all, starts_like_hdf5)
from .registry import Format, open_hdf5, register
from .names import check_names

FORMAT_NAME = "swift"

_UNIT_KEYS = {"M": "Unit mass in cgs (U_M)", "L": "Unit length in cgs (U_L)",
              "t": "Unit time in cgs (U_t)", "I": "Unit current in cgs (U_I)",
              "T": "Unit temperature in cgs (U_T)"}
_CODE_CGS = {"M": float(u.Msun.to(u.g)), "L": float(u.pc.to(u.cm)),
             "t": float(u.Myr.to(u.s)), "I": 1.0, "T": 1.0}
_CF = "Conversion factor to CGS (not including cosmological corrections)"

_GAS = {"pos": "Coordinates", "vel": "Velocities", "mass": "Masses",
        "rho": "Densities", "u": "InternalEnergies", "poten": "Potentials",
        "id": "ParticleIDs"}
_ALIASES = {"Densities": ("Density",), "InternalEnergies": ("InternalEnergy",),
            "SmoothingLengths": ("SmoothingLength",), "Potentials": ("Potential",)}
_SINK = {"pos": "Coordinates", "vel": "Velocities", "mass": "Masses",
         "id": "ParticleIDs", "t_form": "BirthTimes"}

#: Dataset names the reader maps (a name one bit away from one of them, or
#: not printable, is damage: `names.check_names`)
KNOWN_NAMES = (set(_GAS.values()) | set(_SINK.values()) | {"SmoothingLengths"}
               | {a for al in _ALIASES.values() for a in al})


def sniff(path) -> bool:
    """HDF5 whose Header (or Code group) names SWIFT as the code."""
    if not starts_like_hdf5(path):
        return False
    try:
        with h5py.File(path, "r") as f:
            return is_swift(f)
    except Exception:  # a sniffer never raises: corrupt HDF5 is "not mine"
        return False


def _first(v):
    return np.asarray(v).reshape(-1)[0]


def _unit_values(f, group, path):
    g = f.get(group)
    if not isinstance(g, h5py.Group):
        return None
    out = {}
    for k, key in _UNIT_KEYS.items():
        if key in g.attrs:
            out[k] = float(_first(g.attrs[key]))
    if not all(k in out for k in "MLt"):
        raise SnapshotError(path, f"/{group}", "the attributes 'Unit mass in cgs (U_M)',"
                            " 'Unit length in cgs (U_L)', 'Unit time in cgs (U_t)'; "
                            f"found {sorted(g.attrs)}")
    return out


@guarded
def read_swift(path, *, units=None, sink_type=3, kernel_gamma=None) -> Snapshot:
    """Open a SWIFT snapshot lazily.

    Parameters
    ----------
    path : str or os.PathLike
    units : dict, optional
        ``{"length", "mass", "time"|"velocity"}`` Quantities: the unit system
        of the particle arrays (replacing ``/Units`` and the per-dataset
        exponents' base).
    sink_type : int
        3 (sinks) by default; 4 reads stars, 5 black holes.
    kernel_gamma : float, optional
        Kernel support over h_SWIFT, if ``/HydroScheme`` lacks ``Kernel gamma``.
    """
    path = os.fspath(path)
    f = open_hdf5(path)
    with f:
        if not is_swift(f):
            raise FormatError(path, "/Header.attrs['Code']", "SWIFT; not a SWIFT file")
        check_members(path, f)
        check_storage(path, f)
        hd = f["Header"]
        if units is not None:
            U = CGSUnits.from_user(units, path)
            base = {"M": U.mass_g, "L": U.length_cm, "t": U.time_s, "I": 1.0, "T": 1.0}
            internal = base
        else:
            base = _unit_values(f, "Units", path)
            if base is None:
                raise SnapshotError(path, "/Units", "the unit group of the particle "
                                    "arrays; missing. Pass units={'length': ..., 'mass': "
                                    "..., 'time': ...}")
            internal = _unit_values(f, "InternalCodeUnits", path) or base
            U = CGSUnits(base["L"], base["M"], base["t"], source="/Units")
        cosmo = f.get("Cosmology")
        if isinstance(cosmo, h5py.Group) and "Cosmological run" in cosmo.attrs and \
                int(_first(cosmo.attrs["Cosmological run"])):
            raise SnapshotError(path, "/Cosmology.attrs['Cosmological run']",
                                "a non-cosmological run; this one is cosmological")
        if "Time" not in hd.attrs:
            raise SnapshotError(path, "/Header.attrs['Time']", "the simulation time; missing")
        time = float(_first(hd.attrs["Time"])) * internal["t"] / _CODE_CGS["t"]
        gamma = kernel_gamma
        hs = f.get("HydroScheme")
        if gamma is None and isinstance(hs, h5py.Group) and "Kernel gamma" in hs.attrs:
            gamma = float(_first(hs.attrs["Kernel gamma"]))
        meta = {"code": "SWIFT", "header": {k: (v.tolist() if isinstance(v, np.ndarray)
                                                else v) for k, v in hd.attrs.items()},
                "kernel_gamma": gamma, "sink_type": sink_type,
                "h_convention": "h = gamma * SmoothingLengths / 2 (SWIFT h is the "
                                "Dehnen-Aly FWHM-like h, support gamma*h)"}
        sets = {}
        for kind, t in (("gas", 0), ("sinks", sink_type)):
            sets[kind] = _open_type(f, path, kind, t, base, gamma, units is not None)
    return Snapshot(time, sets["gas"], sets["sinks"], units=U.describe(), meta=meta,
                    path=path, format=FORMAT_NAME)


def _find(g, name):
    for n in (name,) + _ALIASES.get(name, ()):
        if n in g and isinstance(g[n], h5py.Dataset):
            return n
    return None


def _factor(path, ds, base, user):
    """cgs -> code-unit factor from a dataset's exponents; None when dimensionless info lacks."""
    keys = {k: f"U_{k} exponent" for k in "MLtIT"}
    if not all(keys[k] in ds.attrs for k in "MLt"):
        return None
    exps = {k: float(_first(ds.attrs[keys[k]])) if keys[k] in ds.attrs else 0.0
            for k in "MLtIT"}
    cgs = 1.0
    code = 1.0
    for k, e in exps.items():
        if e:
            cgs *= base.get(k, 1.0) ** e
            code *= _CODE_CGS[k] ** e
    if not user and _CF in ds.attrs:
        stored = float(_first(ds.attrs[_CF]))
        if not np.isclose(stored, cgs, rtol=1e-5):
            raise SnapshotError(path, f"{ds.name}.attrs[{_CF!r}]",
                                f"{cgs:.6g} (the /Units values raised to the dataset's "
                                f"exponents); found {stored:.6g}")
    return cgs / code


def _open_type(f, path, kind, t, base, gamma, user):
    grp = f"PartType{t}"
    g = f.get(grp)
    hd = f["Header"]
    n_decl = None
    if "NumPart_ThisFile" in hd.attrs:
        arr = np.asarray(hd.attrs["NumPart_ThisFile"]).reshape(-1)
        n_decl = int(arr[t]) if t < arr.size else 0
    if not isinstance(g, h5py.Group):
        if n_decl:
            raise SnapshotError(path, f"/{grp}", f"{n_decl} particles "
                                "(Header NumPart_ThisFile); the group is missing")
        return ParticleSet(kind, 0, source=path)
    check_names(path, f"/{grp}", list(g), KNOWN_NAMES)
    check_members(path, g)
    check_types(path, f"/{grp}", dataset_types(g))
    if "Coordinates" not in g:
        raise SnapshotError(path, f"/{grp}/Coordinates", "particle positions; missing")
    n = g["Coordinates"].shape[0]
    if n_decl is not None and n != n_decl:
        raise SnapshotError(path, f"/{grp}/Coordinates",
                            f"{n_decl} rows (Header NumPart_ThisFile[{t}]); found {n}")
    plan = {}
    used = set()
    table = dict(_GAS if kind == "gas" else _SINK)
    for name, ds in table.items():
        real = _find(g, ds)
        if real is None:
            continue
        d = g[real]
        if d.ndim == 0 or d.shape[0] != n:
            raise SnapshotError(path, d.name, f"{n} rows; found shape {d.shape}")
        used.add(real)
        if name == "id":
            plan["id"] = ("id", real)
            continue
        fac = _factor(path, d, base, user)
        if fac is None:
            raise SnapshotError(path, f"{d.name}.attrs['U_L exponent' ...]",
                                "the unit exponents SWIFT writes on every dataset; missing")
        plan[name] = ("scaled", real, fac)
    hname = _find(g, "SmoothingLengths")
    if hname is not None:
        used.add(hname)
        if gamma is None:
            if kind == "gas":
                raise SnapshotError(path, "/HydroScheme.attrs['Kernel gamma']",
                                    "the kernel support in units of h (to convert "
                                    "SmoothingLengths); missing. Pass kernel_gamma=")
        else:
            fac = _factor(path, g[hname], base, user)
            if fac is None:
                raise SnapshotError(path, f"{g[hname].name}.attrs['U_L exponent']",
                                    "unit exponents; missing")
            plan["h"] = ("scaled", hname, fac * gamma / 2.0)
    for col, ds in (("pos", "Coordinates"), ("vel", "Velocities"), ("mass", "Masses"),
                    ("h", "SmoothingLengths")):
        if col not in plan and (col != "h" or kind == "gas"):
            raise SnapshotError(path, f"/{grp}/{ds}", f"a required dataset of "
                                f"{'gas' if kind == 'gas' else 'the sink type'}; missing "
                                f"(present: {', '.join(g) or 'none'}; a damaged name?)")
    for k in g:
        if k not in used and isinstance(g[k], h5py.Dataset):
            plan["raw_" + k] = ("raw", k)
    return ParticleSet(kind, n, list(plan), loader=_Loader(path, grp, plan), source=path)


@guarded_loader
class _Loader:
    """Reads one dataset, scaled to code units (picklable)."""

    def __init__(self, path, group, plan):
        self.path, self.group, self.plan = path, group, plan

    def __call__(self, name):
        op, ds, *rest = self.plan[name]
        with h5py.File(self.path, "r") as f:
            arr = read_all(self.path, f[self.group][ds])
        if op == "scaled":
            return arr.astype(np.float64) * rest[0]
        if op == "id":
            return arr.astype(np.int64)
        return arr


#: Our columns per kind (`registry.absent_columns`): required (the reader
#: refuses a particle type without them) and optional.
COLUMNS = {"gas": (("pos", "vel", "mass", "h"), ("id", "rho", "u", "poten")),
           "sinks": (("pos", "vel", "mass"), ("id", "h", "t_form"))}

register(Format(FORMAT_NAME, sniff, read_swift, "SWIFT HDF5 snapshot", exclusive=True,
                container="hdf5", columns=COLUMNS))
