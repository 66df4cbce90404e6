"""How a run turns gas into sinks: the number of sinks and the mass in them
against time, the first sink's time, and the sink mass function.

These are the quantities by which two codes' runs of one star-forming
problem are compared (issue #21, docs/validation-phantom.md): the mass in
sinks against time is robust to the chaos of turbulent collapse, individual
sinks are not.  They come from any snapshot series (`growth_from_series`)
or, at a higher cadence, from Phantom's ``.sink`` time series
(`growth_from_tracks`, read by `clustertrace.io.read_phantom_sinkfile`).

Code units: time [Myr], mass [Msun].
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from .core.units import MASS, TIME, code_units
from .sink_identity import merged_mask

__all__ = ["GROWTH_COLUMNS", "growth_from_series", "growth_from_tracks", "first_sink",
           "time_to_fraction",
           "growth_at", "mass_function"]

#: Columns of a growth table: time [Myr], sinks alive, mass in them [Msun],
#: and that mass as a fraction of the run's total mass.
GROWTH_COLUMNS = ("time", "n_sinks", "m_sinks", "f_sinks")


def _table(time, n, m, m_total):
    df = pd.DataFrame({"time": np.asarray(time, float), "n_sinks": np.asarray(n, np.int64),
                       "m_sinks": np.asarray(m, float)})
    df["f_sinks"] = df["m_sinks"] / m_total
    df.attrs["m_total"] = float(m_total)
    df.attrs["units"] = {"time": "Myr", "m_sinks": "solMass", "n_sinks": "", "f_sinks": ""}
    return df


@code_units(m_total=MASS)
def growth_from_series(series, *, m_total=None):
    """Sinks and the mass in them at every snapshot of a series.

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
        Any readable series; only the sinks (and the first snapshot's gas
        masses) are read.  Sinks flagged ``merged`` are not counted.
    m_total : float, optional
        The run's total mass [Msun] for ``f_sinks``; default: the first
        snapshot's gas plus sink mass (at the start of a run nothing has
        been accreted yet).

    Returns
    -------
    pandas.DataFrame
        `GROWTH_COLUMNS`, one row per snapshot; ``attrs["m_total"]``.
    """
    times, ns, ms = [], [], []
    for k, snap in enumerate(series):
        s = snap.sinks
        live = ~merged_mask(s) if s.n else np.zeros(0, bool)
        mass = np.asarray(s["mass"], float)[live] if s.n else np.zeros(0)
        if k == 0 and m_total is None:
            gas = np.asarray(snap.gas["mass"], float) if snap.gas.n else np.zeros(0)
            m_total = float(gas.sum() + mass.sum())
        times.append(float(snap.time))
        ns.append(int(live.sum()))
        ms.append(float(mass.sum()))
    if not times:
        raise ValueError("growth_from_series: the series is empty")
    return _table(times, ns, ms, m_total)


@code_units(m_total=MASS)
def growth_from_tracks(tracks, m_total):
    """Sinks and the mass in them at every sample time of a sink time series.

    Parameters
    ----------
    tracks : pandas.DataFrame
        Columns ``sink_id``, ``time`` [Myr], ``mass`` [Msun], one row per
        sink and sample (`clustertrace.io.read_phantom_sinkfile`).  Phantom
        writes every sink at every sample, so the rows of one time are the
        sinks alive then.
    m_total : float
        The run's total mass [Msun], for ``f_sinks``.

    Returns
    -------
    pandas.DataFrame
        `GROWTH_COLUMNS`, one row per sample time, in time order.
    """
    if not len(tracks):
        raise ValueError("growth_from_tracks: the sink table is empty")
    by = tracks.groupby("time", sort=True)
    n = by["sink_id"].nunique()
    m = by["mass"].sum()
    return _table(n.index.to_numpy(), n.to_numpy(), m.to_numpy(), m_total)


def first_sink(growth):
    """When the first sink appears: the last time without sinks and the first
    time with one [Myr] (NaN where the table has no such row).

    Parameters
    ----------
    growth : pandas.DataFrame
        A growth table (`growth_from_series`, `growth_from_tracks`).

    Returns
    -------
    tuple of float
        ``(t_before, t_first)``; the first sink formed in between.
    """
    has = growth["n_sinks"].to_numpy() > 0
    t = growth["time"].to_numpy()
    if not has.any():
        return (float(t[-1]), float("nan"))
    k = int(np.argmax(has))
    return (float(t[k - 1]) if k else float("nan"), float(t[k]))


@code_units(t=TIME)
def growth_at(growth, t):
    """Sinks and sink mass at times ``t``: the last row at or before each time
    (a step function, as sinks appear and grow between samples).

    Parameters
    ----------
    growth : pandas.DataFrame
        A growth table.
    t : float or array_like or Quantity
        Times [Myr]; before the first row and after the last the answer is
        NaN (the run does not reach them).

    Returns
    -------
    pandas.DataFrame
        `GROWTH_COLUMNS` with ``time`` the times asked for, ``t_row`` the
        time of the row used.
    """
    t = np.atleast_1d(np.asarray(t, float))
    times = growth["time"].to_numpy()
    k = np.searchsorted(times, t * (1 + 1e-12) + 1e-300, side="right") - 1
    out = growth.iloc[np.clip(k, 0, None)].reset_index(drop=True).copy()
    out.insert(1, "t_row", out["time"].to_numpy())
    out["time"] = t
    outside = (k < 0) | (t > times[-1] * (1 + 1e-9) + 1e-300)
    out.loc[outside, ["n_sinks", "m_sinks", "f_sinks", "t_row"]] = np.nan
    out.attrs = dict(growth.attrs)
    return out


def time_to_fraction(growth, fraction):
    """When the sinks first hold ``fraction`` of the mass [Myr].

    Linear interpolation between the two rows around the crossing (the
    mass in sinks grows smoothly between samples, unlike their number).
    Unlike the number of sinks at a given time, this is robust to the
    chaos of turbulent collapse (docs/validation-phantom.md).

    Parameters
    ----------
    growth : pandas.DataFrame
        A growth table (times [Myr], ``f_sinks``).
    fraction : float
        Fraction of the total mass, in (0, 1].

    Returns
    -------
    float
        Time [Myr]; NaN when the run never reaches it.
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction: expected a value in (0, 1], got {fraction!r}")
    t = growth["time"].to_numpy(float)
    f = growth["f_sinks"].to_numpy(float)
    k = int(np.argmax(f >= fraction)) if np.any(f >= fraction) else -1
    if k < 0:
        return float("nan")
    if k == 0 or f[k] == f[k - 1]:
        return float(t[k])
    return float(t[k - 1] + (fraction - f[k - 1]) * (t[k] - t[k - 1]) / (f[k] - f[k - 1]))


@code_units(masses=MASS, edges=MASS)
def mass_function(masses, edges):
    """The number of sinks per mass bin.

    Parameters
    ----------
    masses : array_like or Quantity
        Sink masses [Msun].
    edges : array_like or Quantity
        Bin edges [Msun], increasing.

    Returns
    -------
    numpy.ndarray
        Counts per bin (len(edges) - 1).
    """
    edges = np.asarray(edges, float)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"edges: expected increasing bin edges, got {edges!r}")
    return np.histogram(np.asarray(masses, float), bins=edges)[0]
