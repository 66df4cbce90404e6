"""Stage computations: the chapter 5-6 tables and the data each figure draws.

Every function here takes what earlier stages produced (a `SeriesView`, the
`AccretionHistory`, trace labels, other tables) and returns tidy tables
(pandas DataFrames with ``attrs["units"]``); the pipeline stores them with
`workflows.cache.save_table`.  The physics is the library's
(`clustertrace.reservoirs`, `timescales`, `properties`, `maps`); what is here
is the choice of systems and epochs each thesis figure shows, and the joins
between tables:

- the *final clusters*: traced clusters present at the last snapshot, ranked
  by sink mass (rank 0 = most massive), with their member sinks;
- Fig. 6.6: accretion sites and sink paths relative to the centre of mass of
  the ``n_reference_clusters`` most massive final clusters (thesis 6.5);
- Fig. 6.7: the two epochs (the last snapshot, and the one 80 % of the way
  from the first snapshot with sinks to the last, as the thesis's 4.7 and
  5.7 Myr of a run whose sinks start at about 0.7 Myr);
- Fig. 6.17: accretion and sink distances from each cluster's centre.

Code units throughout (pc, Msun, Myr, pc/Myr); number densities in cm^-3,
potentials in cm^2 s^-2, column densities in Msun pc^-2 and g cm^-2.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from clustertrace.core import units as cu
from clustertrace.maps import gas_scatter_table, snapshot_map
from clustertrace.properties import (centre_of_mass, clump_relation_mass,
                                     iso_density_mass, iso_potential_mass,
                                     lagrangian_radius)
from clustertrace.property_tables import (accretion_distance_table, density_profile,
                                          velocity_distance)
from clustertrace.core.snapshot import Snapshot

#: One pc/Myr in km/s.
KMS = float(cu.VELOCITY.to("km/s"))


def _units(df, units):
    df.attrs["units"] = {c: units.get(c, "") for c in df.columns}
    return df


# ---------------------------------------------------------------- labels
def labels_table(trace_labels):
    """Trace-stage labels (``snapshot, time, sink_id, cluster``) as the library's
    label DataFrame (``snapshot, time, sink_id, cluster_id``)."""
    return trace_labels.rename(columns={"cluster": "cluster_id"})


def final_clusters(labels, clusters):
    """The traced clusters present at the last snapshot, ranked by sink mass.

    Parameters
    ----------
    labels : DataFrame
        `labels_table` output.
    clusters : DataFrame
        `clustertrace.property_tables.cluster_table` output.

    Returns
    -------
    final : DataFrame
        ``cluster_id, rank, m_sinks, m_conserved, n_sinks, x, y, z, hmr_sinks,
        sf_age_mean, sf_age_dispersion`` at the last snapshot, rank 0 the most
        massive.
    members : DataFrame
        ``cluster_id, sink_id``: each final cluster's member sinks.
    """
    cols = ["cluster_id", "rank", "m_sinks", "m_conserved", "n_sinks", "x", "y", "z",
            "hmr_sinks", "sf_age_mean", "sf_age_dispersion"]
    if not len(labels) or not len(clusters):
        return (_units(pd.DataFrame(columns=cols), {}),
                pd.DataFrame({"cluster_id": pd.Series(dtype="int64"),
                              "sink_id": pd.Series(dtype="int64")}))
    k_last = int(labels["snapshot"].max())
    last = labels[(labels["snapshot"] == k_last) & (labels["cluster_id"] >= 0)]
    t_last = float(clusters["time"].max())
    at = clusters[np.isclose(clusters["time"], t_last)]
    at = at[at["cluster_id"].isin(last["cluster_id"].unique())]
    at = at.sort_values(["m_sinks", "cluster_id"], ascending=[False, True])
    final = at.assign(rank=np.arange(len(at)))[cols].reset_index(drop=True)
    members = last[["cluster_id", "sink_id"]].astype("int64").reset_index(drop=True)
    members = members[members["cluster_id"].isin(final["cluster_id"])]
    return (_units(final, {"m_sinks": "Msun", "m_conserved": "Msun", "x": "pc", "y": "pc",
                           "z": "pc", "hmr_sinks": "pc", "sf_age_mean": "Myr",
                           "sf_age_dispersion": "Myr"}),
            members.reset_index(drop=True))


def members_of(members, cluster_id):
    """Sink ids of one final cluster."""
    return members.loc[members["cluster_id"] == cluster_id, "sink_id"].to_numpy(np.int64)


def member_sets(members):
    """{cluster_id: sink ids} of every final cluster."""
    return {int(c): g["sink_id"].to_numpy(np.int64) for c, g in members.groupby("cluster_id")}


def cluster_by_rank(final, rank):
    """Cluster id of the final cluster of ``rank`` (0 = most massive), falling
    back to the most massive when there are fewer; None without clusters."""
    if not len(final):
        return None
    r = rank if rank < len(final) else 0
    return int(final.loc[final["rank"] == r, "cluster_id"].iloc[0])


# ---------------------------------------------------------------- Fig. 4.1, 6.1
def finder_totals(sink_tables, cluster_tables, times):
    """Fig. 6.1 totals from the finder run independently on every snapshot.

    Parameters
    ----------
    sink_tables : list of DataFrame
        Per snapshot ``sink_id, mass`` (the clusters stage's ``sinks.h5``).
    cluster_tables : list of DataFrame
        Per snapshot the finder's cluster table (``mass``).
    times : sequence of float
        Snapshot times [Myr].
    """
    rows = []
    for t, s, c in zip(times, sink_tables, cluster_tables):
        m = c["mass"].to_numpy(float) if len(c) else np.zeros(0)
        rows.append({"time": float(t), "m_sinks_total": float(s["mass"].sum()),
                     "n_sinks": int(len(s)), "m_clustered": float(m.sum()),
                     "m_cluster_mean": float(m.mean()) if len(m) else np.nan,
                     "m_cluster_max": float(m.max()) if len(m) else np.nan,
                     "n_clusters": int(len(m))})
    cols = ["time", "m_sinks_total", "n_sinks", "m_clustered", "m_cluster_mean",
            "m_cluster_max", "n_clusters"]
    return _units(pd.DataFrame(rows, columns=cols),
                  {"time": "Myr", "m_sinks_total": "Msun", "m_clustered": "Msun",
                   "m_cluster_mean": "Msun", "m_cluster_max": "Msun"})


# ---------------------------------------------------------------- Fig. 6.7, 6.8
def fig_6_7_epochs(sinks):
    """The two times of Fig. 6.7 (see the module doc) [Myr]; fewer if the sink
    table has fewer distinct times."""
    times = np.unique(sinks["time"].to_numpy(float)) if len(sinks) else np.zeros(0)
    if len(times) < 2:
        return times
    t0, t1 = times[0], times[-1]
    target = t0 + 0.8 * (t1 - t0)
    early = times[np.argmin(np.abs(times[:-1] - target))]
    return np.array([early, t1])


def sink_density_epochs(sinks, clusters):
    """Fig. 6.7: sink rows at the two epochs with the mass of their cluster.

    Returns
    -------
    DataFrame
        ``time, sink_id, cluster_id, rho_local`` [Msun pc^-3], ``n_proto0``
        [cm^-3] and ``m_cluster`` [Msun] (sink mass of its traced cluster at
        that time; NaN when unclustered).
    """
    epochs = fig_6_7_epochs(sinks)
    sel = sinks[np.isin(sinks["time"].to_numpy(float), epochs)]
    cm = clusters[["time", "cluster_id", "m_sinks"]].rename(columns={"m_sinks": "m_cluster"})
    out = sel[["time", "sink_id", "cluster_id", "rho_local", "n_proto0"]].merge(
        cm, on=["time", "cluster_id"], how="left")
    out.loc[out["cluster_id"] < 0, "m_cluster"] = np.nan
    return _units(out.reset_index(drop=True), {"time": "Myr", "rho_local": "Msun/pc3",
                                               "n_proto0": "cm-3", "m_cluster": "Msun"})


def density_profiles(sinks, clusters, final, members):
    """Fig. 6.8: local sink density vs distance from each final cluster's centre.

    Returns
    -------
    profiles : DataFrame
        ``cluster_id, rank, sink_id, r`` [pc], ``rho_local`` [Msun pc^-3],
        ``member`` -- all sinks of the last snapshot, once per final cluster.
    slopes : DataFrame
        ``cluster_id, rank, m_sinks, slope`` (log-log fit over the members).
    """
    prof_rows, slope_rows = [], []
    if len(final):
        t_last = float(sinks["time"].max())
        at = sinks[np.isclose(sinks["time"], t_last)]
        for row in final.itertuples():
            p, slope = density_profile(at, (row.x, row.y, row.z),
                                       members=members_of(members, row.cluster_id))
            prof_rows.append(p.assign(cluster_id=row.cluster_id, rank=row.rank))
            slope_rows.append({"cluster_id": row.cluster_id, "rank": row.rank,
                               "m_sinks": row.m_sinks, "slope": slope})
    cols = ["cluster_id", "rank", "sink_id", "r", "rho_local", "member"]
    prof = pd.concat(prof_rows, ignore_index=True)[cols] if prof_rows else \
        pd.DataFrame(columns=cols)
    slopes = pd.DataFrame(slope_rows, columns=["cluster_id", "rank", "m_sinks", "slope"])
    return (_units(prof, {"r": "pc", "rho_local": "Msun/pc3"}),
            _units(slopes, {"m_sinks": "Msun"}))


# ---------------------------------------------------------------- Fig. 6.11
def mass_radius_reference(clusters, iso_densities, iso_potentials, n=50, clumps=None):
    """Fig. 6.11 reference lines over the clusters' range of 2 x half-mass radius.

    Parameters
    ----------
    clumps : (float, float), optional
        Coefficients of the clump relation (`clustertrace.properties.
        clump_relation_mass`), drawn at R_eff = R / 2; None: not drawn.

    Returns
    -------
    DataFrame
        ``kind`` ("density" [Msun pc^-3] / "potential" [cm^2 s^-2] / "clumps"
        [value: the slope]), ``value``, ``R`` [pc] (= 2 x half-mass radius),
        ``M`` [Msun].
    """
    r2 = 2.0 * clusters["hmr_sinks"].to_numpy(float) if len(clusters) else np.zeros(0)
    r2 = r2[np.isfinite(r2) & (r2 > 0)]
    lo, hi = (r2.min() / 2, r2.max() * 2) if len(r2) else (0.01, 10.0)
    R = np.geomspace(lo, hi, n)
    rows = [pd.DataFrame({"kind": "density", "value": float(d), "R": R,
                          "M": iso_density_mass(R, d)}) for d in iso_densities]
    rows += [pd.DataFrame({"kind": "potential", "value": float(p), "R": R,
                           "M": iso_potential_mass(R, p)}) for p in iso_potentials]
    if clumps is not None:
        rows.append(pd.DataFrame({"kind": "clumps", "value": float(clumps[1]), "R": R,
                                  "M": clump_relation_mass(R / 2.0, clumps)}))
    out = pd.concat(rows, ignore_index=True) if rows else \
        pd.DataFrame(columns=["kind", "value", "R", "M"])
    return _units(out, {"R": "pc", "M": "Msun"})


# ---------------------------------------------------------------- Fig. 6.6, 6.17
def reference_track(cluster_res, cluster_ids):
    """Centre of mass of the sinks of several final clusters at every snapshot.

    Parameters
    ----------
    cluster_res : DataFrame
        `cluster_reservoir_table` rows (``time, cluster_id, m_sinks, x, y, z``).
    cluster_ids : sequence of int

    Returns
    -------
    DataFrame
        ``time, x, y, z`` [pc] (times where at least one has sinks).
    """
    sub = cluster_res[cluster_res["cluster_id"].isin(list(cluster_ids))
                      & (cluster_res["m_sinks"] > 0)].dropna(subset=["x", "y", "z"])
    rows = []
    for t, g in sub.groupby("time"):
        c = centre_of_mass(g[["x", "y", "z"]].to_numpy(float), g["m_sinks"].to_numpy(float))
        rows.append({"time": float(t), "x": c[0], "y": c[1], "z": c[2]})
    return _units(pd.DataFrame(rows, columns=["time", "x", "y", "z"]),
                  {"time": "Myr", "x": "pc", "y": "pc", "z": "pc"})


def _track_at(track, times):
    """Track centre linearly interpolated (clamped) at ``times``: (N, 3)."""
    t = np.asarray(times, dtype=float)
    if not len(track):
        return np.full((len(t), 3), np.nan)
    tt = track["time"].to_numpy(float)
    return np.stack([np.interp(t, tt, track[k].to_numpy(float)) for k in ("x", "y", "z")],
                    axis=1)


def _with_protosink_flag(table, history):
    _, proto = history.flags(table["gas_id"].to_numpy(np.int64))
    return table.assign(is_protosink=proto)


def sink_paths(sinks, sink_ids, track):
    """Sink positions relative to a centre track, and distance [pc], per snapshot."""
    s = sinks[sinks["sink_id"].isin(np.asarray(sink_ids))].sort_values(["sink_id", "time"])
    c = _track_at(track, s["time"])
    p = s[["x", "y", "z"]].to_numpy(float) - c
    return pd.DataFrame({"sink_id": s["sink_id"].to_numpy(np.int64),
                         "time": s["time"].to_numpy(float), "dx": p[:, 0], "dy": p[:, 1],
                         "dz": p[:, 2], "r": np.linalg.norm(p, axis=1)})


def formation_sites(history, paths, acc):
    """Where each sink formed, relative to the track: its protosink's accretion
    position when known, else its first path point.

    Parameters
    ----------
    history : AccretionHistory
    paths : DataFrame
        `sink_paths` output.
    acc : DataFrame
        Accretion rows relative to the same track (``sink_id, t_acc,
        is_protosink, dx, dy, dz, r``).
    """
    rows = []
    for sid, g in paths.groupby("sink_id"):
        t_form = float(history.formation_time([sid])[0])
        pr = acc[(acc["sink_id"] == sid) & acc["is_protosink"]].dropna(subset=["r"])
        src = pr.iloc[0] if len(pr) else g.sort_values("time").iloc[0]
        rows.append({"sink_id": int(sid),
                     "t_form": t_form if np.isfinite(t_form) else float(g["time"].min()),
                     "dx": float(src["dx"]), "dy": float(src["dy"]), "dz": float(src["dz"]),
                     "r": float(src["r"]), "from_protosink": bool(len(pr))})
    return pd.DataFrame(rows, columns=["sink_id", "t_form", "dx", "dy", "dz", "r",
                                       "from_protosink"])


def accretion_sites(history, sink_ids, track):
    """Accretion positions of the gas of ``sink_ids`` relative to ``track``.

    Uses `clustertrace.property_tables.accretion_distance_table` (distance ``r``
    from the interpolated centre) and adds the offsets ``dx, dy, dz`` [pc]
    and the protosink flag.
    """
    a = accretion_distance_table(history, sink_ids, track)
    c = _track_at(track, a["t_acc"])
    p = a[["x", "y", "z"]].to_numpy(float) - c
    a = a.assign(dx=p[:, 0], dy=p[:, 1], dz=p[:, 2])
    return _with_protosink_flag(a, history)


PATH_UNITS = {"time": "Myr", "t_acc": "Myr", "t_form": "Myr", "dx": "pc", "dy": "pc",
              "dz": "pc", "r": "pc", "x": "pc", "y": "pc", "z": "pc"}


def accretion_maps_6_6(history, sinks, cluster_res, final, members, n_reference):
    """Fig. 6.6 data for the two most massive final clusters.

    Returns
    -------
    sites, paths, formation : DataFrame
        Accretion sites, sink paths and formation sites relative to the centre
        of mass of the ``n_reference`` most massive final clusters, each with
        ``cluster_id, rank``.
    """
    ref = reference_track(cluster_res, final["cluster_id"].head(int(n_reference)))
    sites, paths, forms = [], [], []
    for row in final.head(2).itertuples():
        ids = members_of(members, row.cluster_id)
        a = accretion_sites(history, ids, ref)
        p = sink_paths(sinks, ids, ref)
        tag = {"cluster_id": row.cluster_id, "rank": row.rank}
        sites.append(a.assign(**tag))
        paths.append(p.assign(**tag))
        forms.append(formation_sites(history, p, a).assign(**tag))
    return tuple(_units(pd.concat(x, ignore_index=True) if x else pd.DataFrame(), PATH_UNITS)
                 for x in (sites, paths, forms))


def accretion_distance_6_17(history, sinks, cluster_res, final, members, n=3):
    """Fig. 6.17 data for the ``n`` most massive final clusters.

    Each cluster's centre is its sinks' centre of mass over time (rows of the
    cluster reservoir table); accretion distances come from
    `accretion_distance_table`, sink paths are the members' distances from the
    same centre at each snapshot.

    Returns
    -------
    acc, paths, formation : DataFrame
        Each with ``cluster_id, rank``.
    """
    acc, paths, forms = [], [], []
    for row in final.head(n).itertuples():
        ids = members_of(members, row.cluster_id)
        track = cluster_res[cluster_res["cluster_id"] == row.cluster_id][
            ["time", "x", "y", "z"]].dropna()
        a = accretion_sites(history, ids, track)
        p = sink_paths(sinks, ids, track)
        tag = {"cluster_id": row.cluster_id, "rank": row.rank}
        acc.append(a.assign(**tag))
        paths.append(p.assign(**tag))
        forms.append(formation_sites(history, p, a).assign(**tag))
    return tuple(_units(pd.concat(x, ignore_index=True) if x else pd.DataFrame(), PATH_UNITS)
                 for x in (acc, paths, forms))


def velocity_profile_6_14(snap, final, members, gas_radius):
    """Fig. 6.14: v_y vs distance for the second most massive final cluster
    (the most massive when there is only one) at the last snapshot."""
    cid = cluster_by_rank(final, 1)
    vd = velocity_distance(snap, members_of(members, cid), gas_radius=gas_radius)
    vd.attrs["cluster_id"] = cid
    vd.attrs["rank"] = int(final.loc[final["cluster_id"] == cid, "rank"].iloc[0])
    return vd


# ---------------------------------------------------------------- maps
def subsample(df, max_rows, seed=0):
    """At most ``max_rows`` rows of ``df`` drawn without replacement (seeded);
    ``attrs["fraction"]`` records the fraction kept."""
    n = len(df)
    if n <= max_rows:
        out = df.copy()
        frac = 1.0
    else:
        keep = np.sort(np.random.default_rng(seed).choice(n, int(max_rows), replace=False))
        out = df.iloc[keep].reset_index(drop=True)
        frac = max_rows / n
    out.attrs = dict(df.attrs, fraction=frac)
    return out


def map_table(cmap, *, value_name=None, value_scale=1.0, value_offset=0.0, **attrs):
    """A `ColumnDensityMap` as a table: one row per pixel.

    Columns ``ix, iy, x, y`` (pixel centre) [pc], ``sigma`` [Msun pc^-2],
    ``sigma_cgs`` [g cm^-2] and, with ``value_name``, the projected mean
    ``(mean_value - value_offset) * value_scale``.  ``attrs`` hold the edges,
    the projected axes, the masses and anything passed in.
    """
    from clustertrace.maps import SIGMA_CGS
    ny, nx = cmap.sigma.shape
    iy, ix = np.mgrid[0:ny, 0:nx]
    xc = 0.5 * (cmap.x_edges[:-1] + cmap.x_edges[1:])
    yc = 0.5 * (cmap.y_edges[:-1] + cmap.y_edges[1:])
    df = pd.DataFrame({"ix": ix.ravel(), "iy": iy.ravel(), "x": xc[ix.ravel()],
                       "y": yc[iy.ravel()], "sigma": cmap.sigma.ravel(),
                       "sigma_cgs": cmap.sigma.ravel() * SIGMA_CGS})
    units = {"x": "pc", "y": "pc", "sigma": "Msun/pc2", "sigma_cgs": "g/cm2"}
    if value_name is not None:
        df[value_name] = (cmap.mean_value.ravel() - value_offset) * value_scale
    df.attrs.update(attrs)
    df.attrs.update({"x_edges": cmap.x_edges.tolist(), "y_edges": cmap.y_edges.tolist(),
                     "axes": list(cmap.axes), "mass_in": cmap.mass_in,
                     "mass_total": cmap.mass_total, "nx": nx, "ny": ny})
    return _units(df, units | ({value_name: "km/s"} if value_name else {}))


def padded_extent(snap, axes):
    """Map limits [pc] around a snapshot's gas: its range along the two projected
    axes, padded by twice the median smoothing length (so that particles at
    the edge keep most of their kernel on the map)."""
    p, h = snap.gas["pos"], snap.gas["h"]
    pad = 2.0 * float(np.median(h))
    a, b = axes
    return (p[:, a].min() - pad, p[:, a].max() + pad, p[:, b].min() - pad,
            p[:, b].max() + pad)


def velocity_map_t0(snap, npix):
    """Fig. 5.1 (and the grey background of 5.2, 6.5): x-y column density of all
    gas at the first snapshot with the mass-weighted v_y relative to the
    centre of mass of gas and sinks [km/s]."""
    g, s = snap.gas, snap.sinks
    pos = [g["vel"]] + ([s["vel"]] if len(s) else [])
    mass = [g["mass"]] + ([s["mass"]] if len(s) else [])
    vcom = centre_of_mass(np.concatenate(pos), np.concatenate(mass))
    cm = snapshot_map(snap, axes=(0, 1), npix=npix, values="vy",
                      extent=padded_extent(snap, (0, 1)))
    return map_table(cm, value_name="vy_kms", value_scale=KMS, value_offset=vcom[1],
                     time=snap.time, vcom_kms=(vcom * KMS).tolist())


def gas_map(snap, axes, npix, **kwargs):
    """Column density map of a snapshot's (live) gas over `padded_extent`, as a table."""
    kwargs.setdefault("extent", padded_extent(snap, axes))
    cm = snapshot_map(snap, axes=axes, npix=npix, **kwargs)
    return map_table(cm, time=snap.time)


def zoom_centre_and_radius(snap, history, sink_ids):
    """Centre of mass [pc] of a set of sinks and the gas they will still accrete
    in ``snap``, and the radius holding 95 % of that mass [pc]."""
    gid = np.asarray(snap.gas["id"], np.int64) if len(snap.gas) else np.zeros(0, np.int64)
    sid, tac = history.lookup(gid)
    keep = np.isin(sid, sink_ids) & (tac > snap.time)
    pos = [snap.gas["pos"][keep]] if len(gid) else []
    mass = [snap.gas["mass"][keep]] if len(gid) else []
    if len(snap.sinks):
        sk = np.isin(np.asarray(snap.sinks["id"], np.int64), sink_ids)
        pos.append(snap.sinks["pos"][sk])
        mass.append(snap.sinks["mass"][sk])
    snap.gas.release()
    p = np.concatenate(pos) if pos else np.zeros((0, 3))
    m = np.concatenate(mass) if mass else np.zeros(0)
    if not m.sum() > 0:
        return np.full(3, np.nan), np.nan
    c = centre_of_mass(p, m)
    return c, lagrangian_radius(p, m, 0.95, centre=c)


def zoom_maps(snap, history, sink_ids, centre, width, npix, axes=(0, 1)):
    """Fig. 6.4 panel: all gas and gas still to be accreted by ``sink_ids``.

    Returns
    -------
    all_gas, cluster_gas, sinks : DataFrame
        The two maps (tables) and the member sinks present (``sink_id, x, y, z``).
    """
    common = dict(axes=axes, npix=npix, centre=centre, width=width)
    a = map_table(snapshot_map(snap, **common), time=snap.time, width=width,
                  centre=list(map(float, centre)))
    b = map_table(snapshot_map(snap, history=history, sink_ids=sink_ids, **common),
                  time=snap.time, width=width, centre=list(map(float, centre)))
    if len(snap.sinks):
        ids = np.asarray(snap.sinks["id"], np.int64)
        sel = np.isin(ids, sink_ids)
        p = snap.sinks["pos"][sel]
        s = pd.DataFrame({"sink_id": ids[sel], "x": p[:, 0], "y": p[:, 1], "z": p[:, 2]})
    else:
        s = pd.DataFrame(columns=["sink_id", "x", "y", "z"])
    return a, b, _units(s, {"x": "pc", "y": "pc", "z": "pc"})


def scatter_t0(snap, history, final, members, *, mu, max_points, y_bins=160, n_bins=120):
    """Per-particle data of Figs. 5.2, 5.3, 6.5 at the first snapshot.

    Returns
    -------
    accreted : DataFrame
        `gas_scatter_table` rows of gas accreted later (subsampled to
        ``max_points``): ``x, y, z, n, t_acc, sink_id, cluster_id,
        cluster_mass`` (final cluster and its conserved mass, -1 / NaN when
        the gas goes to no final cluster).
    cities : DataFrame
        Fig. 5.3 grey layer: mass of all gas per (y, log10 n) cell:
        ``y_lo, y_hi, logn_lo, logn_hi, mass``.
    """
    sink_to_cluster = {int(s): int(c) for c, s in
                       zip(members["cluster_id"], members["sink_id"])}
    cmass = dict(zip(final["cluster_id"].astype(int), final["m_conserved"].astype(float)))
    # the per-particle table of the gas accreted later only (a few % of the gas),
    # not of all gas: its columns other than the velocities (not kept here)
    # are per row, so the rows are those of the table of the whole snapshot
    g = snap.gas
    gid = np.asarray(g["id"], np.int64)
    sid, tac = history.lookup(gid)
    later = np.flatnonzero((sid >= 0) & (tac > snap.time))
    del sid, tac
    sub = {"id": gid[later]}
    del gid
    g.release("id")
    for c in ("pos", "vel", "mass", "rho"):
        sub[c] = g[c][later]
    g.release("vel")
    with np.errstate(invalid="ignore", divide="ignore"):
        sc = gas_scatter_table(Snapshot(snap.time, gas=sub, sinks=snap.sinks), history,
                               sink_to_cluster=sink_to_cluster or None,
                               cluster_mass=cmass or None, mu=mu)
    del sub
    acc = sc[sc["accreted"]][["gas_id", "x", "y", "z", "n", "mass", "t_acc", "sink_id",
                              "cluster_id", "cluster_mass"]]
    acc.attrs = dict(sc.attrs)
    acc_units = dict(sc.attrs.get("units", {}))
    del sc
    acc = subsample(acc.reset_index(drop=True), max_points)
    # Fig. 5.3 grey layer over all gas, from the columns themselves
    logn = np.log10(cu.number_density_cgs(np.asarray(g["rho"], float), mu))
    g.release("rho")
    y = np.asarray(g["pos"][:, 1], float)
    ok = np.isfinite(logn) & np.isfinite(y)
    H, ye, ne = np.histogram2d(y[ok], logn[ok], bins=(y_bins, n_bins),
                               weights=np.asarray(g["mass"], float)[ok])
    g.release()
    iy, ink = np.nonzero(H > 0)
    cities = pd.DataFrame({"y_lo": ye[iy], "y_hi": ye[iy + 1], "logn_lo": ne[ink],
                           "logn_hi": ne[ink + 1], "mass": H[iy, ink]})
    return (_units(acc, acc_units),
            _units(cities, {"y_lo": "pc", "y_hi": "pc", "logn_lo": "dex(cm-3)",
                            "logn_hi": "dex(cm-3)", "mass": "Msun"}))


def sink_radii(snap):
    """Median accretion (outer) and inner radius of the sinks of ``snap`` [pc]."""
    s = snap.sinks
    r_acc = float(np.median(s["r_acc"])) if len(s) and "r_acc" in s else np.nan
    r_in = float(np.median(s["r_in"])) if len(s) and "r_in" in s else np.nan
    return r_acc, r_in




# --------------------------------------------------------------------------
# chapter 7
# --------------------------------------------------------------------------
def association_choice(detection, diagnostics, system=None):
    """The one-row ``choice`` table of the associations stage.

    Parameters
    ----------
    detection : AssociationResult
    diagnostics : SystemDiagnostics
    system : int, optional
        A traced cluster named by the user (default the detector's choice,
        `clustertrace.associations.chosen_system`).

    Returns
    -------
    DataFrame
        ``system, flagged, snapshot_min`` (-1 if undefined), ``t_min`` [Myr]
        (NaN if undefined), ``n_members``, ``n_candidates``, ``comparisons``
        (space-separated traced cluster ids, nearest first), ``reason`` (why
        the system is not flagged, "" if it is).
    """
    from clustertrace.associations import chosen_system
    name, flagged, ev = chosen_system(detection.evidence, system)
    comps = [int(c) for c in detection.comparisons_of(name)
             if c in diagnostics.member_sets]
    snap = ev["snapshot_min"] if ev is not None else np.nan
    return pd.DataFrame({
        "system": [int(name)], "flagged": [bool(flagged)],
        "snapshot_min": [int(snap) if np.isfinite(snap) else -1],
        "t_min": [float(ev["t_min"]) if ev is not None else np.nan],
        "n_members": [int(len(diagnostics.member_sets[name]))],
        "n_candidates": [int(len(detection.candidates))],
        "comparisons": [" ".join(str(c) for c in comps)],
        "reason": ["" if flagged or ev is None else str(ev["reason"])]})
