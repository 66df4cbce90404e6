"""Chapter 6 figures, drawn from the pipeline's stage outputs only."""
from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.ticker import FuncFormatter, NullFormatter

from .style import AXIS_NAMES, legend_outside, new_figure


def fig_6_1(totals):
    """Fig. 6.1: sink and cluster masses and the number of clusters over time.

    Parameters
    ----------
    totals : pandas.DataFrame
        ``time`` [Myr], ``m_sinks_total``, ``m_clustered``, ``m_cluster_mean``,
        ``m_cluster_max`` [Msun], ``n_clusters``.
    """
    fig, ax = new_figure()
    t = totals["time"]
    ax.plot(t, totals["m_sinks_total"], "k-", label="all sinks")
    ax.plot(t, totals["m_clustered"], "b-", label="in clusters")
    ax.plot(t, totals["m_cluster_max"], "r--", label="most massive cluster")
    ax.plot(t, totals["m_cluster_mean"], "g:", label="mean cluster")
    ax.set_yscale("log")
    ax.set_xlabel("time [Myr]")
    ax.set_ylabel(r"mass [M$_\odot$]")
    ax2 = ax.twinx()
    ax2.step(t, totals["n_clusters"], where="mid", color="0.5", lw=1)
    ax2.set_ylabel("number of clusters", color="0.4")
    ax.legend(loc="upper left")
    return fig


def fig_6_9(tracks, events, lifetimes):
    """Fig. 6.9: the mass merger tree.

    Cluster mass against time; lines join each traced cluster's successive
    snapshots, coloured by the cluster's lifetime along its main branch
    (dashed across snapshots where it was missing and bridged); merger points
    as dots, red for major (> 30 %) and blue for minor mergers; sinks passed
    from one cluster to another that goes on (``transfer`` events, e.g. part
    of a cluster joining another) as grey triangles on the losing cluster's
    line, so every drop in a cluster's mass is marked by the event behind it.

    Parameters
    ----------
    tracks : pandas.DataFrame
        ``cluster, snapshot, time, mass`` per traced cluster and snapshot.
    events : pandas.DataFrame
        The tracer's events (``kind``, ``time``, ``cluster``, ``other``,
        ``mass``, ``major``...).
    lifetimes : pandas.DataFrame
        ``cluster`` and ``lifetime`` [Myr].
    """
    fig, ax = new_figure()
    life = dict(zip(lifetimes["cluster"], lifetimes["lifetime"]))
    segs, vals, gaps = [], [], []
    for c, g in tracks.sort_values("snapshot").groupby("cluster"):
        pts = g[["time", "mass"]].to_numpy()
        snap = g["snapshot"].to_numpy()
        for k in range(len(pts) - 1):
            (gaps if snap[k + 1] - snap[k] > 1 else segs).append([pts[k], pts[k + 1]])
            if snap[k + 1] - snap[k] == 1:
                vals.append(life.get(c, 0.0))
    if segs:
        lc = LineCollection(segs, array=np.asarray(vals), cmap="viridis", lw=1.5)
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="lifetime [Myr]")
    if gaps:
        ax.add_collection(LineCollection(gaps, colors="0.5", lw=1.0, linestyles="--",
                                         label="missing, bridged"))
    at = tracks.set_index(["cluster", "snapshot"])["mass"]
    mer = events[events["kind"] == "merger"]
    if len(mer):
        merged = mer.merge(tracks[["cluster", "snapshot", "mass"]].rename(
            columns={"mass": "m_merged"}), on=["cluster", "snapshot"], how="left")
        major = merged["major"].astype(bool)
        for sel, colour, label in ((major, "r", "major merger"), (~major, "b", "minor merger")):
            if sel.any():
                ax.scatter(merged.loc[sel, "time"], merged.loc[sel, "m_merged"], c=colour,
                           s=25, zorder=3, label=label)
    tr = events[events["kind"] == "transfer"]
    if len(tr):
        passed = tr.groupby(["other", "snapshot"]).agg(time=("time", "first"),
                                                      mass=("mass", "sum")).reset_index()
        keys = list(zip(passed["other"], passed["snapshot"]))
        on_line = np.array([k in at.index for k in keys])
        y = np.array([at.loc[k] if ok else np.nan for k, ok in zip(keys, on_line)])
        ax.scatter(passed["time"][on_line], y[on_line], marker="v", c="0.4",
                   s=(12 + 40 * passed["mass"] / passed["mass"].max())[on_line], zorder=3,
                   label="sinks passed to another cluster")
    if len(mer) or len(tr) or gaps:
        ax.legend(loc="upper left")
    ax.autoscale()
    ax.set_yscale("log")
    ax.set_xlabel("time [Myr]")
    ax.set_ylabel(r"cluster mass [M$_\odot$]")
    return fig


