"""The thesis's findings, tested on one run's tables (issue #18).

One small function per finding: the pipeline's stored tables in, one
`Finding` out (the thesis's statement and section, the quantity measured on
this run with its number and uncertainty, and a verdict: `HOLDS`,
`DOES_NOT_HOLD` or `NOT_TESTABLE` with the reason).  The verdict rules and
their thresholds are the named constants below, each with the thesis section
it comes from.  Nothing here is tuned to the run: a finding that the tables
cannot decide is reported as not testable, with what would be needed.

Uncertainties: a bootstrap 16-84 % interval (`bootstrap_interval`, seeded, so
the report is reproducible) where the quantity is a statistic of a sample
(clusters, sinks, particles), else the spread over the bins or snapshots the
quantity is taken over; each row says which.

This is the analysis layer: it reads plain `pandas.DataFrame` tables (the
columns of `clustertrace.core.columns.SCHEMAS`, in code units: Msun, pc, Myr,
cm^-3) and imports nothing of ``workflows`` or ``figures``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

__all__ = ["Finding", "HOLDS", "DOES_NOT_HOLD", "NOT_TESTABLE", "bootstrap_interval",
           "spearman", "rayleigh_test", "cluster_onset", "clustered_fraction_plateau",
           "reservoir_extent", "sfe_per_free_fall", "core_timescale", "mass_trend",
           "age_spread", "mass_radius", "angular_momentum_directions",
           "association_expansion", "sink_reservoir_scale"]

HOLDS = "holds"
DOES_NOT_HOLD = "does not hold"
NOT_TESTABLE = "not testable here"

#: Significance level of every correlation / isotropy test (two-sided).
ALPHA = 0.05
#: Bootstrap resamples and seed of every interval (reproducible report).
N_BOOT = 2000
BOOT_SEED = 18
#: Interval of every bootstrap: 16-84 % (one sigma for a normal).
BOOT_Q = (16.0, 84.0)

# thesis 6.1: the first clusters form "only half way through the simulation
# at 3 Myr" while sinks form "almost immediately": a finding about order, so
# the first cluster must appear at a later snapshot than the first sink.
# thesis 6.1: "From 3.5 Myr onwards ... the fraction of the total sink mass in
# clusters stabilises at around 10 to 20 %": half a Myr after the first
# clusters (3 -> 3.5 Myr), over the remaining ~2 Myr.
PLATEAU_DELAY = 0.5      # Myr after the first cluster before the plateau
PLATEAU_WINDOW = 1.0     # Myr of plateau needed to call the fraction stable
PLATEAU_BAND = (0.10, 0.20)
#: "stabilises": the fraction varies by no more than the band's width.
PLATEAU_MAX_SPREAD = PLATEAU_BAND[1] - PLATEAU_BAND[0]
PLATEAU_MIN_SNAPSHOTS = 3

# thesis 6.4, 6.6.4: cluster-forming clouds span several 10 pc; the
# conserved-mass half-mass radii fall by "a factor of almost ten" (10-15 pc
# -> 1-2 pc).  "Far outside": the reservoir's initial half-mass radius at
# least RESERVOIR_MIN_RATIO times the final cluster's.
RESERVOIR_MIN_RATIO = 3.0

# thesis 5.4 (Fig. 5.9): SFE per free-fall time "nearly flat at around 30 %"
# at the high-density end, "as low as 2 to 3 %" at 1e3 cm^-3 for the 0.5-2
# Myr windows.  Tested: the high-density SFE within a factor 2 of 30 %, and
# the SFE near 1e3 cm^-3 at least SFE_MIN_DROP times lower (30 % -> 3 % is 10).
SFE_HIGH_DENSITY = 1e4          # cm^-3: the "highest densities"
SFE_THESIS_HIGH = 0.30
SFE_HIGH_FACTOR = 2.0
SFE_LOW_DENSITY = 1e3           # cm^-3
SFE_LOW_BAND = 2.0              # bins with n_mid within a factor 2 of 1e3
SFE_MIN_DROP = 3.0
SFE_MAX_WINDOW = 2.0            # Myr: the thesis's 0.5-2 Myr windows

# thesis 5.3 (Fig. 5.7): "At densities of several 1e3 cm^-3 t_core/t_depl
# also falls below unity".
CORE_DENSITY_RANGE = (1e3, 1e4)  # cm^-3, bin centres
CORE_MIN_COUNT = 20              # particles in a bin for its median to count
CORE_MIN_BINS = 2                # "several" bins

# thesis 6.6.3, 6.6.6, 6.7, 6.8.2 (and 8.2): trends with cluster mass measured
# over clusters from ~500 to 34,000 Msun (about 15 final clusters over 1.8
# dex).  A trend needs at least TREND_MIN_CLUSTERS over TREND_MIN_SPAN_DEX.
TREND_MIN_CLUSTERS = 10
TREND_MIN_SPAN_DEX = 1.0
# thesis 6.6.5: the sign of the mass-size correlation.  A Spearman rank test
# can reach p < 0.05 from 5 points on (exact p of a perfect ranking: 2/5! =
# 0.017; for 4 points 2/4! = 0.083).
MR_MIN_CLUSTERS = 5

# thesis 6.8.2 (8.2): star formation age dispersions up to 1.4 Myr, high-mass
# clusters "never have such small age dispersions" as below 0.5 Myr; the
# thesis's age spreads 1-2 Myr.  A dispersion (std) of the accretion times can
# be at most half the span they cover, so 1 Myr needs 2 Myr of sink formation.
AGE_SPREAD_THESIS = 1.0          # Myr
# thesis 6.6.7: "the directions of angular momentum vectors are random";
# a Rayleigh test needs about ten vectors to detect a moderate alignment.
ANGMOM_MIN_CLUSTERS = 10
# thesis 7.4, 7.8: the association collapses to 4 Myr then expands (4 -> 5
# Myr, 2-3 times in size).  Seeing an expansion needs the run to go on at
# least ASSOC_MIN_AFTER past a system's maximum compactness.
ASSOC_MIN_AFTER = 0.5            # Myr
# thesis 5.2.1, 5.2.3 (8.1): massive sinks gather their mass from several pc,
# low-mass ones from sub-pc scales.
SINK_MIN_COUNT = 10
SINK_MIN_SPAN_DEX = 0.5


def _count(n, word):
    """``"1 cluster"``, ``"3 clusters"``."""
    return f"{n} {word}" + ("" if n == 1 else "s")


@dataclass
class Finding:
    """One row of the findings report.

    Attributes
    ----------
    key : str
        Short identifier (stable across runs).
    section : str
        Thesis section, e.g. ``"6.1"``.
    statement : str
        The thesis's finding, in a sentence.
    quantity : str
        What is measured on this run (with its unit).
    value : str
        The measured number(s), formatted, or ``"-"``.
    uncertainty : str
        The interval and what it is (bootstrap, spread over bins, ...).
    verdict : str
        `HOLDS`, `DOES_NOT_HOLD` or `NOT_TESTABLE`.
    reason : str
        Why, with the rule's threshold.
    """

    key: str
    section: str
    statement: str
    quantity: str
    value: str = "-"
    uncertainty: str = "-"
    verdict: str = NOT_TESTABLE
    reason: str = ""

    def to_dict(self) -> dict:
        """The row as a plain dict."""
        return asdict(self)


def _row(key, section, statement, quantity, verdict, reason, value="-", unc="-"):
    return Finding(key, section, statement, quantity, value, unc, verdict, reason)


def _g(x, digits=3):
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}g}"


def bootstrap_interval(values, stat=np.median, *, n_boot=N_BOOT, seed=BOOT_SEED,
                       q=BOOT_Q) -> tuple:
    """Bootstrap interval of ``stat`` over a sample.

    Parameters
    ----------
    values : array_like or tuple of array_like
        The sample; a tuple of equal-length arrays is resampled jointly
        (rows), and ``stat`` is called with the arrays.
    stat : callable
        Statistic (default the median); same unit as its result.
    n_boot, seed : int
        Resamples and random seed.
    q : (float, float)
        Percentiles of the interval [%].

    Returns
    -------
    (float, float)
        The ``q`` percentiles of the bootstrap distribution (NaN for an empty
        sample).
    """
    arrs = tuple(np.asarray(v, dtype=float) for v in values) if isinstance(values, tuple) \
        else (np.asarray(values, dtype=float),)
    n = len(arrs[0])
    if n == 0:
        return (np.nan, np.nan)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_boot, n))
    res = np.array([stat(*(a[i] for a in arrs)) for i in idx], dtype=float)
    res = res[np.isfinite(res)]
    if not len(res):
        return (np.nan, np.nan)
    lo, hi = np.percentile(res, q)
    return float(lo), float(hi)


def spearman(x, y) -> tuple:
    """Spearman rank correlation and its two-sided p-value (scipy).

    Parameters
    ----------
    x, y : array_like
        Paired samples (any units: ranks only).

    Returns
    -------
    (float, float)
        ``rho`` and ``p``; NaN for fewer than 3 pairs or a constant sample.
    """
    from scipy.stats import spearmanr
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return (np.nan, np.nan)
    r = spearmanr(x, y)
    return float(r.statistic), float(r.pvalue)


def _rho(x, y):
    return spearman(x, y)[0]


def rayleigh_test(vectors) -> tuple:
    """Rayleigh test of isotropy of 3D directions.

    Parameters
    ----------
    vectors : (N, 3) array_like
        Vectors (any unit; only directions count; zero vectors are dropped).

    Returns
    -------
    (float, float, int)
        Mean resultant length of the unit vectors (0 for isotropic, 1 for
        aligned), the p-value of isotropy (3 N R^2 ~ chi^2 with 3 degrees of
        freedom) and the number of vectors.
    """
    from scipy.stats import chi2
    v = np.asarray(vectors, dtype=float).reshape(-1, 3)
    norm = np.linalg.norm(v, axis=1)
    v = v[np.isfinite(norm) & (norm > 0)]
    n = len(v)
    if n == 0:
        return (np.nan, np.nan, 0)
    u = v / np.linalg.norm(v, axis=1)[:, None]
    r = float(np.linalg.norm(u.mean(axis=0)))
    return r, float(chi2.sf(3 * n * r * r, 3)), n


def _interval_verdict(lo, hi, threshold, what):
    """holds above, does not hold below, not testable when the interval straddles."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return NOT_TESTABLE, f"{what}: no finite value"
    if lo >= threshold:
        return HOLDS, f"whole interval >= {threshold:g}"
    if hi < threshold:
        return DOES_NOT_HOLD, f"whole interval < {threshold:g}"
    return NOT_TESTABLE, f"interval {lo:.3g} - {hi:.3g} straddles the threshold {threshold:g}"


