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
from_snapshot  initial conditions from a snapshot file of any readable
           format, from `refsolver.from_snapshot` (imported when asked for)
=========  ==============================================================

Particle distributions (all seeded, deterministic: ``glass`` by default,
``fcc``, ``cubic``, ``random``) are in `refsolver.distributions`; the
`Problem` container, `ProblemSpec` and the argument checks in
`refsolver.problem_base`.

Gas particles have equal masses in every problem, ids 1..N and initial
smoothing lengths h = hfact (m / rho)^(1/3) from the intended density.
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
import math

import numpy as np

from .distributions import (GLASS_MAX_DIRECT, JITTER, check_distribution, glass_box,
                            lattice_cells, lattice_points, tile_periodic, uniform_box,
                            uniform_sphere)
from .kernel import kernel_w
from .params import SimParams
from .problem_base import (Problem, ProblemError, ProblemSpec, check_count, check_fraction,
                           check_gamma, check_positive, check_seed, stream_rng, subseed,
                           wrap_box)
from .state import State

__all__ = ["PROBLEMS", "ALIASES", "make_problem"]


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
    g = check_gamma(gamma)
    distribution = check_distribution(distribution)
    n_cross = check_count("n_cross", n_cross, 6)
    jitter = check_fraction("jitter", jitter)
    t_end = check_positive("t_end", t_end)
    (rl, vl, pl), (rr, vr, pr) = SOD_LEFT, SOD_RIGHT
    n_r = max(2, int(round(n / 9)))
    ly = n_cross ** 3 / n_r                  # Ly^3 = n_cross^3 dx_R^3 = n_cross^3 Ly^2 / N_R
    right_box = np.array([1.0, ly, ly])
    if distribution in ("fcc", "cubic"):
        cells = lattice_cells(n_r, right_box, distribution)
        right_box[1:] = ly = cells[1] * (1.0 / cells[0])      # cubic cells: a = 1 / kx
        cells[2] = cells[1]
        xr = lattice_points(cells, right_box, distribution, jitter, stream_rng(seed, 11))
        xl = lattice_points(2 * cells, right_box, distribution, jitter, stream_rng(seed, 12))
    elif distribution == "glass":
        reps = np.ones(3, dtype=int)
        while n_r / reps.prod() > GLASS_MAX_DIRECT:
            reps[0] += 1                                       # tile along the tube
        tile = right_box / reps
        n_tile = max(2, int(round(n_r / reps.prod())))
        xr = tile_periodic(glass_box(n_tile, tile, subseed(seed, 11)), tile, reps)
        xl = tile_periodic(glass_box(n_tile, tile / 2, subseed(seed, 12)), tile / 2, 2 * reps)
    else:
        xr = stream_rng(seed, 11).random((n_r, 3)) * right_box
        xl = stream_rng(seed, 12).random((8 * n_r, 3)) * right_box
    n_r, n_l = len(xr), len(xl)
    m = rr * ly * ly / n_r
    xr[:, 0] = np.mod(xr[:, 0] + 1.5, 2.0)          # right state: [1.5, 2) and [0, 0.5)
    xl[:, 0] += 0.5                                 # left state: [0.5, 1.5)
    pos = np.vstack([xl, xr])
    box = (2.0, float(ly), float(ly))
    pos = wrap_box(pos, np.array(box))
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
    g = check_gamma(gamma)
    E, rho0, L = check_positive("E", E), check_positive("rho0", rho0), check_positive("side", side)
    distribution = check_distribution(distribution)
    h_dep = check_positive("h_deposit", h_deposit)
    u_bg = check_fraction("u_background", u_background, 0.0, 0.5)
    t_end = 0.05 * math.sqrt(rho0 * L ** 5 / E) if t_end is None else check_positive("t_end", t_end)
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
    return uniform_sphere(n, R, seed, distribution=check_distribution(distribution), jitter=jitter)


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
    g = check_gamma(gamma)
    M, R = check_positive("mass", mass), check_positive("radius", radius)
    u0 = check_positive("u0", u0)
    t_end = check_positive("t_end", t_end)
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
    M, R = check_positive("mass", mass), check_positive("radius", radius)
    frac = check_fraction("t_end", t_end, 0.0, 1.0)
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
    g = check_gamma(gamma)
    M, R = check_positive("mass", mass), check_positive("radius", radius)
    beta = check_fraction("beta_rot", beta_rot, 0.0, 1.0)
    alpha = check_positive("alpha_th", alpha_th)
    t_end = check_positive("t_end", t_end)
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
                           f"{type(prob).__name__}, expected refsolver.problem_base.Problem")
    return prob


def _build_from_snapshot(n, seed, **options):
    """Initial conditions from a snapshot file (`refsolver.from_snapshot`, imported on demand).

    Options: ``snapshot`` (required: a path or an open Snapshot) and the
    keywords of `refsolver.from_snapshot.from_snapshot` (``params``,
    ``temperature``, ``mu``, ``format``, ``units``, ``"section.key"``
    overrides).
    """
    from .from_snapshot import from_snapshot
    kwargs = dict(options)
    if "snapshot" not in kwargs:
        raise ProblemError("problem 'from_snapshot': give snapshot=PATH (the file to start from)")
    return from_snapshot(kwargs.pop("snapshot"), n=n, seed=seed, **kwargs)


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
    "from_snapshot": ProblemSpec("from_snapshot", "initial conditions from another code's "
                                 "snapshot (refsolver.from_snapshot; option snapshot=PATH)",
                                 _build_from_snapshot, None, 1, None),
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
    seed = check_seed(seed)
    if spec.options is not None:
        bad = sorted(set(options) - set(spec.options))
        if bad:
            raise ProblemError(f"problem {name!r}: unknown option(s) {bad}; "
                               f"expected some of {sorted(spec.options)}")
    if n is None:
        n = spec.default_n
    if n is not None:
        n = check_count("n", n, spec.min_n)
    return spec.build(n, seed, **options)