# ---------------------------------------------------------------------------
# Figs. 6.2-6.8, 6.10-6.19 (6.1 and 6.9 above)
# ---------------------------------------------------------------------------
MSUN = r"M$_\odot$"


def _time_colour(fig, ax, x, y, t, *, s=12, label="time [Myr]", **kwargs):
    sc = ax.scatter(x, y, c=t, s=s, cmap="viridis", lw=0, **kwargs)
    fig.colorbar(sc, ax=ax, label=label)
    return sc


#: Marker area of the sinks over the grey gas of Fig. 6.2 [points^2].
SINK_MARKER_SIZE = 22


def fig_6_2(gas_map, sinks, clusters):
    """Fig. 6.2: x-z column density of gas (grey), sinks as gold dots edged in
    black and clusters as open red circles at their centres of mass, last snapshot.

    Parameters
    ----------
    gas_map : pandas.DataFrame
        x-z map table of the last snapshot's gas.
    sinks : pandas.DataFrame
        Sink-table rows of the last snapshot (``x, z`` [pc]).
    clusters : pandas.DataFrame
        Cluster-table rows of the last snapshot (``x, z`` [pc]).
    """
    from .style import grey_column_density, map_axis_labels
    fig, ax = new_figure()
    im = grey_column_density(ax, gas_map)
    if im is not None:
        fig.colorbar(im, ax=ax, label=r"$\Sigma_{\rm gas}$ [g cm$^{-2}$]")
    ax.scatter(sinks["x"], sinks["z"], s=SINK_MARKER_SIZE, c="gold", edgecolors="k",
               lw=0.6, zorder=3, label="sinks")
    ax.scatter(clusters["x"], clusters["z"], s=120, facecolors="none",
               edgecolors="r", lw=1.2, zorder=4, label="clusters")
    map_axis_labels(ax, gas_map)
    legend_outside(fig, ax)
    return fig


def fig_6_3(sinks):
    """Fig. 6.3: x-z map of sinks coloured by star formation age, last snapshot.

    Parameters
    ----------
    sinks : pandas.DataFrame
        Sink-table rows of the last snapshot: ``x, z`` [pc], ``sf_age`` [Myr].
    """
    fig, ax = new_figure()
    _time_colour(fig, ax, sinks["x"], sinks["z"], sinks["sf_age"], s=10,
                 label="star formation age [Myr]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [pc]")
    ax.set_ylabel("z [pc]")
    return fig


