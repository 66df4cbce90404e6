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

from .core import units as cu

__all__ = ["Finding", "HOLDS", "DOES_NOT_HOLD", "NOT_TESTABLE", "bootstrap_interval",
           "spearman", "rayleigh_test", "box_edge_distance", "edge_band_fraction",
           "cluster_onset",
           "clustered_fraction_plateau", "reservoir_extent", "sfe_per_free_fall",
           "core_timescale", "low_density_flow", "accretion_densities", "mass_trend",
           "age_spread", "mass_radius", "angular_momentum_directions",
           "association_expansion", "tidal_unbinding", "sink_reservoir_scale",
           "sink_formation_mass", "shock_velocity", "continuous_accretion", "cluster_count",
           "density_slope", "merger_age_spread"]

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
# issue #18 (thesis 6.4: the extent of a reservoir is only meaningful if the
# reservoir is whole): a final cluster's reservoir whose nearest particle at
# the first snapshot lies within RESERVOIR_EDGE_MIN of a side of the bounding
# box of that snapshot's gas (as a fraction of the side in that axis) may be
# clipped by the edge of the simulated region, and its extent is not tested.
RESERVOIR_EDGE_MIN = 0.10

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
# thesis 5.3 (Fig. 5.7, and 8.1): "For densities above 1e2 cm^-3
# t_clump/t_depl becomes smaller than unity"; below, "both gravity models ...
# show large t_pred/t_depl ratios" and "sink formation and accretion can only
# be explained at low densities by large scale flow".  Tested on the bins
# with centre at or below FLOW_DENSITY_MAX (same counts as above).
FLOW_DENSITY_MAX = 1e2           # cm^-3, bin centres
FLOW_MIN_BINS = 2

# thesis 5.1.2, 5.4 (Figs. 5.3, 5.8; 8.1 "star forming gas comes from both
# high and low densities"): gas accreted within 0.5 Myr comes mostly from
# ~1e4 cm^-3, at 1-2 Myr from ~1e3, beyond 5 Myr from ~1e2: a decade per
# step.  Tested: the mass-weighted median initial density of the gas
# accreted within the first window (<= ACC_EARLY_WINDOW) at least
# ACC_DENSITY_MIN_DROP times that of the gas accreted later.
ACC_EARLY_WINDOW = 0.5           # Myr
ACC_DENSITY_MIN_DROP = 3.0       # half a decade of the thesis's decade per step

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
# thesis 7.7 (Figs. 7.11, 7.12), 7.8, 8.3: from its maximum compactness (4
# Myr) to the end, the association is bound on kinetic + gravitational
# energy alone (q_kin < 1) but unbound once tidal energy is added (q_tid >
# 1), while its two comparison clusters stay bound (q_tid < 1).  Medians over
# the snapshots from the association's maximum compactness to the end, with
# at least TIDAL_MIN_SNAPSHOTS of them.
BOUND_RATIO = 1.0
TIDAL_MIN_SNAPSHOTS = 3
# thesis 5.2.1, 5.2.3 (8.1): massive sinks gather their mass from several pc,
# low-mass ones from sub-pc scales.
SINK_MIN_COUNT = 10
SINK_MIN_SPAN_DEX = 0.5
# thesis 5.2.1 (Fig. 5.4; 8.1 "low mass sinks ... gain most of their final
# mass through sink formation, while high mass sinks ... accreted their large
# mass from these scales"): just before formation the <100 Msun sinks have
# their reservoir half-mass radius (0.18 pc) inside the outer accretion
# radius (0.25 pc), the >1000 Msun sinks out to 2 pc.  Groups: the
# configured final-mass bins (Figs. 5.4-5.6), each with at least
# FORMATION_MIN_GROUP sinks.
FORMATION_MIN_GROUP = 3

# thesis 5.1.1 (Fig. 5.1), 5.5, 8.1: pre-shock gas moves at v_y ~ +10-20 km/s,
# post-shock gas at 0 to -10 km/s relative to the centre of mass, "a
# difference ... around 20-30 km/s" ("nearly 30", Fig. 5.1; "~30", 5.5;
# "around 30", 8.1); 1.3 quotes 20-40 km/s for spiral shocks.  Measured on
# the first snapshot's x-y map of the mass-weighted v_y: the fastest and the
# slowest SHOCK_TAIL of the mapped mass, the fast gas being the diffuse
# (lower column density) pre-shock gas.
SHOCK_DV_BAND = (20.0, 40.0)     # km/s
SHOCK_TAIL = 0.10
SHOCK_TAILS = (0.05, 0.10, 0.20)  # their spread is the uncertainty
SHOCK_MIN_PIXELS = 100

# thesis 8.1 "significant continuous accretion over several Myr" (5.4: late
# accretion after 2 Myr; 6.8: sinks accrete from 1 Myr to the end): accretion
# onto existing sinks in every ACCRETION_BIN for at least ACCRETION_MIN_SPAN.
ACCRETION_BIN = 0.25             # Myr
ACCRETION_MIN_SPAN = 2.0         # Myr ("several")

# thesis 8.1 "the main ridge ... becomes a massive star forming region with
# dozens of clusters": at least two dozen traced clusters.
CLUSTER_DOZENS = 24

# thesis 6.6.2 (Fig. 6.8: the inner local sink density "approximately
# follows rho ~ R^-3") and 8.2 ("the power law index of -3.2"): the log-log
# slope of the members' local density (eq. 6.1) against distance from the
# centre of the three most massive final clusters, within DENSITY_SLOPE_TOL.
DENSITY_SLOPE_THESIS = -3.2
DENSITY_SLOPE_TOL = 0.5          # the band -3.7 to -2.7 holds the thesis's -3
DENSITY_N_CLUSTERS = 3
DENSITY_MIN_MEMBERS = 6          # the finder's smallest cluster

