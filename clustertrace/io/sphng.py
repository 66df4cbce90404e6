"""sphNG binary dumps as written around 2010-2015 (the code of the thesis run).

Both variants are read:

* **untagged** (sphNG before July 2014): arrays are named by their position
  in each type section (``shared/spec/dump-formats.md`` section 3.3);
* **tagged** (from July 2014): the same arrays with 16-character tags.

Full and small dumps, either byte order, 4- or 8-byte reals and integers,
MPI blocks (each block's ``listpm`` counted within its block), the old magic
numbers (690706, 780806) and the Phantom-style ones.

In sphNG a sink (point mass) is an ordinary particle of sub-block 1 with
``iphase`` 1-9; ``listpm`` (sub-block 2) gives its position and the spin
arrays follow ``listpm`` order.  The reader therefore reads ``iphase`` and
``listpm`` when the file is opened (1 byte per particle plus one integer per
sink) and splits sub-block 1 into our gas and sink sets; every other column
is read on demand.

Mapping (code units pc, Msun, Myr)
----------------------------------
gas: ``id`` (iunique), ``pos`` (x y z), ``vel`` (vx vy vz; full dumps),
``mass`` (m, or the header's ``pmassinitial`` in small dumps with equal
masses), ``h`` (|h|, support 2h), ``rho`` (stored float32 rho), ``u``,
``iphase`` (as stored: 0 gas, >= 10 other SPH types, -1 accreted),
``accreted`` (iphase < 0), ``raw_<name>`` for other arrays (file units).

sinks: ``id`` (iunique), ``pos``, ``vel``, ``mass`` (m), ``r_acc`` (h, set to
the accretion radius when the sink forms), ``spin`` (spinx, spiny, spinz of
sub-block 2), ``iphase`` (the sink type 1-9).
"""
from __future__ import annotations

import os

import numpy as np

from ..core.errors import FormatError, SnapshotError
from ..core.snapshot import ParticleSet, Snapshot
from .fortran import CGSUnits, RecordFile, parse_dump, peek_dump
from .registry import Format, register

FORMAT_NAME = "sphng"

# positional names of untagged arrays: (sub-block, type code) -> names
_FULL_NAMES = {
    (1, 1): ["isteps", "listinactive"],
    (1, 2): ["iphase"],
    (1, 5): ["iunique"],
    (1, 6): ["x", "y", "z", "m", "h", "vx", "vy", "vz", "u",
             "h2ratio", "abHIq", "abhpq", "abeq", "abco"],
    (2, 1): ["listpm"],
    (2, 6): ["spinx", "spiny", "spinz", "angaddx", "angaddy", "angaddz",
             "spinadx", "spinady", "spinadz"],
    (3, 6): ["Erad", "opacity", "Cv", "lambda", "EddingtonFactor"],
    (4, 6): ["Bx", "By", "Bz", "psi"],
    (4, 7): ["divB", "curlBx", "curlBy", "curlBz", "alphaB", "EtaReal", "EtaArtificial"],
}
_FULL_F32 = {4: ["rho", "gradh", "gradsoft", "alpha"], 3: ["rho", "dgrav", "alpha"]}
_SMALL_NAMES = {
    (1, 2): ["iphase"],
    (1, 4): ["iunique"],
    (1, 6): ["x", "y", "z", "m"],
    (1, 7): ["rho", "h", "u"],
    (2, 1): ["listpm"],
    (2, 6): ["m"],
    (3, 7): ["Erad", "Cv"],
    (4, 7): ["Bx", "By", "Bz"],
}
_HEADER_INT_NAMES = ["nparttot", "n1", "n2", "nreassign", "naccrete", "nkill", "nblocks"]


def sniff(path) -> bool:
    """A Fortran dump with valid magic numbers whose identifier is not Phantom's."""
    info = peek_dump(path)
    return bool(info) and "Phantom" not in info["fileident"]


