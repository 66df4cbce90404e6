"""Phantom native binary dumps (tagged Fortran format, dump format version 1).

Reads full and small dumps, little- or big-endian, 4- or 8-byte reals and
integers, 4- or 8-byte record markers, any number of MPI blocks, the gas
sub-block and the sink sub-block.  Layout: docs/formats.md and
``shared/spec/dump-formats.md`` section 2.

Mapping to our columns (code units pc, Msun, Myr)
-------------------------------------------------

==========  ================================================================
gas         from
==========  ================================================================
id          ``iorig`` (present since Phantom v2021.0.0)
pos, vel    ``x y z``, ``vx vy vz`` (no velocities in small dumps)
mass        ``massoftype[abs(itype) - 1]`` (``/ 2**(apr_level-1)`` with APR)
h           ``abs(h)``: Phantom's h, kernel support 2h (cubic spline)
accreted    ``h < 0``: accreted by a sink (kept where it was accreted)
dead        ``h == 0``: killed particle
rho         ``mass * (hfact / |h|)**3`` (NaN for dead particles)
u           ``u`` (absent in isothermal runs)
itype       ``abs(itype)`` (1 gas, 3 boundary, 4 star, 5 DM, 7.. dust)
poten, dt,  converted to (pc/Myr)^2, Myr, 1/Myr
divv
raw_<tag>   any other array, as stored (file units)
==========  ================================================================

Sinks: ``pos`` (x y z), ``vel`` (vx vy vz), ``mass`` (m), ``r_acc`` (h, the
accretion radius), ``h_soft`` (hsoft), ``mass_accreted`` (maccreted),
``spin`` (spin angular momentum), ``t_form`` (tbirth, when written),
``merged`` (m < 0: merged into another sink).  Phantom sinks carry no ids,
so there is no ``id`` column (see :mod:`clustertrace.reconstruct`).
"""
from __future__ import annotations

import os

import numpy as np

from ..core.errors import FormatError, SnapshotError
from ..core.snapshot import ParticleSet, Snapshot
from .fortran import CGSUnits, RecordFile, parse_dump, peek_dump
from .names import check_names
from .registry import Format, register

FORMAT_NAME = "phantom"

# extra gas tags with a known dimension -> converted; others become raw_<tag>
_GAS_DIMS = {"poten": "energy_per_mass", "dt": "time", "divv": "rate",
             "curlvx": "rate", "curlvy": "rate", "curlvz": "rate",
             "alpha": "", "temperature": "", "apr_level": ""}
_SINK_DIMS = {"h_soft": ("hsoft", "length"), "mass_accreted": ("maccreted", "mass"),
              "t_last": ("tlast", "time"), "t_form": ("tbirth", "time")}

#: Tags the reader maps (a tag one bit away from one of them, or not
#: printable, is damage: `names.check_names`)
GAS_TAGS = {"iorig", "x", "y", "z", "vx", "vy", "vz", "h", "u", "itype"} | set(_GAS_DIMS)
SINK_TAGS = ({"x", "y", "z", "vx", "vy", "vz", "m", "h", "spinx", "spiny", "spinz"}
             | {t for t, _ in _SINK_DIMS.values()})
HEADER_TAGS = {"time", "hfact", "massoftype", "nparttot", "nptmass", "udist", "umass",
               "utime"}


def sniff(path) -> bool:
    """True for a Fortran file with Phantom magic numbers whose identifier says Phantom."""
    info = peek_dump(path)
    return bool(info) and "Phantom" in info["fileident"]


def _units(path, layout, units):
    if units is not None:
        return CGSUnits.from_user(units, path)
    h = layout.header
    missing = [k for k in ("udist", "umass", "utime") if k not in h]
    if missing:
        raise SnapshotError(path, f"header float64 {missing[0]!r}",
                            "the unit values udist, umass, utime (cgs) in the header;"
                            f" missing {missing}. Pass units={{'length': ..., 'mass': ...,"
                            " 'time': ...}} to state them")
    return CGSUnits(float(h["udist"]), float(h["umass"]), float(h["utime"]),
                    "header udist/umass/utime").check(path, "header udist/umass/utime")


