"""Which sink is which from one snapshot to the next (files without sink ids).

Phantom and sphNG dumps carry no persistent sink ids: `match_sinks` ties the
sinks of a snapshot to those of the previous one (position predicted from
the velocity, mass never decreasing; merged sinks by slot), `find_mergers`
finds the sinks absorbed between two snapshots, `chain_ids` is the one rule
that gives ids along a series and `sink_identities` applies it to a whole
series (used by the accretion reconstruction, the tracer and the potential
data alike).  `SinkTracks` ties the high-cadence sink time series of
Phantom's ``.sink`` files to the snapshots' sinks.  Code units (pc, Msun, Myr).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from .core.errors import SnapshotError
from .core.hermite import sample_track

__all__ = ["match_sinks", "find_mergers", "merged_mask", "sink_velocities",
           "accretion_radii", "SinkTracks", "chain_ids", "sink_identities",
           "MERGER_COLUMNS"]

#: Columns of the merger table of `find_mergers`.
MERGER_COLUMNS = ["pair", "t_start", "t_end", "sink_id", "into", "mass", "flagged"]


def match_sinks(a, b, *, pos_tol=3.0, max_tol=30.0, order_penalty=5.0, mass_tol=1e-9):
    """Match the sinks of snapshot ``b`` to those of the earlier snapshot ``a``.

    Merged sinks (``merged`` column: Phantom tags a sink absorbed by another
    with a negative mass and keeps it in its array slot) are matched by
    slot: row j of ``b`` to row j of ``a``.  The other ("live") sinks are
    matched among themselves.  The position test uses both the forward
    prediction ``x_a + v_a dt`` and the symmetric one (``x_a + v_a dt/2``
    against ``x_b - v_b dt/2``, exact to second order in dt), in units of
    ``max(r_acc, |v_a| dt)``.  Pairs must have a non-decreasing mass and a
    distance below ``max_tol``.  The array order (which Phantom and our
    solver preserve) is the prior: it is accepted outright when every kept
    sink passes ``pos_tol``; otherwise a minimum-cost assignment decides,
    with ``order_penalty`` added to every pairing that breaks the order.

    Parameters
    ----------
    a, b : Snapshot
    pos_tol, max_tol : float
        Distance thresholds (see above) [1].
    order_penalty : float
        Cost of breaking the array order, in the same scaled distance units.
    mass_tol : float
        Relative mass drop tolerated [1].

    Returns
    -------
    numpy.ndarray of int
        For each sink of ``b``, the row of the same sink in ``a``, or -1 for a
        new sink.
    """
    nA, nB = len(a.sinks), len(b.sinks)
    out = np.full(nB, -1, dtype=np.int64)
    if nA == 0 or nB == 0:
        return out
    gA, gB = merged_mask(a.sinks), merged_mask(b.sinks)
    slot = np.nonzero(gB[:min(nA, nB)])[0]
    out[slot] = slot                               # merged sinks keep their slot
    taken = np.zeros(nA, bool)
    taken[slot] = True
    la = np.nonzero(~gA & ~taken)[0]
    lb = np.nonzero(~gB)[0]
    if len(la) == 0 or len(lb) == 0:
        return out
    dt = b.time - a.time
    pa, va, ma = a.sinks["pos"][la], sink_velocities(a.sinks)[la], a.sinks["mass"][la]
    pb, vb, mb = b.sinks["pos"][lb], sink_velocities(b.sinks)[lb], b.sinks["mass"][lb]
    ra = accretion_radii(a.sinks)[la]
    scale = np.maximum(ra, np.linalg.norm(va, axis=1) * abs(dt)) + 1e-30
    fwd = np.linalg.norm((pa + va * dt)[:, None, :] - pb[None, :, :], axis=2)
    mid = np.linalg.norm((pa + 0.5 * va * dt)[:, None, :]
                         - (pb - 0.5 * vb * dt)[None, :, :], axis=2)
    d = np.minimum(fwd, mid) / scale[:, None]
    mass_ok = mb[None, :] >= ma[:, None] * (1 - mass_tol) - 1e-300
    k = min(len(la), len(lb))
    diag = np.arange(k)
    if len(lb) >= len(la) and np.all((d[diag, diag] <= pos_tol) & mass_ok[diag, diag]):
        out[lb[:len(la)]] = la
        return out
    ok = (d <= max_tol) & mass_ok
    off = np.ones(d.shape)
    off[diag, diag] = 0.0
    cost = np.where(ok, d + order_penalty * off, 1e9)
    rows, cols = linear_sum_assignment(cost)
    good = cost[rows, cols] < 1e9
    out[lb[cols[good]]] = la[rows[good]]
    return out


def find_mergers(a, b, match, *, mass_tol=0.05):
    """Sinks of ``a`` absorbed by another sink by the time of ``b``.

    A live sink of ``a`` merged when its row in ``b`` is flagged ``merged``
    (Phantom) or when no sink of ``b`` matches it (codes that remove merged
    sinks).  Its survivor is the live, matched sink of ``b`` nearest to where
    the absorbed one was predicted to be (``x_a + v_a dt``) among those whose
    mass grew by at least ``(1 - mass_tol)`` of the absorbed mass (momentum
    and mass are conserved in a merger; Phantom puts the survivor at the
    centre of mass).

    Parameters
    ----------
    a, b : Snapshot
    match : ndarray
        From `match_sinks`.
    mass_tol : float
        Relative slack on the mass test [1].

    Returns
    -------
    list of (int, int, float)
        ``(row in a, survivor row in b or -1, absorbed mass [Msun])``.
    """
    nA = len(a.sinks)
    if nA == 0:
        return []
    gA, gB = merged_mask(a.sinks), merged_mask(b.sinks)
    matched_to = np.full(nA, -1, np.int64)
    ok = match >= 0
    matched_to[match[ok]] = np.nonzero(ok)[0]
    gone = [i for i in range(nA) if not gA[i]
            and (matched_to[i] < 0 or gB[matched_to[i]])]
    if not gone:
        return []
    live = np.nonzero(ok & ~gB)[0]
    dt = b.time - a.time
    growth = np.zeros(len(b.sinks))
    growth[live] = b.sinks["mass"][live] - a.sinks["mass"][match[live]]
    out = []
    for i in gone:
        m = float(abs(a.sinks["mass"][i]))
        x = a.sinks["pos"][i] + sink_velocities(a.sinks)[i] * dt
        able = live[growth[live] >= (1 - mass_tol) * m]
        if len(able) == 0:
            out.append((i, -1, m))
            continue
        j = int(able[np.argmin(np.linalg.norm(b.sinks["pos"][able] - x, axis=1))])
        growth[j] -= m                              # one budget per absorbed sink
        out.append((i, j, m))
    return out


def merged_mask(s):
    """Rows of a sink set that are merged sinks (Phantom keeps an absorbed
    sink in its slot, flagged ``merged``): bool (M,); all False without the column."""
    n = len(s)
    if "merged" in s:
        return np.asarray(s["merged"], bool).reshape(n)
    return np.zeros(n, bool)


def sink_velocities(s):
    """Sink velocities [pc/Myr], zeros when the file has none (small dumps)."""
    return s["vel"] if "vel" in s else np.zeros((len(s), 3))


def accretion_radii(s):
    """Accretion radii [pc]; merged sinks (whose radius Phantom may set to -1)
    get the largest live radius (they accrete nothing)."""
    if "r_acc" in s:
        r = np.abs(np.asarray(s["r_acc"], dtype=float))
        live = ~merged_mask(s)
        if np.all(r[live] > 0):
            if (~live).any():
                r = r.copy()
                r[~live] = r[live].max() if live.any() else 1.0
            return r
    raise SnapshotError(s.source, "/sinks/r_acc", "positive accretion radii of the sinks "
                        "(needed to reconstruct accretion)")


class SinkTracks:
    """Sink paths between snapshots from a finely sampled sink time series.

    Parameters
    ----------
    table : DataFrame
        ``sink_id, time, x, y, z, vx, vy, vz`` in code units, e.g. from
        `clustertrace.io.phantom_sinkfile.read_phantom_sinkfile`.
    match_tol : float
        A sink row of a snapshot is tied to the track whose position at the
        snapshot time lies within ``match_tol * r_acc`` (nearest one).

    Between samples the path is a cubic Hermite on the samples' positions and
    velocities; before a track's first sample (a sink not yet born) it is
    held at that sample.  Rows with no track keep the default path.
    """

    def __init__(self, table, *, match_tol=0.1):
        self.match_tol = float(match_tol)
        self._tracks = {}
        for sid, tr in table.sort_values(["sink_id", "time"]).groupby("sink_id"):
            self._tracks[int(sid)] = (tr["time"].to_numpy(),
                                      tr[["x", "y", "z"]].to_numpy(),
                                      tr[["vx", "vy", "vz"]].to_numpy())
        self.n_tied = 0
        self.n_untied = 0

    def at(self, sid, times):
        """Positions (K, 3) of track ``sid`` at ``times`` [Myr]."""
        return sample_track(*self._tracks[sid], times)

    def tie(self, snap):
        """Track id of each sink row of ``snap`` (-1 when none is close)."""
        n = len(snap.sinks)
        out = np.full(n, -1, np.int64)
        if n == 0 or not self._tracks:
            return out
        ids = [k for k, (t, _, _) in self._tracks.items()
               if t[0] <= snap.time + 1e-9 * max(1.0, abs(snap.time)) and t[-1] >= snap.time]
        if not ids:
            self.n_untied += n
            return out
        P = np.array([self.at(k, [snap.time])[0] for k in ids])
        d = np.linalg.norm(snap.sinks["pos"][:, None, :] - P[None], axis=2)
        r = accretion_radii(snap.sinks)
        cost = np.where(d <= self.match_tol * r[:, None], d, 1e9)
        rows, cols = linear_sum_assignment(cost)
        ok = cost[rows, cols] < 1e9
        out[rows[ok]] = np.asarray(ids)[cols[ok]]
        self.n_tied += int(ok.sum())
        self.n_untied += n - int(ok.sum())
        return out

    def paths_for(self, snap):
        """The ``paths(j, times)`` callable of `assign_accretion` for ``snap``."""
        tied = self.tie(snap)

        def paths(j, times):
            return None if tied[j] < 0 else self.at(int(tied[j]), times)
        return paths


def chain_ids(match, prev_ids, next_id):
    """Ids of the sinks of a snapshot from `match_sinks` against the previous
    one: a matched sink keeps its id, a new one takes the next free id.

    Returns (ids, next free id).  The one rule of sink identity, used by
    `reconstruct` and `sink_identities` alike.
    """
    ids = np.empty(len(match), np.int64)
    for j, m in enumerate(match):
        if m >= 0:
            ids[j] = prev_ids[m]
        else:
            ids[j] = next_id
            next_id += 1
    return ids, next_id


def sink_identities(series, *, pos_tol=3.0):
    """Persistent sink ids for a series whose files carry none (Phantom, sphNG).

    The same identity as `reconstruct` gives (`match_sinks` between
    consecutive snapshots, `chain_ids`), without the accretion history: the
    sinks of the first snapshot are 1..n in array order, a matched sink keeps
    its id, a new one takes the next.  Only the sink columns are read.

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
        Consecutive snapshots in time order.
    pos_tol : float
        Distance threshold of `match_sinks` [1].

    Returns
    -------
    list of numpy.ndarray of int64
        For each snapshot, the id of each sink row (merged sinks that a code
        keeps in their slot keep their id).
    """
    out, prev, prev_ids, next_id = [], None, None, 1
    for k in range(len(series)):
        cur = series[k]
        if prev is not None and not cur.time > prev.time:
            raise SnapshotError(cur.path or "<snapshot>", "time",
                                f"times increasing along the series; {cur.time} after "
                                f"{prev.time}")
        if prev is None:
            ids = np.arange(1, len(cur.sinks) + 1, dtype=np.int64)
            next_id = len(ids) + 1
        else:
            ids, next_id = chain_ids(match_sinks(prev, cur, pos_tol=pos_tol), prev_ids,
                                      next_id)
        out.append(ids)
        prev, prev_ids = cur, ids
    return out
