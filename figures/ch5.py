"""Chapter 5 figures (accretion history, reservoirs, timescales, efficiencies).

Every function takes tables written by the pipeline's stages
(docs/pipeline.md) and only draws them: no physics is computed here.
Units as in the thesis: lengths pc, masses Msun, times Myr, gas number
densities cm^-3, column densities g cm^-2, velocities km s^-1.
"""
from __future__ import annotations

import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.ticker import NullFormatter

from .style import grey_column_density, legend_outside, map_axis_labels, map_image, new_figure

#: Colours of the final-sink-mass bins (lowest first).
BIN_COLOURS = ("tab:blue", "tab:green", "tab:orange", "tab:red", "tab:purple", "tab:brown")

MSUN = r"M$_\odot$"


def _bin_label(label):
    return f"{label} {MSUN}"


def fig_5_1(vmap):
    """Fig. 5.1: x-y map of all gas at t = 0 coloured by v_y relative to the centre of mass.

    Parameters
    ----------
    vmap : pandas.DataFrame
        Map table (`workflows.tables.velocity_map_t0`): ``sigma_cgs``
        [g cm^-2] and ``vy_kms`` (mass-weighted v_y - v_y,com [km s^-1]) per pixel.
    """
    fig, ax = new_figure()
    img, extent = map_image(vmap, "vy_kms")
    sig, _ = map_image(vmap, "sigma_cgs")
    smax = np.nanmax(sig) if np.isfinite(sig).any() else 0.0
    img = np.where(sig > 1e-4 * smax, img, np.nan)
    lim = np.nanpercentile(np.abs(img), 99) if np.isfinite(img).any() else 1.0
    im = ax.imshow(img, origin="lower", extent=extent, cmap="RdBu_r",
                   norm=Normalize(-lim, lim), interpolation="nearest", aspect="equal")
    fig.colorbar(im, ax=ax, label=r"$v_y - v_{y,\rm com}$ [km s$^{-1}$]")
    map_axis_labels(ax, vmap)
    ax.set_title(f"t = {vmap.attrs.get('time', 0.0):.3g} Myr")
    return fig


def fig_5_2(background, accreted):
    """Fig. 5.2: all gas at t = 0 (grey) and the gas accreted later, coloured by
    its accretion time.

    Parameters
    ----------
    background : pandas.DataFrame
        Map table of all gas at t = 0 (x-y).
    accreted : pandas.DataFrame
        ``x, y`` [pc] and ``t_acc`` [Myr] of gas accreted later (t = 0 positions).
    """
    fig, ax = new_figure()
    grey_column_density(ax, background)
    sc = ax.scatter(accreted["x"], accreted["y"], c=accreted["t_acc"], s=1.5, lw=0,
                    cmap="plasma")
    fig.colorbar(sc, ax=ax, label="accretion time [Myr]")
    map_axis_labels(ax, background)
    return fig


def _cities_image(cities):
    ye = np.union1d(cities["y_lo"], cities["y_hi"])
    ne = np.union1d(cities["logn_lo"], cities["logn_hi"])
    H = np.full((len(ne) - 1, len(ye) - 1), np.nan)
    iy = np.searchsorted(ye, cities["y_lo"].to_numpy(float))
    inn = np.searchsorted(ne, cities["logn_lo"].to_numpy(float))
    H[inn, iy] = cities["mass"].to_numpy(float)
    return H, ye, ne


def fig_5_3(cities, accreted):
    """Fig. 5.3, the "cities diagram": gas density vs y at t = 0; all gas grey
    (mass per cell), accreted gas coloured by accretion time.

    Parameters
    ----------
    cities : pandas.DataFrame
        ``y_lo, y_hi`` [pc], ``logn_lo, logn_hi`` [log10 cm^-3], ``mass`` [Msun].
    accreted : pandas.DataFrame
        ``y`` [pc], ``n`` [cm^-3], ``t_acc`` [Myr].
    """
    fig, ax = new_figure()
    if len(cities):
        H, ye, ne = _cities_image(cities)
        ax.pcolormesh(ye, 10.0**ne, H, cmap="Greys", norm=LogNorm(), shading="flat")
    sc = ax.scatter(accreted["y"], accreted["n"], c=accreted["t_acc"], s=1.5, lw=0,
                    cmap="plasma")
    fig.colorbar(sc, ax=ax, label="accretion time [Myr]")
    ax.set_yscale("log")
    ax.set_xlabel("y [pc]")
    ax.set_ylabel(r"$n$ [cm$^{-3}$]")
    return fig


def _accretion_radii(ax, bins):
    for name, ls in (("r_in", ":"), ("r_acc", "--")):
        r = bins.attrs.get(name)
        if r is not None and np.isfinite(r) and r > 0:
            ax.axvline(r, color="k", ls=ls, lw=1,
                       label=r"$r_{\rm in}$" if name == "r_in" else r"$r_{\rm out}$")


