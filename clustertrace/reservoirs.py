"""Sink reservoirs: conserved mass, pre-formation profiles, binding and size (thesis 5.2).

The *reservoir* of a sink at time t is the sink itself (once formed) plus
every gas particle that is still gas at t and will later be accreted by that
sink.  Its mass is conserved: it equals the sink's final mass at every
snapshot.  Before the sink forms, its reservoir is centred on the protosink
(the gas particle that becomes the sink); afterwards on the sink.

- `reservoir_table` -- one row per sink per snapshot: reservoir mass, gas
  still to be accreted, half-mass radius with the rule of 5.2.3 (Fig. 5.6).
- `presink_profiles` -- cumulative reservoir mass M(<r) and the enclosed
  energies around each protosink at the last snapshot before formation
  (Figs. 5.4, 5.5), one row per sink per radius.
- `bin_profiles` -- means per final-sink-mass bin with log-standard
  deviations and half-mass radii (Figs. 5.4, 5.5).
- `hmr_age_bins` -- mean reservoir half-mass radius per final-mass and age
  bin (large dots of Fig. 5.6).
- `binding_energies` -- E_kin, E_th, E_grav of a set of particles; E_grav
  goes through `clustertrace.gravity.potential_energy` (the solver's octree
  or direct summation).

Code units (pc, Msun, Myr; energies Msun (pc/Myr)^2).  Tables carry
``attrs["units"]``.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from .core import columns as cc
from .core import units as cu
from .gravity import potential_energy

__all__ = ["reservoir_table", "presink_profiles", "bin_profiles", "hmr_age_bins",
           "binding_energies", "mass_bin_labels", "DEFAULT_MASS_BINS",
           "default_r_grid", "reservoir_state"]

#: Thesis final-sink-mass bin edges [Msun]: <100, 100-300, 300-1000, >1000.
DEFAULT_MASS_BINS = (100.0, 300.0, 1000.0)




@cu.code_units(r_min=cu.LENGTH, r_max=cu.LENGTH)
def default_r_grid(r_min=0.01, r_max=30.0, n=31):
    """Log-spaced radii [pc] for cumulative profiles (default 0.01-30 pc, 31 points)."""
    return np.geomspace(r_min, r_max, n)


@cu.code_units(pos=cu.LENGTH, vel=cu.VELOCITY, mass=cu.MASS, u=cu.ENERGY_PER_MASS,
               h=cu.LENGTH, vref=cu.VELOCITY)
def binding_energies(pos, vel, mass, u=None, h=None, *, vref=None, method="tree"):
    """Kinetic, thermal and gravitational energy of a set of particles.

    Parameters
    ----------
    pos, vel : (N, 3) array_like
        Positions [pc], velocities [pc/Myr].
    mass : (N,) array_like
        Masses [Msun].
    u : (N,) array_like, optional
        Specific internal energies [(pc/Myr)^2]; default 0.
    h : (N,) array_like or float, optional
        Softening lengths [pc] of the gravity sum; default 0 (point masses).
    vref : (3,) array_like, optional
        Velocity the kinetic energy is measured against (the protosink's in
        Fig. 5.5); default the centre-of-mass velocity.
    method : {"tree", "direct"}
        Gravity method, see `clustertrace.gravity.potential_energy`.

    Returns
    -------
    e_kin, e_th, e_grav : float
        [Msun (pc/Myr)^2]; e_grav <= 0.  The binding ratio of Fig. 5.5 is
        (e_kin + e_th) / |e_grav|.
    """
    p = np.asarray(pos, dtype=float)
    v = np.asarray(vel, dtype=float)
    m = np.asarray(mass, dtype=float)
    if vref is None:
        vref = (m[:, None] * v).sum(0) / m.sum()
    e_kin = 0.5 * float(np.dot(m, ((v - np.asarray(vref)) ** 2).sum(axis=1)))
    e_th = 0.0 if u is None else float(np.dot(m, np.broadcast_to(u, m.shape)))
    return e_kin, e_th, potential_energy(p, m, h, method=method)


# ---------------------------------------------------------------------------
# reservoirs of one snapshot
# ---------------------------------------------------------------------------


class _State:
    """Reservoirs of every sink in one snapshot, gas sorted by (sink, distance)."""


def reservoir_state(snap, history, *, gas_columns=()):
    """Reservoirs of all sinks in one snapshot.

    Parameters
    ----------
    snap : Snapshot
    history : AccretionHistory
    gas_columns : sequence of str
        Extra gas columns to carry (e.g. ``"vel", "u", "h"``), sorted like
        the reservoir gas.

    Returns
    -------
    state : object
        Attributes: ``time``; per reservoir (K sinks, sorted by id):
        ``sink_id, formed, centre (K,3), vcentre (K,3), m_sink, m_gas, n_gas,
        start, stop`` (slice of the gas arrays); per reservoir gas particle,
        sorted by reservoir then distance: ``gas_id, group, r, mass, pos`` and
        the requested ``gas_columns``.  The centre is the sink once formed,
        else the protosink particle (else, if the protosink is unknown, the
        centre of mass of the reservoir gas).
    """
    t = snap.time
    st = _State()
    st.time = t
    gid = np.asarray(snap.gas["id"], dtype=np.int64) if len(snap.gas) else np.zeros(0, np.int64)
    sid, tac = history.lookup(gid)
    gi = np.flatnonzero((sid >= 0) & (tac > t))
    gsink = sid[gi]
    if len(snap.sinks):
        sk_id = np.asarray(snap.sinks["id"], dtype=np.int64)
        sk_pos, sk_vel, sk_m = snap.sinks["pos"], snap.sinks["vel"], snap.sinks["mass"]
    else:
        sk_id = np.zeros(0, np.int64)
        sk_pos = sk_vel = np.zeros((0, 3))
        sk_m = np.zeros(0)
    ids = np.union1d(np.unique(gsink), sk_id)
    K = len(ids)
    gpos_all = snap.gas["pos"] if len(snap.gas) else np.zeros((0, 3))
    gvel_all = snap.gas["vel"] if len(snap.gas) else np.zeros((0, 3))
    gmass_all = snap.gas["mass"] if len(snap.gas) else np.zeros(0)
    formed = np.isin(ids, sk_id)
    centre = np.full((K, 3), np.nan)
    vcentre = np.full((K, 3), np.nan)
    m_sink = np.zeros(K)
    if len(sk_id):
        o = np.argsort(sk_id)
        j = np.searchsorted(sk_id[o], ids[formed])
        centre[formed] = sk_pos[o][j]
        vcentre[formed] = sk_vel[o][j]
        m_sink[formed] = sk_m[o][j]
    # protosinks of sinks not yet formed
    pre = np.flatnonzero(~formed)
    if len(pre) and len(gid):
        pid = history.protosink_ids(ids[pre])
        og = np.argsort(gid)
        j = np.clip(np.searchsorted(gid[og], pid), 0, len(gid) - 1)
        hit = gid[og][j] == pid
        centre[pre[hit]] = gpos_all[og[j[hit]]]
        vcentre[pre[hit]] = gvel_all[og[j[hit]]]
    group = np.searchsorted(ids, gsink)
    gm = gmass_all[gi]
    gp = gpos_all[gi]
    # fallback centre: centre of mass of the gas
    miss = np.flatnonzero(~np.isfinite(centre[:, 0]))
    if len(miss):
        w = np.bincount(group, gm, minlength=K)
        for c in range(3):
            centre[miss, c] = (np.bincount(group, gm * gp[:, c], minlength=K)[miss]
                               / np.where(w[miss] > 0, w[miss], np.nan))
            vcentre[miss, c] = (np.bincount(group, gm * gvel_all[gi, c], minlength=K)[miss]
                                / np.where(w[miss] > 0, w[miss], np.nan))
    r = np.linalg.norm(gp - centre[group], axis=1) if len(gi) else np.zeros(0)
    order = np.lexsort((r, group))
    st.sink_id = ids
    st.formed = formed
    st.centre, st.vcentre, st.m_sink = centre, vcentre, m_sink
    st.group = group[order]
    st.gas_id = gid[gi][order]
    st.r = r[order]
    st.mass = gm[order]
    st.pos = gp[order]
    for c in gas_columns:
        setattr(st, c, snap.gas[c][gi][order])
    st.start = np.searchsorted(st.group, np.arange(K), side="left")
    st.stop = np.searchsorted(st.group, np.arange(K), side="right")
    st.n_gas = st.stop - st.start
    st.m_gas = np.bincount(st.group, st.mass, minlength=K) if K else np.zeros(0)
    snap.gas.release()
    return st


def _grouped_half_mass(st, frac=0.5):
    """Lagrangian radius of each reservoir (sink mass at r = 0) [pc]."""
    K = len(st.sink_id)
    out = np.full(K, np.nan)
    if not K:
        return out
    total = st.m_sink + st.m_gas
    target = frac * total * (1 - 1e-12)
    cs = np.cumsum(st.mass)
    base = np.concatenate([[0.0], cs])[st.start]
    cum = cs - base[st.group] + st.m_sink[st.group]
    reached = np.flatnonzero(cum >= target[st.group])
    g, first = np.unique(st.group[reached], return_index=True)
    out[g] = st.r[reached[first]]
    out[(st.m_sink >= target) & (total > 0)] = 0.0
    return out


RES_UNITS = cc.schema("reservoirs")


def _times(series):
    return np.asarray(series.times if hasattr(series, "times")
                      else [s.time for s in series], dtype=float)


def reservoir_table(series, history):
    """Reservoir of every sink at every snapshot (conserved mass, Fig. 5.6).

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
        Streamed; per snapshot the gas id, pos, vel, mass are read.
    history : AccretionHistory

    Returns
    -------
    pandas.DataFrame
        One row per sink per snapshot in which it has a reservoir: ``time,
        sink_id, age`` (t - t_form, negative before formation), ``formed``,
        centre ``x, y, z`` (protosink before formation), ``m_sink, m_gas``
        (gas still to be accreted), ``m_reservoir`` (= m_sink + m_gas, the
        conserved mass), ``n_gas``, ``hmr`` (reservoir half-mass radius from
        the centre) and ``hmr_defined``: True before formation, and after
        formation only while m_gas > m_sink (thesis 5.2.3); ``hmr`` is NaN
        where undefined.  ``m_final`` is the sink's final mass from the
        history.
    """
    rows = []
    for k in range(len(series)):
        snap = series[k]
        st = reservoir_state(snap, history)
        hmr = _grouped_half_mass(st)
        defined = ~st.formed | (st.m_gas > st.m_sink)
        df = pd.DataFrame({
            "time": st.time, "sink_id": st.sink_id,
            "age": st.time - history.formation_time(st.sink_id),
            "formed": st.formed, "x": st.centre[:, 0], "y": st.centre[:, 1],
            "z": st.centre[:, 2], "m_sink": st.m_sink, "m_gas": st.m_gas,
            "m_reservoir": st.m_sink + st.m_gas, "n_gas": st.n_gas,
            "hmr": np.where(defined, hmr, np.nan), "hmr_defined": defined,
            "m_final": history.final_mass(st.sink_id)})
        rows.append(df)
    out = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=list(RES_UNITS))
    cc.annotate(out, "reservoirs")
    return out


PROFILE_UNITS = cc.schema("presink_profiles")


@cu.code_units(r_grid=cu.LENGTH, lead=cu.TIME, softening=cu.LENGTH)
def presink_profiles(series, history, r_grid=None, *, lead=None, energies=True,
                     softening="h", method="tree", sink_ids=None):
    """Cumulative reservoir profiles around each protosink just before formation.

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
    history : AccretionHistory
    r_grid : (R,) array_like, optional
        Radii [pc]; default `default_r_grid`.
    lead : float, optional
        None (default): use the last snapshot before the formation time (the
        thesis's 0.05 Myr was its snapshot spacing).  A number: the last
        snapshot with t <= t_form - lead [Myr].
    energies : bool
        Also compute the enclosed energies and binding ratio (Fig. 5.5).
    softening : "h", float or None
        Softening of the gravitational energy: the gas smoothing lengths
        ("h", default, the solver's softened gravity), a constant [pc], or
        None for point masses (the thesis's plain N^2 sum).
    method : {"tree", "direct"}
        Gravity method of `clustertrace.gravity.potential_energy`.
    sink_ids : sequence of int, optional
        Restrict to these sinks.

    Returns
    -------
    pandas.DataFrame
        One row per sink per radius: ``sink_id, t_snap, t_form, m_final, r,
        m_enc`` (reservoir mass within r of the protosink, protosink
        included), ``n_enc``, and with ``energies``: ``e_kin`` (relative to
        the protosink velocity), ``e_th``, ``e_grav`` (all enclosed pairs),
        ``binding`` = (e_kin + e_th) / |e_grav| (NaN with < 2 particles), and
        ``hmr`` (the sink's reservoir half-mass radius, repeated).
    """
    r_grid = default_r_grid() if r_grid is None else np.asarray(r_grid, dtype=float)
    times = _times(series)
    sk = history.sinks
    ids = sk.index.to_numpy(np.int64) if sink_ids is None else np.asarray(sink_ids, np.int64)
    tform = history.formation_time(ids)
    if lead is None:
        kk = np.searchsorted(times, tform, side="left") - 1
    else:
        kk = np.searchsorted(times, tform - lead, side="right") - 1
    ok = (kk >= 0) & np.isfinite(tform)
    rows = []
    cols = ("vel", "u", "h") if energies else ()
    for k in np.unique(kk[ok]):
        want = ids[ok & (kk == k)]
        snap = series[int(k)]
        st = reservoir_state(snap, history, gas_columns=cols)
        hmr = _grouped_half_mass(st)
        gidx = np.searchsorted(st.sink_id, want)
        valid = (gidx < len(st.sink_id))
        valid[valid] = st.sink_id[gidx[valid]] == want[valid]
        for s, g in zip(want[valid], gidx[valid]):
            if st.formed[g]:
                continue
            a, b = st.start[g], st.stop[g]
            r, m = st.r[a:b], st.mass[a:b]
            n_enc = np.searchsorted(r, r_grid, side="right")
            cm = np.concatenate([[0.0], np.cumsum(m)])
            row = {"sink_id": int(s), "t_snap": st.time,
                   "t_form": float(history.formation_time([s])[0]),
                   "m_final": float(history.final_mass([s])[0]), "r": r_grid,
                   "m_enc": cm[n_enc], "n_enc": n_enc, "hmr": hmr[g]}
            if energies:
                v = st.vel[a:b] - st.vcentre[g]
                ck = np.concatenate([[0.0], np.cumsum(0.5 * m * (v**2).sum(1))])
                cth = np.concatenate([[0.0], np.cumsum(m * st.u[a:b])])
                hs = st.h[a:b] if softening == "h" else (
                    None if softening is None else float(softening))
                eg = np.zeros(len(r_grid))
                cache = {}
                for i, n in enumerate(n_enc):
                    if n < 2:
                        continue
                    if n not in cache:
                        cache[n] = potential_energy(
                            st.pos[a:a + n], m[:n],
                            hs[:n] if isinstance(hs, np.ndarray) else hs, method=method)
                    eg[i] = cache[n]
                with np.errstate(invalid="ignore", divide="ignore"):
                    bind = np.where(n_enc >= 2, (ck[n_enc] + cth[n_enc]) / np.abs(eg), np.nan)
                row.update(e_kin=ck[n_enc], e_th=cth[n_enc], e_grav=eg, binding=bind)
            rows.append(pd.DataFrame(row))
    cols_out = [c for c in PROFILE_UNITS if energies or c not in
                ("e_kin", "e_th", "e_grav", "binding")]
    out = pd.concat(rows, ignore_index=True)[cols_out] if rows else pd.DataFrame(columns=cols_out)
    cc.annotate(out, "presink_profiles")
    return out


@cu.code_units(mass_bins=cu.MASS)
def mass_bin_labels(mass_bins=DEFAULT_MASS_BINS):
    """Labels of the final-mass bins, e.g. ['<100', '100-300', '300-1000', '>1000']."""
    e = [f"{x:g}" for x in mass_bins]
    return [f"<{e[0]}"] + [f"{a}-{b}" for a, b in zip(e[:-1], e[1:])] + [f">{e[-1]}"]


def _mass_bin(m, mass_bins):
    return np.searchsorted(np.asarray(mass_bins, dtype=float), m, side="right")


@cu.code_units(mass_bins=cu.MASS)
def bin_profiles(profiles, value="m_enc", mass_bins=DEFAULT_MASS_BINS):
    """Mean profile per final-sink-mass bin (Figs. 5.4, 5.5).

    Parameters
    ----------
    profiles : DataFrame
        Output of `presink_profiles`.
    value : str
        Column to average: ``"m_enc"`` (Fig. 5.4) or ``"binding"`` (Fig. 5.5).
    mass_bins : sequence of float
        Bin edges of the final sink mass [Msun]; bins are
        (-inf, e0), [e0, e1), ..., [e_last, inf).

    Returns
    -------
    pandas.DataFrame
        One row per bin per radius: ``bin`` (label), ``bin_index``, ``r``,
        ``n`` (sinks with a finite positive value), ``mean`` (arithmetic
        mean), ``log_mean`` and ``log_std`` (mean and standard deviation of
        log10 value: the thesis error bars are 10**(log_mean +- log_std)),
        ``median``; and per bin (repeated on its rows) ``hmr_bin``: the
        radius where the bin-mean cumulative mass reaches half the bin-mean
        final mass (log-interpolated on the grid; only for ``m_enc``), and
        ``hmr_mean``: the mean of the individual half-mass radii.
    """
    labels = mass_bin_labels(mass_bins)
    p = profiles.copy()
    p["bin_index"] = _mass_bin(p["m_final"].to_numpy(float), mass_bins)
    val = p[value].to_numpy(float)
    p["_pos"] = np.isfinite(val) & (val > 0)
    p["_log"] = np.where(p["_pos"], np.log10(np.where(p["_pos"], val, 1.0)), np.nan)
    out = []
    for (b, r), g in p.groupby(["bin_index", "r"], sort=True):
        gv = g[value].to_numpy(float)
        fin = np.isfinite(gv)
        lg = g["_log"].to_numpy(float)
        lg = lg[np.isfinite(lg)]
        out.append({"bin": labels[b], "bin_index": int(b), "r": float(r),
                    "n": int(len(lg)),
                    "mean": float(gv[fin].mean()) if fin.any() else np.nan,
                    "log_mean": float(lg.mean()) if len(lg) else np.nan,
                    "log_std": float(lg.std()) if len(lg) else np.nan,
                    "median": float(np.median(gv[fin])) if fin.any() else np.nan})
    out = pd.DataFrame(out, columns=["bin", "bin_index", "r", "n", "mean", "log_mean",
                                     "log_std", "median"])
    out["hmr_bin"] = np.nan
    out["hmr_mean"] = np.nan
    for b, g in out.groupby("bin_index"):
        sub = p[p["bin_index"] == b].drop_duplicates("sink_id")
        out.loc[g.index, "hmr_mean"] = float(sub["hmr"].mean())
        if value == "m_enc":
            half = 0.5 * float(sub["m_final"].mean())
            rr, mm = g["r"].to_numpy(float), g["mean"].to_numpy(float)
            above = np.flatnonzero(mm >= half)
            if len(above):
                i = above[0]
                if i == 0 or mm[i] == mm[i - 1]:
                    val_r = rr[i]
                else:
                    f = (half - mm[i - 1]) / (mm[i] - mm[i - 1])
                    val_r = 10 ** (np.log10(rr[i - 1]) + f * np.log10(rr[i] / rr[i - 1]))
                out.loc[g.index, "hmr_bin"] = float(val_r)
    cc.annotate(out, f"profile_bins[{value}]")
    return out


@cu.code_units(mass_bins=cu.MASS, age_bins=cu.TIME)
def hmr_age_bins(res_table, mass_bins=DEFAULT_MASS_BINS, age_bins=None):
    """Mean reservoir half-mass radius per final-mass bin and sink-age bin (Fig. 5.6).

    Parameters
    ----------
    res_table : DataFrame
        Output of `reservoir_table` (rows with undefined HMR are skipped).
    mass_bins : sequence of float
        Final sink mass edges [Msun].
    age_bins : array_like, optional
        Age bin edges [Myr]; default 0.25 Myr bins spanning the data.

    Returns
    -------
    pandas.DataFrame
        ``bin, bin_index, age_lo, age_hi, age, n, hmr_mean, hmr_log_mean,
        hmr_log_std``.
    """
    t = res_table[res_table["hmr_defined"] & np.isfinite(res_table["hmr"])]
    if age_bins is None:
        lo = np.floor(t["age"].min() / 0.25) * 0.25 if len(t) else -1.0
        hi = np.ceil(t["age"].max() / 0.25) * 0.25 + 0.25 if len(t) else 1.0
        age_bins = np.arange(lo, hi + 1e-9, 0.25)
    age_bins = np.asarray(age_bins, dtype=float)
    labels = mass_bin_labels(mass_bins)
    mb = _mass_bin(t["m_final"].to_numpy(float), mass_bins)
    ab = np.searchsorted(age_bins, t["age"].to_numpy(float), side="right") - 1
    hm = t["hmr"].to_numpy(float)
    rows = []
    for b in range(len(labels)):
        for a in range(len(age_bins) - 1):
            sel = (mb == b) & (ab == a)
            x = hm[sel]
            pos = x[x > 0]
            rows.append({"bin": labels[b], "bin_index": b, "age_lo": age_bins[a],
                         "age_hi": age_bins[a + 1],
                         "age": 0.5 * (age_bins[a] + age_bins[a + 1]), "n": int(sel.sum()),
                         "hmr_mean": float(x.mean()) if len(x) else np.nan,
                         "hmr_log_mean": float(np.log10(pos).mean()) if len(pos) else np.nan,
                         "hmr_log_std": float(np.log10(pos).std()) if len(pos) else np.nan})
    out = pd.DataFrame(rows)
    cc.annotate(out, "hmr_age_bins")
    return out