def _hval(path, header, tag, what):
    if tag not in header:
        raise SnapshotError(path, f"header {tag!r}", f"{what}; missing")
    return header[tag]


def _aslist(v):
    return list(v) if isinstance(v, list) else [v]


def read_phantom(path, *, units=None) -> Snapshot:
    """Open a Phantom native dump lazily.

    Parameters
    ----------
    path : str or os.PathLike
    units : dict, optional
        ``{"length": Quantity, "mass": Quantity, "time"|"velocity": Quantity}``
        replacing the udist/umass/utime of the header.

    Returns
    -------
    Snapshot
        Only record markers and header records have been read.

    Raises
    ------
    FormatError
        Not a Phantom dump (wrong magic number, untagged or sphNG file).
    SnapshotError
        Truncation, inconsistent lengths, missing header values.
    """
    path = os.fspath(path)
    rf = RecordFile(path)
    L = parse_dump(rf)
    if "Phantom" not in L.fileident:
        raise FormatError(path, "record 1, fileident", "a Phantom file identifier "
                          f"(containing 'Phantom'); found {L.fileident!r} (an sphNG dump?"
                          " read it as format 'sphng': --format sphng)")
    if not L.tagged:
        raise FormatError(path, "record 1, fileident", "a tagged dump ('FT' or 'ST' "
                          f"prefix); found {L.fileident[:2]!r}: untagged Phantom dumps "
                          "(before 2017) are not supported")
    hdr = L.header
    check_names(path, "header tags", list(hdr), HEADER_TAGS)
    U = _units(path, L, units)
    time = float(_hval(path, hdr, "time", "the simulation time")) * U.time

    # -- gas
    n_sub = L.sub_n(1)
    n_gas = int(sum(n_sub))
    if "nparttot" in hdr:
        ntot = int(_aslist(hdr["nparttot"])[0])
        if ntot != n_gas:
            raise SnapshotError(path, "header 'nparttot' / block headers",
                                f"the sum of sub-block 1 lengths over {L.nblocks} MPI "
                                f"block(s) ({n_gas}) to equal nparttot ({ntot})")
    tags = L.tags(1)
    if n_gas:
        _require(path, "gas (block 1)", tags, GAS_REQUIRED + (VEL_TAGS if L.full else ()))
    check_names(path, "gas (block 1) array tags", tags, GAS_TAGS)
    gas_plan = _gas_plan(path, L, tags, hdr)

    # -- sinks
    n_sink_sub = L.sub_n(2)
    sink_blocks = None
    if L.nblocks > 1 and sum(n_sink_sub) > 0:
        sink_blocks = _sink_blocks(L, n_sink_sub)
    n_sink = int(sum(n_sink_sub[b] for b in (sink_blocks or range(L.nblocks))))
    if "nptmass" in hdr:
        npt = int(_aslist(hdr["nptmass"])[0])
        if npt != n_sink:
            raise SnapshotError(path, "header 'nptmass' / block headers",
                                f"{npt} sinks (nptmass); the sink sub-blocks hold {n_sink}")
    stags = L.tags(2)
    if n_sink:
        _require(path, "sinks (block 2)", stags, SINK_REQUIRED + (VEL_TAGS if L.full else ()))
    check_names(path, "sinks (block 2) array tags", stags, SINK_TAGS)
    sink_plan = _sink_plan(stags)

    meta = {"code": "Phantom", "fileident": L.fileident, "full_dump": L.full,
            "byte_order": "little" if L.endian == "<" else "big",
            "real_bytes": L.real_size, "int_bytes": L.int_size,
            "record_marker_bytes": rf.marker, "nblocks": L.nblocks,
            "time_code": float(hdr["time"]), "hfact": hdr.get("hfact"),
            "header": {k: v for k, v in hdr.items()},
            "gas_tags": tags, "sink_tags": stags,
            "h_convention": "h as in Phantom: kernel support 2h (cubic spline)"}
    if U.length_cm == U.mass_g == U.time_s == 1.0:
        meta["units_note"] = ("udist = umass = utime = 1: the file's units are cgs "
                              "(Phantom's default when no units were set); pass units= "
                              "if the run was meant to be dimensionless")
    gas = ParticleSet("gas", n_gas, list(gas_plan),
                      loader=_Loader(L, U, "gas", gas_plan, None), source=path,
                      allow_nonfinite=("rho",))
    sinks = ParticleSet("sinks", n_sink, list(sink_plan) if n_sink else [],
                        loader=_Loader(L, U, "sinks", sink_plan, sink_blocks),
                        source=path)
    return Snapshot(time, gas, sinks, units=U.describe(), meta=meta, path=path,
                    format=FORMAT_NAME)


