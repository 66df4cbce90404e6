"""Seeded particle distributions of the solver's initial conditions.

``glass`` (default)
    `glass_box`: a periodic glass relaxed from a scrambled Halton sequence by
    SPH-like repulsive steps; density scatter ~0.4 % (hfact 1.2).  Boxes of
    more than `GLASS_MAX_DIRECT` particles are tiled with copies of one
    periodic glass (seamless, since each copy is periodic).
``fcc`` / ``cubic``
    close-packed (face-centred cubic) or simple cubic lattice with seeded
    uniform displacements of ``jitter`` times the mean spacing on each axis.
``random``
    Poisson (uniform random) positions: for comparison only (~10 % noise).

`uniform_box` and `uniform_sphere` choose among them; `periodic_density`
gives the SPH density of a periodic set.  Lengths in pc, masses in Msun.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import qmc

from .problem_base import (ProblemError, check_box, check_count, check_fraction,
                           check_positive, check_seed, stream_rng, wrap_box)
from .sph import HFACT, sph_density

__all__ = ["DISTRIBUTIONS", "GLASS_ITERATIONS", "GLASS_STEP", "GLASS_MAX_DIRECT", "JITTER",
           "check_distribution", "glass_box", "lattice_cells", "lattice_points", "tile_periodic", "glass_cube", "lattice_box", "uniform_box",
           "uniform_sphere", "periodic_density"]

#: Relaxation steps of `glass_box` (the scatter is ~0.4 % after 30).
GLASS_ITERATIONS = 40
#: Step of the relaxation in units of the mean spacing per unit repulsion;
#: 0.2 and above overshoot (the scatter then grows instead of falling).
GLASS_STEP = 0.1
#: Largest glass relaxed in one piece; larger boxes are tiled.
GLASS_MAX_DIRECT = 20000
#: Names of the particle distributions.
DISTRIBUTIONS = ("glass", "fcc", "cubic", "random")
#: Default lattice displacement [mean spacing] of ``fcc`` / ``cubic``.
JITTER = 0.1



def check_distribution(value):
    """One of `DISTRIBUTIONS`, or ProblemError."""
    if value not in DISTRIBUTIONS:
        raise ProblemError(f"distribution: expected one of {DISTRIBUTIONS}, got {value!r}")
    return value


def _halton(n, rng):
    try:
        eng = qmc.Halton(d=3, scramble=True, rng=rng)
    except TypeError:                                   # scipy < 1.15
        eng = qmc.Halton(d=3, scramble=True, seed=rng)
    return eng.random(n)


def _repulsion(q):
    """|dW/dq| of the M4 kernel normalised to 1 at its maximum (q = 2/3) and
    held at 1 inside it (Thomas & Couchman 1992), so close pairs separate."""
    out = 0.75 * np.square(np.maximum(2.0 - q, 0.0))
    inner = q < 1.0
    qi = q[inner]
    out[inner] = qi * (3.0 - 2.25 * qi)
    out[q < 2.0 / 3.0] = 1.0
    return out


def glass_box(n, box=(1.0, 1.0, 1.0), seed=1, *, n_iter=GLASS_ITERATIONS, hfact=HFACT,
              step=GLASS_STEP):
    """A periodic glass of n particles in a box, by repulsive relaxation.

    Start: a scrambled Halton sequence (low discrepancy: no Poisson
    fluctuations on large scales, so no slow large-scale relaxation is
    needed).  Each step moves every particle by

        dx_i = step * Delta * sum_j g(r_ij / h) (x_i - x_j) / r_ij,

    the SPH pressure force of a uniform gas with the kernel gradient g =
    |dW/dq| (flattened inside q = 2/3 so that close pairs repel), Delta the
    mean spacing and h = hfact Delta; periodic minimum-image pairs from a
    Verlet list (skin 20 %) rebuilt when particles have moved by more than
    the skin allows.  The end state is a glass: no Bragg peaks in the
    structure factor, S(k) ~ 0 at small k.

    Parameters
    ----------
    n : int
        Number of particles (>= 2).
    box : float or sequence of 3 floats
        Periodic box sides [any length unit]; particles fill [0, L).  Every
        side must exceed about 4.5 hfact mean spacings.
    seed : int
        Seed of the start sequence.
    n_iter : int
        Relaxation steps (0: the Halton start itself).
    hfact : float
        Smoothing length of the relaxation in mean spacings.
    step : float
        Step size (see above); <= 0.1 is stable.

    Returns
    -------
    (n, 3) ndarray
        Positions in [0, L).

    Notes
    -----
    Cost ~ n * n_iter: 4096 particles, 40 steps take ~0.6 s (one core).
    """
    n = check_count("n", n, 2)
    L = check_box("box", box)
    n_iter = check_count("n_iter", n_iter, 0)
    hfact, step = check_positive("hfact", hfact), check_positive("step", step)
    seed = check_seed(seed)
    x = (_halton(n, stream_rng(seed, 0)) * L).T.copy()        # (3, n)
    dx = float(np.prod(L) / n) ** (1.0 / 3.0)
    h = hfact * dx
    r_list = min(2.4 * h, 0.49 * float(L.min()))
    if r_list < 2.05 * h:
        raise ProblemError(f"box: sides {tuple(L)} are too small for a periodic glass of "
                           f"n={n}: every side must exceed {4.1 * h:.4g} (4.1 hfact mean "
                           f"spacings {dx:.4g}); use more particles or a thicker box")
    Lc = L[:, None]
    ref = None
    disp = np.empty_like(x)
    for _ in range(n_iter):
        if ref is None or 2.0 * np.sqrt(((x - ref) ** 2).sum(0)).max() > r_list - 2.0 * h:
            x = wrap_box(x, Lc)
            ref = x.copy()
            pairs = cKDTree(x.T, boxsize=L).query_pairs(r_list, output_type="ndarray")
            i, j = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
        d = np.take(x, i, axis=1) - np.take(x, j, axis=1)
        d -= Lc * np.rint(d / Lc)
        r = np.sqrt((d * d).sum(0))
        w = _repulsion(r / h) / np.maximum(r, 1e-12 * h)
        for a in range(3):
            fa = d[a] * w
            disp[a] = np.bincount(i, fa, n) - np.bincount(j, fa, n)
        x += (step * dx) * disp
    return np.ascontiguousarray(wrap_box(x, Lc).T)


def glass_cube(n, seed=1, **kwargs):
    """A periodic glass of n particles in the unit cube [0, 1)^3.

    See `glass_box` (``kwargs``: ``n_iter``, ``hfact``, ``step``).
    """
    return glass_box(n, (1.0, 1.0, 1.0), seed, **kwargs)


def tile_periodic(pos, tile, reps):
    """Copies of positions in a tile box, repeated reps = (kx, ky, kz) times."""
    reps = tuple(int(k) for k in reps)
    shifts = np.stack(np.meshgrid(*[np.arange(k) for k in reps], indexing="ij"),
                      axis=-1).reshape(-1, 3) * tile
    return (pos[None, :, :] + shifts[:, None, :]).reshape(-1, 3)


def _glass_fill(n, L, seed):
    """Glass of ~n particles filling box L: one piece, or tiles of one glass
    (tile counts raised on the longest tile side until a tile holds at most
    GLASS_MAX_DIRECT); N is then n rounded to a multiple of the tile count."""
    reps = np.ones(3, dtype=int)
    while n / reps.prod() > GLASS_MAX_DIRECT:
        reps[np.argmax(L / reps)] += 1
    n_tile = max(2, int(round(n / reps.prod())))
    tile = L / reps
    return tile_periodic(glass_box(n_tile, tile, seed), tile, reps)


_FCC_BASIS = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.5, 0.0, 0.5], [0.0, 0.5, 0.5]])


def lattice_cells(n, L, kind):
    """Cells (kx, ky, kz) of an ``fcc`` (4 points per cell) or ``cubic``
    lattice with about ``n`` points in the box ``L`` [pc]."""
    per = 4 if kind == "fcc" else 1
    a = (float(np.prod(L)) * per / n) ** (1.0 / 3.0)
    return np.maximum(1, np.rint(L / a)).astype(int)


def lattice_points(cells, L, kind, jitter, rng):
    """Points of the lattice of ``cells`` in box ``L`` [pc], each displaced
    by a uniform ``jitter`` times the cell spacing per axis (``rng``)."""
    basis = _FCC_BASIS + 0.25 if kind == "fcc" else np.array([[0.5, 0.5, 0.5]])
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in cells], indexing="ij"),
                    axis=-1).reshape(-1, 3)
    pos = ((grid[:, None, :] + basis[None, :, :]).reshape(-1, 3)) * (L / cells)
    if jitter > 0:
        spacing = (float(np.prod(L)) / len(pos)) ** (1.0 / 3.0)
        pos = pos + rng.uniform(-0.5, 0.5, pos.shape) * (jitter * spacing)
    return wrap_box(pos, L)


def lattice_box(n, box, seed=1, *, kind="fcc", jitter=0.0):
    """A periodic lattice of about n particles filling a box.

    Parameters
    ----------
    n : int
        Wanted number of particles; the lattice has N = per-cell x cells,
        with round(L / a) cells of the cubic cell size a on each axis (cells
        stretched by < 1/(2 k) per axis to fit the box exactly).
    box : float or sequence of 3 floats
        Box sides [length]; particles fill [0, L).
    seed : int
        Seed of the displacements.
    kind : {"fcc", "cubic"}
        Face-centred cubic (close-packed, 4 per cell) or simple cubic.
    jitter : float
        Seeded displacement, uniform in +-jitter/2 mean spacings per axis
        (0: the perfect lattice), in [0, 1].

    Returns
    -------
    (N, 3) ndarray
        Positions in [0, L).
    """
    n = check_count("n", n, 1)
    L = check_box("box", box)
    if kind not in ("fcc", "cubic"):
        raise ProblemError(f"kind: expected 'fcc' or 'cubic', got {kind!r}")
    jitter = check_fraction("jitter", jitter)
    return lattice_points(lattice_cells(n, L, kind), L, kind, jitter, stream_rng(check_seed(seed), 1))


def uniform_box(n, box, seed=1, *, distribution="glass", jitter=JITTER):
    """About n particles uniformly filling a periodic box.

    Parameters
    ----------
    n : int
        Wanted number of particles (exact for ``glass`` up to
        `GLASS_MAX_DIRECT` and for ``random``; lattices and tiled glasses
        round it).
    box : float or sequence of 3 floats
        Box sides [length]; particles fill [0, L).
    seed : int
        Seed.
    distribution : str
        One of `DISTRIBUTIONS` (module docstring).
    jitter : float
        Lattice displacement in mean spacings (``fcc``, ``cubic``).

    Returns
    -------
    (N, 3) ndarray
        Positions in [0, L).
    """
    n = check_count("n", n, 2)
    L = check_box("box", box)
    seed = check_seed(seed)
    distribution = check_distribution(distribution)
    jitter = check_fraction("jitter", jitter)
    if distribution == "glass":
        return _glass_fill(n, L, seed)
    if distribution == "random":
        return stream_rng(seed, 2).random((n, 3)) * L
    return lattice_box(n, L, seed, kind=distribution, jitter=jitter)


def uniform_sphere(n, radius=1.0, seed=1, *, distribution="glass", jitter=JITTER):
    """Exactly n particles uniformly filling a sphere centred on the origin.

    A uniform cube of side 2 R + 4 Delta (Delta the mean spacing) is cut to
    its n particles nearest the centre, then scaled so that the cut radius
    (midway between the n-th and (n+1)-th radii) is R.

    Parameters
    ----------
    n : int
        Number of particles.
    radius : float
        Sphere radius R [length].
    seed : int
        Seed.
    distribution, jitter
        As `uniform_box`.

    Returns
    -------
    (n, 3) ndarray
        Positions [length], |x| < R.
    """
    n = check_count("n", n, 2)
    R = check_positive("radius", radius)
    dx = R * (4.0 * np.pi / (3.0 * n)) ** (1.0 / 3.0)
    side = 2.0 * R + 4.0 * dx
    n_cube = int(math.ceil(n * side ** 3 / (4.0 * np.pi / 3.0 * R ** 3)))
    pos = uniform_box(n_cube, side, seed, distribution=distribution, jitter=jitter) - 0.5 * side
    r = np.sqrt((pos * pos).sum(axis=1))
    order = np.argsort(r, kind="stable")
    if len(order) <= n:
        raise ProblemError(f"n: the {distribution} cube holds only {len(order)} particles "
                           f"for a sphere of {n}")
    r_cut = 0.5 * (r[order[n - 1]] + r[order[n]])
    return pos[order[:n]] * (R / r_cut)


def periodic_density(pos, mass, box, *, hfact=HFACT, h_guess=None):
    """Grad-h SPH density of particles in a periodic box (`sph_density` on
    the particles plus periodic images within the kernel reach).

    Parameters
    ----------
    pos : (N, 3) array_like
        Positions in the box [0, L) [pc].
    mass : (N,) array_like or float
        Masses [Msun].
    box : sequence of 3 floats
        Box sides [pc].
    hfact : float
        h = hfact (m / rho)^(1/3).
    h_guess : (N,) array_like or float, optional
        Starting h [pc]; default from the mean density.

    Returns
    -------
    rho : (N,) ndarray
        Density [Msun/pc^3].
    h : (N,) ndarray
        Smoothing length [pc].
    """
    pos = np.asarray(pos, dtype=float)
    n = len(pos)
    L = check_box("box", box)
    m = np.ascontiguousarray(np.broadcast_to(np.asarray(mass, float), (n,)))
    if h_guess is None:
        h_guess = hfact * (m * n / m.sum() * np.prod(L) / n) ** (1.0 / 3.0)
    hg = np.ascontiguousarray(np.broadcast_to(np.asarray(h_guess, float), (n,)))
    margin = 3.0 * float(hg.max())
    for _ in range(8):
        k = np.ceil(margin / L).astype(int)
        shifts = np.stack(np.meshgrid(*[np.arange(-a, a + 1) for a in k], indexing="ij"),
                          axis=-1).reshape(-1, 3)
        shifts = shifts[np.any(shifts != 0, axis=1)] * L
        img = pos[None, :, :] + shifts[:, None, :]
        keep = np.all((img > -margin) & (img < L + margin), axis=2)
        src = np.broadcast_to(np.arange(n), keep.shape)[keep]
        allpos = np.vstack([pos, img[keep]])
        rho, h, _, _ = sph_density(allpos, np.concatenate([m, m[src]]),
                                   np.concatenate([hg, hg[src]]), hfact=hfact)
        if 2.0 * h[:n].max() < margin:
            return rho[:n], h[:n]
        margin = 2.5 * float(h[:n].max())
    raise ProblemError("pos: periodic density did not settle (smoothing lengths keep growing)")
