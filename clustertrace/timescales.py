"""Predicted sink-formation timescales and star formation efficiencies (thesis 5.3, 5.4).

For every gas particle of a snapshot (normally t = 0) that is accreted later:

- t_clump = sqrt(3 pi / (32 G rho))               (eq. 5.1, its SPH density)
- t_core  = sqrt(d_sink^3 / (G M_enc(d_sink)))      (eq. 5.2)
- t_flow  = d_sink / v_flow                         (eq. 5.3)
- t_depl  = t_acc - t                               (eq. 5.4)

d_sink is its distance to the sink it will be accreted by (to the protosink
before that sink forms), M_enc the reservoir mass of that sink within d_sink
(gas still to be accreted by it, the particle itself included, plus the sink
mass once formed), v_flow the radial velocity towards the (proto)sink
(positive = approaching).  Particles moving away (v_flow <= 0) never arrive
at constant velocity: their t_flow is +inf; binned means of t_flow/t_depl
are taken over approaching particles only and the fraction receding is
reported per bin (docs/analysis-ch5-6.md).

`density_mass_table` gives the mass histograms against initial density for
all gas and for the gas accreted within chosen times (Fig. 5.8) and the SFE
per free-fall time of eq. 5.5 per density bin (Fig. 5.9).

Densities on the tables' x axes are number densities n = rho / (mu m_H) in
cm^-3 (thesis); everything else is in code units.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from .core import columns as cc
from .core import units as cu
from .reservoirs import reservoir_state

__all__ = ["t_clump", "t_core", "t_flow", "t_depl", "timescale_table",
           "binned_ratios", "density_mass_table", "sfe_per_freefall",
           "default_density_bins"]


@cu.code_units(rho=cu.DENSITY)
def t_clump(rho):
    """Clump (free-fall) collapse time sqrt(3 pi / (32 G rho)) [Myr], eq. 5.1.

    Parameters
    ----------
    rho : array_like
        Mass density [Msun / pc^3].
    """
    return cu.freefall_time(rho)


@cu.code_units(d=cu.LENGTH, m_enc=cu.MASS)
def t_core(d, m_enc):
    """Core collapse time sqrt(d^3 / (G M)) [Myr], eq. 5.2.

    Parameters
    ----------
    d : array_like
        Distance to the (proto)sink [pc].
    m_enc : array_like
        Reservoir mass within d [Msun].
    """
    d = np.asarray(d, dtype=float)
    m = np.asarray(m_enc, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt(d**3 / (cu.G * m))


@cu.code_units(d=cu.LENGTH, v_flow=cu.VELOCITY)
def t_flow(d, v_flow):
    """Flow time d / v_flow [Myr], eq. 5.3; +inf where v_flow <= 0 (receding).

    Parameters
    ----------
    d : array_like
        Distance [pc].
    v_flow : array_like
        Radial velocity towards the sink [pc/Myr].
    """
    d = np.asarray(d, dtype=float)
    v = np.asarray(v_flow, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(v > 0, d / np.where(v > 0, v, 1.0), np.inf)


@cu.code_units(t_acc=cu.TIME, t=cu.TIME)
def t_depl(t_acc, t):
    """Depletion time t_acc - t [Myr], eq. 5.4.

    Parameters
    ----------
    t_acc : array_like or Quantity
        Accretion times [Myr].
    t : float or Quantity
        Time of the snapshot [Myr].
    """
    return np.asarray(t_acc, dtype=float) - float(t)


TS_UNITS = cc.schema("timescales")


def timescale_table(snap, history, *, mu=cu.MU_DEFAULT):
    """Timescales of every gas particle of ``snap`` that is accreted later.

    Parameters
    ----------
    snap : Snapshot
        Usually the first snapshot (the thesis uses t = 0, where t_depl = t_acc).
    history : AccretionHistory
    mu : float
        Mean particle mass [m_H] of the number density column ``n``.

    Returns
    -------
    pandas.DataFrame
        ``gas_id, sink_id, rho, n, mass, d_sink, v_flow, m_enc, t_acc,
        t_clump, t_core, t_flow, t_depl`` and the ratios ``r_clump, r_core,
        r_flow`` (= t_pred / t_depl), ``receding`` (v_flow <= 0) and
        ``centre`` (the particle is the protosink itself: d_sink = 0, ratios
        of t_core and t_flow NaN).
    """
    st = reservoir_state(snap, history, gas_columns=("vel", "rho"))
    t = st.time
    g = st.group
    cs = np.cumsum(st.mass)
    base = np.concatenate([[0.0], cs])[st.start]
    m_enc = cs - base[g] + st.m_sink[g] if len(g) else np.zeros(0)
    dx = st.pos - st.centre[g]
    dv = st.vel - st.vcentre[g]
    d = st.r
    centre = d <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        vf = np.where(centre, np.nan, -(dx * dv).sum(axis=1) / np.where(centre, 1.0, d))
    _, tac = history.lookup(st.gas_id)
    tcl = t_clump(st.rho)
    tco = np.where(centre, np.nan, t_core(d, m_enc))
    tfl = np.where(centre, np.nan, t_flow(d, vf))
    tde = t_depl(tac, t)
    with np.errstate(divide="ignore", invalid="ignore"):
        df = pd.DataFrame({
            "gas_id": st.gas_id, "sink_id": st.sink_id[g] if len(g) else np.zeros(0, np.int64),
            "rho": st.rho, "n": cu.number_density_cgs(st.rho, mu), "mass": st.mass,
            "d_sink": d, "v_flow": vf, "m_enc": m_enc, "t_acc": tac,
            "t_clump": tcl, "t_core": tco, "t_flow": tfl, "t_depl": tde,
            "r_clump": tcl / tde, "r_core": tco / tde, "r_flow": tfl / tde,
            "receding": ~centre & ~(vf > 0), "centre": centre})
    cc.annotate(df, "timescales")
    df.attrs["time"] = t
    return df


@cu.code_units(n_min=cu.NUMBER_DENSITY_CGS_UNIT, n_max=cu.NUMBER_DENSITY_CGS_UNIT)
def default_density_bins(n_min=1e-2, n_max=1e7, per_decade=4):
    """Log-spaced number-density bin edges [cm^-3] (default 1e-2-1e7, 4 per decade)."""
    k = int(round(np.log10(n_max / n_min) * per_decade))
    return np.geomspace(n_min, n_max, k + 1)


@cu.code_units(bins=cu.NUMBER_DENSITY_CGS_UNIT)
def binned_ratios(table, bins=None):
    """Mean t_pred / t_depl per density bin (Fig. 5.7).

    Parameters
    ----------
    table : DataFrame
        Output of `timescale_table`.
    bins : array_like, optional
        Number-density bin edges [cm^-3]; default `default_density_bins`.

    Returns
    -------
    pandas.DataFrame
        One row per bin: ``n_lo, n_hi, n_mid`` (geometric centre), ``count``,
        for each of clump, core, flow: ``mean_<x>`` (arithmetic mean over
        particles with a finite ratio: the protosinks and, for flow, receding
        particles are left out), ``median_<x>`` (over all particles except
        protosinks, receding ones counting as +inf), and ``frac_receding``.
    """
    bins = default_density_bins() if bins is None else np.asarray(bins, dtype=float)
    tb = table[~table["centre"]]
    b = np.searchsorted(bins, tb["n"].to_numpy(float), side="right") - 1
    rows = []
    for i in range(len(bins) - 1):
        sel = b == i
        row = {"n_lo": bins[i], "n_hi": bins[i + 1], "n_mid": np.sqrt(bins[i] * bins[i + 1]),
               "count": int(sel.sum())}
        for name in ("clump", "core", "flow"):
            x = tb[f"r_{name}"].to_numpy(float)[sel]
            f = x[np.isfinite(x)]
            row[f"mean_{name}"] = float(f.mean()) if len(f) else np.nan
            xx = x[~np.isnan(x)]
            row[f"median_{name}"] = float(np.median(xx)) if len(xx) else np.nan
        row["frac_receding"] = float(tb["receding"].to_numpy()[sel].mean()) if sel.any() else np.nan
        rows.append(row)
    out = pd.DataFrame(rows)
    cc.annotate(out, "timescale_bins")
    return out


@cu.code_units(m_acc=cu.MASS, m_all=cu.MASS, t=cu.TIME, t_ff=cu.TIME)
def sfe_per_freefall(m_acc, m_all, t, t_ff):
    """Star formation efficiency per free-fall time, eq. 5.5: (M_acc / M_all) / (t / t_ff).

    Parameters
    ----------
    m_acc, m_all : array_like
        Accreted and total mass [Msun].
    t : float
        Time over which m_acc was accreted [Myr].
    t_ff : array_like
        Free-fall time [Myr].
    """
    m_acc = np.asarray(m_acc, dtype=float)
    m_all = np.asarray(m_all, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (m_acc / m_all) / (float(t) / np.asarray(t_ff, dtype=float))


#: Relative tolerance when comparing an accretion window with the time the run
#: covers (a window equal to the covered time up to rounding is kept).
WINDOW_TOLERANCE = 1e-6


def _covered_windows(times, t_covered):
    """Split accretion windows into those the run covers and those it does not.

    Parameters
    ----------
    times : sequence of float
        Requested windows T [Myr].
    t_covered : float or None
        Time from the snapshot to the end of the run [Myr]; None: unknown
        (every window is kept).

    Returns
    -------
    kept : tuple of float
        Windows T <= t_covered, in the order given, then ``t_covered`` itself
        when some window was longer than the run and ``t_covered`` is longer
        than every kept window (the truncated windows merged into one
        window that ends with the run, normalised by the time it covers).
    dropped : tuple of float
        Windows longer than the run [Myr].
    """
    times = tuple(float(x) for x in times)
    if t_covered is None or not np.isfinite(t_covered):
        return times, ()
    limit = float(t_covered) * (1.0 + WINDOW_TOLERANCE)
    kept = tuple(T for T in times if T <= limit)
    dropped = tuple(T for T in times if T > limit)
    if dropped and t_covered > 0 and all(T < t_covered * (1.0 - WINDOW_TOLERANCE)
                                         for T in kept):
        kept = kept + (float(t_covered),)
    return kept, dropped


@cu.code_units(times=cu.TIME, bins=cu.NUMBER_DENSITY_CGS_UNIT, t_end=cu.TIME)
def density_mass_table(snap, history, times=(0.5, 1.0, 2.0, 5.0), bins=None, *,
                       mu=cu.MU_DEFAULT, t_end=None):
    """Mass per density bin of all gas and of gas accreted within each time (Figs. 5.8, 5.9).

    Parameters
    ----------
    snap : Snapshot
        Initial snapshot (densities are taken from it).
    history : AccretionHistory
    times : sequence of float
        Accretion windows T [Myr]: gas with t_acc - t_snap <= T.
    bins : array_like, optional
        Number-density bin edges [cm^-3]; default `default_density_bins`.
    mu : float
        Mean particle mass [m_H].
    t_end : float, optional
        Time of the run's last snapshot [Myr].  Windows longer than the run
        (T > t_end - snap.time) are dropped, and one window of the covered
        time t_end - snap.time is added in their place (see
        `_covered_windows`), so no window is normalised by time the run does
        not cover.  None: every window is kept as given.

    Returns
    -------
    pandas.DataFrame
        One row per bin: ``n_lo, n_hi, n_mid, t_ff`` (free-fall time at the
        bin's geometric-centre density [Myr]), ``m_all``, ``m_acc`` (accreted
        at any later time), and for each kept T: ``m_acc_<T>`` and ``sfe_ff_<T>``
        = (m_acc_T / m_all) / (T / t_ff) (eq. 5.5; NaN where m_all = 0).
        ``attrs``: ``times`` (the kept windows [Myr]), ``times_dropped``
        (windows longer than the run [Myr]), ``t_covered`` (t_end - snap.time
        [Myr], NaN if t_end is None) and ``window_run_end`` (the added window
        that ends with the run [Myr], NaN if none).
    """
    bins = default_density_bins() if bins is None else np.asarray(bins, dtype=float)
    t = snap.time
    t_covered = None if t_end is None else float(t_end) - float(t)
    requested = tuple(float(x) for x in times)
    times, dropped = _covered_windows(requested, t_covered)
    # one column at a time, each released once used: a few N-arrays at most
    sid, tac = history.lookup(np.asarray(snap.gas["id"], dtype=np.int64))
    snap.gas.release("id")
    later = (sid >= 0) & (tac > t)
    del sid
    n = cu.number_density_cgs(snap.gas["rho"], mu)
    snap.gas.release("rho")
    b = np.searchsorted(bins, n, side="right") - 1
    del n
    m = snap.gas["mass"]
    snap.gas.release()
    inside = (b >= 0) & (b < len(bins) - 1)
    nb = len(bins) - 1
    mid = np.sqrt(bins[:-1] * bins[1:])
    rho_mid = mid * mu * cu.M_H_CGS / cu.DENSITY_CGS
    out = {"n_lo": bins[:-1], "n_hi": bins[1:], "n_mid": mid,
           "t_ff": cu.freefall_time(rho_mid),
           "m_all": np.bincount(b[inside], m[inside], minlength=nb),
           "m_acc": np.bincount(b[inside & later], m[inside & later], minlength=nb)}
    for T in times:
        sel = inside & later & (tac - t <= T)
        mt = np.bincount(b[sel], m[sel], minlength=nb)
        out[f"m_acc_{T:g}"] = mt
        out[f"sfe_ff_{T:g}"] = sfe_per_freefall(mt, out["m_all"], T, out["t_ff"])
    df = pd.DataFrame(out)
    cc.annotate(df, "density_mass")
    df.attrs["times"] = tuple(float(x) for x in times)
    df.attrs["times_dropped"] = dropped
    df.attrs["t_covered"] = np.nan if t_covered is None else t_covered
    added = [T for T in times if T not in requested]
    df.attrs["window_run_end"] = added[0] if added else np.nan
    return df