def fig_6_4(panels):
    """Fig. 6.4: the most massive final cluster at four times; left all gas,
    right only the gas still to be accreted by the cluster; member sinks white.

    Parameters
    ----------
    panels : list of (DataFrame, DataFrame, DataFrame)
        Per time: the all-gas map table, the cluster-gas map table (same
        extent) and the member sinks present (``x, y`` [pc]).
    """
    from matplotlib.colors import LogNorm
    from .style import map_image
    fig, axes = new_figure(nrows=len(panels), ncols=2, figsize=(6.0, 2.6 * len(panels)),
                           squeeze=False)
    imgs = [map_image(t, "sigma_cgs") for p in panels for t in p[:2]]
    vals = np.concatenate([i[np.isfinite(i) & (i > 0)] for i, _ in imgs] or [np.ones(1)])
    norm = LogNorm(vmin=max(vals.max() * 1e-4, vals.min()), vmax=vals.max())
    im = None
    for row, (all_gas, cl_gas, sinks) in enumerate(panels):
        for col, tab in enumerate((all_gas, cl_gas)):
            ax = axes[row, col]
            img, ext = map_image(tab, "sigma_cgs")
            im = ax.imshow(np.where(img > 0, img, np.nan), origin="lower", extent=ext,
                           cmap="inferno", norm=norm, interpolation="nearest")
            ax.set_facecolor("black")
            ax.scatter(sinks["x"], sinks["y"], s=4, c="w", lw=0)
            ax.set_title(f"t = {tab.attrs['time']:.3g} Myr, "
                         f"{'all gas' if col == 0 else 'cluster gas'}", fontsize=8)
            ax.set_xlabel("x [pc]")
            ax.set_ylabel("y [pc]")
    fig.colorbar(im, ax=axes, label=r"$\Sigma$ [g cm$^{-2}$]", shrink=0.6)
    return fig


def fig_6_5(background, cluster_gas):
    """Fig. 6.5: t = 0 positions of gas accreted to each final cluster, coloured by
    the final cluster mass, over all gas (grey).

    Parameters
    ----------
    background : pandas.DataFrame
        x-y map table of all gas at t = 0.
    cluster_gas : pandas.DataFrame
        ``x, y`` [pc], ``cluster_mass`` [Msun] of gas that goes to a final cluster.
    """
    from matplotlib.colors import LogNorm
    from .style import grey_column_density, map_axis_labels
    fig, ax = new_figure()
    grey_column_density(ax, background)
    sc = ax.scatter(cluster_gas["x"], cluster_gas["y"], c=cluster_gas["cluster_mass"],
                    s=1.5, lw=0, cmap="viridis", norm=LogNorm())
    fig.colorbar(sc, ax=ax, label=rf"final cluster mass [{MSUN}]")
    map_axis_labels(ax, background)
    return fig


def fig_6_6(sites, paths, formation):
    """Fig. 6.6: gas at its accretion position (relative to the reference centre of
    mass) coloured by accretion time, sink formation sites (purple) and sink
    paths (grey) of the two most massive final clusters.

    Parameters
    ----------
    sites : pandas.DataFrame
        ``dx, dy`` [pc], ``t_acc`` [Myr].
    paths : pandas.DataFrame
        ``sink_id, time, dx, dy`` [pc].
    formation : pandas.DataFrame
        ``dx, dy`` [pc] per sink.
    """
    fig, ax = new_figure()
    segs = [g.sort_values("time")[["dx", "dy"]].to_numpy() for _, g in
            paths.groupby("sink_id")]
    ax.add_collection(LineCollection(segs, colors="0.55", lw=0.8, zorder=1))
    ok = np.isfinite(sites["dx"])
    sc = ax.scatter(sites.loc[ok, "dx"], sites.loc[ok, "dy"], c=sites.loc[ok, "t_acc"],
                    s=2, lw=0, cmap="plasma", zorder=2)
    fig.colorbar(sc, ax=ax, label="accretion time [Myr]")
    ax.scatter(formation["dx"], formation["dy"], s=25, c="purple", zorder=3,
               label="sink formation")
    ax.autoscale()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(r"$x - x_{\rm com}$ [pc]")
    ax.set_ylabel(r"$y - y_{\rm com}$ [pc]")
    ax.legend(loc="upper right")
    return fig