#: Arrays a Phantom dump must hold for each particle kind present (masses of
#: gas come from the header's massoftype); velocities only in full dumps.
GAS_REQUIRED = ("x", "y", "z", "h")
SINK_REQUIRED = ("x", "y", "z", "m")
VEL_TAGS = ("vx", "vy", "vz")


def _require(path, where, tags, required):
    missing = [t for t in required if t not in tags]
    if missing:
        raise SnapshotError(path, f"{where} array tags", f"the arrays "
                            f"{', '.join(required)}; missing {', '.join(missing)} (tags "
                            f"found: {', '.join(map(repr, tags)) or 'none'}; a damaged tag?)")


def _gas_plan(path, L, tags, hdr):
    plan = {}
    if "iorig" in tags:
        plan["id"] = ("iorig",)
    if all(t in tags for t in "xyz"):
        plan["pos"] = ("vec", "x", "y", "z", "length")
    if all(t in tags for t in ("vx", "vy", "vz")):
        plan["vel"] = ("vec", "vx", "vy", "vz", "velocity")
    plan["mass"] = ("mass",)
    if "h" in tags:
        plan["h"] = ("h",)
        plan["accreted"] = ("accreted",)
        plan["dead"] = ("dead",)
        if "hfact" in hdr:
            plan["rho"] = ("rho",)
    if "u" in tags:
        plan["u"] = ("scalar", "u", "energy_per_mass")
    if "itype" in tags:
        plan["itype"] = ("itype",)
    used = {"iorig", "x", "y", "z", "vx", "vy", "vz", "h", "u", "itype"}
    for t in tags:
        if t in used:
            continue
        if t in _GAS_DIMS:
            plan[t] = ("scalar", t, _GAS_DIMS[t])
        else:
            plan["raw_" + t] = ("raw", t)
    return plan


def _sink_plan(stags):
    plan = {}
    if all(t in stags for t in "xyz"):
        plan["pos"] = ("vec", "x", "y", "z", "length")
    if all(t in stags for t in ("vx", "vy", "vz")):
        plan["vel"] = ("vec", "vx", "vy", "vz", "velocity")
    if "m" in stags:
        plan["mass"] = ("scalar", "m", "mass")
        plan["merged"] = ("merged",)
    if "h" in stags:
        plan["r_acc"] = ("scalar", "h", "length")
    if all(t in stags for t in ("spinx", "spiny", "spinz")):
        plan["spin"] = ("vec", "spinx", "spiny", "spinz", "angmom")
    for name, (tag, dim) in _SINK_DIMS.items():
        if tag in stags:
            plan[name] = ("scalar", tag, dim)
    used = {"x", "y", "z", "vx", "vy", "vz", "m", "h", "spinx", "spiny", "spinz"}
    used |= {t for t, _ in _SINK_DIMS.values()}
    for t in stags:
        if t not in used:
            plan["raw_" + t] = ("raw", t)
    return plan


def _sink_blocks(L, n_sink_sub):
    """MPI blocks to take sinks from: one if every block repeats the same sinks."""
    nz = [b for b, n in enumerate(n_sink_sub) if n > 0]
    if len(set(n_sink_sub)) == 1:
        first = None
        same = True
        for b in range(L.nblocks):
            arrs = [L.blocks[b][1].find(t) for t in ("x", "y", "z", "m")]
            if any(a is None for a in arrs):
                same = False
                break
            vals = np.concatenate([L.records.read_array(a.record, a.dtype, a.n)
                                   for a in arrs])
            if first is None:
                first = vals
            elif not np.array_equal(vals, first):
                same = False
                break
        if same:
            return [0]
    return nz


