"""Accretion history reconstructed from particle identity between snapshots.

Phantom and sphNG dumps flag accreted gas (negative h, ``iphase`` < 0) but do
not say which sink took it, and Phantom sinks carry no ids.  From
consecutive snapshots this module reconstructs

1. **sink identity** (`clustertrace.sink_identity.match_sinks`): sinks of snapshot B are matched to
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
   to the sinks by a capacitated minimum-cost assignment
   (`clustertrace.assignment.capacitated_assignment`) with cost ``(d_min / r_acc)^2``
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
sink paths between snapshots; `clustertrace.reconstruct_validation` scores
the whole against a series with exact event logs.

Everything is in code units (pc, Msun, Myr).  Only the columns ``id``,
``pos``, ``vel``, ``mass``, ``accreted`` (and ``rho``) of gas and ``pos``,
``vel``, ``mass``, ``r_acc`` (and ``r_in``, ``t_form``, ``merged`` when
present) of sinks are read.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .core import units as cu
from .core.errors import SnapshotError
from .assignment import capacitated_assignment
from .core.hermite import hermite_position, hermite_velocity
from .sink_identity import (MERGER_COLUMNS, SinkTracks, accretion_radii, chain_ids,
                            find_mergers, match_sinks, merged_mask, sink_velocities)

__all__ = ["Reconstruction", "assign_accretion", "reconstruct", "ASSIGNED_WARNING",
           "assigned_warning",
           "ACCRETION_COLUMNS", "BUDGET_COLUMNS", "FORMATION_COLUMNS"]

ACCRETION_COLUMNS = ["gas_id", "sink_id", "t_start", "t_end", "mass", "x", "y", "z",
                     "rho", "vanished", "d_over_racc", "n_candidates", "confidence"]
BUDGET_COLUMNS = ["pair", "t_start", "t_end", "sink_id", "new", "merged", "dm", "absorbed",
                  "m_assigned", "explained", "n_expected", "n_assigned", "mean_confidence"]
FORMATION_COLUMNS = ["sink_id", "snapshot", "t_form", "t_form_known", "protosink_id",
                     "m_first"]
#: Below this fraction of the sinks' mass growth assigned to gas particles
#: (`Reconstruction.assigned_fraction`) a reconstructed history is reported with
#: a warning (`assigned_warning`: the pipeline summary and ``clustertrace info``).
ASSIGNED_WARNING = 0.95


def assigned_warning(fraction):
    """The warning for a reconstructed history that assigns only ``fraction``
    of the sinks' mass growth to gas particles, or None at or above
    `ASSIGNED_WARNING` (or when no sink grew: ``fraction`` None)."""
    if fraction is None or fraction >= ASSIGNED_WARNING:
        return None
    return (f"only {100 * fraction:.1f} % of the sinks' mass growth is assigned to gas "
            f"particles (below {100 * ASSIGNED_WARNING:.0f} %): the snapshots are too far "
            "apart for the reconstruction; reservoirs and accretion times are incomplete")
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


#: Gas columns `assign_accretion` reads only for the accreted rows (released after).
_HEAVY_GAS = ("pos", "vel", "mass", "rho")


def _release_columns(pset, names):
    """Free the loaded columns ``names`` of a file-backed ParticleSet (in-memory
    sets keep theirs: they could not be read again)."""
    if getattr(pset, "_loader", None) is not None:
        for c in names:
            if c in pset:
                pset.release(c)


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
    pb, vb, mb = b.sinks["pos"], sink_velocities(b.sinks), b.sinks["mass"]
    pos = np.empty((nB, K, 3))
    vel = np.empty((nB, K, 3))
    mass = np.empty((nB, K))
    born = np.ones((nB, K), bool)
    times = t0 + s * dt
    old = match >= 0
    if old.any():
        ia = match[old]
        pa, va, ma = a.sinks["pos"][ia], sink_velocities(a.sinks)[ia], a.sinks["mass"][ia]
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
    dead = merged_mask(b.sinks)
    mb, rb = np.where(dead, 0.0, b.sinks["mass"]), accretion_radii(b.sinks)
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
    # the budget-constrained assignment runs on them (`capacitated_assignment`),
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
    chosen = capacitated_assignment(e_i, e_j, e_cost, nslots, N)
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
    dead = merged_mask(b.sinks)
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
        ids, next_id = chain_ids(match, prev_ids, next_id)
        paths = sink_tracks.paths_for(cur) if sink_tracks is not None else None
        absorbed = np.zeros(len(cur.sinks))
        for i, j, m in find_mergers(prev, cur, match):
            mergers.append({"pair": k - 1, "t_start": prev.time, "t_end": cur.time,
                            "sink_id": int(prev_ids[i]),
                            "into": int(ids[j]) if j >= 0 else -1, "mass": m,
                            "flagged": bool(i in set(match[merged_mask(cur.sinks)].tolist()))})
            if j >= 0:
                absorbed[j] += m
        acc, bud = assign_accretion(prev, cur, match, ids, tol=tol, nsamp=nsamp,
                                    paths=paths, vanished_path=vanished_path,
                                    absorbed=absorbed, release=True, **assign_kwargs)
        bud.insert(0, "pair", k - 1)
        accs.append({c: acc[c].to_numpy(copy=True) for c in ACCRETION_COLUMNS})
        budgets.append(bud)
        for j in np.nonzero((match < 0) & ~merged_mask(cur.sinks))[0]:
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
                back = s["pos"][j] + sink_velocities(s)[j] * (t_form - b.time)
                pick = int(np.argmin(np.linalg.norm(mine[["x", "y", "z"]].to_numpy() - back,
                                                    axis=1)))
            proto = int(mine["gas_id"].to_numpy()[pick])
    return {"sink_id": int(sid), "snapshot": k, "t_form": t_form, "t_form_known": known,
            "protosink_id": proto, "m_first": float(abs(s["mass"][j]))}


# -------------------------------------------------------------- validation