def _binned_lines(ax, bins, *, hmr=False):
    """One line per final-mass bin: the mean with log-standard-deviation error bars
    (a factor 10**log_std either way)."""
    for b, g in bins.groupby("bin_index"):
        g = g[(g["n"] > 0) & (g["mean"] > 0)].sort_values("r")
        if not len(g):
            continue
        col = BIN_COLOURS[int(b) % len(BIN_COLOURS)]
        mean = g["mean"].to_numpy(float)
        f = 10.0 ** g["log_std"].to_numpy(float)
        ax.errorbar(g["r"], mean, yerr=[mean * (1 - 1 / f), mean * (f - 1)], color=col,
                    marker="o", ms=3, lw=1.2, capsize=2,
                    label=f"{_bin_label(g['bin'].iloc[0])} ({int(g['n'].max())})")
        if hmr and np.isfinite(g["hmr_bin"].iloc[0]):
            rh = float(g["hmr_bin"].iloc[0])
            ax.plot([rh], [np.interp(np.log(rh), np.log(g["r"]), mean)], marker="v",
                    color=col, ms=9, mec="k", ls="none", zorder=4)


def fig_5_4(bins):
    """Fig. 5.4: cumulative reservoir mass vs distance from the protosink just
    before formation, mean per final-sink-mass bin.

    Parameters
    ----------
    bins : pandas.DataFrame
        `clustertrace.reservoirs.bin_profiles` of ``m_enc``: ``bin, bin_index, r``
        [pc], ``n, mean`` [Msun], ``log_std`` [dex], ``hmr_bin`` [pc]; attrs
        ``r_acc``, ``r_in`` [pc] (dashed lines).  Half-mass radii are the
        triangles (R_h).
    """
    fig, ax = new_figure()
    _binned_lines(ax, bins, hmr=True)
    _accretion_radii(ax, bins)
    ax.plot([], [], "v", color="0.5", mec="k", label=r"$R_{\rm h}$")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("distance from protosink [pc]")
    ax.set_ylabel(rf"reservoir mass $M(<r)$ [{MSUN}]")
    ax.legend(loc="upper left")
    return fig


