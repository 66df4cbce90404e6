"""A snapshot series as the chapter 5-6 table functions need it.

The table functions of `clustertrace` (reservoirs, timescales, properties,
maps) expect every snapshot to have sink ``id``\\ s, gas that is still gas, and
(for binding energies) a gas ``u`` column.  Dumps of other codes do not always
give these:

- Phantom sinks carry no ids: the history stage's reconstruction gives each
  sink row of each snapshot a persistent id (``sink_ids`` table: ``snapshot,
  row, sink_id``), which the view attaches as the ``id`` column;
- Phantom and sphNG keep accreted gas in the arrays (flagged ``accreted``,
  frozen where it was accreted); the view shows only live gas (not
  ``accreted``, not ``dead``), so maps, densities and the gas around a
  cluster never include particles that are already inside a sink;
- isothermal Phantom runs store no ``u``: the view gives u = RK2 (the header's
  3/2 c_s^2, Phantom's thermal energy per mass of isothermal gas) converted to
  code units [(pc/Myr)^2], so that E_th of the reservoirs is the isothermal
  thermal energy.  Without either, ``u`` stays absent.

Columns stay lazy: a column of the view is read from the file when first
asked for, masked (only when some rows are not live: otherwise the view's
column is the file's array itself, not a copy), and the file's copy
released, so the view holds no more than one copy of what was asked for.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from clustertrace.core import units as cu
from clustertrace.core.snapshot import ParticleSet


def isothermal_u(snap):
    """Thermal energy per mass of an isothermal Phantom dump [(pc/Myr)^2], or None.

    Phantom writes ``RK2`` = 3/2 polyk = 3/2 c_s^2 (code units) in the header
    of isothermal runs (``ieos`` = 1); with the header's ``udist`` [cm] and
    ``utime`` [s] it converts to (pc/Myr)^2.
    """
    hdr = snap.meta.get("header", {}) if isinstance(snap.meta, dict) else {}
    rk2, udist, utime = hdr.get("RK2"), hdr.get("udist"), hdr.get("utime")
    if hdr.get("ieos") != 1 or not rk2 or not udist or not utime:
        return None
    v_code_cgs = float(cu.VELOCITY.to("cm/s"))
    return float(rk2) * (float(udist) / float(utime)) ** 2 / v_code_cgs**2


def _live_mask(gas):
    """Rows of gas that are still gas (not accreted, not dead); None when every
    row is (no flag column, or no flag set), so that the view's columns are the
    file's arrays rather than masked copies."""
    live = None
    for flag in ("accreted", "dead"):
        if flag in gas:
            gone = np.asarray(gas[flag], dtype=bool)
            live = ~gone if live is None else live & ~gone
            gas.release(flag)
    if live is not None and live.all():
        return None
    return live


class _MaskedLoader:
    """Loader of a ParticleSet view: the file's column, masked; the file's copy released."""

    def __init__(self, base, mask):
        self.base, self.mask = base, mask

    def __call__(self, name):
        arr = self.base[name]
        out = arr if self.mask is None else arr[self.mask]
        self.base.release(name)
        return out


def view_snapshot(snap, *, sink_ids=None, live_only=True, u_fallback=True):
    """A `Snapshot` with live gas only, sink ids attached and ``u`` when derivable.

    Parameters
    ----------
    snap : Snapshot
    sink_ids : (n_sinks,) int array, optional
        Persistent id of each sink row (from the reconstruction), replacing the
        file's ids (whose numbering the reconstructed history does not use);
        checked against the sink count.  Without it, the file's ids or 1..n.
    live_only : bool
        Drop accreted and dead gas rows.
    u_fallback : bool
        Add ``u`` from `isothermal_u` when the file has none.

    Returns
    -------
    Snapshot
        Same time, path, meta and events; lazily loaded columns.
    """
    gas = snap.gas
    mask = _live_mask(gas) if live_only and len(gas) else None
    n_gas = len(gas) if mask is None else int(mask.sum())
    cols = [c for c in gas.columns if c not in ("accreted", "dead")]
    data = {}
    if u_fallback and "u" not in gas.columns and n_gas:
        u = isothermal_u(snap)
        if u is not None:
            data["u"] = np.full(n_gas, u)
    gview = ParticleSet("gas", n_gas, cols, loader=_MaskedLoader(gas, mask), data=data,
                        source=gas.source)
    sinks = snap.sinks
    sdata = {}
    if sink_ids is not None:
        ids = np.asarray(sink_ids, dtype=np.int64)
        if len(ids) != len(sinks):
            raise ValueError(f"{snap.path}: the history stage gives {len(ids)} sink "
                             f"ids for this snapshot but it has {len(sinks)} sinks")
        sdata["id"] = ids
    elif "id" not in sinks.columns and len(sinks):
        sdata["id"] = np.arange(1, len(sinks) + 1, dtype=np.int64)
    sview = ParticleSet("sinks", len(sinks), list(sinks.columns), loader=_MaskedLoader(
        sinks, None), data=sdata, source=sinks.source)
    return snap.with_particles(gas=gview, sinks=sview)


class SeriesView(Sequence):
    """A series whose snapshots are `view_snapshot`\\ s (see the module doc).

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
    sink_id_table : pandas.DataFrame, optional
        ``snapshot, row, sink_id`` (reconstruction), for files without sink ids.
    """

    def __init__(self, series, sink_id_table=None):
        self.series = series
        self.times = np.asarray(series.times if hasattr(series, "times")
                                else [s.time for s in series], dtype=float)
        self._ids = {}
        if sink_id_table is not None and len(sink_id_table):
            t = pd.DataFrame(sink_id_table).sort_values(["snapshot", "row"])
            for k, g in t.groupby("snapshot"):
                self._ids[int(k)] = g["sink_id"].to_numpy(np.int64)

    def __len__(self):
        return len(self.series)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(len(self))[i]]
        k = range(len(self))[i]
        return view_snapshot(self.series[k], sink_ids=self._ids.get(k))

    def sink_ids(self, k, n):
        """Persistent ids of the ``n`` sink rows of snapshot ``k`` (None: the file's)."""
        ids = self._ids.get(int(k))
        if ids is None:
            return None
        if len(ids) != n:
            raise ValueError(f"snapshot {k}: the history stage gives {len(ids)} sink ids "
                             f"but the file has {n} sinks")
        return ids
