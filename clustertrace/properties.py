"""Per-object properties of sinks and clusters (thesis chapter 6).

Pure functions (arrays in, numbers out, code units pc, Msun, Myr; every
length, mass and velocity argument may also be an astropy Quantity in any
compatible unit, converted by `clustertrace.core.units.code_units`):

- `centre_of_mass`, `half_mass_radius`, `lagrangian_radius`,
  `cumulative_mass_profile`, `enclosed_mass_slope`;
- `inertia_tensor` (eqs. 6.2-6.7), `sphericity` (eq. 6.8);
- `angular_momentum`, `specific_angular_momentum` (Figs. 6.12, 6.13);
- `local_density` (eq. 6.1, 5th-7th neighbours, scipy cKDTree),
  `local_density_bias`, `fit_power_law_slope` (Fig. 6.8 inner slope);
- `iso_density_mass`, `iso_potential_mass`, `clump_relation_mass` (reference
  lines of Fig. 6.11).

The tables built from them over a snapshot series (`sink_table`,
`cluster_table`, ...) are in `clustertrace.property_tables`.  Choices the
thesis leaves open are listed in docs/analysis-ch5-6.md.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .core import units as cu

__all__ = [
    "centre_of_mass", "half_mass_radius", "lagrangian_radius",
    "cumulative_mass_profile", "enclosed_mass_slope", "inertia_tensor",
    "sphericity", "angular_momentum", "specific_angular_momentum",
    "local_density", "local_density_bias", "fit_power_law_slope",
    "iso_density_mass", "iso_potential_mass", "clump_relation_mass",
    "URQUHART_2014",
]

# ---------------------------------------------------------------------------
# pure functions
# ---------------------------------------------------------------------------


def _as_pos(pos):
    p = np.asarray(pos, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), not {p.shape}")
    return p


@cu.code_units(pos=(cu.LENGTH, cu.VELOCITY), mass=cu.MASS)
def centre_of_mass(pos, mass):
    """Mass-weighted mean of ``pos``.

    Parameters
    ----------
    pos : (N, 3) array_like
        Positions [pc] (or velocities [pc/Myr] for the centre-of-mass velocity).
    mass : (N,) array_like
        Masses [Msun].

    Returns
    -------
    (3,) ndarray
        Centre of mass [same unit as ``pos``]; NaN when the total mass is 0.
    """
    p = _as_pos(pos)
    m = np.asarray(mass, dtype=float)
    mt = m.sum()
    if not mt > 0:
        return np.full(3, np.nan)
    return (m[:, None] * p).sum(axis=0) / mt


def _radii(pos, mass, centre):
    p = _as_pos(pos)
    if centre is None:
        centre = centre_of_mass(p, mass)
    return np.linalg.norm(p - np.asarray(centre, dtype=float), axis=1)


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, centre=cu.LENGTH, radii=cu.LENGTH)
def lagrangian_radius(pos, mass, frac=0.5, centre=None, *, radii=None):
    """Radius enclosing a fraction ``frac`` of the mass.

    The particles are sorted by distance from ``centre``; the result is the
    distance of the first particle at which the cumulative mass (that particle
    included) reaches ``frac`` times the total.

    Parameters
    ----------
    pos : (N, 3) array_like or None
        Positions [pc]; may be None when ``radii`` is given.
    mass : (N,) array_like
        Masses [Msun].
    frac : float
        Mass fraction in (0, 1].
    centre : (3,) array_like, optional
        Centre [pc]; default the centre of mass.
    radii : (N,) array_like, optional
        Distances from the centre [pc], used instead of ``pos``.

    Returns
    -------
    float
        Lagrangian radius [pc]; NaN for no particles or zero mass.
    """
    m = np.asarray(mass, dtype=float)
    r = np.asarray(radii, dtype=float) if radii is not None else _radii(pos, m, centre)
    if r.size == 0 or not m.sum() > 0:
        return np.nan
    o = np.argsort(r, kind="stable")
    cm = np.cumsum(m[o])
    k = int(np.searchsorted(cm, frac * cm[-1] * (1 - 1e-12), side="left"))
    return float(r[o][min(k, r.size - 1)])


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, centre=cu.LENGTH, radii=cu.LENGTH)
def half_mass_radius(pos, mass, centre=None, *, radii=None):
    """Half-mass (50 % Lagrangian) radius; see `lagrangian_radius`.

    Parameters
    ----------
    pos : (N, 3) array_like or Quantity, or None
        Positions [pc] (None when ``radii`` is given).
    mass : (N,) array_like or Quantity
        Masses [Msun].
    centre : (3,) array_like or Quantity, optional
        Centre [pc]; default the centre of mass.
    radii : (N,) array_like or Quantity, optional
        Distances from the centre [pc], used instead of ``pos``.

    Returns
    -------
    float
        Half-mass radius [pc]; NaN for no particles or zero mass.
    """
    return lagrangian_radius(pos, mass, 0.5, centre, radii=radii)


@cu.code_units(radii=cu.LENGTH, mass=cu.MASS, r_grid=cu.LENGTH)
def cumulative_mass_profile(radii, mass, r_grid):
    """Mass within each radius of ``r_grid`` (inclusive) [Msun].

    Parameters
    ----------
    radii : (N,) array_like
        Particle distances from the centre [pc].
    mass : (N,) array_like
        Particle masses [Msun].
    r_grid : (K,) array_like
        Radii at which to evaluate M(<= r) [pc].
    """
    r = np.asarray(radii, dtype=float)
    m = np.asarray(mass, dtype=float)
    o = np.argsort(r, kind="stable")
    cm = np.concatenate([[0.0], np.cumsum(m[o])])
    return cm[np.searchsorted(r[o], np.asarray(r_grid, dtype=float), side="right")]


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, centre=cu.LENGTH, radii=cu.LENGTH)
def enclosed_mass_slope(pos, mass, centre=None, *, radii=None,
                        mass_range=(0.1, 0.9)):
    """Logarithmic slope d log M(<r) / d log r of the cumulative mass profile.

    A straight line is fitted by least squares to log10 M(<= r_i) against
    log10 r_i, one point per particle, over the particles whose cumulative
    mass fraction lies in ``mass_range`` (default the 10 %-90 % Lagrangian
    shells).  A uniform sphere gives 3; centrally condensed systems less.

    Parameters
    ----------
    pos : (N, 3) array_like or None
        Positions [pc].
    mass : (N,) array_like
        Masses [Msun].
    centre : (3,) array_like, optional
        Centre [pc]; default the centre of mass.
    radii : (N,) array_like, optional
        Distances [pc] instead of ``pos``.
    mass_range : (float, float)
        Cumulative mass fractions bounding the fit.

    Returns
    -------
    float
        The fitted slope (dimensionless); NaN with fewer than 3 points in range.
    """
    m = np.asarray(mass, dtype=float)
    r = np.asarray(radii, dtype=float) if radii is not None else _radii(pos, m, centre)
    if r.size < 3 or not m.sum() > 0:
        return np.nan
    o = np.argsort(r, kind="stable")
    rs, cm = r[o], np.cumsum(m[o])
    q = cm / cm[-1]
    sel = (q >= mass_range[0]) & (q <= mass_range[1]) & (rs > 0)
    if sel.sum() < 3:
        return np.nan
    x, y = np.log10(rs[sel]), np.log10(cm[sel])
    if np.ptp(x) == 0:
        return np.nan
    return float(np.polyfit(x, y, 1)[0])


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, centre=cu.LENGTH)
def inertia_tensor(pos, mass, centre=None):
    """Moment of inertia tensor about ``centre`` (thesis eqs. 6.2-6.7).

    Diagonal: I_xx = sum m (y^2 + z^2) etc.  Off-diagonal: I_xy = -sum m x y
    (the standard sign; the thesis prints eqs. 6.5-6.7 without the minus
    sign, which would make the eigenvalues depend on the orientation of the
    axes -- see docs/analysis-ch5-6.md).

    Parameters
    ----------
    pos : (N, 3) array_like
        Positions [pc].
    mass : (N,) array_like
        Masses [Msun].
    centre : (3,) array_like, optional
        Default the centre of mass of the same particles.

    Returns
    -------
    (3, 3) ndarray
        Inertia tensor [Msun pc^2].
    """
    p = _as_pos(pos)
    m = np.asarray(mass, dtype=float)
    if centre is None:
        centre = centre_of_mass(p, m)
    d = p - np.asarray(centre, dtype=float)
    S = (m[:, None, None] * d[:, :, None] * d[:, None, :]).sum(axis=0) \
        if len(m) < 64 else np.einsum("i,ij,ik->jk", m, d, d)
    return np.trace(S) * np.eye(3) - S


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, centre=cu.LENGTH)
def sphericity(pos, mass, centre=None, *, method="axes"):
    """Sphericity = minor / major axis from the inertia tensor (eq. 6.8).

    Parameters
    ----------
    pos : (N, 3) array_like
        Positions [pc].
    mass : (N,) array_like
        Masses [Msun].
    centre : (3,) array_like, optional
        Default the centre of mass.
    method : {"axes", "eigen"}
        ``"axes"`` (default): the axis lengths of the homogeneous ellipsoid
        with the same inertia tensor, l_k^2 = (5 / 2M)(I_i + I_j - I_k); the
        result is l_min / l_max (c/a for an ellipsoid of semi-axes a >= b >= c).
        ``"eigen"``: the thesis's literal recipe, the ratio of the smallest to
        the largest eigenvalue of I, which for that ellipsoid is
        (b^2 + c^2) / (a^2 + b^2).

    Returns
    -------
    float
        Sphericity in [0, 1]; NaN with fewer than 2 particles.
    """
    m = np.asarray(mass, dtype=float)
    if len(m) < 2 or not m.sum() > 0:
        return np.nan
    ev = np.linalg.eigvalsh(inertia_tensor(pos, m, centre))
    if method == "eigen":
        return float(ev[0] / ev[-1]) if ev[-1] > 0 else np.nan
    if method != "axes":
        raise ValueError(f"method must be 'axes' or 'eigen', not {method!r}")
    l2 = np.clip(0.5 * ev.sum() - ev, 0.0, None)   # = eigenvalues of sum m d d^T
    if not l2.max() > 0:
        return np.nan
    return float(np.sqrt(l2.min() / l2.max()))


@cu.code_units(pos=cu.LENGTH, vel=cu.VELOCITY, mass=cu.MASS, centre=cu.LENGTH,
               vcentre=cu.VELOCITY)
def angular_momentum(pos, vel, mass, centre=None, vcentre=None):
    """Total angular momentum about the centre of mass (Fig. 6.13).

    Parameters
    ----------
    pos, vel : (N, 3) array_like
        Positions [pc] and velocities [pc/Myr].
    mass : (N,) array_like
        Masses [Msun].
    centre, vcentre : (3,) array_like, optional
        Reference position and velocity; default the centre of mass and its
        velocity.

    Returns
    -------
    (3,) ndarray
        L = sum m (r - r_c) x (v - v_c) [Msun pc^2 / Myr].
    """
    p, v = _as_pos(pos), _as_pos(vel)
    m = np.asarray(mass, dtype=float)
    if centre is None:
        centre = centre_of_mass(p, m)
    if vcentre is None:
        vcentre = centre_of_mass(v, m)
    return (m[:, None] * np.cross(p - centre, v - vcentre)).sum(axis=0)


@cu.code_units(pos=cu.LENGTH, vel=cu.VELOCITY, mass=cu.MASS, centre=cu.LENGTH,
               vcentre=cu.VELOCITY)
def specific_angular_momentum(pos, vel, mass, centre=None, vcentre=None):
    """|L| / M about the centre of mass [pc^2 / Myr] (Fig. 6.12)."""
    m = np.asarray(mass, dtype=float)
    if not m.sum() > 0:
        return np.nan
    return float(np.linalg.norm(angular_momentum(pos, vel, m, centre, vcentre))
                 / m.sum())


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, boxsize=cu.LENGTH)
def local_density(pos, mass, neighbours=(5, 6, 7), *, boxsize=None):
    """Local sink density of eq. 6.1 from the 5th, 6th and 7th neighbours.

    rho_i = (1/3) sum_{j in 5,6,7} 3 (m_i + m_j) / (4 pi R_ij^3), where j is
    the j-th nearest other sink.

    Parameters
    ----------
    pos : (N, 3) array_like
        Sink positions [pc].
    mass : (N,) array_like
        Sink masses [Msun].
    neighbours : sequence of int
        Neighbour ranks used (1 = nearest other sink).
    boxsize : float, optional
        Periodic box size (for tests); default open boundaries.

    Returns
    -------
    (N,) ndarray
        Density [Msun / pc^3]; NaN for every sink when N <= max(neighbours).

    Notes
    -----
    For a Poisson cloud of equal masses and true density rho the estimator is
    biased: E[1/V_k] = n/(k-1) for the volume V_k of the k-th neighbour
    sphere, so E[rho_i] = rho (2/3) sum 1/(k-1) = 0.411 rho for k = 5, 6, 7
    (`local_density_bias`).  The thesis used eq. 6.1 uncorrected and so do we.
    """
    p = _as_pos(pos)
    m = np.asarray(mass, dtype=float)
    ks = np.asarray(neighbours, dtype=int)
    n = len(m)
    if n <= ks.max():
        return np.full(n, np.nan)
    tree = cKDTree(p, boxsize=boxsize)
    d, idx = tree.query(p, k=int(ks.max()) + 1)
    R = d[:, ks]
    mj = m[idx[:, ks]]
    with np.errstate(divide="ignore"):
        rho = 3.0 * (m[:, None] + mj) / (4.0 * np.pi * R**3)
    return rho.mean(axis=1)


def local_density_bias(neighbours=(5, 6, 7)):
    """Expected eq.-6.1 density / true density for a Poisson cloud of equal masses.

    Returns (2 / len(k)) sum_k 1/(k - 1); 0.4111 for (5, 6, 7).
    """
    ks = np.asarray(neighbours, dtype=float)
    return float(2.0 * np.mean(1.0 / (ks - 1.0)))


def fit_power_law_slope(x, y, x_range=(None, None)):
    """Least-squares slope of log10 y against log10 x over ``x_range``.

    Used for the inner slope of the local density profile (Fig. 6.8,
    thesis: about -3).  Points with x <= 0 or y <= 0 or non-finite are
    ignored.

    Returns
    -------
    slope, intercept, n : float, float, int
        NaN slope with fewer than 3 points.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    sel = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    lo, hi = x_range
    if lo is not None:
        sel &= x >= lo
    if hi is not None:
        sel &= x <= hi
    n = int(sel.sum())
    if n < 3 or np.ptp(np.log10(x[sel])) == 0:
        return np.nan, np.nan, n
    a, b = np.polyfit(np.log10(x[sel]), np.log10(y[sel]), 1)
    return float(a), float(b), n