class _Loader:
    """Reads one column on demand (picklable: holds the decoded layout)."""

    def __init__(self, layout, units, kind, plan, blocks):
        self.L, self.U, self.kind, self.plan, self.blocks = layout, units, kind, plan, blocks

    def _col(self, tag):
        sub = 1 if self.kind == "gas" else 2
        return self.L.read_column(sub, tag, blocks=self.blocks)

    def __call__(self, name):
        L, U = self.L, self.U
        spec = self.plan[name]
        op = spec[0]
        if op == "vec":
            fac = U.factor(spec[4])
            return np.column_stack([self._col(t).astype(np.float64) for t in spec[1:4]]) * fac
        if op == "scalar":
            fac = U.factor(spec[2])
            return self._col(spec[1]).astype(np.float64) * fac
        if op == "raw":
            entries = [a for a in L.blocks[0][0 if self.kind == "gas" else 1].find_all(spec[1])]
            if len(entries) <= 1:
                return self._col(spec[1])
            return self._repeated(spec[1], len(entries))
        if op == "iorig":
            return self._col("iorig").astype(np.int64)
        if op == "h":
            return np.abs(self._col("h").astype(np.float64)) * U.length
        if op == "accreted":
            return self._col("h") < 0
        if op == "dead":
            return self._col("h") == 0
        if op == "merged":
            return self._col("m") < 0
        if op == "itype":
            return np.abs(self._col("itype").astype(np.int64))
        if op == "mass":
            return self._mass()
        if op == "rho":
            m = self._mass()
            h = np.abs(self._col("h").astype(np.float64)) * U.length
            hfact = float(_aslist(L.header["hfact"])[0])
            with np.errstate(divide="ignore", invalid="ignore"):
                rho = m * (hfact / h) ** 3
            rho[h == 0] = np.nan
            return rho
        raise KeyError(name)

    def _repeated(self, tag, k):
        parts = []
        for b, blk in enumerate(self.L.blocks):
            sb = blk[0 if self.kind == "gas" else 1]
            if sb.n == 0 or (self.blocks is not None and b not in self.blocks):
                continue
            es = sb.find_all(tag)
            if len(es) != k:
                raise SnapshotError(self.L.path, f"block {b + 1}, array {tag!r}",
                                    f"{k} arrays tagged {tag!r} as in block 1; found {len(es)}")
            parts.append(np.column_stack([self.L.records.read_array(e.record, e.dtype, e.n)
                                          for e in es]))
        return np.concatenate(parts)

    def _mass(self):
        L, U = self.L, self.U
        path = L.path
        mot = [float(v) for v in _aslist(_hval(path, L.header, "massoftype",
                                               "particle masses per type"))]
        n = sum(L.sub_n(1))
        tags = L.tags(1)
        if "itype" in tags:
            it = np.abs(self._col("itype").astype(np.int64))
        else:
            it = np.ones(n, dtype=np.int64)
        if n and (it.min() < 1 or it.max() > len(mot)):
            raise SnapshotError(path, "/particles itype",
                                f"particle types 1..{len(mot)} (ntypes); found "
                                f"{int(it.min())}..{int(it.max())}")
        mot_arr = np.asarray(mot)
        used = np.unique(it)
        zero = [int(t) for t in used if mot_arr[t - 1] <= 0]
        if zero:
            raise SnapshotError(path, "header 'massoftype'",
                                f"a positive mass for every particle type present; "
                                f"type(s) {zero} have massoftype <= 0")
        m = mot_arr[it - 1]
        if "apr_level" in tags:
            lev = self._col("apr_level").astype(np.int64)
            m = m / 2.0 ** (lev - 1)
        return m * U.mass


#: Our columns per kind (`registry.absent_columns`): required (the reader
#: refuses a dump without them; ``vel`` too in full dumps) and optional.
COLUMNS = {"gas": (("pos", "mass", "h"), ("id", "vel", "u", "rho", "poten", "dt",
                                          "divv")),
           "sinks": (("pos", "mass"), ("vel", "r_acc", "spin", "t_form", "h_soft",
                                       "mass_accreted", "t_last"))}

register(Format(FORMAT_NAME, sniff, read_phantom,
                "Phantom native binary dump (tagged Fortran, full or small)",
                exclusive=True, container="binary", columns=COLUMNS))