def _positional_name(layout, sub, entry):
    if layout.full:
        if (sub, entry.typecode) == (1, 7):
            n7 = layout.blocks[0][0].nums[6] if layout.blocks else 0
            names = _FULL_F32.get(n7, _FULL_F32[4])
        else:
            names = _FULL_NAMES.get((sub, entry.typecode), [])
    else:
        names = _SMALL_NAMES.get((sub, entry.typecode), [])
    if entry.position < len(names):
        return names[entry.position]
    return f"t{entry.typecode}_{entry.position + 1}"


class _Names:
    """Name -> entry per MPI block for one sub-block (tags or positions)."""

    def __init__(self, layout, sub):
        self.per_block = []
        order = []
        for blk in layout.blocks:
            d = {}
            if len(blk) >= sub:
                for e in blk[sub - 1].arrays:
                    nm = e.tag if layout.tagged else _positional_name(layout, sub, e)
                    d.setdefault(nm, e)
                    if nm not in order:
                        order.append(nm)
            self.per_block.append(d)
        self.order = order

    def __contains__(self, name):
        return name in self.order


def _read(layout, names, sub, name, blocks=None):
    parts = []
    for b, blk in enumerate(layout.blocks):
        if blocks is not None and b not in blocks:
            continue
        n = blk[sub - 1].n if len(blk) >= sub else 0
        if n == 0:
            continue
        e = names.per_block[b].get(name)
        if e is None:
            raise SnapshotError(layout.path, f"block {b + 1}, sub-block {sub}, array {name!r}",
                                f"the array in every MPI block; missing in block {b + 1}")
        parts.append(layout.records.read_array(e.record, e.dtype, e.n))
    if not parts:
        return np.zeros(0)
    return np.concatenate(parts) if len(parts) > 1 else parts[0]


def _header(layout, tag, typecode, position):
    """Header value by tag (tagged files) or by position in its type section."""
    if layout.tagged and tag in layout.header:
        v = layout.header[tag]
        return v[0] if isinstance(v, list) else v
    vals = layout.header_by_type.get(typecode, [])
    if not layout.tagged and position < len(vals):
        return vals[position]
    return None