def fig_6_7(sinks):
    """Fig. 6.7: sink local density (eq. 6.1) at two times vs the initial density
    of its protosink; unclustered grey, clustered coloured by cluster mass.

    Parameters
    ----------
    sinks : pandas.DataFrame
        ``time`` [Myr], ``n_proto0`` [cm^-3], ``rho_local`` [Msun pc^-3],
        ``cluster_id``, ``m_cluster`` [Msun].
    """
    from matplotlib.colors import LogNorm
    times = np.unique(sinks["time"])
    fig, axes = new_figure(ncols=max(len(times), 1), figsize=(4.2 * max(len(times), 1), 3.8),
                           squeeze=False, sharey=True)
    mc = sinks["m_cluster"].to_numpy(float)
    fin = mc[np.isfinite(mc) & (mc > 0)]
    norm = LogNorm(fin.min(), fin.max()) if len(fin) else None
    sc = None
    for ax, t in zip(axes[0], times):
        g = sinks[sinks["time"] == t]
        free = g["cluster_id"] < 0
        ax.scatter(g.loc[free, "n_proto0"], g.loc[free, "rho_local"], s=8, c="0.6", lw=0,
                   label="unclustered")
        if (~free).any():
            sc = ax.scatter(g.loc[~free, "n_proto0"], g.loc[~free, "rho_local"], s=12,
                            c=g.loc[~free, "m_cluster"], cmap="viridis", norm=norm, lw=0)
        ax.set_xscale("log")
        ax.set_yscale("log")
        # minor labels only at 2 and 5 x 10^k: 3 and 4 x 10^k collide
        ax.xaxis.set_minor_formatter(FuncFormatter(_label_2_5))
        ax.yaxis.set_minor_formatter(FuncFormatter(_label_2_5))
        ax.set_title(f"t = {t:.3g} Myr")
        ax.set_xlabel(r"initial protosink density $n$ [cm$^{-3}$]")
    axes[0, 0].set_ylabel(rf"sink local density [{MSUN} pc$^{{-3}}$]")
    if sc is not None:
        fig.colorbar(sc, ax=axes, label=rf"cluster mass [{MSUN}]")
    return fig


#: Colours of the three most massive clusters (Figs. 6.8, 6.17).
TOP_COLOURS = ("tab:red", "tab:blue", "tab:green")


def fig_6_8(profiles, slopes):
    """Fig. 6.8: sink local density vs distance from each final cluster's centre of
    mass; the three most massive in colour (with their fitted inner slopes),
    the others grey; last snapshot.

    Parameters
    ----------
    profiles : pandas.DataFrame
        ``rank, r`` [pc], ``rho_local`` [Msun pc^-3].
    slopes : pandas.DataFrame
        ``rank, m_sinks, slope``.
    """
    fig, ax = new_figure()
    rest = profiles[profiles["rank"] >= 3]
    ax.scatter(rest["r"], rest["rho_local"], s=4, c="0.65", lw=0, label="other clusters")
    for rank in range(3):
        g = profiles[profiles["rank"] == rank]
        if not len(g):
            continue
        s = slopes[slopes["rank"] == rank].iloc[0]
        ax.scatter(g["r"], g["rho_local"], s=9, c=TOP_COLOURS[rank], lw=0,
                   label=f"{s['m_sinks']:.3g} {MSUN}, inner slope {s['slope']:.2f}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("distance from cluster centre of mass [pc]")
    ax.set_ylabel(rf"sink local density [{MSUN} pc$^{{-3}}$]")
    ax.legend(loc="lower left")
    return fig


def fig_6_10(cluster_res):
    """Fig. 6.10: half-mass radius of the conserved mass (sinks + gas still to be
    accreted) of each final cluster vs time, coloured by final mass.

    Parameters
    ----------
    cluster_res : pandas.DataFrame
        `cluster_reservoir_table`: ``cluster_id, time`` [Myr],
        ``hmr_conserved`` [pc], ``m_conserved`` [Msun] (constant per cluster).
    """
    import matplotlib
    import matplotlib.cm as cm
    from matplotlib.colors import LogNorm
    fig, ax = new_figure()
    m = cluster_res.groupby("cluster_id")["m_conserved"].max()
    norm = LogNorm(m.min(), m.max()) if m.max() > 1.01 * m.min() else \
        LogNorm(m.min() / 2, m.min() * 2)
    cmap = matplotlib.colormaps["viridis"]
    for c, g in cluster_res.sort_values("time").groupby("cluster_id"):
        g = g[np.isfinite(g["hmr_conserved"])]
        ax.plot(g["time"], g["hmr_conserved"], "-o", ms=3, lw=1, color=cmap(norm(m[c])))
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax,
                 label=rf"final cluster mass [{MSUN}]")
    ax.set_yscale("log")
    ax.set_xlabel("time [Myr]")
    ax.set_ylabel("half-mass radius (conserved mass) [pc]")
    return fig