# ---------------------------------------------------------------- 6.1
def cluster_onset(totals) -> Finding:
    """Clusters form after the first sinks (thesis 6.1).

    Parameters
    ----------
    totals : pandas.DataFrame
        The ``totals`` stage table (``time`` [Myr], ``n_sinks``,
        ``n_clusters``: the finder run on every snapshot, Fig. 6.1).

    Returns
    -------
    Finding
        The lag [Myr] between the first snapshot with a sink and the first
        with a cluster, with the snapshot spacing as its uncertainty.
    """
    st = ("The first sinks form almost immediately; the first clusters only later, "
          "about half-way through the run (3 of 5.6 Myr), from existing sinks")
    qty = "first cluster time - first sink time [Myr] (fraction of the run since the first sink)"
    t = totals["time"].to_numpy(float)
    ks = np.flatnonzero(totals["n_sinks"].to_numpy() > 0)
    kc = np.flatnonzero(totals["n_clusters"].to_numpy() > 0)
    if not len(ks):
        return _row("cluster_onset", "6.1", st, qty, NOT_TESTABLE, "no sink formed")
    if not len(kc):
        return _row("cluster_onset", "6.1", st, qty, NOT_TESTABLE,
                    f"no cluster found in {len(t)} snapshots (run ends at {t[-1]:.3g} Myr)")
    ts, tc = t[ks[0]], t[kc[0]]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else np.nan
    frac = (tc - ts) / (t[-1] - ts) if t[-1] > ts else np.nan
    value = (f"{tc - ts:.3g} Myr (first sink {ts:.3g}, first cluster {tc:.3g}; "
             f"{_g(frac, 2)} of the run)")
    unc = f"+- {_g(dt)} Myr (snapshot spacing)"
    if kc[0] > ks[0]:
        return _row("cluster_onset", "6.1", st, qty, HOLDS,
                    f"the first cluster appears {kc[0] - ks[0]} snapshot(s) after the first sink",
                    value, unc)
    return _row("cluster_onset", "6.1", st, qty, DOES_NOT_HOLD,
                "the first cluster appears in the same snapshot as the first sink", value, unc)