def read_sphng(path, *, units=None) -> Snapshot:
    """Open an sphNG dump lazily.

    Parameters
    ----------
    path : str or os.PathLike
    units : dict, optional
        ``{"length", "mass", "time"|"velocity"}`` Quantities replacing the
        udist/umass/utime of the header.

    Returns
    -------
    Snapshot
        ``iphase`` and ``listpm`` have been read; other columns load on demand.
    """
    path = os.fspath(path)
    rf = RecordFile(path)
    L = parse_dump(rf)
    if "Phantom" in L.fileident:
        raise FormatError(path, "record 1, fileident", "an sphNG file identifier; found "
                          f"{L.fileident!r} (a Phantom dump: read it as format 'phantom': --format phantom)")
    if units is not None:
        U = CGSUnits.from_user(units, path)
    else:
        vals = [_header(L, t, 8, i) for i, t in enumerate(("udist", "umass", "utime"))]
        if any(v is None for v in vals):
            raise SnapshotError(path, "header float64 section (udist, umass, utime)",
                                "the cgs units of the run; found "
                                f"{len(L.header_by_type.get(8, []))} float64 header values."
                                " Pass units={'length': ..., 'mass': ..., 'time': ...}")
        U = CGSUnits(*map(float, vals), source="header udist/umass/utime").check(
            path, "header udist/umass/utime")
    gt = _header(L, "gt", 6, 0)
    if gt is None:
        raise SnapshotError(path, "header default real 'gt'", "the simulation time; missing")
    time = float(gt) * U.time

    n1 = _Names(L, 1)
    n2 = _Names(L, 2)
    sub1 = L.sub_n(1)
    ntot = int(sum(sub1))
    nparttot = _header(L, "nparttot", 1, 0)
    if nparttot is not None and int(nparttot) != ntot:
        raise SnapshotError(path, "header 'nparttot' / block headers",
                            f"the sum of sub-block 1 lengths ({ntot}) to equal nparttot "
                            f"({int(nparttot)})")
    for req in ("x", "y", "z", "h") + (("vx", "vy", "vz") if L.full else ()):
        if ntot and req not in n1:
            raise SnapshotError(path, f"sub-block 1 array {req!r}",
                                f"the array; present: {n1.order}")

    # sinks: listpm (per-block, 1-based) and iphase
    iphase = (_read(L, n1, 1, "iphase").astype(np.int64) if "iphase" in n1
              else np.zeros(ntot, np.int64))
    rows = []
    offset = 0
    for b, blk in enumerate(L.blocks):
        nb = blk[0].n
        if len(blk) >= 2 and blk[1].n:
            e = n2.per_block[b].get("listpm")
            if e is None:
                raise SnapshotError(path, f"block {b + 1}, sub-block 2, array 'listpm'",
                                    "the positions of the sinks in sub-block 1; missing")
            lp = L.records.read_array(e.record, e.dtype, e.n).astype(np.int64)
            if lp.size and (lp.min() < 1 or lp.max() > nb):
                raise SnapshotError(path, f"block {b + 1}, sub-block 2, array 'listpm'",
                                    f"positions 1..{nb} (the block's particles); found "
                                    f"{int(lp.min())}..{int(lp.max())}")
            rows.append(lp - 1 + offset)
        offset += nb
    sink_rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    is_pm = (iphase >= 1) & (iphase <= 9)
    if len(np.unique(sink_rows)) != len(sink_rows):
        raise SnapshotError(path, "sub-block 2 'listpm'", "distinct sink positions; "
                            "some repeat")
    if sink_rows.size and not np.all(is_pm[sink_rows]):
        bad = sink_rows[~is_pm[sink_rows]][:5]
        raise SnapshotError(path, "sub-block 1 'iphase' / sub-block 2 'listpm'",
                            f"iphase 1-9 (point mass) at every listpm position; rows "
                            f"{(bad + 1).tolist()} have iphase {iphase[bad].tolist()}")
    if int(is_pm.sum()) != sink_rows.size:
        raise SnapshotError(path, "sub-block 1 'iphase' / sub-block 2 'listpm'",
                            f"as many point masses (iphase 1-9: {int(is_pm.sum())}) as "
                            f"listpm entries ({sink_rows.size})")
    gas_rows = np.nonzero(~is_pm)[0] if sink_rows.size else None
    n_gas = ntot - sink_rows.size

    pmass = None
    if "m" not in n1:
        pmass = _header(L, "pmassinitial", 6, 22)
        if pmass is None or not float(pmass) > 0:
            raise SnapshotError(path, "header 'pmassinitial' (default real 23)",
                                "the particle mass of a small dump without per-particle"
                                f" masses; found {pmass}")
    iunique_max = _header(L, "iuniquemax", 5, 0)
    has_id = "iunique" in n1
    ctx = {"path": path, "L": L, "n1": n1, "n2": n2, "U": U, "pmass": pmass,
           "gas_rows": gas_rows, "sink_rows": sink_rows, "iuniquemax": iunique_max}

    gplan = _plan(n1, has_id, full_vel=all(t in n1 for t in ("vx", "vy", "vz")))
    gplan["accreted"] = ("accreted",)
    splan = dict(gplan)
    for k in ("accreted", "rho", "u"):
        splan.pop(k, None)
    splan = {("r_acc" if k == "h" else k): v for k, v in splan.items()}
    if all(t in n2 for t in ("spinx", "spiny", "spinz")):
        splan["spin"] = ("spin",)
    meta = {"code": "sphNG", "fileident": L.fileident, "tagged": L.tagged,
            "full_dump": L.full, "byte_order": "little" if L.endian == "<" else "big",
            "real_bytes": L.real_size, "int_bytes": L.int_size, "nblocks": L.nblocks,
            "time_code": float(gt), "header": dict(L.header),
            "header_by_type": {k: v for k, v in L.header_by_type.items()},
            "gas_arrays": n1.order, "sink_arrays": n2.order,
            "h_convention": "h as in sphNG: kernel support 2h"}
    if not has_id:
        meta["ids_note"] = "no iunique array: particles have no persistent ids"
    gas = ParticleSet("gas", n_gas, list(gplan), loader=_Loader(ctx, "gas", gplan),
                      source=path)
    sinks = ParticleSet("sinks", int(sink_rows.size), list(splan) if sink_rows.size else [],
                        loader=_Loader(ctx, "sinks", splan), source=path)
    return Snapshot(time, gas, sinks, units=U.describe(), meta=meta, path=path,
                    format=FORMAT_NAME)


