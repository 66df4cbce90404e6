"""Test problems of the reference solver: initial conditions, run defaults and
the analytic numbers their validation needs (issue #4).

``make_problem(name, n, seed, **options)`` returns a `Problem`: a `State` at
t = 0, the `SimParams` suited to the problem and an ``info`` dictionary of
reference values.  Everything is in clustertrace code units (pc, Msun, Myr,
G = `clustertrace.core.units.G`); the dimensionless textbook problems are scaled
as stated in each builder and in ``info["scaling"]`` (docs/problems.md).

=========  ==============================================================
name       problem
=========  ==============================================================
sod        3D Sod shock tube in a periodic tube (two interfaces)
sedov      Sedov-Taylor blast wave in a uniform periodic cube
evrard     adiabatic collapse of a cold rho ~ 1/r gas sphere (self-gravity)
freefall   pressure-less collapse of a uniform sphere (gravity only)
rotating   uniform sphere in solid-body rotation (angular momentum test)
spiral     the thesis's spiral-arm problem, from `refsolver.spiral`
           (imported only when asked for; also called ``spiral-arm``)
=========  ==============================================================

Particle distributions (all seeded, deterministic):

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

Gas particles have equal masses in every problem, ids 1..N and initial
smoothing lengths h = hfact (m / rho)^(1/3) from the intended density.
"""
from __future__ import annotations

import importlib
import inspect
import math
import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import qmc

from clustertrace.core.errors import ClustertraceError

from .kernel import kernel_w
from .params import SimParams
from .sph import HFACT, sph_density
from .state import State

__all__ = ["Problem", "ProblemSpec", "ProblemError", "PROBLEMS", "DISTRIBUTIONS",
           "make_problem", "glass_box", "glass_cube", "lattice_box", "uniform_box",
           "uniform_sphere", "periodic_density", "GLASS_ITERATIONS", "GLASS_STEP",
           "GLASS_MAX_DIRECT"]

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


class ProblemError(ClustertraceError, ValueError):
    """A problem name, size, seed or option is invalid."""