def clustered_fraction_plateau(totals) -> Finding:
    """The clustered fraction of sink mass stabilises at 10-20 % (thesis 6.1).

    Parameters
    ----------
    totals : pandas.DataFrame
        The ``totals`` table (``time`` [Myr], ``m_sinks_total``,
        ``m_clustered`` [Msun], ``n_clusters``).

    Returns
    -------
    Finding
        The median clustered fraction over the last `PLATEAU_WINDOW` Myr,
        with its range over those snapshots.
    """
    st = ("From half a Myr after the first clusters to the end, the fraction of the sink "
          "mass in clusters stabilises at around 10-20 %")
    qty = f"median m_clustered / m_sinks over the last {PLATEAU_WINDOW:g} Myr"
    t = totals["time"].to_numpy(float)
    kc = np.flatnonzero(totals["n_clusters"].to_numpy() > 0)
    if not len(kc):
        return _row("clustered_plateau", "6.1", st, qty, NOT_TESTABLE, "no cluster formed")
    need = PLATEAU_DELAY + PLATEAU_WINDOW
    after = t[-1] - t[kc[0]]
    if after < need - 1e-9:
        return _row("clustered_plateau", "6.1", st, qty, NOT_TESTABLE,
                    f"run ends at {t[-1]:.3g} Myr, {after:.3g} Myr after the first cluster: no "
                    f"plateau can be seen (needs {need:g} Myr: {PLATEAU_DELAY:g} to settle + "
                    f"{PLATEAU_WINDOW:g} of plateau)")
    win = t >= t[-1] - PLATEAU_WINDOW - 1e-9
    ms = totals["m_sinks_total"].to_numpy(float)[win]
    mc = totals["m_clustered"].to_numpy(float)[win]
    f = np.where(ms > 0, mc / np.where(ms > 0, ms, 1), np.nan)
    f = f[np.isfinite(f)]
    if len(f) < PLATEAU_MIN_SNAPSHOTS:
        return _row("clustered_plateau", "6.1", st, qty, NOT_TESTABLE,
                    f"{len(f)} snapshots in the window (needs {PLATEAU_MIN_SNAPSHOTS})")
    med, lo, hi = float(np.median(f)), float(f.min()), float(f.max())
    value = f"{100 * med:.3g} %"
    unc = f"{100 * lo:.3g} - {100 * hi:.3g} % (range over the window's {len(f)} snapshots)"
    inband = PLATEAU_BAND[0] <= med <= PLATEAU_BAND[1]
    stable = hi - lo <= PLATEAU_MAX_SPREAD + 1e-12
    if inband and stable:
        return _row("clustered_plateau", "6.1", st, qty, HOLDS,
                    f"median in {PLATEAU_BAND[0]:.0%}-{PLATEAU_BAND[1]:.0%} and varying by "
                    f"<= {PLATEAU_MAX_SPREAD:.0%}", value, unc)
    why = []
    if not inband:
        why.append(f"median outside {PLATEAU_BAND[0]:.0%}-{PLATEAU_BAND[1]:.0%}")
    if not stable:
        why.append(f"varies by {100 * (hi - lo):.3g} % (> {PLATEAU_MAX_SPREAD:.0%}): no plateau")
    return _row("clustered_plateau", "6.1", st, qty, DOES_NOT_HOLD, "; ".join(why), value, unc)