# thesis 6.8 (Fig. 6.17), 8.2: "Merging subclusters, which formed in different
# environments with different star formation times, also increase stellar age
# spreads".  A rank test over the final clusters (as the mass trends) with
# at least MERGER_MIN_EACH clusters with and without a merger.
MERGER_MIN_EACH = 3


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


#: Most resample indices drawn at once (memory: 8 bytes each); the draws are
#: the same as in one block.
_BOOT_BLOCK = 2_000_000


def _resamples(rng, n, n_boot):
    """Blocks of rows of the (n_boot, n) bootstrap index matrix, in order."""
    rows = max(1, _BOOT_BLOCK // max(n, 1))
    for start in range(0, n_boot, rows):
        yield rng.integers(0, n, size=(min(rows, n_boot - start), n))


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
    res = np.array([stat(*(a[i] for a in arrs)) for block in _resamples(rng, n, n_boot)
                    for i in block], dtype=float)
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


def _side_distances(points, lo, hi):
    """(K, A) distances of the finite points from the nearer side of the box
    along each axis with a side > 0, per that side, and those A axes;
    (None, axes) without points or sides."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    side = hi - lo
    axes = np.flatnonzero(np.isfinite(side) & (side > 0))
    p = p[np.isfinite(p).all(axis=1)]
    if not len(p) or not len(axes):
        return None, axes
    return np.minimum(p[:, axes] - lo[axes], hi[axes] - p[:, axes]) / side[axes], axes


@cu.code_units(points=cu.LENGTH, lo=cu.LENGTH, hi=cu.LENGTH)
def box_edge_distance(points, lo, hi) -> tuple:
    """Smallest distance of any point from a side of a box, per the box's side.

    Parameters
    ----------
    points : (N, 3) array_like
        Positions [pc] (e.g. a cluster reservoir's particles at the first
        snapshot).
    lo, hi : (3,) array_like
        Lower and upper corners of the box [pc] (e.g. the range of that
        snapshot's gas positions).

    Returns
    -------
    (float, int)
        The smallest ``min(x - lo, hi - x) / (hi - lo)`` over the points and
        the axes with a side > 0 (0: a point on a side, 0.5: every point at the
        centre, < 0: a point outside the box), and that axis (0, 1, 2);
        ``(nan, -1)`` without points or sides.
    """
    d, axes = _side_distances(points, lo, hi)
    if d is None:
        return (np.nan, -1)
    per_axis = d.min(axis=0)
    k = int(np.argmin(per_axis))
    return float(per_axis[k]), int(axes[k])


@cu.code_units(points=cu.LENGTH, lo=cu.LENGTH, hi=cu.LENGTH)
def edge_band_fraction(points, lo, hi, band=None) -> float:
    """Fraction of the points within ``band`` of a side of a box, per side.

    Parameters
    ----------
    points : (N, 3) array_like
        Positions [pc].
    lo, hi : (3,) array_like
        Lower and upper corners of the box [pc].
    band : float, optional
        Width of the band as a fraction of each side; default
        `RESERVOIR_EDGE_MIN` (0.1).

    Returns
    -------
    float
        The fraction of the finite points with ``min(x - lo, hi - x) <
        band (hi - lo)`` on some axis with a side > 0 (points outside the box
        count); nan without points or sides.  With `box_edge_distance` it
        tells a few stray particles at an edge (a small fraction) from a
        reservoir that lies at it.
    """
    band = RESERVOIR_EDGE_MIN if band is None else float(band)
    d, _ = _side_distances(points, lo, hi)
    if d is None:
        return float("nan")
    return float(np.mean((d < band).any(axis=1)))


def _band_verdict(lo, hi, band, what):
    """holds inside the band, does not hold outside it, not testable across an edge."""
    a, b = band
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return NOT_TESTABLE, f"{what}: no finite value"
    if a <= lo and hi <= b:
        return HOLDS, f"whole interval within {a:g} to {b:g}"
    if hi < a or lo > b:
        return DOES_NOT_HOLD, f"whole interval outside {a:g} to {b:g}"
    return NOT_TESTABLE, f"interval {lo:.3g} - {hi:.3g} crosses an edge of {a:g} to {b:g}"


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
def reservoir_extent(cluster_reservoirs, edge=None) -> Finding:
    """Cluster reservoirs come from far outside the final clusters (thesis 6.4, 6.6.4).

    Parameters
    ----------
    cluster_reservoirs : pandas.DataFrame
        The ``cluster_reservoirs`` table: each final cluster's member set at
        every snapshot (``time`` [Myr], ``cluster_id``, ``hmr_conserved``,
        ``hmr_sinks`` [pc]).
    edge : (float, int) or str, optional
        How close the final clusters' reservoirs come to the edge of the gas
        at the first snapshot: `box_edge_distance` of their particles (a
        fraction of the side, and the axis), optionally followed by the
        `edge_band_fraction` of the same particles, or why it could not be
        measured.  ``None``: not measured.  Issue #18: the extent is only
        tested when the reservoirs keep at least `RESERVOIR_EDGE_MIN` from
        every side.

    Returns
    -------
    Finding
        Median over final clusters of hmr_conserved at the first snapshot /
        hmr_sinks at the last, with its bootstrap interval; not testable when
        a reservoir may be clipped by the edge of the simulated gas or the
        edges were not checked.
    """
    st = ("Cluster-forming clouds span several 10 pc: the conserved-mass half-mass radii "
          "fall by almost a factor of ten (10-15 pc to 1-2 pc)")
    qty = ("median over final clusters of R_h(reservoir, first snapshot) / R_h(sinks, end); "
           "nearest approach of the reservoirs to the edge of the first snapshot's gas "
           "[fraction of the side]")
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
    why = f"{_count(len(r), 'final cluster')}; {why} (far outside: >= {RESERVOIR_MIN_RATIO:g})"
    value = f"{med:.3g} (R_h at start {np.median(a.dropna()):.3g} pc)"
    unc = f"{lo:.3g} - {hi:.3g} ({how})"
    if isinstance(edge, str) or edge is None:
        note = edge or "not measured"
        return _row("reservoir_extent", "6.4", st, qty, NOT_TESTABLE,
                    f"box edges not checked ({note}): a reservoir clipped by the edge of the "
                    f"gas would make the extent meaningless; without the check: {why}",
                    value + "; edge -", unc)
    frac, axis = float(edge[0]), int(edge[1])
    ax = "xyz"[axis] if 0 <= axis < 3 else "?"
    value += f"; nearest edge {_g(100 * frac)} % of the side ({ax})"
    if len(edge) > 2 and np.isfinite(float(edge[2])):
        value += (f"; {_g(100 * float(edge[2]))} % of the reservoir particles within "
                  f"{RESERVOIR_EDGE_MIN:.0%} of a side")
    if not np.isfinite(frac):
        return _row("reservoir_extent", "6.4", st, qty, NOT_TESTABLE,
                    "box edges not checked (no reservoir particle at the first snapshot)",
                    value, unc)
    if frac < RESERVOIR_EDGE_MIN:
        return _row("reservoir_extent", "6.4", st, qty, NOT_TESTABLE,
                    f"reservoir within {_g(100 * max(frac, 0.0), 2)} % of the box edge: "
                    f"clipped ({ax} axis; the extent needs every reservoir >= "
                    f"{RESERVOIR_EDGE_MIN:.0%} of the side from the edges of the gas at the "
                    f"first snapshot); the ratio alone: {why}", value, unc)
    return _row("reservoir_extent", "6.4", st, qty, verdict,
                f"{why}; every reservoir >= {RESERVOIR_EDGE_MIN:.0%} of the side from the "
                "edges of the gas", value, unc)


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


def low_density_flow(timescales, timescale_bins) -> Finding:
    """At low densities gravity is too slow and the flow brings the gas in (5.3, 8.1).

    Parameters
    ----------
    timescales : pandas.DataFrame
        Per-particle ``timescales`` table (``n`` [cm^-3], ``r_clump``,
        ``r_core``, ``r_flow``: t_pred / t_depl, dimensionless; ``centre``).
    timescale_bins : pandas.DataFrame
        Its density bins (``n_lo``, ``n_hi``, ``n_mid`` [cm^-3]).

    Returns
    -------
    Finding
        Per bin with centre at or below `FLOW_DENSITY_MAX` and at least
        `CORE_MIN_COUNT` particles: the median t_clump/t_depl,
        t_core/t_depl and t_flow/t_depl, with the bootstrap interval of each.
        Holds when in at least `FLOW_MIN_BINS` bins both gravity ratios are
        above 1 (too slow) and the flow ratio below 1.
    """
    st = ("Low-density gas cannot reach its sinks in time by self-gravity (t_clump, t_core > "
          "t_depl below 1e2 cm^-3); the large-scale flow of the shock brings it in "
          "(t_flow < t_depl)")
    qty = "median t_clump/t_depl, t_core/t_depl, t_flow/t_depl per bin with centre <= 1e2 cm^-3"
    tb = timescales[~timescales["centre"].astype(bool)]
    n = tb["n"].to_numpy(float)
    cols = {k: tb[f"r_{k}"].to_numpy(float) for k in ("clump", "core", "flow")}
    rows, parts, good = [], [], 0
    for row in timescale_bins.itertuples():
        if row.n_mid > FLOW_DENSITY_MAX:
            continue
        sel = (n >= row.n_lo) & (n < row.n_hi)
        if sel.sum() < CORE_MIN_COUNT:
            continue
        med = {}
        for k, x in cols.items():
            v = x[sel]
            v = v[~np.isnan(v)]          # +inf (receding, no flow time) stays
            med[k] = float(np.median(v)) if len(v) else np.nan
            lo, hi = bootstrap_interval(v) if len(v) else (np.nan, np.nan)
            parts.append(f"{row.n_mid:.3g} {k}: {lo:.3g}-{hi:.3g}")
        ok = med["clump"] > 1 and med["core"] > 1 and med["flow"] < 1
        good += ok
        rows.append(f"{row.n_mid:.3g} cm^-3: {med['clump']:.3g}, {med['core']:.3g}, "
                    f"{med['flow']:.3g} (N={int(sel.sum())})")
    if len(rows) < FLOW_MIN_BINS:
        return _row("low_density_flow", "5.3", st, qty, NOT_TESTABLE,
                    f"{len(rows)} bins at or below {FLOW_DENSITY_MAX:g} cm^-3 with >= "
                    f"{CORE_MIN_COUNT} later-accreted particles (needs {FLOW_MIN_BINS})")
    value = "; ".join(rows)
    unc = "bootstrap 16-84 % of each median: " + "; ".join(parts)
    return _row("low_density_flow", "5.3", st, qty,
                HOLDS if good >= FLOW_MIN_BINS else DOES_NOT_HOLD,
                f"{good} of {len(rows)} bins with t_clump, t_core > t_depl and t_flow < t_depl "
                f"(needs {FLOW_MIN_BINS})", value, unc)


def _median_log_density(n_lo, n_hi, mass):
    """Mass-weighted median log10 n of a binned histogram (log-uniform within a bin)."""
    o = np.argsort(n_lo)
    a, b, m = np.log10(n_lo[o]), np.log10(n_hi[o]), mass[o]
    c = np.cumsum(m)
    k = int(np.searchsorted(c, 0.5 * c[-1]))
    before = c[k - 1] if k else 0.0
    return float(a[k] + (0.5 * c[-1] - before) / m[k] * (b[k] - a[k]))


def accretion_densities(density_mass, first_sink_lag=0.0) -> Finding:
    """Early accretion draws on dense gas, later accretion on ever lower densities (5.4, 8.1).

    Parameters
    ----------
    density_mass : pandas.DataFrame
        The ``density_mass`` table (``n_lo``, ``n_hi`` [cm^-3], ``m_acc`` and
        ``m_acc_<T>`` [Msun]: gas accreted at any later time and within T of
        the first snapshot; ``attrs["times"]``: the windows T [Myr]).
    first_sink_lag : float
        Time from the first snapshot to the first sink [Myr].  The thesis's
        sinks form almost at once, so its early window is the start of
        accretion; here the early window is the shortest one holding
        accretion that ends within `ACC_EARLY_WINDOW` of the first sink.

    Returns
    -------
    Finding
        The mass-weighted median initial density of the gas accreted within
        the early window over that of the gas accreted later, with +- one
        histogram bin on each median.
    """
    st = ("Star-forming gas comes from both high and low densities: early accretion from "
          "~1e4 cm^-3, later accretion from ever lower densities (1e3 at 1-2 Myr, 1e2 later)")
    qty = ("median initial n of the gas accreted within the first window / of the gas "
           "accreted later (mass-weighted)")
    dm = density_mass
    times = sorted(float(x) for x in dm.attrs.get("times", []) if f"m_acc_{float(x):g}" in dm)
    if not times:
        times = sorted(float(c[len("m_acc_"):]) for c in dm.columns if c.startswith("m_acc_"))
    lag = max(float(first_sink_lag), 0.0) if np.isfinite(first_sink_lag) else 0.0
    early_windows = [T for T in times if T - lag <= ACC_EARLY_WINDOW + 1e-9
                     and np.clip(dm[f"m_acc_{T:g}"].to_numpy(float), 0, None).sum() > 0]
    if not early_windows:
        after = f" of the first sink ({lag:g} Myr after the first snapshot)" if lag else ""
        if not any(T - lag <= ACC_EARLY_WINDOW + 1e-9 for T in times):
            return _row("accretion_densities", "5.4", st, qty, NOT_TESTABLE,
                        f"no accretion window ends within {ACC_EARLY_WINDOW:g} Myr{after}")
        return _row("accretion_densities", "5.4", st, qty, NOT_TESTABLE,
                    f"no gas accreted within {ACC_EARLY_WINDOW:g} Myr{after}")
    T = early_windows[0]
    early = np.clip(dm[f"m_acc_{T:g}"].to_numpy(float), 0, None)
    late = np.clip(dm["m_acc"].to_numpy(float) - early, 0, None)
    if late.sum() <= 1e-9 * max(early.sum(), 1.0):
        return _row("accretion_densities", "5.4", st, qty, NOT_TESTABLE,
                    f"no gas accreted after {T:g} Myr")
    n_lo, n_hi = dm["n_lo"].to_numpy(float), dm["n_hi"].to_numpy(float)
    le, ll = _median_log_density(n_lo, n_hi, early), _median_log_density(n_lo, n_hi, late)
    w = float(np.median(np.log10(n_hi / n_lo)))
    d = le - ll
    value = (f"{10 ** d:.3g} (median {10 ** le:.3g} cm^-3 within {T:g} Myr, "
             f"{10 ** ll:.3g} cm^-3 later; {early.sum():.3g} / {late.sum():.3g} Msun)")
    unc = f"{10 ** (d - w):.3g} - {10 ** (d + w):.3g} (+- one density bin, {w:.2g} dex)"
    verdict, why = _interval_verdict(10 ** (d - w), 10 ** (d + w), ACC_DENSITY_MIN_DROP,
                                     "ratio")
    return _row("accretion_densities", "5.4", st, qty, verdict,
                f"{why} (early gas denser by >= x{ACC_DENSITY_MIN_DROP:g})", value, unc)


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


def _window_ratios(rows, column, t_from):
    """Finite values of ``column`` of one system's rows at t >= t_from."""
    r = rows[rows["time"].to_numpy(float) >= t_from - 1e-9]
    x = r[column].to_numpy(float)
    return x[np.isfinite(x)]


def tidal_unbinding(systems, choice) -> Finding:
    """Tidal energy unbinds the association; its comparison clusters stay bound (7.7, 8.3).

    Parameters
    ----------
    systems : pandas.DataFrame
        The associations stage's ``systems`` diagnostics (``time`` [Myr],
        ``system``, ``q_kin_sph`` = E_kin / abs(E_grav) and ``q_tid_sph`` =
        (E_kin + E_tid) / abs(E_grav), dimensionless).
    choice : pandas.DataFrame
        Its one-row ``choice`` table (``system``, ``flagged``, ``t_min``
        [Myr]: maximum compactness, ``comparisons``: space-separated ids).

    Returns
    -------
    Finding
        Medians over the snapshots from the association's maximum
        compactness to the end: q_kin and q_tid of the association, q_tid of
        each comparison cluster, with the 16-84 % spread over those
        snapshots.  Holds when the association has q_kin < 1 and q_tid > 1
        and every comparison q_tid < 1.
    """
    st = ("Tidal energy added to the kinetic energy makes the association unbound (q_tid > 1 "
          "from its maximum compactness on), while it is bound without it (q_kin < 1) and "
          "the two comparison clusters stay bound (q_tid < 1)")
    qty = ("median binding ratios from the association's maximum compactness to the end: "
           "q_kin, q_tid of the association; q_tid of each comparison")
    if not len(choice) or not bool(choice["flagged"].iloc[0]):
        return _row("tidal_unbinding", "7.7", st, qty, NOT_TESTABLE,
                    "no association candidate (the detector flags no system; see the "
                    "association row)")
    c = choice.iloc[0]
    sysid, t_min = c["system"], float(c["t_min"])
    comps = [int(x) for x in str(c["comparisons"]).split() if x.lstrip("-").isdigit()]
    t_end = float(systems["time"].max()) if len(systems) else np.nan
    if not np.isfinite(t_min):
        return _row("tidal_unbinding", "7.7", st, qty, NOT_TESTABLE,
                    "the association's maximum compactness is undefined")
    if not t_end - t_min >= ASSOC_MIN_AFTER - 1e-9:
        return _row("tidal_unbinding", "7.7", st, qty, NOT_TESTABLE,
                    f"the run ends {_g(t_end - t_min)} Myr after the association's maximum "
                    f"compactness (needs {ASSOC_MIN_AFTER:g})")
    own = systems[systems["system"] == sysid]
    qk, qt = (_window_ratios(own, col, t_min) for col in ("q_kin_sph", "q_tid_sph"))
    if min(len(qk), len(qt)) < TIDAL_MIN_SNAPSHOTS:
        return _row("tidal_unbinding", "7.7", st, qty, NOT_TESTABLE,
                    f"the association has binding ratios at {min(len(qk), len(qt))} snapshots "
                    f"after its maximum compactness (needs {TIDAL_MIN_SNAPSHOTS})")
    cq = {k: _window_ratios(systems[systems["system"] == k], "q_tid_sph", t_min)
          for k in comps}
    cq = {k: v for k, v in cq.items() if len(v) >= TIDAL_MIN_SNAPSHOTS}
    if not cq:
        return _row("tidal_unbinding", "7.7", st, qty, NOT_TESTABLE,
                    f"no comparison cluster with binding ratios at >= {TIDAL_MIN_SNAPSHOTS} "
                    f"snapshots after t = {t_min:.3g} Myr (comparisons: {comps or 'none'})")

    def spread(x):
        lo, hi = np.percentile(x, BOOT_Q)
        return f"{lo:.3g}-{hi:.3g}"
    mk, mt = float(np.median(qk)), float(np.median(qt))
    mc = {k: float(np.median(v)) for k, v in cq.items()}
    value = (f"association {sysid}: q_kin {mk:.3g}, q_tid {mt:.3g}; "
             + ", ".join(f"comparison {k}: q_tid {m:.3g}" for k, m in mc.items())
             + f" (t >= {t_min:.3g} Myr)")
    unc = (f"16-84 % over the snapshots: q_kin {spread(qk)}, q_tid {spread(qt)}; "
           + ", ".join(f"{k}: {spread(v)}" for k, v in cq.items()))
    why = []
    if not mk < BOUND_RATIO:
        why.append(f"unbound already without tides (q_kin {mk:.3g} >= 1)")
    if not mt > BOUND_RATIO:
        why.append(f"still bound with tides (q_tid {mt:.3g} <= 1)")
    unb = [k for k, m in mc.items() if not m < BOUND_RATIO]
    if unb:
        why.append(f"comparison(s) {', '.join(map(str, unb))} unbound too (q_tid >= 1)")
    if why:
        return _row("tidal_unbinding", "7.7", st, qty, DOES_NOT_HOLD, "; ".join(why),
                    value, unc)
    return _row("tidal_unbinding", "7.7", st, qty, HOLDS,
                f"association q_kin < 1 < q_tid; {_count(len(mc), 'comparison')} with "
                "q_tid < 1", value, unc)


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


def sink_formation_mass(profiles, r_acc, mass_bins) -> Finding:
    """Low-mass sinks form with most of their mass, high-mass ones accrete it (5.2.1, 8.1).

    Parameters
    ----------
    profiles : pandas.DataFrame
        The presink stage's ``profiles`` (``sink_id``, ``m_final`` [Msun],
        ``hmr`` [pc]: the reservoir's half-mass radius just before formation).
    r_acc : float
        Outer accretion radius [pc] (the presink tables' ``attrs["r_acc"]``).
    mass_bins : sequence of float
        Edges of the final-mass groups [Msun] (the presink tables'
        ``attrs["mass_bins"]``; the thesis's 100, 300, 1000).

    Returns
    -------
    Finding
        The median pre-formation half-mass radius of the lowest group (below
        the first edge) and of the highest group with `FORMATION_MIN_GROUP`
        sinks, with bootstrap intervals.  Holds when the lowest group's is
        inside r_acc (more than half the final mass within reach at
        formation) and the highest group's outside it.
    """
    st = ("Low-mass sinks are bound locally and gain most of their final mass at formation "
          "(reservoir R_h inside the accretion radius just before formation); high-mass "
          "sinks accrete most of theirs from larger scales")
    qty = ("median pre-formation reservoir R_h [pc] of the lowest and highest final-mass "
           "groups vs r_acc")
    per = profiles.groupby("sink_id")[["m_final", "hmr"]].first() if len(profiles) else \
        pd.DataFrame({"m_final": [], "hmr": []})
    m, h = per["m_final"].to_numpy(float), per["hmr"].to_numpy(float)
    ok = np.isfinite(m) & np.isfinite(h) & (h > 0)
    m, h = m[ok], h[ok]
    edges = [float(x) for x in mass_bins]
    if not (np.isfinite(r_acc) and r_acc > 0) or not edges:
        return _row("sink_formation", "5.2.1", st, qty, NOT_TESTABLE,
                    "no accretion radius or no mass groups")
    group = np.searchsorted(edges, m, side="right")        # 0: below the first edge
    labels = [f"< {edges[0]:g}"] + [f"{a:g}-{b:g}" for a, b in zip(edges, edges[1:])] + \
        [f">= {edges[-1]:g}"]
    low = h[group == 0]
    if len(low) < FORMATION_MIN_GROUP:
        return _row("sink_formation", "5.2.1", st, qty, NOT_TESTABLE,
                    f"{_count(len(low), 'sink')} below {edges[0]:g} Msun (needs "
                    f"{FORMATION_MIN_GROUP})")
    top = [g for g in range(len(edges), 0, -1) if (group == g).sum() >= FORMATION_MIN_GROUP]
    if not top:
        return _row("sink_formation", "5.2.1", st, qty, NOT_TESTABLE,
                    f"no final-mass group above {edges[0]:g} Msun with >= "
                    f"{FORMATION_MIN_GROUP} sinks (largest sink {_g(m.max())} Msun)")
    high = h[group == top[0]]
    ml, mh = float(np.median(low)), float(np.median(high))
    (ll, lh), (hl, hh) = bootstrap_interval(low), bootstrap_interval(high)
    value = (f"{ml:.3g} pc ({labels[0]} Msun, N={len(low)}), {mh:.3g} pc "
             f"({labels[top[0]]} Msun, N={len(high)}); r_acc {r_acc:.3g} pc")
    unc = f"{ll:.3g}-{lh:.3g} and {hl:.3g}-{hh:.3g} pc (bootstrap 16-84 %)"
    if lh < r_acc and hl > r_acc:
        return _row("sink_formation", "5.2.1", st, qty, HOLDS,
                    "low-mass R_h interval inside r_acc, high-mass interval outside", value, unc)
    why = []
    if ll >= r_acc:
        why.append("low-mass R_h interval outside r_acc: they accrete most of their mass")
    if hh <= r_acc:
        why.append("high-mass R_h interval inside r_acc: most of their mass is there at "
                   "formation")
    if why:
        return _row("sink_formation", "5.2.1", st, qty, DOES_NOT_HOLD, "; ".join(why),
                    value, unc)
    return _row("sink_formation", "5.2.1", st, qty, NOT_TESTABLE,
                "an interval straddles r_acc", value, unc)


def _weighted_tail_means(v, w, q):
    """Weighted means of v over the lowest and highest fraction q of the weight,
    and the index sets of those tails (v sorted ascending)."""
    c = np.cumsum(w) / w.sum()
    lo = np.flatnonzero(c <= q)
    hi = np.flatnonzero(c >= 1 - q)
    lo = lo if len(lo) else np.array([0])
    hi = hi if len(hi) else np.array([len(v) - 1])
    return (float(np.average(v[lo], weights=w[lo])), float(np.average(v[hi], weights=w[hi])),
            lo, hi)


def shock_velocity(velocity_map) -> Finding:
    """Pre-shock gas flows in at ~30 km/s relative to the post-shock gas (5.1.1, 8.1).

    Parameters
    ----------
    velocity_map : pandas.DataFrame
        The maps stage's ``t0_xy`` table (Fig. 5.1): one row per pixel of
        the first snapshot's x-y map, ``sigma`` [Msun pc^-2] and ``vy_kms``
        [km/s], the mass-weighted v_y relative to the centre of mass.

    Returns
    -------
    Finding
        Delta v = mean v_y of the fastest `SHOCK_TAIL` of the mapped mass
        minus that of the slowest (mass-weighted over pixels), with its range
        over the tails `SHOCK_TAILS`.  Holds when Delta v is in
        `SHOCK_DV_BAND` and the fast gas is the diffuse one (lower mean
        column density than the slow gas).
    """
    st = ("The pre-shock inter-arm gas flows into the arm at ~30 km/s relative to the dense "
          "post-shock gas (v_y ~ +10-20 vs 0 to -10 km/s about the centre of mass)")
    qty = ("v_y of the fastest 10 % of the gas mass - of the slowest 10 % [km/s], first "
           "snapshot x-y map (and their mean column densities)")
    s = velocity_map["sigma"].to_numpy(float)
    v = velocity_map["vy_kms"].to_numpy(float)
    ok = np.isfinite(s) & np.isfinite(v) & (s > 0)
    if ok.sum() < SHOCK_MIN_PIXELS:
        return _row("shock_velocity", "5.1.1", st, qty, NOT_TESTABLE,
                    f"{int(ok.sum())} map pixels with gas (needs {SHOCK_MIN_PIXELS})")
    o = np.argsort(v[ok], kind="stable")
    s, v = s[ok][o], v[ok][o]
    dv = {}
    for q in sorted(set(SHOCK_TAILS) | {SHOCK_TAIL}):
        slow, fast, lo, hi = _weighted_tail_means(v, s, q)
        dv[q] = fast - slow
        if q == SHOCK_TAIL:
            v_post, v_pre = slow, fast
            sig_post, sig_pre = float(s[lo].mean()), float(s[hi].mean())
    d = dv[SHOCK_TAIL]
    spread = [dv[q] for q in SHOCK_TAILS]
    value = (f"{d:.3g} km/s (fast gas {v_pre:+.3g}, slow gas {v_post:+.3g} km/s; mean column "
             f"density {sig_pre:.3g} vs {sig_post:.3g} Msun/pc^2)")
    unc = (f"{min(spread):.3g} - {max(spread):.3g} km/s (tails of "
           f"{', '.join(f'{100 * q:g}' for q in SHOCK_TAILS)} % of the mass)")
    a, b = SHOCK_DV_BAND
    inband = a <= d <= b
    diffuse = sig_pre < sig_post
    if inband and diffuse:
        return _row("shock_velocity", "5.1.1", st, qty, HOLDS,
                    f"Delta v in {a:g}-{b:g} km/s and the fast gas is the diffuse one",
                    value, unc)
    why = []
    if not inband:
        why.append(f"Delta v outside {a:g}-{b:g} km/s")
    if not diffuse:
        why.append("the fast gas is not the lower-column-density gas: no pre-shock inflow")
    return _row("shock_velocity", "5.1.1", st, qty, DOES_NOT_HOLD, "; ".join(why), value, unc)


def continuous_accretion(accretion, t_end) -> Finding:
    """Accretion goes on continuously over several Myr (thesis 8.1; 5.4, 6.8).

    Parameters
    ----------
    accretion : pandas.DataFrame
        The history stage's ``accretion`` table (``time`` [Myr], ``mass``
        [Msun], ``at_creation``: the gas a sink formed from).
    t_end : float
        Time of the last snapshot [Myr].

    Returns
    -------
    Finding
        The longest stretch of consecutive `ACCRETION_BIN` bins from the first
        sink formation with gas accreted onto existing sinks in each, with
        +- one bin; and the fraction of the sink mass that came by accretion.
    """
    st = "Star formation shows significant continuous accretion onto sinks over several Myr"
    qty = (f"longest stretch with accretion onto existing sinks in every {ACCRETION_BIN:g} Myr "
           "[Myr] (accreted fraction of the sink mass)")
    a = accretion
    if not len(a):
        return _row("continuous_accretion", "8.1", st, qty, NOT_TESTABLE, "no gas accreted")
    t = a["time"].to_numpy(float)
    m = a["mass"].to_numpy(float)
    m = np.where(np.isfinite(m), m, 0.0)
    creation = a["at_creation"].to_numpy(bool) if "at_creation" in a else np.zeros(len(a), bool)
    t0 = float(t[creation].min()) if creation.any() else float(np.nanmin(t))
    span = float(t_end) - t0
    acc = ~creation & (m > 0) & np.isfinite(t)
    frac = float(m[acc].sum() / m.sum()) if m.sum() > 0 else np.nan
    edges = np.arange(t0, float(t_end) + 1e-9, ACCRETION_BIN)
    if len(edges) < 2 or edges[-1] < float(t_end) - 1e-9:
        edges = np.append(edges, float(t_end))
    k = np.clip(np.searchsorted(edges, t[acc], side="right") - 1, 0, len(edges) - 2)
    filled = np.zeros(len(edges) - 1, bool)
    filled[k] = True
    width = np.diff(edges)
    best = run = 0.0
    for f, w in zip(filled, width):
        run = run + w if f else 0.0
        best = max(best, run)
    value = f"{best:.3g} Myr of {span:.3g} Myr since the first sink; accreted {_g(100 * frac)} %"
    unc = f"+- {ACCRETION_BIN:g} Myr (bin width)"
    if best >= ACCRETION_MIN_SPAN - 1e-9:
        return _row("continuous_accretion", "8.1", st, qty, HOLDS,
                    f">= {ACCRETION_MIN_SPAN:g} Myr without an empty bin", value, unc)
    if span < ACCRETION_MIN_SPAN - 1e-9:
        return _row("continuous_accretion", "8.1", st, qty, NOT_TESTABLE,
                    f"the run ends {span:.3g} Myr after the first sink formation (needs "
                    f"{ACCRETION_MIN_SPAN:g} Myr)", value, unc)
    return _row("continuous_accretion", "8.1", st, qty, DOES_NOT_HOLD,
                f"< {ACCRETION_MIN_SPAN:g} Myr without an empty {ACCRETION_BIN:g} Myr bin "
                f"in {span:.3g} Myr", value, unc)


def cluster_count(lifetimes) -> Finding:
    """The main star-forming region forms dozens of clusters (thesis 8.1).

    Parameters
    ----------
    lifetimes : pandas.DataFrame
        The trace stage's ``lifetimes`` (one row per traced cluster).

    Returns
    -------
    Finding
        The number N of traced clusters with a Poisson interval N +- sqrt(N);
        holds when the interval is at or above `CLUSTER_DOZENS`.
    """
    st = "The main ridge becomes a massive star-forming region with dozens of clusters"
    qty = "traced clusters over the run"
    n = int(len(lifetimes))
    lo, hi = n - np.sqrt(n), n + np.sqrt(n)
    verdict, why = _interval_verdict(lo, hi, CLUSTER_DOZENS, "count")
    if n == 0:
        verdict, why = DOES_NOT_HOLD, "no cluster traced"
    return _row("cluster_count", "8.1", st, qty, verdict,
                f"{why} (dozens: >= {CLUSTER_DOZENS})", str(n),
                f"{max(lo, 0):.3g} - {hi:.3g} (Poisson +- sqrt N)")


def _ls_slopes(x, y, idx):
    """Least-squares slopes of y on x for each row of index matrix ``idx``."""
    X, Y = x[idx], y[idx]
    X = X - X.mean(axis=-1, keepdims=True)
    Y = Y - Y.mean(axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (X * Y).sum(axis=-1) / (X * X).sum(axis=-1)


def density_slope(profiles) -> Finding:
    """Cluster density profiles fall as a power law of index ~-3.2 (thesis 6.6.2, 8.2).

    Parameters
    ----------
    profiles : pandas.DataFrame
        The figure_data stage's ``profiles_6_8`` (Fig. 6.8): ``cluster_id``,
        ``rank`` (0 = most massive final cluster), ``r`` [pc],
        ``rho_local`` [Msun pc^-3] (eq. 6.1) and ``member``.

    Returns
    -------
    Finding
        The median over the `DENSITY_N_CLUSTERS` most massive final clusters
        (with `DENSITY_MIN_MEMBERS` members) of the log-log least-squares
        slope of the members' local density against r, with the bootstrap
        interval (members resampled within each cluster).  Holds when the
        interval lies within `DENSITY_SLOPE_TOL` of `DENSITY_SLOPE_THESIS`.
    """
    st = ("Cluster density profiles fall outwards as a power law of index about -3.2 "
          "(local sink density, rho ~ R^-3 in the inner part)")
    qty = "median log-log slope of member local density vs distance, 3 most massive final clusters"
    band = (DENSITY_SLOPE_THESIS - DENSITY_SLOPE_TOL, DENSITY_SLOPE_THESIS + DENSITY_SLOPE_TOL)
    p = profiles[profiles["member"].astype(bool)] if len(profiles) else profiles
    data, skipped = [], 0
    for rank in sorted(p["rank"].unique())[:DENSITY_N_CLUSTERS] if len(p) else []:
        g = p[p["rank"] == rank]
        r, rho = g["r"].to_numpy(float), g["rho_local"].to_numpy(float)
        ok = np.isfinite(r) & np.isfinite(rho) & (r > 0) & (rho > 0)
        if ok.sum() < DENSITY_MIN_MEMBERS or np.ptp(np.log10(r[ok])) == 0:
            skipped += 1
            continue
        data.append((int(g["cluster_id"].iloc[0]), np.log10(r[ok]), np.log10(rho[ok])))
    if not data:
        return _row("density_slope", "6.6.2", st, qty, NOT_TESTABLE,
                    f"no final cluster with >= {DENSITY_MIN_MEMBERS} members at distinct radii "
                    f"({skipped} examined)")
    slopes = [float(_ls_slopes(x, y, np.arange(len(x)))) for _, x, y in data]
    rng = np.random.default_rng(BOOT_SEED)
    boot = np.stack([np.concatenate([_ls_slopes(x, y, b) for b in
                                     _resamples(rng, len(x), N_BOOT)]) for _, x, y in data])
    boot = np.nanmedian(boot, axis=0)
    boot = boot[np.isfinite(boot)]
    lo, hi = np.percentile(boot, BOOT_Q) if len(boot) else (np.nan, np.nan)
    med = float(np.median(slopes))
    value = f"{med:.3g} (" + ", ".join(f"cluster {c}: {s:.3g}" for (c, _, _), s in
                                       zip(data, slopes)) + ")"
    unc = f"{lo:.3g} - {hi:.3g} (bootstrap 16-84 %, members resampled)"
    verdict, why = _band_verdict(lo, hi, band, "slope")
    return _row("density_slope", "6.6.2", st, qty, verdict,
                f"{_count(len(data), 'cluster')}; {why} (thesis -3.2 +- "
                f"{DENSITY_SLOPE_TOL:g})", value, unc)


def merger_age_spread(age_dispersion, n_mergers) -> Finding:
    """Clusters grown by mergers have larger age spreads (thesis 6.8, 8.2).

    Parameters
    ----------
    age_dispersion : array_like
        Star formation age dispersion of each final cluster [Myr].
    n_mergers : array_like
        Mergers in each one's history (counts).

    Returns
    -------
    Finding
        Spearman rho and p of the dispersion against the merger count, with
        the bootstrap interval of rho; needs `TREND_MIN_CLUSTERS` clusters,
        `MERGER_MIN_EACH` of them with and without a merger.
    """
    st = ("Merging subclusters, formed at different times, increase the age spreads of "
          "clusters")
    qty = "sf_age_dispersion [Myr] vs mergers in the history, final clusters"
    d, k = np.asarray(age_dispersion, dtype=float), np.asarray(n_mergers, dtype=float)
    ok = np.isfinite(d) & np.isfinite(k)
    d, k = d[ok], k[ok]
    n, with_ = len(d), int((k > 0).sum())
    if n < TREND_MIN_CLUSTERS:
        return _row("merger_age_spread", "6.8", st, qty, NOT_TESTABLE,
                    f"{_count(n, 'cluster')}: too few (needs {TREND_MIN_CLUSTERS})")
    if min(with_, n - with_) < MERGER_MIN_EACH:
        return _row("merger_age_spread", "6.8", st, qty, NOT_TESTABLE,
                    f"{with_} of {n} clusters have merged (needs >= {MERGER_MIN_EACH} with "
                    "and without a merger)")
    rho, p = spearman(k, d)
    if not np.isfinite(rho):
        return _row("merger_age_spread", "6.8", st, qty, NOT_TESTABLE,
                    "the age dispersions are all equal: no rank correlation")
    lo, hi = bootstrap_interval((k, d), _rho)
    value = f"Spearman rho = {rho:.2f}, p = {p:.2g} (N = {n}, {with_} merged)"
    unc = f"rho {lo:.2f} - {hi:.2f} (bootstrap 16-84 %)"
    if p < ALPHA and rho > 0:
        return _row("merger_age_spread", "6.8", st, qty, HOLDS, f"positive at p < {ALPHA:g}",
                    value, unc)
    if p < ALPHA:
        return _row("merger_age_spread", "6.8", st, qty, DOES_NOT_HOLD,
                    f"negative at p < {ALPHA:g}: the opposite trend", value, unc)
    return _row("merger_age_spread", "6.8", st, qty, DOES_NOT_HOLD,
                f"no significant positive correlation (p >= {ALPHA:g})", value, unc)
