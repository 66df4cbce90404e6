"""Accretion history of a run: which gas went into which sink, and when (thesis 5.2).

`AccretionHistory` is built from one tidy table, one row per gas particle
that ended up in a sink:

===============  ======  ==================================================
column           unit    meaning
===============  ======  ==================================================
gas_id                   gas particle id
sink_id                  the sink it became part of
time             Myr     accretion time (creation time for creation members)
mass             Msun    its mass (NaN if unknown)
at_creation              True if it went into the sink at creation
is_protosink             True if it was the protosink of that sink
confidence               1 for exact logs; a reconstruction may give less
x, y, z          pc      position just before accretion (NaN if unknown)
vx, vy, vz       pc/Myr  velocity just before accretion (NaN if unknown)
===============  ======  ==================================================

plus a per-sink creation table (``sink_id, protosink_id, time,
n_members``).  `AccretionHistory.from_events` builds both from the exact
`~clustertrace.core.snapshot.EventLog` of our runs; a reconstructed history (e.g.
from Phantom dumps) gives ``AccretionHistory(table, creation)`` with at least
``gas_id, sink_id, time`` and ideally ``confidence``.

All look-ups are vectorised (sorted id arrays and ``searchsorted``).
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from .ids import rows_of

__all__ = ["AccretionHistory"]


TABLE_UNITS = {"gas_id": "", "sink_id": "", "time": "Myr", "mass": "Msun",
               "at_creation": "", "is_protosink": "", "confidence": "",
               "x": "pc", "y": "pc", "z": "pc", "vx": "pc/Myr", "vy": "pc/Myr",
               "vz": "pc/Myr"}
SINK_UNITS = {"sink_id": "", "protosink_id": "", "t_form": "Myr", "n_members": "",
              "m_creation": "Msun", "m_accreted": "Msun", "m_final": "Msun",
              "n_accreted": "", "t_acc_mean": "Myr", "t_acc_last": "Myr",
              "confidence_min": ""}
_POSVEL = ["x", "y", "z", "vx", "vy", "vz"]


def _mass_lookup(gas_ids, gas_mass):
    if gas_mass is None:
        return np.full(len(gas_ids), np.nan)
    if np.isscalar(gas_mass):
        return np.full(len(gas_ids), float(gas_mass))
    s = gas_mass if isinstance(gas_mass, pd.Series) else pd.Series(dict(gas_mass))
    return s.reindex(np.asarray(gas_ids)).to_numpy(dtype=float)


class AccretionHistory:
    """Per-gas and per-sink accretion history.

    Parameters
    ----------
    table : pandas.DataFrame
        One row per accreted gas particle; columns ``gas_id, sink_id, time``
        required, the others of the module table optional (``mass`` from
        ``gas_mass`` if absent, ``confidence`` 1, ``at_creation`` inferred as
        time within 1e-9 Myr of the sink's formation time, ``is_protosink``
        from ``creation``).  A gas id listed twice keeps its earliest row.
    creation : pandas.DataFrame, optional
        ``sink_id, protosink_id, time`` (and optionally ``n_members``).
        Default: each sink's formation time is its earliest accretion time and
        its protosink unknown (-1).
    gas_mass : float or mapping gas_id -> mass, optional
        Masses for rows without a ``mass`` column or with NaN mass.

    Attributes
    ----------
    table : pandas.DataFrame
        The tidy per-gas table sorted by gas id (``attrs["units"]`` set).
    sinks : pandas.DataFrame
        Per sink, indexed by ``sink_id``: ``protosink_id, t_form, n_members,
        m_creation, m_accreted, m_final, n_accreted, t_acc_mean, t_acc_last,
        confidence_min``.
    """

    def __init__(self, table, creation=None, *, gas_mass=None):
        t = pd.DataFrame(table).copy()
        for c in ("gas_id", "sink_id", "time"):
            if c not in t:
                raise ValueError(f"accretion table needs a {c!r} column")
        t["gas_id"] = t["gas_id"].astype(np.int64)
        t["sink_id"] = t["sink_id"].astype(np.int64)
        t["time"] = t["time"].astype(float)
        t = t[t["sink_id"] >= 0]          # unassigned rows of a reconstruction
        if "mass" not in t:
            t["mass"] = _mass_lookup(t["gas_id"], gas_mass)
        elif gas_mass is not None:
            miss = t["mass"].isna().to_numpy()
            if miss.any():
                t.loc[miss, "mass"] = _mass_lookup(t["gas_id"][miss], gas_mass)
        if "confidence" not in t:
            t["confidence"] = 1.0
        for c in _POSVEL:
            if c not in t:
                t[c] = np.nan
        t = t.sort_values(["gas_id", "time"], kind="stable")
        t = t.drop_duplicates("gas_id", keep="first").reset_index(drop=True)

        if creation is None or len(creation) == 0:
            g = t.groupby("sink_id")["time"].min()
            cr = pd.DataFrame({"sink_id": g.index.to_numpy(np.int64),
                               "protosink_id": np.full(len(g), -1, np.int64),
                               "time": g.to_numpy(float)})
        else:
            cr = pd.DataFrame(creation).copy()
            cr["sink_id"] = cr["sink_id"].astype(np.int64)
            cr["protosink_id"] = cr.get("protosink_id", -1)
            cr["protosink_id"] = cr["protosink_id"].astype(np.int64)
            cr = cr.drop_duplicates("sink_id", keep="first")
        cr = cr.set_index("sink_id").sort_index()
        tform = cr["time"].reindex(t["sink_id"]).to_numpy(float)
        if "at_creation" not in t:
            t["at_creation"] = np.abs(t["time"].to_numpy() - tform) <= 1e-9
        t["at_creation"] = t["at_creation"].fillna(False).astype(bool)
        if "is_protosink" not in t:
            pid = cr["protosink_id"].reindex(t["sink_id"]).fillna(-1).to_numpy(np.int64)
            t["is_protosink"] = t["gas_id"].to_numpy() == pid
        t["is_protosink"] = t["is_protosink"].fillna(False).astype(bool)
        cols = list(TABLE_UNITS) + [c for c in t.columns if c not in TABLE_UNITS]
        self.table = t[cols]
        self.table.attrs["units"] = dict(TABLE_UNITS)
        self._creation = cr
        self._index()

    # -- construction --------------------------------------------------------
    @classmethod
    def from_events(cls, events, *, gas_mass=None):
        """Build from an exact `EventLog` (creation members + accretion rows).

        Parameters
        ----------
        events : EventLog
            Joined logs of a run (``series.events()``).
        gas_mass : float or mapping gas_id -> mass, optional
            Masses of creation members (the creation log does not hold them).
            Accretion rows carry their own mass.
        """
        cr = events.creation
        mem = events.creation_members.merge(
            cr[["sink_id", "protosink_id", "time"]], on="sink_id", how="left")
        mem = pd.DataFrame({
            "gas_id": mem["gas_id"].to_numpy(np.int64),
            "sink_id": mem["sink_id"].to_numpy(np.int64),
            "time": mem["time"].to_numpy(float),
            "mass": _mass_lookup(mem["gas_id"], gas_mass),
            "at_creation": True,
            "is_protosink": (mem["gas_id"] == mem["protosink_id"]).to_numpy(),
            "confidence": 1.0})
        acc = events.accretion.copy()
        acc["at_creation"] = False
        acc["is_protosink"] = False
        acc["confidence"] = 1.0
        table = pd.concat([mem, acc], ignore_index=True)
        return cls(table, cr, gas_mass=gas_mass)

    @classmethod
    def from_reconstruction(cls, recon, *, time="t_end", gas_mass=None):
        """Build from a reconstructed history (`clustertrace.reconstruct`).

        Parameters
        ----------
        recon : object with ``accretion`` and ``formation`` DataFrames
            ``accretion``: ``gas_id, sink_id`` (-1 = unassigned, dropped),
            ``t_start, t_end`` (the snapshot interval) or ``time``, and
            optionally ``mass, x, y, z, confidence``; ``formation``:
            ``sink_id, t_form, protosink_id``.
        time : {"t_end", "t_start", "mid"}
            Which time of the interval is the accretion time (default the
            end: the first snapshot where the particle is gone, so that
            "still gas at t" agrees with the snapshots).
        gas_mass : float or mapping, optional
            Masses where ``mass`` is missing.
        """
        acc = recon.accretion.copy()
        if "time" not in acc:
            if time == "mid":
                acc["time"] = 0.5 * (acc["t_start"] + acc["t_end"])
            else:
                acc["time"] = acc[time]
        acc = acc[acc["sink_id"] >= 0]
        keep = [c for c in acc.columns if c in TABLE_UNITS]
        fm = getattr(recon, "formation", None)
        cr = None
        if fm is not None and len(fm):
            cr = pd.DataFrame({"sink_id": fm["sink_id"].to_numpy(np.int64),
                               "protosink_id": fm.get("protosink_id", pd.Series(
                                   -1, index=fm.index)).fillna(-1).to_numpy(np.int64),
                               "time": fm["t_form"].to_numpy(float)})
        return cls(acc[keep], cr, gas_mass=gas_mass)

    @classmethod
    def from_series(cls, series, *, events=None):
        """Build from a series with event logs; creation-member masses are
        read from the first snapshot (gas id -> mass).  ``events``: the
        series' joined logs when already read (``series.events()``)."""
        ev = series.events() if events is None else events
        if ev is None:
            raise ValueError("the series has no event logs; build the history "
                             "from a reconstructed accretion table instead")
        snap = series[0]
        gm = None
        if len(snap.gas):
            # only the logged gas ids are ever looked up: a mass series of those
            # (not of every particle, whose index hash table would be several
            # times the id and mass columns)
            gid = np.asarray(snap.gas["id"], np.int64)
            logged = np.concatenate([ev.creation_members["gas_id"].to_numpy(np.int64),
                                     ev.accretion["gas_id"].to_numpy(np.int64)])
            sel = rows_of(gid, logged)
            gm = pd.Series(np.asarray(snap.gas["mass"], float)[sel], index=gid[sel])
            del gid
            snap.gas.release()
        return cls.from_events(ev, gas_mass=gm)

    # -- internal index --------------------------------------------------------
    def _index(self):
        t = self.table
        self._gid = t["gas_id"].to_numpy(np.int64)          # sorted
        self._gsink = t["sink_id"].to_numpy(np.int64)
        self._gtime = t["time"].to_numpy(float)
        # per sink, rows sorted by time; cumulative moments for look-ups
        o = np.lexsort((self._gtime, self._gsink))
        self._ssink = self._gsink[o]
        self._stime = self._gtime[o]
        m = t["mass"].to_numpy(float)[o]
        m = np.where(np.isfinite(m), m, 0.0)
        self._cm0 = np.concatenate([[0.0], np.cumsum(m)])
        self._cm1 = np.concatenate([[0.0], np.cumsum(m * self._stime)])
        self._cm2 = np.concatenate([[0.0], np.cumsum(m * self._stime**2)])
        self._sink_ids = np.unique(self._ssink)
        self._sstart = np.searchsorted(self._ssink, self._sink_ids, side="left")
        self._send = np.searchsorted(self._ssink, self._sink_ids, side="right")
        # per-sink summary
        g = t.groupby("sink_id")
        cr = self._creation
        ids = np.union1d(self._sink_ids, cr.index.to_numpy(np.int64))
        mc = t[t["at_creation"]].groupby("sink_id")["mass"].sum()
        nc = t[t["at_creation"]].groupby("sink_id").size()
        ma = t[~t["at_creation"]].groupby("sink_id")["mass"].sum()
        na = t[~t["at_creation"]].groupby("sink_id").size()
        mw = (t["mass"] * t["time"]).groupby(t["sink_id"]).sum() / g["mass"].sum()
        s = pd.DataFrame(index=pd.Index(ids, name="sink_id"))
        s["protosink_id"] = cr["protosink_id"].reindex(ids).fillna(-1).astype(np.int64)
        s["t_form"] = cr["time"].reindex(ids).astype(float)
        s["n_members"] = nc.reindex(ids).fillna(0).astype(np.int64)
        s["m_creation"] = mc.reindex(ids).fillna(0.0)
        s["m_accreted"] = ma.reindex(ids).fillna(0.0)
        s["m_final"] = s["m_creation"] + s["m_accreted"]
        s["n_accreted"] = na.reindex(ids).fillna(0).astype(np.int64)
        s["t_acc_mean"] = mw.reindex(ids)
        s["t_acc_last"] = g["time"].max().reindex(ids)
        s["confidence_min"] = g["confidence"].min().reindex(ids)
        s.attrs["units"] = dict(SINK_UNITS)
        self.sinks = s

    # -- per gas ---------------------------------------------------------------
    def __len__(self):
        return len(self._gid)

    def __repr__(self):
        return (f"<AccretionHistory: {len(self)} accreted gas particles, "
                f"{len(self.sinks)} sinks>")

    def lookup(self, gas_ids):
        """Sink and accretion time of each gas id.

        Parameters
        ----------
        gas_ids : (N,) array_like of int

        Returns
        -------
        sink_id : (N,) int64 ndarray
            -1 for gas never accreted.
        t_acc : (N,) float ndarray
            Accretion time [Myr]; NaN for gas never accreted.
        """
        q = np.asarray(gas_ids, dtype=np.int64)
        sid = np.full(q.shape, -1, dtype=np.int64)
        tac = np.full(q.shape, np.nan)
        if len(self._gid) and q.size:
            j = np.searchsorted(self._gid, q)
            np.minimum(j, len(self._gid) - 1, out=j)      # in place: one N-array less
            hit = self._gid[j] == q
            j = j[hit]
            sid[hit] = self._gsink[j]
            tac[hit] = self._gtime[j]
        return sid, tac

    def remaining(self, gas_ids, t):
        """Boolean mask: gas that is still gas at ``t`` and will be accreted later."""
        sid, tac = self.lookup(gas_ids)
        return (sid >= 0) & (tac > t)

    def flags(self, gas_ids):
        """``at_creation`` and ``is_protosink`` flags of each gas id (False if never accreted)."""
        q = np.asarray(gas_ids, dtype=np.int64)
        a = np.zeros(q.shape, bool)
        p = np.zeros(q.shape, bool)
        if len(self._gid) and q.size:
            j = np.clip(np.searchsorted(self._gid, q), 0, len(self._gid) - 1)
            hit = self._gid[j] == q
            a[hit] = self.table["at_creation"].to_numpy()[j[hit]]
            p[hit] = self.table["is_protosink"].to_numpy()[j[hit]]
        return a, p

    # -- per sink --------------------------------------------------------------
    def members(self, sink_id):
        """Gas ids that made up ``sink_id`` at creation (protosink included)."""
        t = self.table
        return t.loc[(t["sink_id"] == sink_id) & t["at_creation"], "gas_id"].to_numpy()

    def accreted(self, sink_id):
        """Rows of everything ``sink_id`` accreted after creation, by time."""
        t = self.table
        return t[(t["sink_id"] == sink_id) & ~t["at_creation"]].sort_values("time")

    def gas_of(self, sink_ids):
        """Rows of all gas (creation + accretion) of the given sinks."""
        return self.table[self.table["sink_id"].isin(np.asarray(list(sink_ids)))]

    def formation_time(self, sink_ids):
        """Formation time of each sink [Myr] (NaN if unknown)."""
        return self.sinks["t_form"].reindex(np.asarray(sink_ids, dtype=np.int64)).to_numpy(float)

    def final_mass(self, sink_ids):
        """Total mass of gas the sink ever received [Msun] (its conserved mass)."""
        return self.sinks["m_final"].reindex(np.asarray(sink_ids, dtype=np.int64)).to_numpy(float)

    def protosink_ids(self, sink_ids):
        """Gas id of each sink's protosink (-1 if unknown)."""
        return self.sinks["protosink_id"].reindex(
            np.asarray(sink_ids, dtype=np.int64)).fillna(-1).to_numpy(np.int64)

    def sink_moments(self, sink_ids, t, *, raw=False):
        """Mass of gas each sink holds at time ``t`` and its accretion-time moments.

        Parameters
        ----------
        sink_ids : (N,) array_like of int
        t : float
            Time [Myr]; gas with accretion time <= t counts.
        raw : bool
            Return the raw moments (sum m, sum m t, sum m t^2) instead.

        Returns
        -------
        mass : (N,) ndarray
            Sum of accreted masses up to t [Msun].
        mean : (N,) ndarray
            Mass-weighted mean accretion time [Myr] (the sink's star
            formation time; NaN if it holds nothing).
        var : (N,) ndarray
            Mass-weighted variance of the accretion times [Myr^2].
        """
        q = np.asarray(sink_ids, dtype=np.int64)
        m0 = np.zeros(q.shape)
        m1 = np.zeros(q.shape)
        m2 = np.zeros(q.shape)
        if len(self._sink_ids) and q.size:
            j = np.clip(np.searchsorted(self._sink_ids, q), 0, len(self._sink_ids) - 1)
            hit = self._sink_ids[j] == q
            lo, hi = self._sstart[j[hit]], self._send[j[hit]]
            # index of first row of that sink with time > t
            # rows of a sink are sorted by time, so those with time <= t are a
            # prefix: count them exactly (O(rows), one pass per call)
            c = np.concatenate([[0], np.cumsum(self._stime <= t)])
            k = lo + (c[hi] - c[lo])
            m0[hit] = self._cm0[k] - self._cm0[lo]
            m1[hit] = self._cm1[k] - self._cm1[lo]
            m2[hit] = self._cm2[k] - self._cm2[lo]
        if raw:
            return m0, m1, m2
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(m0 > 0, m1 / m0, np.nan)
            var = np.where(m0 > 0, np.clip(m2 / m0 - mean**2, 0.0, None), np.nan)
        return m0, mean, var

    def accreted_mass(self, sink_ids, t):
        """Mass each sink holds at ``t`` from the history [Msun]."""
        return self.sink_moments(sink_ids, t)[0]