# ---------------------------------------------------------------- 6.4
def reservoir_extent(cluster_reservoirs) -> Finding:
    """Cluster reservoirs come from far outside the final clusters (thesis 6.4, 6.6.4).

    Parameters
    ----------
    cluster_reservoirs : pandas.DataFrame
        The ``cluster_reservoirs`` table: each final cluster's member set at
        every snapshot (``time`` [Myr], ``cluster_id``, ``hmr_conserved``,
        ``hmr_sinks`` [pc]).

    Returns
    -------
    Finding
        Median over final clusters of hmr_conserved at the first snapshot /
        hmr_sinks at the last, with its bootstrap interval.
    """
    st = ("Cluster-forming clouds span several 10 pc: the conserved-mass half-mass radii "
          "fall by almost a factor of ten (10-15 pc to 1-2 pc)")
    qty = "median over final clusters of R_h(reservoir, first snapshot) / R_h(sinks, end)"
    cr = cluster_reservoirs
    if not len(cr):
        return _row("reservoir_extent", "6.4", st, qty, NOT_TESTABLE, "no final cluster")
    t0, t1 = cr["time"].min(), cr["time"].max()
    a = cr[np.isclose(cr["time"], t0)].set_index("cluster_id")["hmr_conserved"]
    b = cr[np.isclose(cr["time"], t1)].set_index("cluster_id")["hmr_sinks"]
    r = (a / b).replace([np.inf, -np.inf], np.nan).dropna().to_numpy(float)
    if not len(r):
        return _row("reservoir_extent", "6.4", st, qty, NOT_TESTABLE,
                    "no final cluster with both half-mass radii defined")
    med = float(np.median(r))
    lo, hi = bootstrap_interval(r) if len(r) >= 3 else (float(r.min()), float(r.max()))
    how = "bootstrap 16-84 %" if len(r) >= 3 else "range over the clusters"
    verdict, why = _interval_verdict(lo, hi, RESERVOIR_MIN_RATIO, "ratio")
    return _row("reservoir_extent", "6.4", st, qty, verdict,
                f"{_count(len(r), 'final cluster')}; {why} "
                f"(far outside: >= {RESERVOIR_MIN_RATIO:g})",
                f"{med:.3g} (R_h at start {np.median(a.dropna()):.3g} pc)",
                f"{lo:.3g} - {hi:.3g} ({how})")


