"""Accretion history reconstructed from particle identity between snapshots.

Phantom and sphNG dumps flag accreted gas (negative h, ``iphase`` < 0) but do
not say which sink took it, and Phantom sinks carry no ids.  From
consecutive snapshots this module reconstructs

1. **sink identity** (`match_sinks`): sinks of snapshot B are matched to
   those of A using the array order (Phantom appends new sinks and never
   reorders), checked against the position predicted from A's velocity and
   against mass continuity (a sink's mass never drops without a merger);
   when the order check fails, an optimal assignment on the same cost
   decides.  Unmatched sinks of B are new.  **Mergers** (`find_mergers`):
   a sink of A flagged ``merged`` in B (Phantom keeps an absorbed sink in
   its slot with a negative mass) or unmatched in B (codes that remove it)
   was absorbed by the nearest sink whose mass grew by at least its mass;
   that mass is taken off the survivor's budget (it is not gas) and the
   merger is listed in ``Reconstruction.mergers``.
2. **sink formation** : the formation time (``t_form`` when the file gives
   it, else the middle of the interval) and the **protosink**: of the gas
   assigned to the new sink in its first interval, the densest (``rho`` as
   last seen: the solvers form a sink on its densest particle), or, without
   densities, the one nearest the new sink's position traced back to
   ``t_form``.
3. **which sink accreted each gas particle** that became accreted between
   A and B (`assign_accretion`).  Sink paths: cubic Hermite between their A
   and B states (masses linear); new sinks traced back linearly from B to
   ``t_form`` and held there before.  Gas paths: flagged gas (Phantom,
   sphNG) is frozen where it was accreted; gas that vanished from the
   arrays (our format, GIZMO) starts from its last-seen state and falls in
   the softened gravity of the sinks on their paths (``vanished_path=
   "sinks"``; or ``"ballistic"``, ``"frozen"``).  A candidate sink must
   pass within ``(1 + tol) * r_acc`` of the particle's path (``(1 +
   tol_new) * r_acc`` for a sink born in the interval, which sits at the
   centre of mass of its gas, not on the protosink).  Each sink's mass
   growth fixes how many particles it took (``dm / m_particle`` when
   masses are equal, else a mass capacity); the particles are then assigned
   to sink "slots" by a minimum-cost assignment
   (`scipy.optimize.linear_sum_assignment`) with cost ``(d_min / r_acc)^2``
   plus ``w_bind`` times the particle's specific energy relative to the
   sink at the closest approach (in units of G M / r_acc), minus
   ``w_rule`` for the sink the solvers' accretion rule picks along the
   paths (`_rule_choice`: inside r_in the most bound sink, else the most
   bound sink if within r_acc, bound and with j^2 < G M r_acc; failing
   that, the new sink it is near at its birth).  Ambiguous particles
   (inside two accretion radii) thus go where the rule and the budget
   need them.  Particles no candidate can take are left unassigned
   (``sink_id = -1``).

Confidence of one assignment: ``w_best / sum(w)`` over its candidate sinks
with ``w = exp(-(d/r_acc)^2 / (2 * 0.25^2))``; 1 when only one sink could
have taken it.  The budget report gives, per snapshot pair and sink, the
mass growth, the mass assigned, and the fraction explained.

Gas that vanishes from the arrays (our format, GIZMO) counts as accreted;
a sampled sink time series (Phantom ``.sink``, `SinkTracks`) can replace the
sink paths between snapshots; `validate_reconstruction` scores the whole
against a series with exact event logs.

Everything is in code units (pc, Msun, Myr).  Only the columns ``id``,
``pos``, ``vel``, ``mass``, ``accreted`` (and ``rho``) of gas and ``pos``,
``vel``, ``mass``, ``r_acc`` (and ``r_in``, ``t_form``, ``merged`` when
present) of sinks are read.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from .core import units as cu
from .core.errors import SnapshotError
from .core.hermite import hermite_position, hermite_velocity, sample_track
from .core.snapshot import Snapshot

ACCRETION_COLUMNS = ["gas_id", "sink_id", "t_start", "t_end", "mass", "x", "y", "z",
                     "rho", "vanished", "d_over_racc", "n_candidates", "confidence"]
BUDGET_COLUMNS = ["pair", "t_start", "t_end", "sink_id", "new", "merged", "dm", "absorbed",
                  "m_assigned", "explained", "n_expected", "n_assigned", "mean_confidence"]
MERGER_COLUMNS = ["pair", "t_start", "t_end", "sink_id", "into", "mass", "flagged"]
FORMATION_COLUMNS = ["sink_id", "snapshot", "t_form", "t_form_known", "protosink_id",
                     "m_first"]
#: Below this fraction of the sinks' mass growth assigned to gas particles
#: (`Reconstruction.assigned_fraction`) a reconstructed history is reported with
#: a warning (the pipeline summary: ``workflows.figures_stage.ASSIGNED_WARNING``).
ASSIGNED_WARNING = 0.95
#: (particle, sink, sample) triples handled at once by `_rule_choice` (memory bound:
#: about 150 bytes per triple in its temporaries).
_RULE_BLOCK = 1 << 14
#: (particle, sink, sample) triples per block of `assign_accretion`: the gas paths
#: and closest approaches of one block of particles at a time (about 70 bytes per
#: triple), so that its memory does not grow with the particles of an interval.
_PAIR_BLOCK = 1 << 15
#: Softening of the sinks' gravity on vanished gas (``vanished_path="sinks"``)
#: [r_acc]: the gas is accreted before it gets this close, so the value hardly
#: matters (0.05-1 changed the validation numbers by at most 0.5 % of the mass).
_SOFTENING = 0.25


@dataclass
class Reconstruction:
    """Result of `reconstruct` (pandas tables, code units).

    Attributes
    ----------
    sinks : DataFrame
        ``snapshot, row, sink_id``: the persistent id of every sink row of
        every snapshot.
    formation : DataFrame
        One row per sink: ``sink_id, snapshot`` (first seen), ``t_form``
        [Myr], ``t_form_known`` (True when read from the file), ``protosink_id``
        (gas id), ``m_first`` [Msun] (mass when first seen).
    accretion : DataFrame
        One row per accreted gas particle: ``gas_id, sink_id`` (-1 when
        unassigned), ``t_start, t_end`` (the interval) [Myr], ``mass``
        [Msun], accretion position ``x, y, z`` [pc] (for ``vanished`` gas,
        removed from the arrays rather than flagged: its last-seen position),
        ``rho`` [Msun/pc^3] (density there; NaN when the file has none),
        ``vanished``, ``d_over_racc`` (closest approach to the chosen sink,
        or to the nearest when unassigned, [r_acc]), ``n_candidates``,
        ``confidence``.
    budget : DataFrame
        Per pair and sink: ``new``, ``merged`` (absorbed by another sink;
        accretes nothing), ``dm`` (mass growth), ``absorbed`` (of it, the
        mass of sinks it absorbed), ``m_assigned``, ``explained`` (=
        m_assigned / (dm - absorbed)), ``n_expected``, ``n_assigned``,
        ``mean_confidence``.
    mergers : DataFrame
        One row per sink absorbed by another (`find_mergers`): ``pair,
        t_start, t_end`` (the interval), ``sink_id``, ``into`` (the
        survivor, -1 if none could take its mass), ``mass`` [Msun],
        ``flagged`` (True: the file flags it merged, as Phantom; False: it
        vanished from the arrays).
    meta : dict
        The parameters of the call.
    """

    sinks: pd.DataFrame
    formation: pd.DataFrame
    accretion: pd.DataFrame
    budget: pd.DataFrame
    mergers: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=MERGER_COLUMNS))
    meta: dict = field(default_factory=dict)

    def accreted_by(self):
        """``gas_id -> sink_id`` as a pandas Series (assigned particles only)."""
        a = self.accretion[self.accretion["sink_id"] >= 0]
        return pd.Series(a["sink_id"].to_numpy(), index=a["gas_id"].to_numpy())

    def assigned_fraction(self):
        """Fraction of the sinks' mass growth from gas that is assigned to gas particles.

        ``sum(m_assigned) / sum(dm - absorbed)`` over the budget rows whose gas
        growth is positive (mass a sink absorbed in a sink merger is not gas);
        None when no sink grew.  Low values mean the snapshots are too far
        apart for the reconstruction (gas accreted and moved on, or taken
        where no sink path passes): below `ASSIGNED_WARNING` the pipeline
        summary and ``clustertrace info --history`` warn.
        """
        b = self.budget
        if not len(b):
            return None
        gas = b["dm"].to_numpy(float) - b["absorbed"].to_numpy(float)
        grow = float(gas[gas > 0].sum())
        return float(b["m_assigned"].to_numpy(float).sum()) / grow if grow > 0 else None


# ---------------------------------------------------------------- sinks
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
    gA, gB = _merged(a.sinks), _merged(b.sinks)
    slot = np.nonzero(gB[:min(nA, nB)])[0]
    out[slot] = slot                               # merged sinks keep their slot
    taken = np.zeros(nA, bool)
    taken[slot] = True
    la = np.nonzero(~gA & ~taken)[0]
    lb = np.nonzero(~gB)[0]
    if len(la) == 0 or len(lb) == 0:
        return out
    dt = b.time - a.time
    pa, va, ma = a.sinks["pos"][la], _vel(a.sinks)[la], a.sinks["mass"][la]
    pb, vb, mb = b.sinks["pos"][lb], _vel(b.sinks)[lb], b.sinks["mass"][lb]
    ra = _racc(a.sinks)[la]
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
    gA, gB = _merged(a.sinks), _merged(b.sinks)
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
        x = a.sinks["pos"][i] + _vel(a.sinks)[i] * dt
        able = live[growth[live] >= (1 - mass_tol) * m]
        if len(able) == 0:
            out.append((i, -1, m))
            continue
        j = int(able[np.argmin(np.linalg.norm(b.sinks["pos"][able] - x, axis=1))])
        growth[j] -= m                              # one budget per absorbed sink
        out.append((i, j, m))
    return out


#: Gas columns `assign_accretion` reads only for the accreted rows (released after).
_HEAVY_GAS = ("pos", "vel", "mass", "rho")


def _release_columns(pset, names):
    """Free the loaded columns ``names`` of a file-backed ParticleSet (in-memory
    sets keep theirs: they could not be read again)."""
    if getattr(pset, "_loader", None) is not None:
        for c in names:
            if c in pset:
                pset.release(c)


def _merged(s):
    n = len(s)
    if "merged" in s:
        return np.asarray(s["merged"], bool).reshape(n)
    return np.zeros(n, bool)


def _vel(s):
    return s["vel"] if "vel" in s else np.zeros((len(s), 3))


def _racc(s):
    """Accretion radii [pc]; merged sinks (whose radius Phantom may set to -1)
    get the largest live radius (they accrete nothing)."""
    if "r_acc" in s:
        r = np.abs(np.asarray(s["r_acc"], dtype=float))
        live = ~_merged(s)
        if np.all(r[live] > 0):
            if (~live).any():
                r = r.copy()
                r[~live] = r[live].max() if live.any() else 1.0
            return r
    raise SnapshotError(s.source, "/sinks/r_acc", "positive accretion radii of the sinks "
                        "(needed to reconstruct accretion)")


def _sink_paths(a, b, match, s, paths):
    """Positions, velocities and masses of the sinks of ``b`` along the interval.

    Old sinks follow the cubic Hermite curve through their A and B states,
    their mass growing linearly from A's to B's.  A sink born in the interval
    moves on a straight line back from B to its birth time ``t_form`` (the
    interval's start when unknown) and is held there before; its mass is B's
    from birth on and 0 before.  ``paths`` (see `assign_accretion`) replaces
    positions where it gives them (velocities then by finite differences).

    Returns
    -------
    pos, vel : (nB, K, 3) ndarray
        [pc], [pc/Myr].
    mass : (nB, K) ndarray
        [Msun].
    born : (nB, K) ndarray of bool
        True where the sink exists.
    """
    t0, t1 = a.time, b.time
    dt = t1 - t0
    nB, K = len(b.sinks), len(s)
    pb, vb, mb = b.sinks["pos"], _vel(b.sinks), b.sinks["mass"]
    pos = np.empty((nB, K, 3))
    vel = np.empty((nB, K, 3))
    mass = np.empty((nB, K))
    born = np.ones((nB, K), bool)
    times = t0 + s * dt
    old = match >= 0
    if old.any():
        ia = match[old]
        pa, va, ma = a.sinks["pos"][ia], _vel(a.sinks)[ia], a.sinks["mass"][ia]
        sk = s[None, :, None]
        pos[old] = hermite_position(pa[:, None], va[:, None], pb[old][:, None],
                                    vb[old][:, None], dt, sk)
        vel[old] = hermite_velocity(pa[:, None], va[:, None], pb[old][:, None],
                                    vb[old][:, None], dt, sk)
        mass[old] = ma[:, None] + (mb[old] - ma)[:, None] * s[None, :]
    if (~old).any():
        tf = np.full(nB, t0)
        if "t_form" in b.sinks:
            tf = np.clip(b.sinks["t_form"], t0, t1)
        tt = np.maximum(times[None, :], tf[:, None])             # before birth: at birth
        new = ~old
        pos[new] = pb[new][:, None, :] + vb[new][:, None, :] * (tt[new] - t1)[:, :, None]
        vel[new] = vb[new][:, None, :]
        born[new] = times[None, :] >= tf[new][:, None] - 1e-12 * max(1.0, abs(t1))
        mass[new] = np.where(born[new], mb[new][:, None], 0.0)
    if paths is not None:
        for j in range(nB):
            pj = paths(j, times)
            if pj is not None:
                pos[j] = pj
                vel[j] = np.gradient(pj, times, axis=0) if K > 1 else vb[j]
    return pos, vel, mass, born


def _gas_paths(xp, vp, nf, s, dt, mode, spos, smass, soft, G):
    """Paths of the accreted gas along the interval: (N, K, 3) positions and velocities.

    The first ``nf`` particles are flagged accreted (frozen where they were
    accreted, Phantom/sphNG): held at their position with their velocity.
    The others vanished from the arrays and start from their last-seen state
    in A: ``mode="frozen"`` holds them, ``"ballistic"`` moves them on
    straight lines, ``"sinks"`` integrates them (kick-drift-kick on the
    sample grid) in the softened point-mass gravity of the sinks
    (``spos`` (nB, K, 3), ``smass`` (nB, K), softening ``soft`` (nB,) [pc]).
    """
    N, K = len(xp), len(s)
    pos = np.repeat(xp[:, None, :], K, axis=1)
    vel = np.repeat(vp[:, None, :], K, axis=1)
    nv = N - nf
    if nv == 0 or mode == "frozen":
        return pos, vel
    if mode == "ballistic" or len(smass) == 0 or K < 2:
        pos[nf:] += vp[nf:, None, :] * (s * dt)[None, :, None]
        return pos, vel

    def accel(x, k):
        d = spos[None, :, k, :] - x[:, None, :]                  # (nv, nB, 3)
        r2 = np.einsum("ijk,ijk->ij", d, d) + soft[None, :] ** 2
        return G * np.einsum("ij,ijk->ik", smass[None, :, k] / r2**1.5, d)

    h = np.diff(s) * dt
    x, v = xp[nf:].copy(), vp[nf:].copy()
    acc = accel(x, 0)
    for k in range(K - 1):
        v_half = v + 0.5 * h[k] * acc
        x = x + h[k] * v_half
        acc = accel(x, k + 1)
        v = v_half + 0.5 * h[k] * acc
        pos[nf:, k + 1], vel[nf:, k + 1] = x, v
    return pos, vel


def _rule_choice(ppos, pvel, spos, svel, smass, born, r_out, r_in, G, new=None,
                 r_new=None):
    """The sink the solvers' accretion rule would pick, and when (sample index).

    At each sample, in time order, a particle is taken by the most bound sink
    (lowest e = |dv|^2/2 - G M/r) among those within ``r_in`` if any; else
    by the most bound sink overall if it lies within ``r_out``, e < 0 and
    |dx x dv|^2 < G M r_out (Bate et al. 1995; sphNG, our solver; Phantom
    is alike).  Failing that, at the first sample where a sink of ``new``
    (bool, (nB,)) exists, gas within ``r_new`` [pc] of it formed it (the
    nearest such new sink).  Returns (N,) arrays ``sink`` (-1: never) and
    ``sample``.
    """
    N, K = ppos.shape[:2]
    nB = len(smass)
    sink = np.full(N, -1, np.int64)
    when = np.full(N, -1, np.int64)
    if nB == 0 or N == 0:
        return sink, when
    at_birth = None
    if new is not None and np.any(new):
        at_birth = np.zeros((nB, K), bool)
        at_birth[np.arange(nB), np.argmax(born, axis=1)] = True
        at_birth &= np.asarray(new, bool)[:, None]
    step = max(1, _RULE_BLOCK // (nB * K))
    for c0 in range(0, N, step):
        sl = slice(c0, min(N, c0 + step))
        n = sl.stop - sl.start
        dx = ppos[sl, None, :, :] - spos[None, :, :, :]            # (n, nB, K, 3)
        dv = pvel[sl, None, :, :] - svel[None, :, :, :]
        r = np.sqrt(np.einsum("ijkl,ijkl->ijk", dx, dx))
        with np.errstate(divide="ignore", invalid="ignore"):
            e = 0.5 * np.einsum("ijkl,ijkl->ijk", dv, dv) - G * smass[None] / r
        e = np.where(born[None], e, np.inf)
        inner = born[None] & (r < r_in[None, :, None])
        has_in = inner.any(axis=1)                                 # (n, K)
        s_in = np.argmin(np.where(inner, e, np.inf), axis=1)
        s_best = np.argmin(e, axis=1)                              # (n, K)
        ii, kk = np.meshgrid(np.arange(n), np.arange(K), indexing="ij")
        rb, eb = r[ii, s_best, kk], e[ii, s_best, kk]
        jv = np.cross(dx[ii, s_best, kk], dv[ii, s_best, kk])     # only for the best sink
        jb = np.einsum("ijk,ijk->ij", jv, jv)
        ok = ((rb < r_out[s_best]) & (eb < 0)
              & (jb < G * smass[s_best, kk] * r_out[s_best]))
        take = has_in | ok
        choice = np.where(has_in, s_in, s_best)
        if at_birth is not None:
            near = at_birth[None] & (r < r_new[None, :, None])      # (n, nB, K)
            formed = near.any(axis=1) & ~take
            choice = np.where(formed, np.argmin(np.where(near, r, np.inf), axis=1),
                              choice)
            take = take | formed
        first = np.argmax(take, axis=1)
        hit = take[np.arange(n), first]
        rows = np.arange(sl.start, sl.stop)[hit]
        sink[rows] = choice[np.arange(n), first][hit]
        when[rows] = first[hit]
    return sink, when


def _pair_costs(ppos, pvel, spos, svel, smass, born, mb, rb, slack, dead, escale, w_bind,
                G):
    """Closest approach, candidacy and cost of each (particle, sink) pair of a block.

    ``ppos, pvel`` (n, K, 3): the particles' paths; the sinks' paths as
    `_sink_paths` gives them (``smass``/``born`` zeroed for merged sinks).
    Returns ``q`` (n, nB): closest approach [r_acc]; ``cand`` (n, nB): the
    sink passes within ``slack * r_acc`` and is live; ``cost`` (n, nB):
    ``q^2 + w_bind * clip(e / (G M / r_acc), -10, 10)``, ``e`` the specific
    energy of the particle relative to the sink at the closest approach (the
    sink's mass there; a new sink's mass at B).  Per particle, independent of
    the other particles of the block.
    """
    n, nB = len(ppos), len(mb)
    d = np.linalg.norm(ppos[:, None, :, :] - spos[None, :, :, :], axis=3)   # (n, nB, K)
    kmin = np.argmin(d, axis=2)
    dmin = np.take_along_axis(d, kmin[:, :, None], axis=2)[:, :, 0]
    del d
    ar = np.arange(n)
    q = dmin / rb[None, :]
    cand = (q <= slack[None, :]) & ~dead[None, :]
    rows = ar[:, None]
    cols = np.arange(nB)[None, :]
    dv = pvel[rows, kmin] - svel[cols, kmin]
    m_at = np.where(born[cols, kmin], smass[cols, kmin], mb[None, :])
    with np.errstate(divide="ignore"):
        eb = (0.5 * np.sum(dv ** 2, axis=2)
              - G * m_at / np.maximum(dmin, 1e-12 * rb[None, :]))
    return q, cand, q**2 + w_bind * np.clip(eb / escale[None, :], -10, 10)


def _capacitated_assignment(ei, ej, cost, cap, n, *, tol=1e-12):
    """Minimum-cost assignment of particles to sinks of limited capacity.

    Particle ``ei[e]`` may go to sink ``ej[e]`` at ``cost[e]`` (the candidate
    pairs only, sorted by particle then sink); sink ``j`` takes at most
    ``cap[j]`` particles, a particle at most one sink.  The answer has the
    largest number of particles assigned and, among those, the least total
    cost: the optimum of `_slot_assignment_dense` (one column per slot, a
    large cost off the candidate pairs, `scipy.optimize.linear_sum_assignment`)
    without its particles x slots matrix.

    Successive shortest paths (min-cost flow) on the residual graph contracted
    to the sinks: a path enters sink j with its cheapest unassigned candidate
    (``entry``) and may move a particle assigned to k on to j at ``c_ij - c_ik``
    (``W[k, j]``, the cheapest such move, kept in heaps); Bellman-Ford over
    the sinks finds the cheapest path to a sink with room, which is applied;
    until no unassigned particle can be placed.  Memory O(pairs + sinks^2),
    time O(assigned x (sinks^2 x path length)).  ``tol``: improvements
    smaller than it are ignored (round-off; costs are of order 1).

    Returns
    -------
    (n,) ndarray of int64
        Sink of each particle, -1 when unassigned.
    """
    import heapq

    assign = np.full(n, -1, np.int64)
    cap = np.asarray(cap, np.int64)
    M = len(cap)
    keep = cap[ej] > 0 if len(ej) else np.zeros(0, bool)
    ei, ej, cost = ei[keep], ej[keep], np.asarray(cost, float)[keep]
    if not len(ei):
        return assign
    pstart = np.searchsorted(ei, np.arange(n + 1))            # a particle's pairs
    o = np.lexsort((ei, cost, ej))                            # per sink, cheapest first
    s_part, s_cost = ei[o], cost[o]
    sstart = np.searchsorted(ej[o], np.arange(M + 1))
    ptr = sstart[:-1].copy()
    entry = np.full(M, np.inf)
    entry_p = np.full(M, -1, np.int64)

    def advance(j):
        p = ptr[j]
        while p < sstart[j + 1] and assign[s_part[p]] >= 0:
            p += 1
        ptr[j] = p
        if p < sstart[j + 1]:
            entry[j], entry_p[j] = s_cost[p], s_part[p]
        else:
            entry[j], entry_p[j] = np.inf, -1

    for j in range(M):
        advance(j)
    W = np.full((M, M), np.inf)
    heaps = [dict() for _ in range(M)]          # heaps[k][j]: (c_ij - c_ik, i), i in k
    load = np.zeros(M, np.int64)

    def place(i, k):
        assign[i] = k
        a, b = pstart[i], pstart[i + 1]
        ck = cost[a:b][ej[a:b] == k][0]
        for j, c in zip(ej[a:b].tolist(), cost[a:b].tolist()):
            if j != k:
                heapq.heappush(heaps[k].setdefault(j, []), (c - ck, int(i)))

    def refresh(k):
        for j, h in heaps[k].items():
            while h and assign[h[0][1]] != k:
                heapq.heappop(h)
            W[k, j] = h[0][0] if h else np.inf

    ar = np.arange(M)
    while True:
        D = entry.copy()
        pred = np.full(M, -1, np.int64)
        for _ in range(M):
            via = D[:, None] + W
            k = np.argmin(via, axis=0)
            best = via[k, ar]
            better = best < D - tol
            if not better.any():
                break
            D[better] = best[better]
            pred[better] = k[better]
        Dfree = np.where(load < cap, D, np.inf)
        t = int(np.argmin(Dfree))
        if not np.isfinite(Dfree[t]):
            break
        moves, j, seen = [], t, {t}
        while pred[j] >= 0:
            k = int(pred[j])
            if k in seen:                                     # a negative cycle
                raise RuntimeError("capacitated assignment: negative cycle in the "
                                   "residual graph (round-off beyond tol)")
            seen.add(k)
            moves.append((heaps[k][j][0][1], j))
            j = k
        p = int(entry_p[j])
        for i, to in moves:
            place(i, to)
        place(p, j)
        load[t] += 1
        a, b = pstart[p], pstart[p + 1]
        for jj in ej[a:b].tolist():
            advance(jj)
        for k in seen:
            refresh(k)
    return assign


def _slot_assignment_dense(ei, ej, cost, cap, n, big=1e6):
    """The reference of `_capacitated_assignment`: one column per slot of each
    sink, ``big`` off the candidate pairs, `linear_sum_assignment` on the dense
    (particles x slots) matrix (the method before the streamed one; memory
    8 n sum(cap) bytes, so for tests and small cases)."""
    cap = np.asarray(cap, np.int64)
    M = len(cap)
    chosen = np.full(n, -1, np.int64)
    slot_sink = np.repeat(np.arange(M), cap)
    if not len(slot_sink) or not n:
        return chosen
    full = np.full((n, M), big)
    full[ei, ej] = cost
    C = full[:, slot_sink]
    rows_, cols_ = linear_sum_assignment(C)
    ok = C[rows_, cols_] < big
    chosen[rows_[ok]] = slot_sink[cols_[ok]]
    return chosen


# ------------------------------------------------------------ accretion
def assign_accretion(a, b, match, sink_ids_b, *, tol=0.05, tol_new=0.5, nsamp=33,
                     w_bind=0.1, w_rule=1.0, paths=None, vanished_path="sinks",
                     absorbed=None, G=cu.G, release=False):
    """Assign the gas accreted between snapshots ``a`` and ``b`` to sinks of ``b``.

    Parameters
    ----------
    a, b : Snapshot
    match : ndarray
        From `match_sinks`.
    sink_ids_b : ndarray
        Persistent id of each sink of ``b``.
    tol : float
        Relative slack on the accretion radius [1].
    tol_new : float
        Relative slack on the accretion radius of a sink born in the interval
        [1]: the sink sits at the centre of mass of the gas it formed from,
        which lies within r_acc of the protosink (not of the centre of mass).
    nsamp : int
        Samples along each sink trajectory.
    w_bind : float
        Weight of the binding-energy term in the cost [1].
    w_rule : float
        Cost bonus [1] for the sink the accretion rule picks along the
        particle's path (`_rule_choice`; disable with 0).
    paths : callable, optional
        ``paths(j, times) -> (K, 3)`` positions of sink row ``j`` of ``b`` at
        ``times`` [Myr], or None when it has no better path (see
        `SinkTracks`); replaces the Hermite/linear path for those sinks.
    vanished_path : {"sinks", "ballistic", "frozen"}
        Path of gas that vanished from the arrays, from its last-seen state
        in ``a``: in the gravity of the sinks (default), straight, or held.
    absorbed : (nB,) ndarray, optional
        Mass each sink of ``b`` absorbed in sink mergers in the interval
        [Msun] (`find_mergers`); it is not gas to assign.  Merged sinks of
        ``b`` accrete nothing.
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    release : bool
        Free the file-backed gas columns ``pos, vel, mass, rho`` of ``a``
        once read, and those of ``b`` when no gas vanished (they are read
        again from the file if asked for): what `reconstruct` does while it
        streams a series, so that one snapshot's columns at most are loaded.

    Returns
    -------
    accretion : DataFrame
        Columns `ACCRETION_COLUMNS`.
    budget : DataFrame
        Columns `BUDGET_COLUMNS` (without ``pair``).
    """
    if vanished_path not in ("sinks", "ballistic", "frozen"):
        raise ValueError("vanished_path must be 'sinks', 'ballistic' or 'frozen', "
                         f"got {vanished_path!r}")
    ga, gb = a.gas, b.gas
    ida, idb = ga["id"], gb["id"]
    acc_a = ga["accreted"] if "accreted" in ga else np.zeros(len(ida), bool)
    acc_b = gb["accreted"] if "accreted" in gb else np.zeros(len(idb), bool)
    gone = np.zeros(0, dtype=np.int64)             # rows of a whose id vanished in b
    if not np.array_equal(ida, idb):
        ia = pd.Index(ida)
        pos_in_a = ia.get_indexer(idb)
        if np.any(pos_in_a < 0):
            missing = idb[pos_in_a < 0][:5].tolist()
            raise SnapshotError(b.path or "<b>", "/gas/id", f"every gas id of the later "
                                f"snapshot present in the earlier one; new ids {missing}"
                                " (ids jump: particles created or renumbered)")
        prev_acc = acc_a[pos_in_a]
        present = np.zeros(len(ida), bool)
        present[pos_in_a] = True
        # gas removed from the arrays (our format, GIZMO) counts as accreted,
        # unless it was already flagged accreted in a
        gone = np.nonzero(~present & ~acc_a)[0]
    else:
        prev_acc = acc_a
    if np.any(prev_acc & ~acc_b):
        bad = idb[prev_acc & ~acc_b][:5].tolist()
        raise SnapshotError(b.path or "<b>", "/gas/accreted", "accreted particles to "
                            f"stay accreted; ids {bad} were accreted in {a.path} and are "
                            "not any more")
    new = np.nonzero(acc_b & ~prev_acc)[0]
    t0, t1 = a.time, b.time
    dt = t1 - t0
    nB = len(b.sinks)
    nf = len(new)                                  # flagged (frozen) first, then vanished
    # the rows of the accreted gas, from a (vanished) first and then from b
    # (flagged), so that with ``release`` one snapshot's columns at most are
    # loaded at a time; a's are read only when gas vanished
    ng = len(gone)
    pick_a = {c: (ga[c][gone] if c in ("pos", "mass") or c in ga else None) if ng else None
              for c in _HEAVY_GAS}
    if release:
        _release_columns(ga, _HEAVY_GAS)
    pick_b = {c: gb[c][new] if c in ("pos", "mass") or c in gb else None for c in _HEAVY_GAS}
    if release and not ng:
        # gas is flagged, not removed (Phantom, sphNG): the next interval will not
        # read these rows of b again (it reloads them if it does)
        _release_columns(gb, _HEAVY_GAS)

    def stack(c, shape, fill):
        return np.concatenate([pick_b[c] if pick_b[c] is not None else np.full(
            (nf,) + shape, fill), pick_a[c] if pick_a[c] is not None else np.full(
            (ng,) + shape, fill)])
    xp, mp = stack("pos", (3,), np.nan), stack("mass", (), np.nan)
    vel_p, rho_p = stack("vel", (3,), 0.0), stack("rho", (), np.nan)
    del pick_a, pick_b
    gid = np.concatenate([idb[new], ida[gone]]).astype(np.int64)
    acc = pd.DataFrame({"gas_id": gid,
                        "sink_id": np.full(len(gid), -1, np.int64),
                        "t_start": t0, "t_end": t1, "mass": mp,
                        "x": xp[:, 0], "y": xp[:, 1], "z": xp[:, 2], "rho": rho_p,
                        "d_over_racc": np.nan, "n_candidates": 0, "confidence": 0.0,
                        "vanished": np.arange(len(gid)) >= nf})
    absorbed = np.zeros(nB) if absorbed is None else np.asarray(absorbed, float)
    if nB == 0 or len(gid) == 0:
        return acc[ACCRETION_COLUMNS], _budget(a, b, match, sink_ids_b, acc, absorbed)
    dead = _merged(b.sinks)
    mb, rb = np.where(dead, 0.0, b.sinks["mass"]), _racc(b.sinks)
    r_in = np.asarray(b.sinks["r_in"], float) if "r_in" in b.sinks else np.zeros(nB)
    s = np.linspace(0.0, 1.0, nsamp)
    old = match >= 0
    spos, svel, smass, born = _sink_paths(a, b, match, s, paths)
    smass[dead] = 0.0
    born[dead] = False
    # Streamed over blocks of particles: the paths (flagged particles frozen
    # where they were accreted; vanished ones last seen in a, moving on as
    # ``vanished_path`` says), the closest approaches and the costs of one
    # block at a time; only the candidate pairs (particle, sink) are kept, and
    # the budget-constrained assignment runs on them (`_capacitated_assignment`),
    # never on a particles x slots matrix.
    N = len(gid)
    slack = np.where(old, 1.0 + tol, 1.0 + tol_new)
    escale = np.maximum(G * mb / rb, 1e-300)
    r_out, r_new, soft = rb * (1.0 + tol), rb * (1.0 + tol_new), _SOFTENING * rb
    qmin, wsum = np.empty(N), np.empty(N)
    ncand = np.zeros(N, np.int64)
    n_cand_sink = np.zeros(nB, np.int64)
    pairs = []                                     # per block: (i, j, cost, q, w)
    step = max(1, _PAIR_BLOCK // (nB * nsamp))
    for c0 in range(0, N, step):
        c1 = min(N, c0 + step)
        ppos, pvel = _gas_paths(xp[c0:c1], vel_p[c0:c1], min(max(nf - c0, 0), c1 - c0), s,
                                dt, vanished_path, spos, smass, soft, G)
        q, cand, cost_pair = _pair_costs(ppos, pvel, spos, svel, smass, born, mb, rb, slack,
                                         dead, escale, w_bind, G)
        if w_rule:
            # the rule picks a sink within r_in, r_out or r_new of the path: a
            # candidate, so particles without candidates are left out
            some = np.nonzero(cand.any(axis=1))[0]
            rule, _ = _rule_choice(ppos[some], pvel[some], spos, svel, smass, born, r_out,
                                   r_in, G, new=~old & ~dead, r_new=r_new)
            hit = rule >= 0
            cost_pair[some[hit], rule[hit]] -= w_rule
        del ppos, pvel
        w = np.where(cand, np.exp(-q**2 / (2 * 0.25**2)), 0.0)
        wsum[c0:c1] = w.sum(axis=1)
        qmin[c0:c1] = q.min(axis=1)
        ncand[c0:c1] = cand.sum(axis=1)
        n_cand_sink += cand.sum(axis=0)
        ii, jj = np.nonzero(cand)                  # row-major: sorted by (particle, sink)
        pairs.append((ii + c0, jj, cost_pair[ii, jj], q[ii, jj], w[ii, jj]))
        del q, cand, cost_pair, w
    e_i, e_j, e_cost, e_q, e_w = (np.concatenate([p[k] for p in pairs]) for k in range(5))
    del pairs
    # slots from the mass budget
    dm = mb.copy()
    if old.any():
        dm[old] = mb[old] - a.sinks["mass"][match[old]]
    dm = np.where(dead, 0.0, dm - absorbed)
    mref = float(np.median(mp))
    equal = np.allclose(mp, mref, rtol=1e-6)
    nslots = np.clip(np.rint(dm / mref), 0, None).astype(int)
    # a sink cannot take more slots than candidates; no budget -> no slot
    nslots = np.minimum(nslots, n_cand_sink)
    chosen = _capacitated_assignment(e_i, e_j, e_cost, nslots, N)
    # particles with candidates but no slot left (unequal masses, budget noise):
    # give them to their best candidate so the table says where they most likely went
    if not equal:
        o = np.lexsort((e_j, e_cost, e_i))         # per particle: cheapest, lowest sink
        first = o[np.r_[True, e_i[o][1:] != e_i[o][:-1]]] if len(o) else o
        best = np.full(N, -1, np.int64)
        best[e_i[first]] = e_j[first]
        rest = (chosen < 0) & (ncand > 0)
        chosen[rest] = best[rest]
    has = chosen >= 0
    # the chosen pair's row among the candidate pairs (sorted by particle, sink)
    k = np.searchsorted(e_i * nB + e_j, np.nonzero(has)[0] * nB + chosen[has])
    conf = np.zeros(N)
    conf[has] = e_w[k] / np.where(wsum[has] > 0, wsum[has], 1)
    conf[has & (ncand == 1)] = 1.0
    d_over = qmin.copy()
    d_over[has] = e_q[k]
    acc["sink_id"] = np.where(has, sink_ids_b[np.maximum(chosen, 0)], -1)
    acc["d_over_racc"] = d_over
    acc["n_candidates"] = ncand
    acc["confidence"] = conf
    return acc[ACCRETION_COLUMNS], _budget(a, b, match, sink_ids_b, acc, absorbed)


def _budget(a, b, match, sink_ids_b, acc, absorbed=None):
    nB = len(b.sinks)
    rows = []
    mb = b.sinks["mass"] if nB else np.zeros(0)
    dead = _merged(b.sinks)
    absorbed = np.zeros(nB) if absorbed is None else absorbed
    mref = float(np.median(acc["mass"])) if len(acc) else np.nan
    for j in range(nB):
        if dead[j]:
            dm, ab = 0.0, 0.0
        else:
            dm = mb[j] - (a.sinks["mass"][match[j]] if match[j] >= 0 else 0.0)
            ab = float(absorbed[j])
        mine = acc[acc["sink_id"] == sink_ids_b[j]]
        m_ass = float(mine["mass"].sum())
        gas = dm - ab
        rows.append({"t_start": a.time, "t_end": b.time, "sink_id": int(sink_ids_b[j]),
                     "new": bool(match[j] < 0), "merged": bool(dead[j]), "dm": float(dm),
                     "absorbed": ab, "m_assigned": m_ass,
                     "explained": m_ass / gas if gas > 0 else np.nan,
                     "n_expected": int(round(gas / mref)) if np.isfinite(mref) else 0,
                     "n_assigned": int(len(mine)),
                     "mean_confidence": float(mine["confidence"].mean()) if len(mine) else np.nan})
    return pd.DataFrame(rows, columns=[c for c in BUDGET_COLUMNS if c != "pair"])


# ------------------------------------------------------------ sink tracks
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
        r = _racc(snap.sinks)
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


# ------------------------------------------------------------------ driver
def reconstruct(series, *, tol=0.05, pos_tol=3.0, nsamp=33, sink_tracks=None,
                vanished_path="sinks", **assign_kwargs) -> Reconstruction:
    """Reconstruct sink identities, formation and accretion over a series.

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
        Consecutive snapshots, in time order, whose gas has ``id`` and
        ``accreted`` columns (Phantom with ``iorig``, sphNG).
    tol, pos_tol, nsamp : see `assign_accretion` and `match_sinks`.
    sink_tracks : DataFrame or SinkTracks, optional
        A sink time series sampled between snapshots (Phantom ``.sink``
        files via `clustertrace.io.phantom_sinkfile.read_phantom_sinkfile`):
        sink paths between snapshots follow it instead of the Hermite
        interpolation of the two snapshots' states.
    vanished_path : {"sinks", "ballistic", "frozen"}
        Path of gas that vanished from the arrays between two snapshots
        (treated as accreted): from its last-seen state, falling in the
        sinks' gravity (default), ballistic or held.
    **assign_kwargs
        ``tol_new``, ``w_bind``, ``w_rule``, ``G`` of `assign_accretion`.

    Returns
    -------
    Reconstruction
    """
    snaps = series
    n = len(snaps)
    if sink_tracks is not None and not isinstance(sink_tracks, SinkTracks):
        sink_tracks = SinkTracks(sink_tracks)
    if n < 2:
        raise ValueError("reconstruct needs at least two snapshots")
    sink_rows, formation, accs, budgets, mergers = [], [], [], [], []
    prev = snaps[0]
    prev_ids = np.arange(1, len(prev.sinks) + 1, dtype=np.int64)
    next_id = len(prev.sinks) + 1
    for j in range(len(prev.sinks)):
        formation.append(_formation_row(None, prev, j, prev_ids[j], 0))
    sink_rows += [(0, j, int(prev_ids[j])) for j in range(len(prev.sinks))]
    for k in range(1, n):
        cur = snaps[k]
        if not cur.time > prev.time:
            raise SnapshotError(cur.path or "<snapshot>", "time",
                                f"times increasing along the series; {cur.time} after "
                                f"{prev.time}")
        match = match_sinks(prev, cur, pos_tol=pos_tol)
        ids, next_id = _chain_ids(match, prev_ids, next_id)
        paths = sink_tracks.paths_for(cur) if sink_tracks is not None else None
        absorbed = np.zeros(len(cur.sinks))
        for i, j, m in find_mergers(prev, cur, match):
            mergers.append({"pair": k - 1, "t_start": prev.time, "t_end": cur.time,
                            "sink_id": int(prev_ids[i]),
                            "into": int(ids[j]) if j >= 0 else -1, "mass": m,
                            "flagged": bool(i in set(match[_merged(cur.sinks)].tolist()))})
            if j >= 0:
                absorbed[j] += m
        acc, bud = assign_accretion(prev, cur, match, ids, tol=tol, nsamp=nsamp,
                                    paths=paths, vanished_path=vanished_path,
                                    absorbed=absorbed, release=True, **assign_kwargs)
        bud.insert(0, "pair", k - 1)
        accs.append({c: acc[c].to_numpy(copy=True) for c in ACCRETION_COLUMNS})
        budgets.append(bud)
        for j in np.nonzero((match < 0) & ~_merged(cur.sinks))[0]:
            formation.append(_formation_row(prev, cur, j, ids[j], k, acc))
        del acc
        sink_rows += [(k, j, int(ids[j])) for j in range(len(cur.sinks))]
        prev, prev_ids = cur, ids
    return Reconstruction(
        sinks=pd.DataFrame(sink_rows, columns=["snapshot", "row", "sink_id"]),
        formation=pd.DataFrame(formation, columns=FORMATION_COLUMNS),
        accretion=_concat_columns(accs),
        budget=pd.concat(budgets, ignore_index=True) if budgets else
        pd.DataFrame(columns=BUDGET_COLUMNS),
        mergers=pd.DataFrame(mergers, columns=MERGER_COLUMNS),
        meta={"tol": tol, "pos_tol": pos_tol, "nsamp": nsamp, "n_snapshots": n,
              "sink_tracks": None if sink_tracks is None else
              {"rows_tied": sink_tracks.n_tied, "rows_untied": sink_tracks.n_untied},
              "vanished_path": vanished_path,
              "paths": _paths_of(snaps) if n < 1000 else None})


def _concat_columns(pieces):
    """The accretion table from per-pair dicts of columns, one column at a time
    (each column's pieces freed once joined: the table is not held twice)."""
    if not pieces:
        return pd.DataFrame(columns=ACCRETION_COLUMNS)
    cols = {}
    for c in ACCRETION_COLUMNS:
        cols[c] = np.concatenate([p.pop(c) for p in pieces])
    return pd.DataFrame(cols, columns=ACCRETION_COLUMNS, copy=False)


def _chain_ids(match, prev_ids, next_id):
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
    consecutive snapshots, `_chain_ids`), without the accretion history: the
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
            ids, next_id = _chain_ids(match_sinks(prev, cur, pos_tol=pos_tol), prev_ids,
                                      next_id)
        out.append(ids)
        prev, prev_ids = cur, ids
    return out


def _paths_of(snaps):
    """File of each snapshot (without opening them again when the series knows)."""
    paths = getattr(snaps, "paths", None)
    if paths is not None:
        return list(paths)
    return [getattr(s, "path", None) for s in snaps]


def _formation_row(a, b, j, sid, k, acc=None):
    s = b.sinks
    known = "t_form" in s
    t_form = float(s["t_form"][j]) if known else (b.time if a is None else
                                                  0.5 * (a.time + b.time))
    proto = -1
    if acc is not None and len(acc):
        mine = acc[acc["sink_id"] == sid]
        if len(mine):
            rho = mine["rho"].to_numpy(dtype=float) if "rho" in mine else np.full(len(mine),
                                                                                 np.nan)
            if np.isfinite(rho).any():
                # the solvers form a sink on its densest gas particle
                pick = int(np.nanargmax(rho))
            else:
                back = s["pos"][j] + _vel(s)[j] * (t_form - b.time)
                pick = int(np.argmin(np.linalg.norm(mine[["x", "y", "z"]].to_numpy() - back,
                                                    axis=1)))
            proto = int(mine["gas_id"].to_numpy()[pick])
    return {"sink_id": int(sid), "snapshot": k, "t_form": t_form, "t_form_known": known,
            "protosink_id": proto, "m_first": float(abs(s["mass"][j]))}


def accuracy(recon: Reconstruction, truth) -> dict:
    """Fraction of accreted mass assigned to the right sink.

    Parameters
    ----------
    recon : Reconstruction
    truth : mapping or Series ``gas_id -> true sink_id`` (ids in the
        reconstruction's numbering; map them first if the truth uses others).

    Returns
    -------
    dict
        ``mass_fraction_correct``, ``n``, ``n_correct``, ``n_unassigned``.
    """
    a = recon.accretion
    t = pd.Series(truth)
    true = t.reindex(a["gas_id"].to_numpy()).to_numpy()
    ok = a["sink_id"].to_numpy() == true
    m = a["mass"].to_numpy()
    return {"mass_fraction_correct": float(m[ok].sum() / m.sum()) if m.sum() else np.nan,
            "n": int(len(a)), "n_correct": int(ok.sum()),
            "n_unassigned": int((a["sink_id"] < 0).sum())}


# -------------------------------------------------------------- validation
#: Columns a dump without logs gives and the reconstruction reads.
_GAS_KEEP = ("id", "pos", "vel", "mass", "rho", "h", "accreted")
_SINK_KEEP = ("pos", "vel", "mass", "r_acc", "r_in", "t_form", "merged")


class _Forward:
    """Loader of a stripped ParticleSet: the base column, the base's copy released."""

    def __init__(self, base):
        self.base = base

    def __call__(self, name):
        arr = self.base[name]
        if getattr(self.base, "_loader", None) is not None:
            self.base.release(name)
        return arr


def _strip(snap, drop=("id",)):
    """A lazy view of ``snap`` with only what a dump without logs would give:
    no event logs, no sink ids (nor the sink columns in ``drop``), and only
    the columns the reconstruction reads (`_GAS_KEEP`, `_SINK_KEEP`)."""
    from .core.snapshot import ParticleSet

    g, k = snap.gas, snap.sinks
    gas = ParticleSet("gas", len(g), [c for c in _GAS_KEEP if c in g], loader=_Forward(g),
                      source=g.source)
    sinks = ParticleSet("sinks", len(k), [c for c in _SINK_KEEP if c in k and c not in drop],
                        loader=_Forward(k), source=k.source)
    return Snapshot(snap.time, gas, sinks, path=snap.path,
                    meta={"stripped_from": snap.path, "dropped": list(drop)})


class _Stripped(Sequence):
    """The snapshots ``keep`` of a series, each stripped (`_strip`) when asked for."""

    def __init__(self, series, keep, drop):
        self.series, self.keep, self.drop = series, list(keep), tuple(drop)

    def __len__(self):
        return len(self.keep)

    @property
    def paths(self):
        """Files of the kept snapshots (None for in-memory ones)."""
        sp = getattr(self.series, "paths", None)
        return [sp[i] if sp is not None else None for i in self.keep]

    def __getitem__(self, k):
        return _strip(self.series[self.keep[k]], self.drop)


def _true_history(series, first, last, keep=()):
    """Logged accretions and creations in (t_first, t_last] of a series with logs.

    Returns ``truth`` (indexed by gas id: ``sink_id, mass``; creation members
    included, their masses from the previous snapshot's gas), ``creations``
    (``sink_id, protosink_id, time``) and, for the snapshots ``keep``, their
    times and sink ids (None without an ``id`` column).
    """
    acc_rows, mem_rows, cre_rows = [], [], []
    keep = set(keep)
    kept = {}
    prev = series[first]

    def note(i, snap):
        if i in keep:
            sk = snap.sinks
            kept[i] = (snap.time, np.asarray(sk["id"]) if len(sk) and "id" in sk else None)
    note(first, prev)
    for i in range(first + 1, last + 1):
        s = series[i]
        note(i, s)
        if not s.has_events:
            raise SnapshotError(s.path or "<series>", "/events",
                                "event logs in every snapshot (exact accretion logs)")
        ev = s.events
        acc_rows.append(ev.accretion[["gas_id", "sink_id", "mass"]])
        if len(ev.creation_members):
            mem = ev.creation_members[["gas_id", "sink_id"]].copy()
            mass = pd.Series(np.asarray(prev.gas["mass"], float),
                             index=np.asarray(prev.gas["id"], np.int64))
            mem["mass"] = mass.reindex(mem["gas_id"].to_numpy()).to_numpy()
            mem_rows.append(mem)
            cre_rows.append(ev.creation[["sink_id", "protosink_id", "time"]])
        if getattr(prev.gas, "_loader", None) is not None:
            prev.gas.release()
        prev = s
    rows = acc_rows + mem_rows
    truth = (pd.concat(rows, ignore_index=True) if rows
             else pd.DataFrame({"gas_id": pd.Series(dtype="int64"),
                                "sink_id": pd.Series(dtype="int64"),
                                "mass": pd.Series(dtype="float64")}))
    truth = truth.drop_duplicates("gas_id", keep="first").set_index("gas_id")
    creations = (pd.concat(cre_rows, ignore_index=True) if cre_rows
                 else pd.DataFrame(columns=["sink_id", "protosink_id", "time"]))
    return truth, creations, kept


def _score_creations(recon, creations, sink_map, kept_times):
    """Per true sink created in the span: found, formation time within one
    (kept) snapshot interval, protosink right."""
    inv = {}
    for r, t in sorted(sink_map.items()):
        inv.setdefault(t, r)                       # the first reconstructed id of it
    fm = recon.formation.set_index("sink_id")
    rows = []
    for c in creations.itertuples(index=False):
        r = inv.get(int(c.sink_id))
        k = int(np.searchsorted(kept_times, c.time, side="left"))   # interval (k-1, k]
        width = (kept_times[k] - kept_times[k - 1]) if 0 < k < len(kept_times) else np.nan
        row = {"sink_id": int(c.sink_id), "t_true": float(c.time),
               "protosink_true": int(c.protosink_id), "recon_id": -1, "t_form": np.nan,
               "protosink_id": -1, "interval": width, "found": False,
               "time_right": False, "protosink_right": False}
        if r is not None and r in fm.index and fm.loc[r, "snapshot"] > 0:
            f = fm.loc[r]
            row.update(recon_id=int(r), t_form=float(f["t_form"]),
                       protosink_id=int(f["protosink_id"]), found=True,
                       time_right=bool(abs(float(f["t_form"]) - c.time) <= width),
                       protosink_right=int(f["protosink_id"]) == int(c.protosink_id))
        rows.append(row)
    table = pd.DataFrame(rows, columns=["sink_id", "t_true", "protosink_true", "recon_id",
                                        "t_form", "protosink_id", "interval", "found",
                                        "time_right", "protosink_right"])
    n = len(table)
    frac = (lambda c: float(table[c].mean()) if n else np.nan)
    return {"n_true": n, "n_found": int(table["found"].sum()),
            "n_time_right": int(table["time_right"].sum()),
            "n_protosink_right": int(table["protosink_right"].sum()),
            "fraction_time_right": frac("time_right"),
            "fraction_protosink_right": frac("protosink_right"),
            "fraction_right": float((table["time_right"] & table["protosink_right"]).mean())
            if n else np.nan, "table": table}


def validate_reconstruction(series_with_logs, every=1, *, drop_sink_columns=("id",),
                            **kwargs) -> dict:
    """Score `reconstruct` against a series that logged its accretion exactly.

    The event logs and the sink ids of the series are dropped (views of the
    snapshots, `_strip`, read lazily); the accretion history is
    reconstructed from every ``every``-th snapshot alone (the first and,
    when ``every`` does not divide the series, not the last); the answer is
    compared with the logs.

    Parameters
    ----------
    series_with_logs : SnapshotSeries or sequence of Snapshot
        Snapshots with `EventLog`\\ s (our format) and sink ``id`` columns.
        Gas removed from the arrays counts as accreted.
    every : int
        Cadence: keep snapshots 0, every, 2 every, ...
    drop_sink_columns : sequence of str
        Sink columns hidden from the reconstruction: ``("id",)`` (default:
        as Phantom dumps, which have formation times), ``("id", "t_form")``
        (as dumps without them).
    **kwargs
        Passed to `reconstruct`.

    Returns
    -------
    dict
        ``mass_fraction_correct`` (mass of true accretions, creation members
        included, assigned to the right sink / mass of all true accretions in
        the span), ``n_true, n_correct, n_wrong, n_unassigned, n_missed``
        (true accretions the reconstruction did not see),
        ``n_spurious`` (seen, not in the logs), ``confusion`` (DataFrame:
        true sink x assigned sink, ``-1`` unassigned, ``-2`` missed; counts),
        ``sink_map`` (reconstruction id -> true id, by majority over the
        snapshot rows), ``creations`` (sinks created in the span: ``n_true,
        n_found, n_time_right`` (formation time within the kept snapshot
        interval of the true one), ``n_protosink_right``, their fractions,
        ``fraction_right`` (both right) and the per-sink ``table``),
        ``every``, ``n_snapshots``, ``dt`` (median kept interval [Myr]),
        ``reconstruction``.
    """
    if every < 1:
        raise ValueError("every must be >= 1")
    n_all = len(series_with_logs)
    keep = list(range(0, n_all, every))
    if len(keep) < 2:
        raise ValueError(f"every={every} leaves fewer than two of {n_all} snapshots")
    truth, creations, kept = _true_history(series_with_logs, keep[0], keep[-1], keep)

    recon = reconstruct(_Stripped(series_with_logs, keep, drop_sink_columns), **kwargs)

    # reconstruction id -> true id: majority over the snapshot rows
    votes, kept_times = [], []
    for k, i in enumerate(keep):
        t, sid = kept[i]
        kept_times.append(t)
        if sid is not None:
            rows = recon.sinks[recon.sinks["snapshot"] == k]
            fid = sid[rows["row"].to_numpy()]
            votes.append(pd.DataFrame({"recon": rows["sink_id"].to_numpy(), "true": fid}))
    sink_map = {}
    if votes:
        v = pd.concat(votes)
        sink_map = {int(r): int(g["true"].mode().iloc[0]) for r, g in v.groupby("recon")}
    a = recon.accretion
    assigned = pd.Series(a["sink_id"].to_numpy(), index=a["gas_id"].to_numpy())
    mapped = assigned.map(lambda x: sink_map.get(int(x), -3) if x >= 0 else -1)
    got = mapped.reindex(truth.index)
    got = got.fillna(-2).astype(np.int64)
    true_sink = truth["sink_id"].astype(np.int64)
    ok = (got == true_sink).to_numpy()
    m = truth["mass"].to_numpy(dtype=float)
    confusion = pd.crosstab(true_sink.rename("true_sink"), got.rename("assigned"))
    kept_times = np.asarray(kept_times)
    return {"mass_fraction_correct": float(m[ok].sum() / m.sum()) if m.sum() else np.nan,
            "n_true": int(len(truth)), "n_correct": int(ok.sum()),
            "n_wrong": int(((got >= 0) | (got == -3)).to_numpy().sum() - ok.sum()),
            "n_unassigned": int((got == -1).sum()), "n_missed": int((got == -2).sum()),
            "n_spurious": int((~assigned.index.isin(truth.index)).sum()),
            "confusion": confusion, "sink_map": sink_map,
            "creations": _score_creations(recon, creations, sink_map, kept_times),
            "every": every, "n_snapshots": len(keep),
            "dt": float(np.median(np.diff(kept_times))), "reconstruction": recon}