# ------------------------------------------------------------ containers
@dataclass
class Problem:
    """A test problem ready to run.

    Attributes
    ----------
    name : str
        Registry name (`PROBLEMS`).
    description : str
        One line on what the problem is and its scaling.
    state : State
        Initial state, t = 0 (code units).
    params : SimParams
        Run parameters suited to the problem (box, gamma, physics switches,
        ``output.t_end``, ``output.dt_out``, ``integrator.dt_max``,
        ``output.seed``).
    info : dict
        Reference values of the validation, in code units, plus
        ``"scaling"`` (the code-unit values of the problem's length, mass,
        time, ... units) and ``"options"`` (the options used).
    """

    name: str
    description: str
    state: State
    params: SimParams
    info: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of gas particles."""
        return self.state.n_gas

    def __repr__(self):
        return (f"Problem(name={self.name!r}, n={self.n}, t_end={self.params.output.t_end:.6g}"
                f" Myr, gravity={self.params.gravity.enabled}, hydro={self.params.hydro.enabled})")


@dataclass(frozen=True)
class ProblemSpec:
    """Registry entry of a problem.

    Attributes
    ----------
    name, description : str
        Name and one-line description.
    build : callable
        ``build(n, seed, **options) -> Problem``.
    default_n : int or None
        Particle number when ``n`` is not given (None: the builder decides).
    min_n : int
        Smallest accepted ``n``.
    options : dict or None
        Option names and defaults; None means the options are passed
        through unchecked (lazy ``spiral``).
    """

    name: str
    description: str
    build: Callable
    default_n: int | None
    min_n: int
    options: dict | None


# -------------------------------------------------------------- checks
def _count(name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ProblemError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ProblemError(f"{name}: expected an integer >= {minimum}, got {value}")
    return int(value)


def _seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ProblemError(f"seed: expected an integer >= 0, got {seed!r}")
    return int(seed)


def _positive(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ProblemError(f"{name}: expected a positive number, got {value!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise ProblemError(f"{name}: expected a positive number, got {value!r}")
    return v


def _fraction(name, value, lo=0.0, hi=1.0):
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not lo <= v <= hi:
        raise ProblemError(f"{name}: expected a number in [{lo}, {hi}], got {value!r}")
    return v


def _gamma(value):
    try:
        g = float(value)
    except (TypeError, ValueError):
        g = float("nan")
    if not 1.0 < g < 3.0:
        raise ProblemError(f"gamma: expected an adiabatic index 1 < gamma < 3, got {value!r}")
    return g


def _box(name, box):
    try:
        b = np.array(np.broadcast_to(np.asarray(box, dtype=float), (3,)))
    except (TypeError, ValueError):
        raise ProblemError(f"{name}: expected three positive side lengths [pc], "
                           f"got {box!r}") from None
    if not np.all((b > 0) & np.isfinite(b)):
        raise ProblemError(f"{name}: expected three positive side lengths [pc], got {box!r}")
    return b


def _distribution(value):
    if value not in DISTRIBUTIONS:
        raise ProblemError(f"distribution: expected one of {DISTRIBUTIONS}, got {value!r}")
    return value


def _rng(seed, stream):
    """Independent generator for one purpose (``stream``) of a seeded problem."""
    return np.random.default_rng([int(seed), int(stream)])


def _subseed(seed, stream):
    """A seed for a sub-generator (e.g. a second glass) derived from (seed, stream)."""
    return int(np.random.SeedSequence([int(seed), int(stream)]).generate_state(1)[0])


def _wrap(x, box):
    """Positions into [0, L) on each axis (x may be (N, 3) or (3, N) with box
    broadcast accordingly)."""
    y = np.mod(x, box)
    return np.where(y >= box, 0.0, y)        # mod can round up to exactly L


# ------------------------------------------------------- distributions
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
    n = _count("n", n, 2)
    L = _box("box", box)
    n_iter = _count("n_iter", n_iter, 0)
    hfact, step = _positive("hfact", hfact), _positive("step", step)
    seed = _seed(seed)
    x = (_halton(n, _rng(seed, 0)) * L).T.copy()        # (3, n)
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
            x = _wrap(x, Lc)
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
    return np.ascontiguousarray(_wrap(x, Lc).T)


def glass_cube(n, seed=1, **kwargs):
    """A periodic glass of n particles in the unit cube [0, 1)^3.

    See `glass_box` (``kwargs``: ``n_iter``, ``hfact``, ``step``).
    """
    return glass_box(n, (1.0, 1.0, 1.0), seed, **kwargs)


def _tile(pos, tile, reps):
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
    return _tile(glass_box(n_tile, tile, seed), tile, reps)


_FCC_BASIS = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.5, 0.0, 0.5], [0.0, 0.5, 0.5]])


def _lattice_cells(n, L, kind):
    per = 4 if kind == "fcc" else 1
    a = (float(np.prod(L)) * per / n) ** (1.0 / 3.0)
    return np.maximum(1, np.rint(L / a)).astype(int)


def _lattice_points(cells, L, kind, jitter, rng):
    basis = _FCC_BASIS + 0.25 if kind == "fcc" else np.array([[0.5, 0.5, 0.5]])
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in cells], indexing="ij"),
                    axis=-1).reshape(-1, 3)
    pos = ((grid[:, None, :] + basis[None, :, :]).reshape(-1, 3)) * (L / cells)
    if jitter > 0:
        spacing = (float(np.prod(L)) / len(pos)) ** (1.0 / 3.0)
        pos = pos + rng.uniform(-0.5, 0.5, pos.shape) * (jitter * spacing)
    return _wrap(pos, L)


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
    n = _count("n", n, 1)
    L = _box("box", box)
    if kind not in ("fcc", "cubic"):
        raise ProblemError(f"kind: expected 'fcc' or 'cubic', got {kind!r}")
    jitter = _fraction("jitter", jitter)
    return _lattice_points(_lattice_cells(n, L, kind), L, kind, jitter, _rng(_seed(seed), 1))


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
    n = _count("n", n, 2)
    L = _box("box", box)
    seed = _seed(seed)
    distribution = _distribution(distribution)
    jitter = _fraction("jitter", jitter)
    if distribution == "glass":
        return _glass_fill(n, L, seed)
    if distribution == "random":
        return _rng(seed, 2).random((n, 3)) * L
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
    n = _count("n", n, 2)
    R = _positive("radius", radius)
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
    L = _box("box", box)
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


# ---------------------------------------------------------------- helpers
def _gravity_scaling(M, R, G):
    """Code-unit values of the units of a G = M = R = 1 problem."""
    t = math.sqrt(R ** 3 / (G * M))
    return {"length": R, "mass": M, "time": t, "velocity": R / t,
            "specific_energy": G * M / R, "energy": G * M * M / R,
            "density": M / R ** 3, "G": G,
            "note": f"lengths in units of R = {R:g} pc, masses of M = {M:g} Msun, "
                    "times of sqrt(R^3 / (G M)), G = clustertrace.core.units.G"}


_CODE_SCALING = {"length": 1.0, "mass": 1.0, "time": 1.0, "velocity": 1.0,
                 "specific_energy": 1.0, "density": 1.0, "pressure": 1.0,
                 "note": "the dimensionless textbook values read directly in code units: "
                         "pc, Msun, Myr; rho in Msun/pc^3, P in Msun/(pc Myr^2)"}


def _h_from_density(m, rho, hfact):
    return hfact * (m / rho) ** (1.0 / 3.0)


def _state(pos, vel, m, u, h):
    n = len(pos)
    return State(t=0.0, pos=pos, vel=vel, mass=np.full(n, m), u=u, h=h,
                 id=np.arange(1, n + 1, dtype=np.int64))


def _params(overrides, seed):
    p = SimParams().updated(overrides, source="refsolver.problems")
    p.output.seed = int(seed)
    return p


def _recentre(pos, vel=None):
    pos = pos - pos.mean(axis=0)                       # equal masses
    return pos if vel is None else (pos, vel - vel.mean(axis=0))


# --------------------------------------------------------------- builders
SOD_LEFT = (1.0, 0.0, 1.0)          # rho [Msun/pc^3], v [pc/Myr], P [Msun/(pc Myr^2)]
SOD_RIGHT = (0.125, 0.0, 0.1)


def _build_sod(n, seed, *, gamma=5.0 / 3.0, distribution="glass", n_cross=6, jitter=JITTER,
               t_end=0.2):
    """Sod shock tube, 3D, periodic.

    Scaling: the textbook values in code units -- rho_L = 1, rho_R = 0.125
    Msun/pc^3, P_L = 1, P_R = 0.1 Msun/(pc Myr^2), v = 0, lengths in pc,
    times in Myr (t_end = 0.2 Myr).

    Geometry: box [0, 2) x [0, Ly) x [0, Ly) pc, periodic; the left (dense)
    state fills the middle half 0.5 <= x < 1.5, the right state the rest,
    so there are two interfaces: x = 1.5 is the standard tube (dense gas on
    its left) and x = 0.5 its mirror image.  Waves from the two interfaces
    first meet at t ~ 0.29 (gamma 5/3), after t_end.  Ly holds ``n_cross``
    right-state mean spacings.  Equal-mass particles; the density ratio 8 is
    made by spacing: the left state is the right state's distribution at
    half the spacing (2 x 2 x 2 tiles of an independent glass or lattice of
    the right state's size), so N_L = 8 N_R exactly.

    Run defaults: individual timesteps with the neighbour limiter
    (``integrator.limiter = 2``); exact linear momentum needs
    ``integrator.individual = False``.
    """
    g = _gamma(gamma)
    distribution = _distribution(distribution)
    n_cross = _count("n_cross", n_cross, 6)
    jitter = _fraction("jitter", jitter)
    t_end = _positive("t_end", t_end)
    (rl, vl, pl), (rr, vr, pr) = SOD_LEFT, SOD_RIGHT
    n_r = max(2, int(round(n / 9)))
    ly = n_cross ** 3 / n_r                  # Ly^3 = n_cross^3 dx_R^3 = n_cross^3 Ly^2 / N_R
    right_box = np.array([1.0, ly, ly])
    if distribution in ("fcc", "cubic"):
        cells = _lattice_cells(n_r, right_box, distribution)
        right_box[1:] = ly = cells[1] * (1.0 / cells[0])      # cubic cells: a = 1 / kx
        cells[2] = cells[1]
        xr = _lattice_points(cells, right_box, distribution, jitter, _rng(seed, 11))
        xl = _lattice_points(2 * cells, right_box, distribution, jitter, _rng(seed, 12))
    elif distribution == "glass":
        reps = np.ones(3, dtype=int)
        while n_r / reps.prod() > GLASS_MAX_DIRECT:
            reps[0] += 1                                       # tile along the tube
        tile = right_box / reps
        n_tile = max(2, int(round(n_r / reps.prod())))
        xr = _tile(glass_box(n_tile, tile, _subseed(seed, 11)), tile, reps)
        xl = _tile(glass_box(n_tile, tile / 2, _subseed(seed, 12)), tile / 2, 2 * reps)
    else:
        xr = _rng(seed, 11).random((n_r, 3)) * right_box
        xl = _rng(seed, 12).random((8 * n_r, 3)) * right_box
    n_r, n_l = len(xr), len(xl)
    m = rr * ly * ly / n_r
    xr[:, 0] = np.mod(xr[:, 0] + 1.5, 2.0)          # right state: [1.5, 2) and [0, 0.5)
    xl[:, 0] += 0.5                                 # left state: [0.5, 1.5)
    pos = np.vstack([xl, xr])
    box = (2.0, float(ly), float(ly))
    pos = _wrap(pos, np.array(box))
    is_left = np.r_[np.ones(n_l, bool), np.zeros(n_r, bool)]
    rho = np.where(is_left, rl, rr)
    u = np.where(is_left, pl / ((g - 1) * rl), pr / ((g - 1) * rr))
    order = np.argsort(pos[:, 0], kind="stable")
    pos, rho, u = pos[order], rho[order], u[order]
    params = _params({"hydro.box": list(box), "hydro.gamma": g, "gravity.enabled": False,
                      "integrator.limiter": 2,
                      "output.t_end": t_end, "output.dt_out": t_end / 10,
                      "integrator.dt_max": t_end / 20}, seed)
    h = _h_from_density(m, rho, params.hydro.hfact)
    state = _state(pos, np.zeros_like(pos), m, u, h)
    info = {"rho_left": rl, "v_left": vl, "p_left": pl,
            "rho_right": rr, "v_right": vr, "p_right": pr, "gamma": g,
            "x_interfaces": (0.5, 1.5), "box": box, "n_left": n_l, "n_right": n_r,
            "mass": m, "spacing_left": (m / rl) ** (1 / 3), "spacing_right": (m / rr) ** (1 / 3),
            "t_end": t_end, "scaling": dict(_CODE_SCALING)}
    return state, params, info


def _build_sedov(n, seed, *, gamma=5.0 / 3.0, E=1.0, rho0=1.0, side=1.0, distribution="glass",
                 jitter=JITTER, h_deposit=1.0, u_background=1e-6, t_end=None):
    """Sedov-Taylor blast wave in a uniform periodic cube.

    Scaling: code units directly -- E = 1 Msun pc^2/Myr^2, rho0 = 1
    Msun/pc^3, cube side 1 pc; t_end = 0.05 sqrt(rho0 L^5 / E) Myr, when the
    shock radius xi0 (E t^2 / rho0)^(1/5) is 0.347 L (gamma 5/3).

    Energy: the background has specific energy u_b = u_background E / M
    (total u_background E: cold, Mach ~ 3e3 at t_end); the remaining
    (1 - u_background) E is deposited as thermal energy in the particles
    within 2 h_d of the centre with the kernel weights m_i W(|x_i - c|, h_d)
    / sum_j m_j W(|x_j - c|, h_d), h_d = h_deposit x hfact (m / rho0)^(1/3)
    (about 58 particles for h_deposit = 1).  The total energy is E.

    Run defaults: individual timesteps with the neighbour limiter
    (``integrator.limiter = 2``, Saitoh & Makino 2009), so the cold
    background takes long steps and is woken as the blast arrives (without
    the limiter the energy error is 1.6e-3 at N = 2e4, with it 5e-4).
    Exact linear momentum needs ``integrator.individual = False``.
    """
    g = _gamma(gamma)
    E, rho0, L = _positive("E", E), _positive("rho0", rho0), _positive("side", side)
    distribution = _distribution(distribution)
    h_dep = _positive("h_deposit", h_deposit)
    u_bg = _fraction("u_background", u_background, 0.0, 0.5)
    t_end = 0.05 * math.sqrt(rho0 * L ** 5 / E) if t_end is None else _positive("t_end", t_end)
    pos = uniform_box(n, L, seed, distribution=distribution, jitter=jitter)
    n = len(pos)
    m = rho0 * L ** 3 / n
    params = _params({"hydro.box": [L, L, L], "hydro.gamma": g, "gravity.enabled": False,
                      "integrator.limiter": 2,
                      "output.t_end": t_end, "output.dt_out": t_end / 10,
                      "integrator.dt_max": t_end / 20}, seed)
    hfact = params.hydro.hfact
    h0 = _h_from_density(m, rho0, hfact)
    centre = np.full(3, 0.5 * L)
    hd = h_dep * h0
    w = kernel_w(np.sqrt(((pos - centre) ** 2).sum(axis=1)), hd)
    if not np.any(w > 0):
        raise ProblemError(f"h_deposit: no particle within 2 h_d = {2 * hd:.4g} pc of the centre")
    e_bg = u_bg * E
    u = np.full(n, e_bg / (m * n)) + (E - e_bg) * w / (m * w.sum())
    state = _state(pos, np.zeros_like(pos), m, u, np.full(n, h0))
    info = {"E": E, "rho0": rho0, "gamma": g, "centre": tuple(float(c) for c in centre),
            "box": (L, L, L),
            "h_deposit": hd, "n_deposit": int(np.count_nonzero(w)),
            "u_background": e_bg / (m * n), "E_total": float((m * u).sum()),
            "mass": m, "t_end": t_end, "scaling": dict(_CODE_SCALING)}
    return state, params, info


def _sphere(n, seed, R, distribution, jitter):
    return uniform_sphere(n, R, seed, distribution=_distribution(distribution), jitter=jitter)


def _build_evrard(n, seed, *, gamma=5.0 / 3.0, u0=0.05, mass=1.0, radius=1.0,
                  distribution="glass", jitter=JITTER, t_end=3.0):
    """Evrard (1988) adiabatic collapse of a cold gas sphere.

    Scaling: M = ``mass`` Msun, R = ``radius`` pc, G the code value; times in
    units of t_u = sqrt(R^3 / (G M)) (14.91 Myr for M = R = 1), energies of G
    M^2 / R; u = u0 G M / R with u0 = 0.05; t_end = 3 t_u, outputs every 0.1
    t_u.

    Density rho = M / (2 pi R^2 r), r < R: a uniform sphere of radius R
    (`uniform_sphere`) is stretched radially, r -> R (r / R)^(3/2) =
    r^(3/2) R^(-1/2), which maps the enclosed mass fraction (r/R)^3 of the
    uniform sphere to (r'/R)^2, that of rho ~ 1/r.  The stretch is locally
    anisotropic by the constant factor dr'/dr / (r'/r) = 3/2.  The sphere is
    then recentred on its centre of mass (a shift of ~1e-3 R).
    E_pot = -2/3 G M^2 / R (continuous sphere), E_th = u0 G M^2 / R exactly.
    """
    g = _gamma(gamma)
    M, R = _positive("mass", mass), _positive("radius", radius)
    u0 = _positive("u0", u0)
    t_end = _positive("t_end", t_end)
    pos = _sphere(n, seed, R, distribution, jitter)
    r = np.sqrt((pos * pos).sum(axis=1))
    pos = _recentre(pos * np.sqrt(r / R)[:, None])
    sc = _gravity_scaling(M, R, SimParams().gravity.G)
    m = M / n
    params = _params({"hydro.gamma": g, "gravity.enabled": True,
                      "output.t_end": t_end * sc["time"], "output.dt_out": 0.1 * sc["time"],
                      "integrator.dt_max": 0.05 * sc["time"]}, seed)
    rr = np.maximum(np.sqrt((pos * pos).sum(axis=1)), 0.5 * R / math.sqrt(n))
    h = _h_from_density(m, M / (2 * np.pi * R * R * rr), params.hydro.hfact)
    u = np.full(n, u0 * sc["specific_energy"])
    state = _state(pos, np.zeros_like(pos), m, u, h)
    info = {"mass": M, "radius": R, "G": sc["G"], "gamma": g, "u": u0 * sc["specific_energy"],
            "E_pot": -2.0 / 3.0 * sc["energy"], "E_th": u0 * sc["energy"], "E_kin": 0.0,
            "E_total": (u0 - 2.0 / 3.0) * sc["energy"], "t_unit": sc["time"],
            "t_compare": 0.8 * sc["time"], "t_end": t_end * sc["time"], "scaling": sc}
    return state, params, info


def _build_freefall(n, seed, *, mass=1.0, radius=1.0, distribution="glass", jitter=JITTER,
                    t_end=0.95):
    """Pressure-less collapse of a uniform sphere (hydro off, gravity on).

    Scaling: M = ``mass`` Msun, R = ``radius`` pc, G the code value; rho =
    3 M / (4 pi R^3); t_ff = sqrt(3 pi / (32 G rho)) (16.56 Myr for M = R =
    1); t_end = ``t_end`` t_ff (0.95: the radius is then 0.227 R), outputs
    every t_ff / 40.  u = 0, v = 0.
    """
    M, R = _positive("mass", mass), _positive("radius", radius)
    frac = _fraction("t_end", t_end, 0.0, 1.0)
    G = SimParams().gravity.G
    rho = 3.0 * M / (4.0 * np.pi * R ** 3)
    t_ff = math.sqrt(3.0 * math.pi / (32.0 * G * rho))
    pos = _recentre(_sphere(n, seed, R, distribution, jitter))
    m = M / n
    params = _params({"hydro.enabled": False, "gravity.enabled": True,
                      "output.t_end": frac * t_ff, "output.dt_out": t_ff / 40,
                      "integrator.dt_max": t_ff / 80}, seed)
    state = _state(pos, np.zeros_like(pos), m, np.zeros(n),
                   np.full(n, _h_from_density(m, rho, params.hydro.hfact)))
    info = {"mass": M, "radius": R, "G": G, "rho": rho, "t_ff": t_ff,
            "t_end": frac * t_ff, "E_pot": -0.6 * G * M * M / R,
            "scaling": _gravity_scaling(M, R, G)}
    return state, params, info


def _build_rotating(n, seed, *, mass=1.0, radius=1.0, beta_rot=0.05, alpha_th=0.45,
                    gamma=5.0 / 3.0, distribution="glass", jitter=JITTER, t_end=1.0):
    """Uniform adiabatic sphere in solid-body rotation about z, self-gravity on.

    Scaling: M = ``mass`` Msun, R = ``radius`` pc, G the code value.  Rotation
    Omega = sqrt(3 beta_rot G M / R^3), so E_rot / |E_pot| = beta_rot for the
    continuous sphere (E_rot = M R^2 Omega^2 / 5, E_pot = -3/5 G M^2/R);
    uniform u = alpha_th (3/5) G M / R, so E_th / |E_pot| = alpha_th.  The
    defaults (0.05, 0.45) put the sphere near virial balance
    (alpha + beta = 1/2 for gamma 5/3): a gentle, cheap evolution.
    t_end = ``t_end`` t_ff, outputs every 0.1 t_ff.

    Run defaults for exact angular-momentum conservation: direct gravity
    (pairwise central forces), KDK leapfrog on one global timestep (each kick
    and drift conserves sum m x cross v exactly for central pair forces;
    RKF2 and individual steps do not).
    """
    g = _gamma(gamma)
    M, R = _positive("mass", mass), _positive("radius", radius)
    beta = _fraction("beta_rot", beta_rot, 0.0, 1.0)
    alpha = _positive("alpha_th", alpha_th)
    t_end = _positive("t_end", t_end)
    G = SimParams().gravity.G
    rho = 3.0 * M / (4.0 * np.pi * R ** 3)
    t_ff = math.sqrt(3.0 * math.pi / (32.0 * G * rho))
    pos = _recentre(_sphere(n, seed, R, distribution, jitter))
    omega = math.sqrt(3.0 * beta * G * M / R ** 3)
    vel = omega * np.column_stack([-pos[:, 1], pos[:, 0], np.zeros(n)])
    m = M / n
    params = _params({"hydro.gamma": g, "gravity.enabled": True, "gravity.method": "direct",
                      "integrator.scheme": "leapfrog", "integrator.individual": False,
                      "output.t_end": t_end * t_ff, "output.dt_out": 0.1 * t_ff,
                      "integrator.dt_max": 0.05 * t_ff}, seed)
    u = np.full(n, alpha * 0.6 * G * M / R)
    state = _state(pos, vel, m, u, np.full(n, _h_from_density(m, rho, params.hydro.hfact)))
    L = (m * np.cross(pos, vel)).sum(axis=0)
    info = {"mass": M, "radius": R, "G": G, "gamma": g, "omega": omega,
            "beta_rot": beta, "alpha_th": alpha, "L": tuple(float(c) for c in L),
            "L_continuous": 0.4 * M * R * R * omega,
            "E_rot": 0.5 * m * float((vel * vel).sum()), "E_th": float((m * u).sum()),
            "E_pot_continuous": -0.6 * G * M * M / R, "t_ff": t_ff, "t_end": t_end * t_ff,
            "scaling": _gravity_scaling(M, R, G)}
    return state, params, info


def _build_spiral(n, seed, **options):
    """The spiral-arm problem of `refsolver.spiral` (imported on demand).

    Contract: ``refsolver.spiral.make_spiral(n=None, seed=1, **options)``
    returns a `Problem`.
    """
    try:
        mod = importlib.import_module("refsolver.spiral")
    except ImportError as exc:
        raise ProblemError("problem 'spiral': cannot import refsolver.spiral (it provides "
                           f"make_spiral; is that module installed?): {exc}") from exc
    make = getattr(mod, "make_spiral", None)
    if not callable(make):
        raise ProblemError("problem 'spiral': refsolver.spiral has no function make_spiral")
    kwargs = dict(options)
    if n is not None:
        kwargs["n"] = n
    prob = make(seed=seed, **kwargs)
    if not isinstance(prob, Problem):
        raise ProblemError("problem 'spiral': refsolver.spiral.make_spiral returned "
                           f"{type(prob).__name__}, expected refsolver.problems.Problem")
    return prob


def _options_of(fn):
    return {k: p.default for k, p in inspect.signature(fn).parameters.items()
            if p.kind is inspect.Parameter.KEYWORD_ONLY}


def _wrap_builder(name, description, fn):
    defaults = _options_of(fn)

    def build(n, seed, **options):
        state, params, info = fn(n, seed, **options)
        info["options"] = {**defaults, **options}
        info["n"] = state.n_gas
        return Problem(name, description, state, params, info)
    build.__doc__ = fn.__doc__
    return build


def _spec(name, description, fn, default_n, min_n):
    return ProblemSpec(name, description, _wrap_builder(name, description, fn), default_n,
                       min_n, _options_of(fn))


#: The registry: problem name -> `ProblemSpec`.
PROBLEMS: dict[str, ProblemSpec] = {
    "sod": _spec("sod", "3D Sod shock tube, periodic tube with two interfaces (code units: "
                 "rho 1 / 0.125 Msun/pc^3, P 1 / 0.1 Msun/(pc Myr^2), t_end 0.2 Myr)",
                 _build_sod, 10000, 500),
    "sedov": _spec("sedov", "Sedov-Taylor blast wave in a uniform periodic cube (E = 1 Msun "
                   "pc^2/Myr^2, rho0 = 1 Msun/pc^3, side 1 pc, t_end 0.05 Myr)",
                   _build_sedov, 10000, 500),
    "evrard": _spec("evrard", "Evrard collapse of a cold rho ~ 1/r sphere, M = R = G = 1 "
                    "scaled (R 1 pc, M 1 Msun, t unit 14.9 Myr), u = 0.05 G M / R",
                    _build_evrard, 10000, 100),
    "freefall": _spec("freefall", "pressure-less collapse of a uniform sphere (M 1 Msun, "
                      "R 1 pc; hydro off), t_ff = sqrt(3 pi / (32 G rho))",
                      _build_freefall, 5000, 100),
    "rotating": _spec("rotating", "uniform adiabatic sphere in solid-body rotation, "
                      "self-gravity (angular-momentum conservation test)",
                      _build_rotating, 2000, 100),
    "spiral": ProblemSpec("spiral", "spiral-arm gas flow of the thesis (refsolver.spiral, "
                          "imported when asked for)", _build_spiral, None, 1, None),
}
#: Other names of problems (issue #5 calls the default problem "spiral-arm").
ALIASES = {"spiral-arm": "spiral"}
PROBLEMS["spiral-arm"] = dataclasses.replace(PROBLEMS["spiral"], name="spiral-arm")


def make_problem(name, n=None, seed=1, **options) -> Problem:
    """Build a test problem.

    Parameters
    ----------
    name : str
        A key of `PROBLEMS`: ``sod``, ``sedov``, ``evrard``, ``freefall``,
        ``rotating`` or ``spiral``.
    n : int, optional
        Number of gas particles (default per problem: ``PROBLEMS[name].default_n``).
        Exact for the spheres and for glasses up to `GLASS_MAX_DIRECT`; the
        tube, lattices and tiled glasses round it (``problem.n`` is the
        actual number).
    seed : int
        Seed (>= 0) of every random number of the problem; also stored in
        ``params.output.seed``.
    **options
        Problem options, listed with their defaults in
        ``PROBLEMS[name].options`` (e.g. ``gamma``, ``distribution``).

    Returns
    -------
    Problem

    Raises
    ------
    ProblemError
        For an unknown name or option, or an invalid n, seed or option value.
    """
    spec = PROBLEMS.get(name) if isinstance(name, str) else None
    if spec is None:
        raise ProblemError(f"name: unknown problem {name!r}; expected one of {sorted(PROBLEMS)}")
    seed = _seed(seed)
    if spec.options is not None:
        bad = sorted(set(options) - set(spec.options))
        if bad:
            raise ProblemError(f"problem {name!r}: unknown option(s) {bad}; "
                               f"expected some of {sorted(spec.options)}")
    if n is None:
        n = spec.default_n
    if n is not None:
        n = _count("n", n, spec.min_n)
    return spec.build(n, seed, **options)