# ---------------------------------------------------------------- 5.4
def sfe_per_free_fall(density_mass) -> Finding:
    """SFE per free-fall time ~30 % at the highest densities, 2-3 % at 1e3 cm^-3 (5.4).

    Parameters
    ----------
    density_mass : pandas.DataFrame
        The ``density_mass`` table (``n_mid`` [cm^-3], ``m_all`` [Msun],
        ``sfe_ff_<T>`` columns; ``attrs["times"]``: the windows T [Myr]).

    Returns
    -------
    Finding
        For the longest window up to `SFE_MAX_WINDOW`: the median SFE over the
        bins above `SFE_HIGH_DENSITY` and over the bins near 1e3 cm^-3, with
        the range over those bins.
    """
    st = ("SFE per free-fall time is nearly flat at about 30 % at the highest densities and "
          "drops to 2-3 % at 1e3 cm^-3 (0.5-2 Myr windows)")
    qty = "SFE_ff at n >= 1e4 cm^-3 and near 1e3 cm^-3 (median over bins)"
    dm = density_mass
    times = [float(x) for x in dm.attrs.get("times", [])]
    cols = {T: f"sfe_ff_{T:g}" for T in times if f"sfe_ff_{T:g}" in dm.columns}
    if not cols:
        cols = {float(c[len("sfe_ff_"):]): c for c in dm.columns if c.startswith("sfe_ff_")}
    use = [T for T in cols if T <= SFE_MAX_WINDOW + 1e-9]
    if not use:
        return _row("sfe_ff", "5.4", st, qty, NOT_TESTABLE,
                    f"no window of <= {SFE_MAX_WINDOW:g} Myr within the run")
    T = max(use)
    n = dm["n_mid"].to_numpy(float)
    sfe = dm[cols[T]].to_numpy(float)
    ok = np.isfinite(sfe) & (dm["m_all"].to_numpy(float) > 0)
    hi_sel = ok & (n >= SFE_HIGH_DENSITY) & (sfe > 0)
    lo_sel = ok & (n >= SFE_LOW_DENSITY / SFE_LOW_BAND) & (n <= SFE_LOW_DENSITY * SFE_LOW_BAND)
    if not hi_sel.any() or not lo_sel.any():
        miss = "no accreted gas above 1e4 cm^-3" if not hi_sel.any() else \
            "no gas within a factor 2 of 1e3 cm^-3"
        return _row("sfe_ff", "5.4", st, qty, NOT_TESTABLE, f"window {T:g} Myr: {miss}")
    h, l_ = sfe[hi_sel], sfe[lo_sel]
    mh, ml = float(np.median(h)), float(np.median(l_))
    value = f"{100 * mh:.3g} % (high), {100 * ml:.3g} % (1e3) in the {T:g} Myr window"
    unc = (f"{100 * h.min():.3g} - {100 * h.max():.3g} % over {len(h)} bins; "
           f"{100 * l_.min():.3g} - {100 * l_.max():.3g} % over {len(l_)} bins (spread over bins)")
    high_ok = SFE_THESIS_HIGH / SFE_HIGH_FACTOR <= mh <= SFE_THESIS_HIGH * SFE_HIGH_FACTOR
    drop_ok = ml * SFE_MIN_DROP <= mh
    rule = (f"high within x{SFE_HIGH_FACTOR:g} of {SFE_THESIS_HIGH:.0%}: {high_ok}; "
            f"drop to 1e3 cm^-3 >= x{SFE_MIN_DROP:g}: {drop_ok}")
    return _row("sfe_ff", "5.4", st, qty, HOLDS if high_ok and drop_ok else DOES_NOT_HOLD,
                rule, value, unc)