def _label_2_5(value, _pos):
    """Tick label of a log axis' minor tick at 2 or 5 x 10^k, else none."""
    if not value > 0:
        return ""
    mant = value / 10.0 ** np.floor(np.log10(value))
    return f"{value:g}" if round(mant) in (2, 5) and abs(mant - round(mant)) < 1e-6 else ""


def fig_6_11(clusters, reference):
    """Fig. 6.11: cluster mass vs 2 x half-mass radius, all clusters all times,
    coloured by time, with iso-density and iso-potential lines and the clump
    mass-radius relation (solid magenta, as in the thesis) when given.

    Parameters
    ----------
    clusters : pandas.DataFrame
        Cluster table: ``time`` [Myr], ``m_sinks`` [Msun], ``hmr_sinks`` [pc].
    reference : pandas.DataFrame
        ``kind, value, R`` [pc], ``M`` [Msun] (`workflows.tables.mass_radius_reference`).
    """
    fig, ax = new_figure()
    ok = clusters["hmr_sinks"] > 0
    _time_colour(fig, ax, 2 * clusters.loc[ok, "hmr_sinks"], clusters.loc[ok, "m_sinks"],
                 clusters.loc[ok, "time"])
    colours = iter(("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple",
                    "tab:brown", "tab:pink", "tab:olive"))
    for (kind, value), g in reference.groupby(["kind", "value"], sort=False):
        if kind == "clumps":
            ax.plot(g["R"], g["M"], "-", color="magenta", lw=1.5,
                    label=rf"clumps, Urquhart et al. 2014 (M $\propto$ R$^{{{value:.2f}}}$)")
            continue
        if kind == "density":
            lab = rf"$\rho$ = {value:.0e} {MSUN} pc$^{{-3}}$"
            ls = "--"
        else:
            lab = rf"$|\Phi|$ = {value:.0e} cm$^2$ s$^{{-2}}$"
            ls = ":"
        ax.plot(g["R"], g["M"], ls=ls, color=next(colours, "0.3"), lw=1.2, label=lab)
    ax.set_xscale("log")
    ax.set_yscale("log")
    lo = clusters.loc[ok, "m_sinks"].min() if ok.any() else 1.0
    hi = clusters.loc[ok, "m_sinks"].max() if ok.any() else 10.0
    ax.set_ylim(lo / 5, hi * 5)
    ax.set_xlabel(r"2 $\times$ half-mass radius [pc]")
    ax.set_ylabel(rf"cluster mass [{MSUN}]")
    # minor labels only at 2 and 5 x 10^k (all of them collide over 1-2 decades)
    ax.xaxis.set_minor_formatter(FuncFormatter(_label_2_5))
    ax.yaxis.set_minor_formatter(NullFormatter())
    legend_outside(fig, ax, fontsize=6)
    return fig


def fig_6_12(clusters):
    """Fig. 6.12: specific angular momentum vs cluster mass, all clusters all
    times, coloured by time.

    Parameters
    ----------
    clusters : pandas.DataFrame
        ``time`` [Myr], ``m_sinks`` [Msun], ``j_spec`` [pc^2 Myr^-1].
    """
    fig, ax = new_figure()
    ok = clusters["j_spec"] > 0
    _time_colour(fig, ax, clusters.loc[ok, "m_sinks"], clusters.loc[ok, "j_spec"],
                 clusters.loc[ok, "time"])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(rf"cluster mass [{MSUN}]")
    ax.set_ylabel(r"specific angular momentum [pc$^2$ Myr$^{-1}$]")
    return fig