def fig_5_5(bins):
    """Fig. 5.5: binding ratio (E_kin + E_th) / |E_grav| of the reservoir within r,
    mean per final-sink-mass bin, just before formation.

    Parameters
    ----------
    bins : pandas.DataFrame
        `bin_profiles` of ``binding`` (columns as in `fig_5_4`).
    """
    fig, ax = new_figure()
    _binned_lines(ax, bins)
    _accretion_radii(ax, bins)
    ax.axhline(1.0, color="0.4", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("distance from protosink [pc]")
    ax.set_ylabel(r"$(E_{\rm kin} + E_{\rm th}) / |E_{\rm grav}|$")
    legend_outside(fig, ax)
    return fig


def fig_5_6(reservoirs, hmr_bins):
    """Fig. 5.6: reservoir half-mass radius vs sink age; dots per sink coloured by
    final mass, bin means as large dots.

    Parameters
    ----------
    reservoirs : pandas.DataFrame
        `reservoir_table`: ``age`` [Myr], ``hmr`` [pc], ``hmr_defined``,
        ``m_final`` [Msun].
    hmr_bins : pandas.DataFrame
        `hmr_age_bins`: ``bin, bin_index, age, hmr_mean`` [pc].
    """
    fig, ax = new_figure()
    r = reservoirs[reservoirs["hmr_defined"] & (reservoirs["hmr"] > 0)]
    if len(r):
        sc = ax.scatter(r["age"], r["hmr"], c=r["m_final"], s=3, lw=0, cmap="viridis",
                        norm=LogNorm())
        fig.colorbar(sc, ax=ax, label=rf"final sink mass [{MSUN}]")
    for b, g in hmr_bins[hmr_bins["hmr_mean"] > 0].groupby("bin_index"):
        ax.scatter(g["age"], g["hmr_mean"], s=45, color=BIN_COLOURS[int(b) % 6],
                   edgecolor="k", zorder=3, label=_bin_label(g["bin"].iloc[0]))
    ax.axvline(0.0, color="0.5", lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("sink age [Myr]")
    ax.set_ylabel("reservoir half-mass radius [pc]")
    legend_outside(fig, ax, ncols=3)
    return fig


#: Columns of the three predicted timescales of Fig. 5.7 and their labels.
TIMESCALES = (("median_clump", r"$t_{\rm clump}$ (eq. 5.1)", "tab:blue"),
              ("median_core", r"$t_{\rm core}$ (eq. 5.2)", "tab:orange"),
              ("median_flow", r"$t_{\rm flow}$ (eq. 5.3)", "tab:green"))

#: Fewest particles a density bin of Fig. 5.7 needs to be drawn (sparser bins
#: are masked: a median of a handful of ratios says little).
MIN_BIN_COUNT = 10


def fig_5_7(bins):
    """Fig. 5.7: median t_pred / t_depl vs initial gas density for t_clump, t_core, t_flow.

    Bins holding fewer than `MIN_BIN_COUNT` particles are masked; the number
    of particles per bin is written above the x axis.

    Parameters
    ----------
    bins : pandas.DataFrame
        `clustertrace.timescales.binned_ratios`: ``n_mid`` [cm^-3], ``count``,
        ``median_clump, median_core, median_flow`` (receding particles count
        as +inf for t_flow).
    """
    from matplotlib.transforms import blended_transform_factory
    fig, ax = new_figure()
    b = bins[bins["count"] >= MIN_BIN_COUNT]
    for col, label, colour in TIMESCALES:
        ok = np.isfinite(b[col]) & (b[col] > 0)
        ax.plot(b.loc[ok, "n_mid"], b.loc[ok, col], marker="o", ms=3, color=colour,
                label=label)
    ax.axhline(1.0, color="0.4", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    trans = blended_transform_factory(ax.transData, ax.transAxes)
    for n, c in zip(b["n_mid"], b["count"]):
        ax.text(n, 0.02, f"{int(c)}", transform=trans, ha="center", va="bottom",
                fontsize=6, color="0.3")
    sparse = bins[(bins["count"] > 0) & (bins["count"] < MIN_BIN_COUNT)]
    ax.set_title(f"particles per bin at the bottom; {len(sparse)} bins of "
                 f"< {MIN_BIN_COUNT} masked", fontsize=8)
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(r"initial gas density $n$ [cm$^{-3}$]")
    ax.set_ylabel(r"median $t_{\rm pred} / t_{\rm depl}$")
    legend_outside(fig, ax, ncols=3)
    return fig


_LINESTYLES = ("-", "--", "-.", ":", (0, (5, 1)), (0, (1, 3)), (0, (3, 1, 1, 1)))


def _density_xlim(ax, dm):
    """Limit the density axis to the bins holding gas (one empty bin either side)."""
    full = np.flatnonzero(dm["m_all"].to_numpy(float) > 0)
    if len(full):
        lo, hi = max(full[0] - 1, 0), min(full[-1] + 1, len(dm) - 1)
        ax.set_xlim(dm["n_lo"].iloc[lo], dm["n_hi"].iloc[hi])


def _windows(table):
    """(T [Myr], legend label) of each window of a `density_mass_table`."""
    end = float(table.attrs.get("window_run_end", np.nan))
    out = []
    for T in (float(t) for t in table.attrs.get("times", ())):
        if np.isfinite(end) and np.isclose(T, end):
            out.append((T, f"accreted by the end of the run ({T:.3g} Myr)"))
        else:
            out.append((T, f"accreted within {T:g} Myr"))
    return out


def _dropped_note(ax, table):
    """Title naming the windows longer than the run (not drawn)."""
    dropped = table.attrs.get("times_dropped", ())
    if len(dropped):
        cov = float(table.attrs.get("t_covered", np.nan))
        ax.set_title(f"windows of {', '.join(f'{T:g}' for T in dropped)} Myr omitted: "
                     f"longer than the run ({cov:.3g} Myr)", fontsize=8)


def _edges(table):
    return np.append(table["n_lo"].to_numpy(float), table["n_hi"].to_numpy(float)[-1])


def fig_5_8(dm):
    """Fig. 5.8: mass per initial density bin, all gas and gas accreted within each window.

    Parameters
    ----------
    dm : pandas.DataFrame
        `density_mass_table`: ``n_lo, n_hi`` [cm^-3], ``m_all``, ``m_acc_<T>``
        [Msun]; ``attrs["times"]`` the windows T [Myr] (a window equal to
        ``attrs["window_run_end"]`` ends with the run and is labelled so;
        ``attrs["times_dropped"]``, windows longer than the run, are named
        in the title, not drawn).
    """
    fig, ax = new_figure()
    edges = _edges(dm)
    ax.stairs(dm["m_all"], edges, color="k", lw=1.5, label="all gas")
    for (T, label), ls in zip(_windows(dm), _LINESTYLES):
        m = dm[f"m_acc_{T:g}"]
        ax.stairs(m, edges, lw=1.3, ls=ls, label=label + ("" if m.sum() > 0 else " (none)"))
    _density_xlim(ax, dm)
    _dropped_note(ax, dm)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"initial gas density $n$ [cm$^{-3}$]")
    ax.set_ylabel(rf"mass [{MSUN}]")
    legend_outside(fig, ax, ncols=1)
    return fig


def fig_5_9(dm):
    """Fig. 5.9: star formation efficiency per free-fall time (eq. 5.5) vs initial density.

    Parameters
    ----------
    dm : pandas.DataFrame
        `density_mass_table`: ``n_mid`` [cm^-3], ``sfe_ff_<T>``; attrs as in
        `fig_5_8` (each window normalised by the time it covers).
    """
    fig, ax = new_figure()
    for (T, label), ls in zip(_windows(dm), _LINESTYLES):
        s = dm[f"sfe_ff_{T:g}"]
        ok = np.isfinite(s) & (s > 0)
        ax.plot(dm.loc[ok, "n_mid"], s[ok], marker="o", ms=3, ls=ls,
                label=label + ("" if ok.any() else " (none)"))
    _density_xlim(ax, dm)
    _dropped_note(ax, dm)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"initial gas density $n$ [cm$^{-3}$]")
    ax.set_ylabel(r"SFE per free-fall time $\epsilon_{\rm ff}$")
    legend_outside(fig, ax, ncols=1)
    return fig