def _plan(n1, has_id, full_vel):
    plan = {}
    if has_id:
        plan["id"] = ("id",)
    plan["pos"] = ("vec", ("x", "y", "z"), "length")
    if full_vel:
        plan["vel"] = ("vec", ("vx", "vy", "vz"), "velocity")
    plan["mass"] = ("mass",)
    plan["h"] = ("abs", "h", "length")
    if "rho" in n1:
        plan["rho"] = ("scalar", "rho", "density")
    if "u" in n1:
        plan["u"] = ("scalar", "u", "energy_per_mass")
    if "iphase" in n1:
        plan["iphase"] = ("int", "iphase")
    used = {"iunique", "x", "y", "z", "vx", "vy", "vz", "m", "h", "rho", "u", "iphase"}
    for nm in n1.order:
        if nm not in used:
            plan["raw_" + nm] = ("raw", nm)
    return plan


class _Loader:
    """Reads one column of sub-block 1 (split into gas/sinks) on demand."""

    def __init__(self, ctx, kind, plan):
        self.c, self.kind, self.plan = ctx, kind, plan

    def _col(self, name):
        c = self.c
        arr = _read(c["L"], c["n1"], 1, name)
        rows = c["gas_rows"] if self.kind == "gas" else c["sink_rows"]
        return arr if rows is None else arr[rows]

    def __call__(self, name):
        c = self.c
        U = c["U"]
        spec = self.plan[name]
        op = spec[0]
        if op == "vec":
            return np.column_stack([self._col(t).astype(np.float64)
                                    for t in spec[1]]) * U.factor(spec[2])
        if op == "scalar":
            return self._col(spec[1]).astype(np.float64) * U.factor(spec[2])
        if op == "abs":
            return np.abs(self._col(spec[1]).astype(np.float64)) * U.factor(spec[2])
        if op == "int":
            return self._col(spec[1]).astype(np.int64)
        if op == "raw":
            return self._col(spec[1])
        if op == "accreted":
            return self._col("iphase") < 0
        if op == "mass":
            if c["pmass"] is not None and "m" not in c["n1"]:
                n = len(self._col("x"))
                m = np.full(n, float(c["pmass"]))
            else:
                m = self._col("m").astype(np.float64)
            if self.kind == "sinks" and "m" in c["n2"]:
                m = _read(c["L"], c["n2"], 2, "m").astype(np.float64)
            return m * U.mass
        if op == "id":
            ids = self._col("iunique").astype(np.int64)
            mx = c["iuniquemax"]
            if mx is not None and ids.size and (ids.min() < 1 or ids.max() > int(mx)):
                raise SnapshotError(c["path"], "sub-block 1 'iunique'",
                                    f"ids in 1..iuniquemax={int(mx)}; found "
                                    f"{int(ids.min())}..{int(ids.max())}")
            return ids
        if op == "spin":
            return np.column_stack([_read(c["L"], c["n2"], 2, t).astype(np.float64)
                                    for t in ("spinx", "spiny", "spinz")]) * U.angmom
        raise KeyError(name)


#: Our columns per kind (`registry.absent_columns`): required (``vel`` too
#: in full dumps) and optional.
COLUMNS = {"gas": (("pos", "mass", "h"), ("id", "vel", "rho", "u")),
           "sinks": (("pos", "mass"), ("id", "vel", "r_acc", "spin"))}

register(Format(FORMAT_NAME, sniff, read_sphng,
                "sphNG binary dump, untagged (2007-2014) or tagged (2014-)",
                exclusive=True, container="binary", columns=COLUMNS))