# ---------------------------------------------------------------- 5.3
def core_timescale(timescales, timescale_bins) -> Finding:
    """t_core / t_depl falls below 1 at several 1e3 cm^-3 (thesis 5.3, Fig. 5.7).

    Parameters
    ----------
    timescales : pandas.DataFrame
        Per-particle ``timescales`` table (``n`` [cm^-3], ``r_core``,
        ``centre``).
    timescale_bins : pandas.DataFrame
        Its density bins (``n_lo``, ``n_hi``, ``n_mid`` [cm^-3]).

    Returns
    -------
    Finding
        Per bin with `CORE_MIN_COUNT` particles and centre in
        `CORE_DENSITY_RANGE`: the median t_core/t_depl, with bootstrap
        intervals.
    """
    st = "At densities of several 1e3 cm^-3, t_core / t_depl falls below unity"
    qty = "median t_core/t_depl per density bin with centre in 1e3-1e4 cm^-3"
    tb = timescales[~timescales["centre"].astype(bool)]
    n = tb["n"].to_numpy(float)
    r = tb["r_core"].to_numpy(float)
    meds, parts, below = [], [], 0
    for row in timescale_bins.itertuples():
        if not (CORE_DENSITY_RANGE[0] <= row.n_mid <= CORE_DENSITY_RANGE[1]):
            continue
        x = r[(n >= row.n_lo) & (n < row.n_hi)]
        x = x[~np.isnan(x)]
        if len(x) < CORE_MIN_COUNT:
            continue
        m = float(np.median(x))
        lo, hi = bootstrap_interval(x)
        meds.append(m)
        below += m < 1
        parts.append(f"{row.n_mid:.3g}: {lo:.3g}-{hi:.3g} (N={len(x)})")
    if len(meds) < CORE_MIN_BINS:
        return _row("core_timescale", "5.3", st, qty, NOT_TESTABLE,
                    f"{len(meds)} bins in 1e3-1e4 cm^-3 with >= {CORE_MIN_COUNT} particles "
                    f"(needs {CORE_MIN_BINS})")
    value = ", ".join(f"{m:.3g}" for m in meds)
    unc = "bootstrap 16-84 % of each median: " + "; ".join(parts)
    ok = below >= CORE_MIN_BINS
    return _row("core_timescale", "5.3", st, qty, HOLDS if ok else DOES_NOT_HOLD,
                f"{below} of {len(meds)} bins below 1 (needs {CORE_MIN_BINS})", value, unc)