def projection_of_largest_component(L):
    """The projection plane that contains the largest angular-momentum component.

    Parameters
    ----------
    L : (n, 3) array_like
        Angular momenta (any unit).

    Returns
    -------
    (int, int)
        Axis indices (0 = x, 1 = y, 2 = z), in increasing order: the axis of
        the largest total |L_k| (summed over the rows) and the next largest.
    """
    tot = np.nansum(np.abs(np.asarray(L, dtype=float).reshape(-1, 3)), axis=0)
    first, second = np.argsort(-tot, kind="stable")[:2]
    return tuple(sorted((int(first), int(second))))


def fig_6_13(sinks, clusters):
    """Fig. 6.13: sinks (grey), cluster centres (red) and angular momentum vectors
    projected on the plane holding the largest component (the axis of the
    largest total |L_k| and the next largest; `projection_of_largest_component`),
    coloured by |L|, last snapshot.  The axis labels say which is the largest.

    Parameters
    ----------
    sinks : pandas.DataFrame
        Last-snapshot sink rows (``x, y, z`` [pc]).
    clusters : pandas.DataFrame
        Last-snapshot cluster rows: ``x, y, z`` [pc], ``Lx, Ly, Lz`` [Msun pc^2 Myr^-1].
    """
    from matplotlib.colors import LogNorm
    fig, ax = new_figure()
    L = clusters[["Lx", "Ly", "Lz"]].to_numpy(float)
    i, j = projection_of_largest_component(L) if len(L) else (0, 2)
    a, b = AXIS_NAMES[i], AXIS_NAMES[j]
    ax.scatter(sinks[a], sinks[b], s=3, c="0.6", lw=0, label="sinks")
    ax.scatter(clusters[a], clusters[b], s=25, c="r", zorder=3, label="cluster centres")
    mag = np.linalg.norm(L, axis=1)
    ok = mag > 0
    if ok.any():
        from matplotlib.colors import Normalize
        span = max(np.ptp(sinks[a]), np.ptp(sinks[b]), 1e-3)
        length = span / 6.0
        x0, z0 = clusters.loc[ok, a].to_numpy(), clusters.loc[ok, b].to_numpy()
        ux, uz = L[ok, i] / mag[ok], L[ok, j] / mag[ok]
        lo, hi = mag[ok].min(), mag[ok].max()
        norm = LogNorm(lo, hi) if hi > lo * 1.01 else Normalize(0.9 * lo, 1.1 * hi)
        q = ax.quiver(x0, z0, ux, uz, mag[ok], cmap="plasma", norm=norm, angles="xy",
                      scale_units="xy", scale=1.0 / length, width=0.006, zorder=4)
        ax.update_datalim(np.column_stack([x0 + ux * length, z0 + uz * length]))
        ax.autoscale_view()
        fig.colorbar(q, ax=ax, label=rf"$|L|$ [{MSUN} pc$^2$ Myr$^{{-1}}$]")
    big = int(np.argmax(np.nansum(np.abs(L), axis=0))) if len(L) else -1
    mark = {k: (f" (largest component $L_{AXIS_NAMES[k]}$)" if k == big else "")
            for k in (i, j)}
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{a} [pc]{mark[i]}")
    ax.set_ylabel(f"{b} [pc]{mark[j]}")
    legend_outside(fig, ax)
    return fig


