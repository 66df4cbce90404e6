"""Choosing the finder's background threshold Phi_bg from a run (thesis 4.1.4).

The thesis reads Phi_bg off its Fig. 4.1: the ratio of a sink's local
potential (eq. 4.1) at two successive snapshots, against their mean.
Distributed sinks, carried by large-scale flows, have steady potentials (the
ratio stays near one); sinks in clusters move on virialised orbits, and
their potentials scatter.  The threshold is where the scatter starts:
-1e11 cm^2 s^-2 in the thesis run, whose clusters hold 1e3-1e4 Msun.

`calibrate_phi_bg` makes that reading a change-point estimate with an
uncertainty:

* data: for every pair, ``x = log10(-Phi_mean)`` and ``y = ln(ratio)``;
* model: |y| Laplace-distributed with one scale ``b_s`` on the shallow side
  of a break ``x_c`` and another ``b_d`` on the deep side (the Laplace scale,
  the mean of |y|, is less sensitive than a variance to the few large jumps
  of sinks passing each other);
* estimate: the ``x_c`` of largest likelihood over the splits of the pairs
  sorted by ``x`` that leave at least ``min_segment`` pairs on each side and
  where the deep side scatters more (``b_d / b_s >= min_rise``: the thesis's
  reading, scatter rising towards deeper potentials);
* a break counts when that two-scale model beats the one-scale model by
  ``delta_bic >= min_delta_bic`` (Schwarz criterion, two extra parameters);
* uncertainty: the 16-84 % range of ``x_c`` over bootstrap resamples of the
  pairs (seeded), and the fraction of resamples that find a break at all.

Without a break (an N-body scene, a few sinks, a sink-only snapshot series
whose potentials never settle) the result says so (``method = "no-break"``,
``warning``) and gives no value: the caller decides (`phi_bg_from_depth` is
one fallback: a decade above the deepest local potentials).

Units: Phi in cm^2 s^-2 (the thesis's), positions in pc, masses in Msun.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .core import units as cu

__all__ = ["PhiBgCalibration", "calibrate_phi_bg", "phi_bg_from_depth", "THESIS_PHI_BG"]

#: The thesis's threshold [cm^2 s^-2] (4.1.4).
THESIS_PHI_BG = -1e11


@dataclass
class PhiBgCalibration:
    """The outcome of `calibrate_phi_bg`.

    Attributes
    ----------
    phi_bg : float or None
        The threshold [cm^2 s^-2], or None when the data show no break.
    phi_bg_low, phi_bg_high : float or None
        16-84 % bootstrap range [cm^2 s^-2] (low = deeper).
    method : str
        "change-point" or "no-break".
    thesis_phi_bg : float
        The thesis value, -1e11 cm^2 s^-2, for comparison.
    n_pairs : int
        Pairs (sink, successive snapshots) used.
    scatter_shallow, scatter_deep : float or None
        Mean |ln ratio| on either side of the break.
    delta_bic : float or None
        Improvement of the two-scale model over one scale.
    break_fraction : float or None
        Fraction of bootstrap resamples that find a break.
    warning : str or None
        Why no value is given, or why it is uncertain.
    """

    phi_bg: float | None
    phi_bg_low: float | None
    phi_bg_high: float | None
    method: str
    thesis_phi_bg: float
    n_pairs: int
    scatter_shallow: float | None = None
    scatter_deep: float | None = None
    delta_bic: float | None = None
    break_fraction: float | None = None
    warning: str | None = None

    def to_dict(self) -> dict:
        """Plain dict (for JSON summaries)."""
        return asdict(self)

    def describe(self) -> str:
        """One line: the value, its range and the thesis value side by side."""
        if self.phi_bg is None:
            return f"no break in the potential-change scatter ({self.warning})"
        return (f"Phi_bg = {self.phi_bg:.3g} cm^2/s^2 (16-84 %: {self.phi_bg_low:.3g} to "
                f"{self.phi_bg_high:.3g}; thesis {self.thesis_phi_bg:.3g}): the scatter of "
                f"ln(ratio) rises from {self.scatter_shallow:.3g} to {self.scatter_deep:.3g}"
                f" over {self.n_pairs} pairs")


def _best_split(x_sorted, y_abs_sorted, min_segment, min_rise):
    """The split of largest two-scale Laplace likelihood among those where
    the deep side scatters at least ``min_rise`` times the shallow side (the
    thesis's reading: scatter rises towards deeper potentials).

    Returns (index k: the deep side starts at k, delta log-likelihood, b_s,
    b_d) or None when no split leaves ``min_segment`` on each side with such
    a rise.
    """
    n = len(x_sorted)
    if n < 2 * min_segment:
        return None
    c = np.concatenate([[0.0], np.cumsum(y_abs_sorted)])
    k = np.arange(min_segment, n - min_segment + 1)
    # splits only between distinct x
    k = k[x_sorted[k - 1] < x_sorted[np.minimum(k, n - 1)]]
    if not len(k):
        return None
    tiny = 1e-300
    b_s = np.maximum(c[k] / k, tiny)
    b_d = np.maximum((c[n] - c[k]) / (n - k), tiny)
    b_0 = max(c[n] / n, tiny)
    ll = -k * np.log(b_s) - (n - k) * np.log(b_d)
    rise = b_d >= min_rise * b_s
    if not rise.any():
        return None
    ll = np.where(rise, ll, -np.inf)
    j = int(np.argmax(ll))
    return int(k[j]), float(ll[j] + n * np.log(b_0)), float(b_s[j]), float(b_d[j])


def _break_x(x, y_abs, min_segment, min_rise, min_delta_bic):
    """Break position (log10 -Phi) or None, with the fit's numbers."""
    o = np.argsort(x, kind="stable")
    xs, ys = x[o], y_abs[o]
    best = _best_split(xs, ys, min_segment, min_rise)
    if best is None:
        return None, None
    k, dll, b_s, b_d = best
    dbic = 2.0 * dll - 2.0 * np.log(len(xs))
    fit = dict(scatter_shallow=b_s, scatter_deep=b_d, delta_bic=float(dbic))
    if dbic < min_delta_bic:
        return None, fit
    return 0.5 * (xs[k - 1] + xs[k]), fit


def calibrate_phi_bg(change, *, n_boot=200, seed=0, min_segment=None, min_rise=1.5,
                     min_delta_bic=10.0, max_boot_pairs=20000) -> PhiBgCalibration:
    """Phi_bg from a run's Fig. 4.1 data, with a bootstrap uncertainty.

    Parameters
    ----------
    change : pandas.DataFrame
        `clustertrace.potentials.potential_change_data` of the run (columns
        ``phi_mean_cgs`` [cm^2 s^-2] and ``ratio``).
    n_boot : int
        Bootstrap resamples for the range (0: none).
    seed : int
        Seed of the resampling.
    min_segment : int, optional
        Fewest pairs on either side of a break (default: max(10, 2 % of
        the pairs)).
    min_rise : float
        Deep-side scatter over shallow-side scatter needed for a break.
    min_delta_bic : float
        Improvement of the Schwarz criterion needed for a break (10: very
        strong evidence).
    max_boot_pairs : int
        Resamples draw at most this many pairs (for speed on big runs).

    Returns
    -------
    PhiBgCalibration
    """
    phi = np.asarray(change["phi_mean_cgs"], float)
    ratio = np.asarray(change["ratio"], float)
    ok = (phi < 0) & np.isfinite(phi) & (ratio > 0) & np.isfinite(ratio)
    x, y = np.log10(-phi[ok]), np.abs(np.log(ratio[ok]))
    n = len(x)
    seg = max(10, int(0.02 * n)) if min_segment is None else int(min_segment)
    base = dict(thesis_phi_bg=THESIS_PHI_BG, n_pairs=int(n))
    xc, fit = _break_x(x, y, seg, min_rise, min_delta_bic)
    fit = fit or {}
    if xc is None:
        if n < 2 * seg:
            why = f"only {n} pairs"
        elif not fit:
            why = (f"no split with the deeper side scattering {min_rise:g} times the "
                   "shallower side")
        else:
            why = (f"the best rise ({fit['scatter_shallow']:.3g} -> "
                   f"{fit['scatter_deep']:.3g}) improves the Schwarz criterion by "
                   f"{fit['delta_bic']:.3g} (needed {min_delta_bic:g})")
        return PhiBgCalibration(None, None, None, "no-break", warning=why, **base, **fit)
    lo = hi = -10.0 ** xc
    frac = None
    if n_boot:
        rng = np.random.default_rng(seed)
        m = min(n, max_boot_pairs)
        found = []
        for _ in range(int(n_boot)):
            idx = rng.integers(0, n, m)
            xb, _ = _break_x(x[idx], y[idx], max(10, int(seg * m / n)), min_rise,
                             min_delta_bic)
            if xb is not None:
                found.append(xb)
        frac = len(found) / n_boot
        if found:
            q16, q84 = np.percentile(found, [16, 84])
            lo, hi = -10.0 ** q84, -10.0 ** q16
    warning = None
    if frac is not None and frac < 0.8:
        warning = f"only {frac:.0%} of bootstrap resamples find a break"
    return PhiBgCalibration(-10.0 ** xc, lo, hi, "change-point", break_fraction=frac,
                            warning=warning, **base, **fit)


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, r_pot_out=cu.LENGTH, epsilon=cu.LENGTH)
def phi_bg_from_depth(pos, mass, *, r_pot_out=2.0, epsilon=0.05, fraction=0.1,
                      percentile=90.0):
    """A fallback Phi_bg: ``fraction`` of the deep end of the local potentials.

    The thesis threshold lies a decade above its deepest cluster potentials
    (its clusters fall between the 1e11 and 1e12 cm^2 s^-2 iso-potential
    lines, thesis Fig. 6.11), hence ``fraction = 0.1`` of the
    ``percentile``-th percentile of -Phi_local (eq. 4.1) of the given sinks.

    Parameters
    ----------
    pos : (N, 3) array_like
        Sink positions [pc].
    mass : (N,) array_like
        Masses [Msun].
    r_pot_out, epsilon : float
        Outer radius and smoothing of the local potential [pc].
    fraction, percentile : float
        As above.

    Returns
    -------
    tuple
        (Phi_bg [cm^2 s^-2], the deep-end potential [cm^2 s^-2]), or (None,
        None) when no sink has a neighbour within ``r_pot_out``.
    """
    from .potentials import local_potential
    pos = np.asarray(pos, float).reshape(-1, 3)
    mass = np.asarray(mass, float).reshape(-1)
    phi = np.asarray(cu.potential_to_cgs(local_potential(pos, mass, r_pot_out, epsilon)))
    phi = phi[phi < 0]
    if not len(phi):
        return None, None
    deep = -float(np.percentile(-phi, percentile))
    return fraction * deep, deep