# ---------------------------------------------------------------- trends with mass
def _trend(key, section, st, qty, mass, y, *, min_n, min_span):
    mass, y = np.asarray(mass, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(mass) & np.isfinite(y) & (mass > 0)
    mass, y = mass[ok], y[ok]
    n = len(mass)
    span = float(np.log10(mass.max() / mass.min())) if n else 0.0
    if n < min_n:
        return _row(key, section, st, qty, NOT_TESTABLE,
                    f"{_count(n, 'cluster')}: too few for a mass trend (needs {min_n})")
    if span < min_span:
        return _row(key, section, st, qty, NOT_TESTABLE,
                    f"{_count(n, 'cluster')} spanning {span:.2g} dex in mass: too narrow (needs "
                    f"{min_span:g} dex)")
    rho, p = spearman(mass, y)
    if not np.isfinite(rho):
        return _row(key, section, st, qty, NOT_TESTABLE,
                    f"{_count(n, 'cluster')}: the quantity is constant, no rank correlation")
    lo, hi = bootstrap_interval((mass, y), _rho)
    value = f"Spearman rho = {rho:.2f}, p = {p:.2g} (N = {n}, {span:.2g} dex)"
    unc = f"rho {lo:.2f} - {hi:.2f} (bootstrap 16-84 %)"
    if p < ALPHA and rho > 0:
        return _row(key, section, st, qty, HOLDS, f"positive at p < {ALPHA:g}", value, unc)
    if p < ALPHA:
        return _row(key, section, st, qty, DOES_NOT_HOLD,
                    f"negative at p < {ALPHA:g}: the opposite trend", value, unc)
    return _row(key, section, st, qty, DOES_NOT_HOLD,
                f"no significant positive correlation (p >= {ALPHA:g}) with {_count(n, 'cluster')}",
                value, unc)


#: The mass trends of thesis 6.6.3, 6.6.6, 6.7 and 6.8.2: key -> (section,
#: statement, quantity).
MASS_TRENDS = {
    "mergers": ("6.6.3", "More massive clusters have richer merger histories",
                "mergers as the parent vs peak mass, all traced clusters"),
    "lifetimes": ("6.6.3", "More massive clusters have longer lifetimes",
                  "traced lifetime [Myr] vs peak mass, all traced clusters"),
    "j_spec": ("6.6.6", "More massive clusters have larger specific angular momentum",
               "j_spec [pc^2/Myr] vs m_sinks, final clusters at the end"),
    "age_spread_trend": ("6.8.2", "More massive clusters have larger star formation age "
                         "dispersions", "sf_age_dispersion [Myr] vs m_sinks, final clusters"),
    "accretion_in_cluster": ("6.7", "Massive clusters accrete gas onto sinks already in the "
                             "cluster (up to 40 % of their mass); low-mass ones hardly",
                             "f_acc_clustered vs m_sinks, final clusters at the end"),
}


def mass_trend(key, mass, y) -> Finding:
    """A trend with cluster mass (thesis 6.6.3, 6.6.6, 6.7, 6.8.2): see `MASS_TRENDS`.

    Parameters
    ----------
    key : str
        A key of `MASS_TRENDS`.
    mass : array_like
        Cluster masses [Msun].
    y : array_like
        The quantity (any unit; ranks only).

    Returns
    -------
    Finding
        Spearman rho and p with the bootstrap interval of rho; needs
        `TREND_MIN_CLUSTERS` spanning `TREND_MIN_SPAN_DEX`.
    """
    section, st, qty = MASS_TRENDS[key]
    return _trend(key, section, st, qty, mass, y, min_n=TREND_MIN_CLUSTERS,
                  min_span=TREND_MIN_SPAN_DEX)


def mass_radius(mass, hmr) -> Finding:
    """More massive clusters are larger (thesis 6.6.5): the sign of the correlation.

    Parameters
    ----------
    mass : array_like
        Final cluster masses [Msun].
    hmr : array_like
        Their half-mass radii [pc].

    Returns
    -------
    Finding
        Spearman rho and p (`MR_MIN_CLUSTERS` needed).
    """
    return _trend("mass_radius", "6.6.5", "More massive clusters are larger (mass-radius "
                  "relation)", "hmr_sinks [pc] vs m_sinks, final clusters at the end",
                  mass, hmr, min_n=MR_MIN_CLUSTERS, min_span=0.0)


def age_spread(final, t_first_sink, t_end) -> Finding:
    """Cluster age spreads of 1-2 Myr (thesis 6.8.2).

    Parameters
    ----------
    final : pandas.DataFrame
        The ``final`` clusters (``sf_age_dispersion`` [Myr]).
    t_first_sink, t_end : float
        Time of the first sink and of the last snapshot [Myr].

    Returns
    -------
    Finding
        The largest age dispersion over final clusters, with their range.
    """
    st = "Clusters have star formation age dispersions of 1-2 Myr (up to 1.4 Myr)"
    qty = "largest sf_age_dispersion of the final clusters [Myr]"
    d = final["sf_age_dispersion"].to_numpy(float) if len(final) else np.zeros(0)
    d = d[np.isfinite(d)]
    if not len(d):
        return _row("age_spread", "6.8.2", st, qty, NOT_TESTABLE, "no final cluster")
    value = f"{d.max():.3g} Myr"
    unc = f"{d.min():.3g} - {d.max():.3g} Myr (range over {_count(len(d), 'final cluster')})"
    if d.max() >= AGE_SPREAD_THESIS:
        return _row("age_spread", "6.8.2", st, qty, HOLDS,
                    f">= {AGE_SPREAD_THESIS:g} Myr", value, unc)
    span = t_end - t_first_sink
    if span / 2 < AGE_SPREAD_THESIS:
        return _row("age_spread", "6.8.2", st, qty, NOT_TESTABLE,
                    f"sinks form over {span:.3g} Myr only: a dispersion can be at most "
                    f"{span / 2:.3g} Myr (needs {2 * AGE_SPREAD_THESIS:g} Myr of sink "
                    "formation)", value, unc)
    return _row("age_spread", "6.8.2", st, qty, DOES_NOT_HOLD,
                f"< {AGE_SPREAD_THESIS:g} Myr after {span:.3g} Myr of sink formation", value, unc)


def angular_momentum_directions(L) -> Finding:
    """Cluster angular momentum directions are random (thesis 6.6.7).

    Parameters
    ----------
    L : (N, 3) array_like
        Angular momentum vectors of the final clusters [Msun pc^2/Myr].

    Returns
    -------
    Finding
        Rayleigh test: mean resultant length and p-value, with the
        bootstrap interval of the length.
    """
    st = "Cluster angular momentum directions are random (no link to the arm or shock)"
    qty = "mean resultant length of the final clusters' L directions (Rayleigh test)"
    r, p, n = rayleigh_test(L)
    if n < ANGMOM_MIN_CLUSTERS:
        return _row("angmom_directions", "6.6.7", st, qty, NOT_TESTABLE,
                    f"{_count(n, 'vector')}: too few for an isotropy test "
                    f"(needs {ANGMOM_MIN_CLUSTERS})",
                    _g(r, 2) if n else "-")
    v = np.asarray(L, dtype=float).reshape(-1, 3)
    v = v[np.linalg.norm(v, axis=1) > 0]
    lo, hi = bootstrap_interval((v[:, 0], v[:, 1], v[:, 2]),
                                lambda x, y, z: rayleigh_test(np.c_[x, y, z])[0])
    value = f"R = {r:.2f}, p = {p:.2g} (N = {n}; random gives ~{np.sqrt(1 / n):.2f})"
    unc = f"R {lo:.2f} - {hi:.2f} (bootstrap 16-84 %)"
    if p >= ALPHA:
        return _row("angmom_directions", "6.6.7", st, qty, HOLDS,
                    f"isotropy not rejected (p >= {ALPHA:g})", value, unc)
    return _row("angmom_directions", "6.6.7", st, qty, DOES_NOT_HOLD,
                f"aligned: isotropy rejected at p < {ALPHA:g}", value, unc)


# ---------------------------------------------------------------- chapter 7
def association_expansion(evidence, t_end) -> Finding:
    """A system collapses then re-expands: an OB association (thesis 7.1, 7.4, 7.8).

    Parameters
    ----------
    evidence : pandas.DataFrame
        The associations stage's ``evidence`` (``system``, ``t_min`` [Myr],
        ``expansion_factor``, ``candidate``).
    t_end : float
        Time of the last snapshot [Myr].

    Returns
    -------
    Finding
        Candidates among the systems observed for `ASSOC_MIN_AFTER` Myr past
        their maximum compactness, with the range of their expansion factors.
    """
    st = ("One system collapses like a cluster (to 4 Myr) and then expands 2-3 times "
          "(4-5 Myr), unbound once tidal energy is counted: an OB association")
    qty = "association candidates among systems seen >= 0.5 Myr past maximum compactness"
    if not len(evidence):
        return _row("association", "7", st, qty, NOT_TESTABLE, "no system examined")
    tmin = evidence["t_min"].to_numpy(float)
    seen = np.isfinite(tmin) & (t_end - tmin >= ASSOC_MIN_AFTER - 1e-9)
    if not seen.any():
        last = np.nanmax(tmin) if np.isfinite(tmin).any() else np.nan
        return _row("association", "7", st, qty, NOT_TESTABLE,
                    f"{_count(len(evidence), 'system')}; each reaches its maximum "
                    f"compactness less than {ASSOC_MIN_AFTER:g} Myr before the end "
                    f"({t_end:.3g} Myr; latest {_g(last)}): no expansion can be seen")
    ev = evidence[seen]
    ncand = int(ev["candidate"].astype(bool).sum())
    ef = ev["expansion_factor"].to_numpy(float)
    ef = ef[np.isfinite(ef)]
    value = f"{ncand} of {len(ev)} systems"
    unc = (f"expansion factor {ef.min():.3g} - {ef.max():.3g} (range over those systems)"
           if len(ef) else "-")
    if ncand:
        return _row("association", "7", st, qty, HOLDS,
                    "the detector flags a collapsing-then-expanding system", value, unc)
    return _row("association", "7", st, qty, DOES_NOT_HOLD,
                f"no system seen >= {ASSOC_MIN_AFTER:g} Myr past its maximum compactness "
                "is flagged", value, unc)


# ---------------------------------------------------------------- 5.2 (8.1)
def sink_reservoir_scale(profiles) -> Finding:
    """Massive sinks gather their mass from larger scales (thesis 5.2.1, 5.2.3, 8.1).

    Parameters
    ----------
    profiles : pandas.DataFrame
        The presink stage's ``profiles`` (``sink_id``, ``m_final`` [Msun],
        ``hmr`` [pc]: the reservoir's half-mass radius before formation).

    Returns
    -------
    Finding
        Spearman rank correlation of final sink mass with the pre-formation
        half-mass radius (`SINK_MIN_COUNT` sinks over `SINK_MIN_SPAN_DEX`).
    """
    per = profiles.groupby("sink_id")[["m_final", "hmr"]].first() if len(profiles) else \
        pd.DataFrame({"m_final": [], "hmr": []})
    f = _trend("sink_reservoir", "5.2", "Massive sinks gain their mass from scales of "
               "several pc, low-mass ones from sub-pc scales",
               "pre-formation reservoir R_h [pc] vs final sink mass, all sinks",
               per["m_final"], per["hmr"], min_n=SINK_MIN_COUNT, min_span=SINK_MIN_SPAN_DEX)
    f.reason = f.reason.replace("clusters", "sinks")
    f.value = f.value.replace("clusters", "sinks")
    return f