def fig_6_14(vd):
    """Fig. 6.14: v_y relative to the cluster centre of mass vs distance; sinks red,
    gas within the radius grey; last snapshot.

    Parameters
    ----------
    vd : pandas.DataFrame
        `clustertrace.property_tables.velocity_distance`: ``kind`` ("sink"/"gas"),
        ``r`` [pc], ``v_kms`` [km s^-1].
    """
    fig, ax = new_figure()
    gas, sk = vd[vd["kind"] == "gas"], vd[vd["kind"] == "sink"]
    ax.scatter(gas["r"], gas["v_kms"], s=1.5, c="0.6", lw=0, label="gas")
    ax.scatter(sk["r"], sk["v_kms"], s=10, c="r", lw=0, label="sinks")
    ax.axhline(0.0, color="0.3", lw=0.6)
    ax.set_xlabel("distance from cluster centre of mass [pc]")
    ax.set_ylabel(r"$v_y - v_{y,\rm com}$ [km s$^{-1}$]")
    ax.legend(loc="upper right")
    return fig


def _arrow_track(ax, x, y, c, norm, cmap, ls):
    for i in range(len(x) - 1):
        ax.annotate("", xy=(x[i + 1], y[i + 1]), xytext=(x[i], y[i]),
                    arrowprops=dict(arrowstyle="->", color=cmap(norm(c[i + 1])), lw=1.2,
                                    ls=ls))


def fig_6_15(track):
    """Fig. 6.15: enclosed mass slope vs sphericity of one cluster over time, for
    sinks only (dashed) and sinks + gas still to be accreted (solid), arrows
    towards later times, coloured by the sink mass fraction.

    Parameters
    ----------
    track : pandas.DataFrame
        Cluster-reservoir rows of one cluster: ``time``, ``sphericity_sinks,
        slope_sinks, sphericity_conserved, slope_conserved, f_sink``.
    """
    import matplotlib
    from matplotlib.colors import Normalize
    fig, ax = new_figure()
    cmap = matplotlib.colormaps["viridis"]
    norm = Normalize(0.0, 1.0)
    tr = track.sort_values("time")
    for kind, ls, marker in (("conserved", "-", "o"), ("sinks", "--", "s")):
        g = tr[np.isfinite(tr[f"sphericity_{kind}"]) & np.isfinite(tr[f"slope_{kind}"])]
        x, y = g[f"sphericity_{kind}"].to_numpy(), g[f"slope_{kind}"].to_numpy()
        c = g["f_sink"].to_numpy()
        _arrow_track(ax, x, y, c, norm, cmap, ls)
        ax.scatter(x, y, c=c, cmap=cmap, norm=norm, s=20, marker=marker, zorder=3,
                   edgecolor="k", lw=0.4,
                   label="sinks + gas to be accreted" if kind == "conserved" else "sinks only")
    fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax,
                 label="sink mass fraction")
    ax.set_xlabel("sphericity (minor / major axis)")
    ax.set_ylabel(r"enclosed mass slope $d\log M / d\log r$")
    ax.legend(loc="best")
    return fig


def fig_6_16(clusters, tracks):
    """Fig. 6.16: fraction of cluster mass accreted by sinks while in the cluster vs
    cluster mass, all clusters all times; the two most massive final clusters
    as red and blue tracks.

    Parameters
    ----------
    clusters : pandas.DataFrame
        Cluster table: ``m_sinks`` [Msun], ``f_acc_clustered``.
    tracks : list of DataFrame
        Cluster-table rows of each highlighted cluster (most massive first).
    """
    fig, ax = new_figure()
    ax.scatter(clusters["m_sinks"], clusters["f_acc_clustered"], s=8, c="0.5", lw=0,
               label="all clusters, all times")
    for g, col, name in zip(tracks, ("r", "b"), ("most massive", "second most massive")):
        g = g.sort_values("time")
        ax.plot(g["m_sinks"], g["f_acc_clustered"], "-o", ms=3, color=col,
                label=f"{name} final cluster ({int(g['cluster_id'].iloc[0])})")
    ax.set_xscale("log")
    ax.set_xlabel(rf"cluster mass [{MSUN}]")
    ax.set_ylabel("mass accreted inside the cluster / cluster mass")
    legend_outside(fig, ax, ncols=1)
    return fig