@cu.code_units(radius=cu.LENGTH, density=cu.DENSITY)
def iso_density_mass(radius, density):
    """Mass M = (4 pi / 3) rho R^3 of a sphere of mean density ``density``.

    Parameters
    ----------
    radius : array_like
        Radius R [pc] (Fig. 6.11 plots against 2 x half-mass radius).
    density : float
        Mean density [Msun / pc^3].

    Returns
    -------
    ndarray
        Mass [Msun].
    """
    return 4.0 / 3.0 * np.pi * float(density) * np.asarray(radius, dtype=float) ** 3


@cu.code_units(radius=cu.LENGTH, potential_cgs=cu.POTENTIAL_CGS_UNIT)
def iso_potential_mass(radius, potential_cgs):
    """Mass M = |phi| R / G with potential G M / R equal to ``potential_cgs``.

    Parameters
    ----------
    radius : array_like
        Radius R [pc].
    potential_cgs : float
        |phi| in cm^2 s^-2 (thesis uses 1e11, 1e12).

    Returns
    -------
    ndarray
        Mass [Msun].
    """
    phi = abs(float(potential_cgs)) / cu.POTENTIAL_CGS
    return phi * np.asarray(radius, dtype=float) / cu.G


#: The clump mass-radius relation of Fig. 6.11, log10 M = a + b log10 R_eff
#: (M [Msun], R_eff [pc]): (a, b) = (3.42, 1.67) for the ATLASGAL clumps
#: hosting RMS massive young stellar objects and HII regions, Urquhart et al.
#: (2014, MNRAS 443, 1555).  The thesis draws "the Urquhart et al. (2014) M-R
#: relation" without printing it (and cites the companion paper MNRAS 437,
#: 1791); these coefficients are our reading of the paper's fit, set them in
#: the configuration (``tables.clump_relation``) to use another.
URQUHART_2014 = (3.42, 1.67)


@cu.code_units(radius=cu.LENGTH)
def clump_relation_mass(radius, coefficients=URQUHART_2014):
    """Mass of the clump mass-radius relation M = 10^a R^b.

    Parameters
    ----------
    radius : array_like
        Clump effective radius R [pc].  Fig. 6.11 plots against twice the
        clusters' half-mass radius; the relation is drawn at R = half the
        abscissa (radius against radius).
    coefficients : (float, float)
        (a, b): log10 of the mass [Msun] at 1 pc, and the slope.

    Returns
    -------
    ndarray
        Mass [Msun].
    """
    a, b = (float(c) for c in coefficients)
    return 10.0 ** a * np.asarray(radius, dtype=float) ** b
