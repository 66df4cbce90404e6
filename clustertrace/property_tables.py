"""Tables of sink and cluster properties over a snapshot series (thesis chapter 6).

Each table function streams a series one snapshot at a time and computes the
per-object properties of `clustertrace.properties` for its sinks and clusters:

- `sink_table`: one row per sink per snapshot (Figs. 6.3, 6.7, 6.8, 6.17);
- `cluster_table`: one row per cluster per snapshot, membership given per
  snapshot by the tracer's labels (Figs. 6.1, 6.10-6.13, 6.15, 6.16, 6.18, 6.19);
- `cluster_reservoir_table`: the same properties for *fixed* sets of sinks
  (e.g. the members of each final cluster), so that a cluster's reservoir can
  be followed back to t = 0 (Fig. 6.10, 6.15);
- `totals_table`: Fig. 6.1 totals per snapshot;
- `velocity_distance`: Fig. 6.14 data; `density_profile`: Fig. 6.8 data;
- `accretion_distance_table`; `labels_at` (the cluster labels of one snapshot).

All tables are pandas DataFrames with ``df.attrs["units"]`` mapping column ->
unit string (code units pc, Msun, Myr).  Choices the thesis leaves open are
listed in docs/analysis-ch5-6.md.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from .core import columns as cc
from .core import units as cu
from .ids import label_array, rows_of
from .properties import (angular_momentum, centre_of_mass, enclosed_mass_slope,
                         fit_power_law_slope, half_mass_radius, local_density,
                         sphericity)

__all__ = ["sink_table", "cluster_table", "cluster_reservoir_table", "totals_table",
           "velocity_distance", "density_profile", "labels_at",
           "accretion_distance_table", "SINK_UNITS", "CLUSTER_UNITS"]


# ---------------------------------------------------------------------------
# cluster labels
# ---------------------------------------------------------------------------


@cu.code_units(time=cu.TIME)
def labels_at(labels, k, time=None):
    """Cluster label mapping {sink_id: cluster_id} of snapshot ``k``.

    Parameters
    ----------
    labels : sequence of mapping, mapping of int -> mapping, or DataFrame
        Per snapshot: a mapping sink_id -> cluster_id (-1 = unclustered), or
        a pandas Series indexed by sink id; or a mapping from snapshot index
        to such a mapping; or a DataFrame with columns ``snapshot`` (index in
        the series) or ``time``, ``sink_id``, ``cluster_id``.
    k : int
        Snapshot index.
    time : float, optional
        Snapshot time [Myr], used with a DataFrame that has ``time`` only.

    Returns
    -------
    dict
        sink_id -> cluster_id (may be empty).
    """
    if labels is None:
        return {}
    if isinstance(labels, pd.DataFrame):
        if "snapshot" in labels:
            sub = labels[labels["snapshot"] == k]
        else:
            sub = labels[np.isclose(labels["time"], time, rtol=1e-9, atol=1e-12)]
        return dict(zip(sub["sink_id"].astype(int), sub["cluster_id"].astype(int)))
    if isinstance(labels, Mapping):
        lab = labels.get(k, {})
    else:
        lab = labels[k] if k < len(labels) else {}
    if isinstance(lab, pd.Series):
        return dict(zip(lab.index.astype(int), lab.values.astype(int)))
    return dict(lab)


class _ClusteredAccretion:
    """Per-sink mass accreted during snapshot intervals at both ends of which
    the sink existed and was in a cluster (any cluster)."""

    def __init__(self, history):
        self.history = history
        self.acc = {}
        self.prev = None          # (time, {sink_id: label} of sinks present)

    def update(self, t, ids, lab):
        if self.prev is not None and len(ids):
            t0, was_map = self.prev
            was = label_array(was_map, ids)
            both = (was >= 0) & (lab >= 0)
            if both.any():
                sel = ids[both]
                inc = (self.history.sink_moments(sel, t)[0]
                       - self.history.sink_moments(sel, t0)[0])
                for s_, x in zip(sel.tolist(), inc.tolist()):
                    self.acc[s_] = self.acc.get(s_, 0.0) + x
        self.prev = (t, dict(zip(ids.tolist(), lab.tolist())))

    def get(self, s, default=0.0):
        return self.acc.get(int(s), default)


# ---------------------------------------------------------------------------
# tables over a series
# ---------------------------------------------------------------------------

SINK_UNITS = cc.schema("sink_table")

CLUSTER_UNITS = cc.schema("cluster_table")


def _snapshot_arrays(snap, history, want_gas=True, gas_vel=False):
    """Sinks and still-to-be-accreted gas of one snapshot, in code units."""
    s = snap.sinks
    sinks = {"id": np.asarray(s["id"], dtype=np.int64) if len(s) else np.zeros(0, np.int64)}
    for c in ("pos", "vel", "mass"):
        sinks[c] = s[c] if len(s) else np.zeros((0, 3) if c != "mass" else 0)
    gas = None
    if want_gas and len(snap.gas):
        gid = np.asarray(snap.gas["id"], dtype=np.int64)
        sid, tacc = history.lookup(gid)
        keep = (sid >= 0) & (tacc > snap.time)
        gas = {"id": gid[keep], "sink_id": sid[keep], "t_acc": tacc[keep],
               "pos": snap.gas["pos"][keep], "mass": snap.gas["mass"][keep]}
        if gas_vel:
            gas["vel"] = snap.gas["vel"][keep]
        snap.gas.release()
    return sinks, gas




def sink_table(series, history, labels=None, *, neighbours=(5, 6, 7), mu=cu.MU_DEFAULT):
    """One row per sink per snapshot.

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
        Streamed one snapshot at a time.
    history : clustertrace.history.AccretionHistory
        Accretion history of the run.
    labels : optional
        Cluster labels per snapshot (see `labels_at`); None = all unclustered.
    neighbours : sequence of int
        Neighbour ranks of eq. 6.1.
    mu : float
        Mean particle mass in m_H for the protosink number density.

    Returns
    -------
    pandas.DataFrame
        Columns ``time, sink_id, cluster_id, mass, x, y, z, vx, vy, vz, age,
        rho_local`` (eq. 6.1 among all sinks of the snapshot), ``t_sf_mean``
        (mass-weighted mean accretion time of the gas the sink holds at t),
        ``sf_age`` (t - t_sf_mean), ``m_acc_clustered`` (mass the sink has
        accreted during snapshot intervals at both ends of which it existed
        and was in a cluster), ``d_cluster`` (distance to its cluster's sink centre of
        mass), ``rho_proto0`` / ``n_proto0`` (density of its protosink in the
        first snapshot, Fig. 6.7).
    """
    rows = []
    acc_cl = _ClusteredAccretion(history)
    proto_rho = None
    for k in range(len(series)):
        snap = series[k]
        t = snap.time
        if k == 0:
            proto_rho = _protosink_density(snap, history)
        sinks, _ = _snapshot_arrays(snap, history, want_gas=False)
        ids = sinks["id"]
        lab = label_array(labels_at(labels, k, t), ids)
        acc_cl.update(t, ids, lab)
        _, tmean, _ = history.sink_moments(ids, t)
        rho = local_density(sinks["pos"], sinks["mass"], neighbours) if len(ids) else np.zeros(0)
        dcl = np.full(len(ids), np.nan)
        for c in np.unique(lab[lab >= 0]):
            sel = lab == c
            com = centre_of_mass(sinks["pos"][sel], sinks["mass"][sel])
            dcl[sel] = np.linalg.norm(sinks["pos"][sel] - com, axis=1)
        tf = history.formation_time(ids)
        rp = np.array([proto_rho.get(int(s), np.nan) for s in ids])
        df = pd.DataFrame({
            "time": t, "sink_id": ids, "cluster_id": lab, "mass": sinks["mass"],
            "x": sinks["pos"][:, 0], "y": sinks["pos"][:, 1], "z": sinks["pos"][:, 2],
            "vx": sinks["vel"][:, 0], "vy": sinks["vel"][:, 1], "vz": sinks["vel"][:, 2],
            "age": t - tf, "rho_local": rho, "t_sf_mean": tmean, "sf_age": t - tmean,
            "m_acc_clustered": [acc_cl.get(s) for s in ids],
            "d_cluster": dcl, "rho_proto0": rp,
            "n_proto0": cu.number_density_cgs(rp, mu)})
        rows.append(df)
    out = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=list(SINK_UNITS))
    return cc.annotate(out, "sink_table")


def _protosink_density(snap, history):
    """{sink_id: rho of its protosink in ``snap``} for protosinks present."""
    sk = history.sinks
    if not len(sk) or not len(snap.gas):
        return {}
    gid = np.asarray(snap.gas["id"], dtype=np.int64)
    pid = sk["protosink_id"].to_numpy(dtype=np.int64)
    # the rows of the protosinks (few) first: no sort of all the gas ids
    rows = rows_of(gid, pid)
    sub = gid[rows]
    del gid
    o = np.argsort(sub)
    j = np.clip(np.searchsorted(sub[o], pid), 0, max(len(sub) - 1, 0))
    hit = sub[o][j] == pid if len(sub) else np.zeros(len(pid), bool)
    rho = np.asarray(snap.gas["rho"], dtype=float)[rows[o[j]]] if len(sub) else \
        np.zeros(len(pid))
    out = dict(zip(sk.index.to_numpy(np.int64)[hit].tolist(), rho[hit].tolist()))
    snap.gas.release()
    return out


def _group_rows(t, groups, sinks, gas, history, acc_cl, *, mass_range):
    """Properties of each group of sinks (and of the gas they will accrete).

    groups : dict cluster_id -> array of sink ids (sinks not yet formed are
    represented only by their gas).
    """
    out = []
    sid_sorted = np.argsort(sinks["id"])
    if gas is not None and len(gas["id"]):
        go = np.argsort(gas["sink_id"], kind="stable")
        g_sid = gas["sink_id"][go]
    for c, members in groups.items():
        members = np.asarray(sorted(set(int(x) for x in members)), dtype=np.int64)
        # sinks of the group present in this snapshot
        if len(sinks["id"]):
            j = np.clip(np.searchsorted(sinks["id"][sid_sorted], members), 0,
                        len(sinks["id"]) - 1)
            hit = sinks["id"][sid_sorted][j] == members
            si = sid_sorted[j[hit]]
        else:
            si = np.zeros(0, dtype=np.int64)
        sp, sv, sm = sinks["pos"][si], sinks["vel"][si], sinks["mass"][si]
        # gas still to be accreted by those sinks
        if gas is not None and len(gas["id"]):
            lo = np.searchsorted(g_sid, members, side="left")
            hi = np.searchsorted(g_sid, members, side="right")
            gi = go[np.concatenate([np.arange(a, b) for a, b in zip(lo, hi)])] \
                if len(members) else np.zeros(0, dtype=np.int64)
            gp, gm = gas["pos"][gi], gas["mass"][gi]
        else:
            gp, gm = np.zeros((0, 3)), np.zeros(0)
        ms, mg = float(sm.sum()), float(gm.sum())
        allp = np.concatenate([sp, gp])
        allm = np.concatenate([sm, gm])
        com_s = centre_of_mass(sp, sm) if len(sm) else np.full(3, np.nan)
        vcom_s = centre_of_mass(sv, sm) if len(sm) else np.full(3, np.nan)
        L = angular_momentum(sp, sv, sm) if len(sm) >= 2 else np.full(3, np.nan)
        ids_here = sinks["id"][si]
        m_acc, tmean, _ = history.sink_moments(ids_here, t)
        # all gas held by the group's sinks: combine per-sink moments
        mom = history.sink_moments(ids_here, t, raw=True)
        M0, M1, M2 = (float(np.sum(x)) for x in mom)
        disp = np.sqrt(max(M2 / M0 - (M1 / M0) ** 2, 0.0)) if M0 > 0 else np.nan
        macl = float(sum(acc_cl.get(s) for s in ids_here))
        out.append({
            "time": t, "cluster_id": int(c), "n_sinks": len(si), "n_gas": len(gm),
            "m_sinks": ms, "m_gas": mg, "m_conserved": ms + mg,
            "f_sink": ms / (ms + mg) if ms + mg > 0 else np.nan,
            "x": com_s[0], "y": com_s[1], "z": com_s[2],
            "vx": vcom_s[0], "vy": vcom_s[1], "vz": vcom_s[2],
            "hmr_sinks": half_mass_radius(sp, sm) if len(sm) >= 2 else np.nan,
            "hmr_conserved": half_mass_radius(allp, allm) if len(allm) >= 2 else np.nan,
            "j_spec": (np.linalg.norm(L) / ms) if len(sm) >= 2 else np.nan,
            "Lx": L[0], "Ly": L[1], "Lz": L[2],
            "sphericity_sinks": sphericity(sp, sm) if len(sm) >= 3 else np.nan,
            "sphericity_conserved": sphericity(allp, allm) if len(allm) >= 3 else np.nan,
            "slope_sinks": enclosed_mass_slope(sp, sm, mass_range=mass_range),
            "slope_conserved": enclosed_mass_slope(allp, allm, mass_range=mass_range),
            "m_acc_clustered": macl,
            "f_acc_clustered": macl / ms if ms > 0 else np.nan,
            "t_sf_mean": M1 / M0 if M0 > 0 else np.nan,
            "sf_age_mean": float(np.nanmean(t - tmean)) if len(tmean) and
            np.isfinite(tmean).any() else np.nan,
            "sf_age_dispersion": disp,
        })
    return out


def cluster_table(series, history, labels, *, mass_range=(0.1, 0.9)):
    """One row per traced cluster per snapshot, membership from ``labels``.

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
        Streamed one snapshot at a time (only the sink columns and the id,
        pos, mass of gas still to be accreted are read).
    history : AccretionHistory
    labels : see `labels_at`
        {sink_id: cluster_id} per snapshot (-1 = unclustered).
    mass_range : (float, float)
        Mass-fraction range of the enclosed-mass-slope fit.

    Returns
    -------
    pandas.DataFrame
        Columns of ``CLUSTER_UNITS``: sink and conserved (sinks + gas still to
        be accreted by the member sinks) mass, half-mass radii, centre of mass
        and velocity of the sinks, specific angular momentum and L vector of
        the sinks about their centre of mass, sphericities and enclosed-mass
        slopes (sinks only / conserved), mass accreted while clustered and its
        fraction of the sink mass (Fig. 6.16), mean star-formation time, mean
        star formation age over members and the age dispersion (std of the
        accretion times of all gas in the members, mass weighted).
    """
    rows = []
    acc_cl = _ClusteredAccretion(history)
    for k in range(len(series)):
        snap = series[k]
        t = snap.time
        lab_map = labels_at(labels, k, t)
        sinks, gas = _snapshot_arrays(snap, history, want_gas=bool(lab_map))
        ids = sinks["id"]
        lab = label_array(lab_map, ids)
        acc_cl.update(t, ids, lab)
        groups = {int(c): ids[lab == c] for c in np.unique(lab[lab >= 0])}
        rows += _group_rows(t, groups, sinks, gas, history, acc_cl, mass_range=mass_range)
    out = pd.DataFrame(rows, columns=list(CLUSTER_UNITS))
    return cc.annotate(out, "cluster_table")


def cluster_reservoir_table(series, history, members, *, mass_range=(0.1, 0.9),
                            labels=None):
    """Properties of fixed sets of sinks at every snapshot (cluster reservoirs).

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
    history : AccretionHistory
    members : mapping cluster_id -> sequence of sink ids
        E.g. the members of each cluster at the last snapshot.  At each
        snapshot the group is the sinks of the set formed so far plus all gas
        still to be accreted by any sink of the set (before any sink forms,
        gas only): its mass is conserved.
    mass_range : (float, float)
        Fit range of the enclosed mass slope.
    labels : optional
        Labels per snapshot, used only for ``m_acc_clustered``.

    Returns
    -------
    pandas.DataFrame
        Same columns as `cluster_table`.
    """
    rows = []
    acc_cl = _ClusteredAccretion(history)
    groups = {int(c): np.asarray(list(v), dtype=np.int64) for c, v in members.items()}
    for k in range(len(series)):
        snap = series[k]
        t = snap.time
        sinks, gas = _snapshot_arrays(snap, history, want_gas=True)
        if labels is not None:
            ids = sinks["id"]
            acc_cl.update(t, ids, label_array(labels_at(labels, k, t), ids))
        rows += _group_rows(t, groups, sinks, gas, history, acc_cl, mass_range=mass_range)
    out = pd.DataFrame(rows, columns=list(CLUSTER_UNITS))
    return cc.annotate(out, "cluster_table")


def totals_table(sinks, clusters):
    """Fig. 6.1 totals per snapshot.

    Parameters
    ----------
    sinks : DataFrame
        Output of `sink_table`.
    clusters : DataFrame
        Output of `cluster_table`.

    Returns
    -------
    pandas.DataFrame
        ``time, m_sinks_total, m_clustered, m_cluster_mean, m_cluster_max,
        n_clusters, n_sinks`` (one row per snapshot time of ``sinks``).
    """
    times = np.unique(sinks["time"]) if len(sinks) else np.zeros(0)
    st = sinks.groupby("time")["mass"].agg(["sum", "size"]).reindex(times)
    cg = clusters.groupby("time")["m_sinks"].agg(["sum", "mean", "max", "size"]) \
        .reindex(times) if len(clusters) else pd.DataFrame(index=times,
                                                           columns=["sum", "mean", "max", "size"])
    out = pd.DataFrame({
        "time": times, "m_sinks_total": st["sum"].fillna(0).to_numpy(float),
        "n_sinks": st["size"].fillna(0).to_numpy(int),
        "m_clustered": cg["sum"].fillna(0).to_numpy(float),
        "m_cluster_mean": cg["mean"].to_numpy(float),
        "m_cluster_max": cg["max"].to_numpy(float),
        "n_clusters": cg["size"].fillna(0).to_numpy(int)})
    return cc.annotate(out, "totals")


@cu.code_units(gas_radius=cu.LENGTH)
def velocity_distance(snap, sink_ids, *, gas_radius=3.0, axis=1):
    """Fig. 6.14: velocity component vs distance for a cluster's sinks and nearby gas.

    Parameters
    ----------
    snap : Snapshot
    sink_ids : sequence of int
        The cluster's member sinks.
    gas_radius : float
        Gas within this distance of the sinks' centre of mass is included [pc].
    axis : int
        Velocity component (1 = v_y, as in the thesis).

    Returns
    -------
    pandas.DataFrame
        ``kind`` ("sink" / "gas"), ``id``, ``r`` [pc], ``v`` [pc/Myr] relative
        to the sinks' centre-of-mass velocity, ``v_kms`` [km/s].
    """
    sid = np.asarray(snap.sinks["id"], dtype=np.int64)
    sel = np.isin(sid, np.asarray(list(sink_ids), dtype=np.int64))
    sp, sv, sm = snap.sinks["pos"][sel], snap.sinks["vel"][sel], snap.sinks["mass"][sel]
    com, vcom = centre_of_mass(sp, sm), centre_of_mass(sv, sm)
    gp = snap.gas["pos"]
    rg = np.linalg.norm(gp - com, axis=1)
    gsel = rg <= gas_radius
    gv = snap.gas["vel"][gsel]
    gid = snap.gas["id"][gsel]
    snap.gas.release()
    kms = float((cu.VELOCITY).to("km/s"))
    df = pd.DataFrame({
        "kind": ["sink"] * int(sel.sum()) + ["gas"] * int(gsel.sum()),
        "id": np.concatenate([sid[sel], gid]),
        "r": np.concatenate([np.linalg.norm(sp - com, axis=1), rg[gsel]]),
        "v": np.concatenate([sv[:, axis] - vcom[axis], gv[:, axis] - vcom[axis]])})
    df["v_kms"] = df["v"] * kms
    return cc.annotate(df, "velocity_distance")


@cu.code_units(centre=cu.LENGTH, r_range=cu.LENGTH)
def density_profile(sinks_at_t, centre, *, r_range=(None, None), members=None):
    """Fig. 6.8: local sink density against distance from a cluster centre.

    Parameters
    ----------
    sinks_at_t : DataFrame
        Rows of `sink_table` at one time (all sinks of the snapshot).
    centre : (3,) array_like
        Cluster centre of mass [pc].
    r_range : (float or None, float or None)
        Radial range of the inner-slope fit [pc]; default (None, None) means
        the range spanned by ``members`` (or all sinks if None).
    members : sequence of int, optional
        Member sink ids; the fit uses only them when given.

    Returns
    -------
    profile : DataFrame
        ``sink_id, r, rho_local, member`` sorted by r.
    slope : float
        Fitted log-log slope of rho_local vs r (thesis: about -3).
    """
    p = sinks_at_t[["x", "y", "z"]].to_numpy(float)
    r = np.linalg.norm(p - np.asarray(centre, dtype=float), axis=1)
    mem = np.ones(len(r), bool) if members is None else \
        np.isin(sinks_at_t["sink_id"].to_numpy(), np.asarray(list(members)))
    prof = pd.DataFrame({"sink_id": sinks_at_t["sink_id"].to_numpy(), "r": r,
                         "rho_local": sinks_at_t["rho_local"].to_numpy(float),
                         "member": mem}).sort_values("r", kind="stable")
    x, y = r[mem], sinks_at_t["rho_local"].to_numpy(float)[mem]
    slope, _, _ = fit_power_law_slope(x, y, r_range)
    return cc.annotate(prof.reset_index(drop=True), "density_profile"), slope


def accretion_distance_table(history, sink_ids, track):
    """Fig. 6.17: accretion time of gas against its distance from a cluster centre.

    Parameters
    ----------
    history : AccretionHistory
        Needs the accretion positions (exact logs carry them; creation
        members take the position of their protosink's row if known, else NaN).
    sink_ids : sequence of int
        The cluster's sinks (e.g. its final members).
    track : DataFrame
        The cluster's centre over time: columns ``time, x, y, z`` (e.g. the
        rows of one cluster from `cluster_table` or
        `cluster_reservoir_table`); it is interpolated linearly in time to
        each accretion time (clamped at the ends).

    Returns
    -------
    pandas.DataFrame
        ``gas_id, sink_id, t_acc, at_creation, x, y, z, r`` with r the
        distance from the interpolated centre [pc].
    """
    rows = history.gas_of(sink_ids).sort_values("time", kind="stable")
    tr = track.dropna(subset=["x", "y", "z"]).sort_values("time")
    t = rows["time"].to_numpy(float)
    c = np.stack([np.interp(t, tr["time"].to_numpy(float), tr[k].to_numpy(float))
                  for k in ("x", "y", "z")], axis=1) if len(tr) else np.full((len(t), 3), np.nan)
    p = rows[["x", "y", "z"]].to_numpy(float)
    out = pd.DataFrame({"gas_id": rows["gas_id"].to_numpy(), "sink_id": rows["sink_id"].to_numpy(),
                        "t_acc": t, "at_creation": rows["at_creation"].to_numpy(),
                        "x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
                        "r": np.linalg.norm(p - c, axis=1)})
    return cc.annotate(out, "accretion_distance")