def fig_6_17(acc, paths, formation):
    """Fig. 6.17: accretion time of gas vs its distance from the cluster centre of
    mass at accretion (small dots), sink paths (lines) and formation events
    (large dots), one panel per cluster (the three most massive).  Paths are
    drawn only at times the cluster holds two or more sinks (a lone sink is
    its centre of mass, r = 0): a one-sink cluster gets none.

    Parameters
    ----------
    acc : pandas.DataFrame
        ``rank, r`` [pc], ``t_acc`` [Myr].
    paths : pandas.DataFrame
        ``rank, sink_id, time`` [Myr], ``r`` [pc].
    formation : pandas.DataFrame
        ``rank, r`` [pc], ``t_form`` [Myr].
    """
    ranks = sorted(paths["rank"].unique()) if len(paths) else [0]
    fig, axes = new_figure(ncols=len(ranks), figsize=(3.6 * len(ranks), 3.8),
                           squeeze=False, sharey=True)
    for ax, rank in zip(axes[0], ranks):
        a = acc[acc["rank"] == rank]
        ax.scatter(a["r"], a["t_acc"], s=2, c="0.5", lw=0, label="accretion")
        mine = paths[paths["rank"] == rank]
        n_sinks = mine["sink_id"].nunique()
        colour = TOP_COLOURS[int(rank) % 3]
        # a lone sink is its own centre of mass (r = 0): paths start at the
        # first time the cluster holds two sinks
        per_time = mine.groupby("time")["sink_id"].transform("nunique")
        mine = mine[per_time.to_numpy() > 1]
        if n_sinks > 1:
            for _, g in mine.groupby("sink_id"):
                g = g.sort_values("time")
                ax.plot(g["r"], g["time"], lw=0.9, color=colour, alpha=0.8,
                        label="sink paths")
        f = formation[formation["rank"] == rank]
        ax.scatter(f["r"], f["t_form"], s=30, c=colour,
                   edgecolor="k", zorder=3, label="sink formation")
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_title(f"cluster rank {int(rank) + 1}"
                     + (" (one sink: no path)" if n_sinks == 1 else ""))
        ax.set_xlabel("distance from cluster centre of mass [pc]")
    axes[0, 0].set_ylabel("time [Myr]")
    legend_outside(fig, axes, ncols=3 if len(ranks) > 1 else 2)
    return fig


def fig_6_18(clusters):
    """Fig. 6.18: cluster mean star formation age vs cluster mass, all clusters all
    times, coloured by time.

    Parameters
    ----------
    clusters : pandas.DataFrame
        ``time`` [Myr], ``m_sinks`` [Msun], ``sf_age_mean`` [Myr].
    """
    fig, ax = new_figure()
    ok = np.isfinite(clusters["sf_age_mean"])
    _time_colour(fig, ax, clusters.loc[ok, "m_sinks"], clusters.loc[ok, "sf_age_mean"],
                 clusters.loc[ok, "time"])
    ax.set_xscale("log")
    ax.set_xlabel(rf"cluster mass [{MSUN}]")
    ax.set_ylabel("mean star formation age [Myr]")
    return fig


def fig_6_19(clusters):
    """Fig. 6.19: star formation age dispersion vs cluster mass, coloured by time.

    Parameters
    ----------
    clusters : pandas.DataFrame
        ``time`` [Myr], ``m_sinks`` [Msun], ``sf_age_dispersion`` [Myr].
    """
    fig, ax = new_figure()
    ok = np.isfinite(clusters["sf_age_dispersion"])
    _time_colour(fig, ax, clusters.loc[ok, "m_sinks"],
                 clusters.loc[ok, "sf_age_dispersion"], clusters.loc[ok, "time"])
    ax.set_xscale("log")
    ax.set_xlabel(rf"cluster mass [{MSUN}]")
    ax.set_ylabel("star formation age dispersion [Myr]")
    return fig
