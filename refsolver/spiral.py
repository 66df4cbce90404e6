"""The embedded default problem: a patch of a spiral arm entering its shock.

A laptop-scale analogue of the thesis "Gravity" run (Bonnell et al. 2013;
thesis 3.1-3.2, 5.1): clumpy two-phase gas flows into the spiral shock of
the galactic potential, cools, fragments and forms sinks under self-gravity.

Geometry (all derived from `refsolver.extpot.GalacticPotential`, sphNG sense
of rotation: gas and pattern turn clockwise):

* the patch is centred on a point X0 of an arm ridge (minimum of the spiral
  potential) at R0 = 8 kpc, at the azimuth theta0 = 90 deg + pitch where the
  arm normal -grad(gamma)/|grad(gamma)| is the +y axis; the potential's
  ``phase0`` puts the ridge through X0 at t = 0.  Locally the ridge runs
  along x, the gas crosses it along +y, z is vertical;
* in the pattern frame the gas moves along -theta at
  w = v_c(R0) - |Omega_p| R0 (79 km/s with the default potential), so it
  crosses the arm at v_n = w sin(pitch) (20.5 km/s): the velocity jump of
  the spiral shock.  Pre-shock (upstream, y < y_shock) gas moves on
  circular orbits, v = v_c(R) (sin theta, -cos theta); post-shock gas has
  lost its normal velocity relative to the pattern: v - v_n y-hat;
* positions are offsets from X0 in a translating frame (exact Galilean
  boost, no fictitious forces) moving with the post-shock gas at X0, so the
  arm potential is at rest along y in the frame.  Relative to the centre of
  mass the pre-shock gas moves at about +15 km/s and the post-shock gas at
  about -4 km/s along y (thesis 5.1.1: 10-20 and 0 to -10 km/s).

Gas: a log-normal density field (Gaussian random field of ln rho, power
spectrum k^-11/3) sampled with equal-mass particles, denser and more
structured behind the shock; internal energies on the Koyama & Inutsuka
equilibrium curve u_eq(rho) at each particle's SPH density, which makes the
gas two-phase (warm ~5000-7500 K at n < 1 cm^-3, cold 20-100 K at
n > 30 cm^-3); a correlated (k^-4) Gaussian turbulent velocity field on top.

Scaling (docs/default-problem.md): the
region has ``density`` times the thesis region's mean density (1.71e6 Msun
in 250 pc; default 8, a cloud complex of the arm rather than an average
patch) at a smaller mass (default 3.2e4 Msun, so 250 pc (M / 1.71e6 Msun /
8)^(1/3) = 33 pc), and the sink scale is set by a resolution in Jeans
units: rho_crit is the density at which the Jeans mass (at the equilibrium
temperature) is ``jeans_ratio`` times the minimum sink mass n_members m
(thesis run: 2.48 x 70 m; default 1.5 x 32 m, the Bate & Burkert 1997
limit M_J >= 1.5 N_neigh m for 32 neighbours), and r_out is the radius
holding n_members particles at rho_crit (the thesis rule), r_in = 0.4 r_out
and r_crit = r_out as in the thesis.  With m = 0.156 Msun, 70 members and
the thesis ratio the rule returns the thesis values (rho_crit = 6.8e3
cm^-3, r_out = 0.25 pc): `make_spiral_thesis`.
"""
from __future__ import annotations

import dataclasses

import astropy.units as u
import numpy as np
from scipy import ndimage

from clustertrace.core import units as cu

from .cooling import KoyamaInutsukaCooling
from .extpot import GalacticPotential
from .params import ParameterError
from .presets import (THESIS_N_MEMBERS, THESIS_PARTICLE_MASS, THESIS_R_IN, THESIS_R_OUT,
                      jeans_mass, number_density, thesis_jeans_ratio, thesis_params,
                      uniform_sphere_density)
from .problem_base import Problem
from .sph import sph_density
from .state import State

__all__ = ["make_spiral", "make_spiral_thesis", "scaled_sink_params", "spiral_potential",
           "spiral_geometry", "taper_window", "taper_mean", "centred_field", "DEFAULTS",
           "THESIS_OPTIONS", "THESIS_REGION_MASS", "THESIS_REGION_SIZE"]

#: The thesis region (thesis 3.2): 1.71e6 Msun within 250 pc.
THESIS_REGION_MASS = 1.71e6
THESIS_REGION_SIZE = 250.0
KMS = float((1.0 * u.km / u.s).to_value(u.pc / u.Myr))   # pc/Myr per km/s

#: Default options of `make_spiral` (see its docstring for the meaning): the
#: cloud-complex run (`clustertrace demo --run cloud`, the demo's default
#: until issue 18), tuned for 2 cores; the default demo run changes n, mass,
#: density, t_end and dt_out (workflows.demo.DEMO_RUNS, docs/default-problem.md).
DEFAULTS = dict(
    n=56000, mass=1.12e5, particle_mass=None, density=8.0, R0=8000.0, thickness=0.4,
    y_shock=-0.05, f_pre=0.2, sigma_pre=1.5, sigma_post=2.5, rho_max=1.0,
    density_slope=11.0 / 3.0, v_turb=1.0, velocity_slope=4.0, shock_speed=None,
    cells=128, t_end=1.7, dt_out=0.05, n_members=32, jeans_ratio=1.5,
    override_factor=1000.0, taper=0.0, taper_floor=0.01, centre_field=False,
)
#: The options of the thesis-like configuration that differ from `DEFAULTS`
#: (`make_spiral_thesis`): the thesis region's mean density, turbulence, 70
#: particles per sink and kernel, and the thesis run's Jeans resolution.
THESIS_OPTIONS = dict(density=1.0, v_turb=2.0, n_members=THESIS_N_MEMBERS, jeans_ratio=None)


# ------------------------------------------------------------------ scaling
def scaled_sink_params(particle_mass, *, n_members=THESIS_N_MEMBERS, jeans_ratio=None,
                       cooling=None, params=None):
    """Sink parameters of a run at another resolution, in the thesis' Jeans units.

    rho_crit solves M_J(rho, u_eq(rho)) = jeans_ratio * n_members * m (the
    Jeans mass at the Koyama-Inutsuka equilibrium temperature falls
    monotonically with density); r_out = (n_members m / (4/3 pi rho_crit))^(1/3)
    (the thesis rule: n_members particles within r_out);
    r_in = (0.1/0.25) r_out and r_crit = r_out (thesis ratios);
    min_mass = n_members m.

    Parameters
    ----------
    particle_mass : float
        Gas particle mass [Msun].
    n_members : int
        Particles per new sink (thesis: 70).
    jeans_ratio : float, optional
        M_J(rho_crit) / (n_members m); default `presets.thesis_jeans_ratio`.
    cooling : KoyamaInutsukaCooling, optional
        Equilibrium curve; default from ``params.cooling``.
    params : SimParams, optional
        Default `presets.thesis_params()`.

    Returns
    -------
    dict
        ``rho_crit`` [Msun pc^-3], ``n_crit`` [cm^-3, rho/m_H], ``r_out``,
        ``r_in``, ``r_crit`` [pc], ``min_mass`` [Msun], ``T_crit`` [K] (the
        equilibrium temperature at rho_crit), ``jeans_mass`` [Msun] and
        ``jeans_ratio``.
    """
    params = thesis_params() if params is None else params
    cooling = KoyamaInutsukaCooling.from_params(params) if cooling is None else cooling
    ratio = thesis_jeans_ratio(cooling, thesis_params()) if jeans_ratio is None else jeans_ratio
    target = ratio * n_members * particle_mass
    gamma = params.hydro.gamma

    def mj(log_rho):
        rho = np.exp(log_rho)
        return jeans_mass(rho, cooling.equilibrium_energy(rho), gamma)

    lo, hi = np.log(1e-4), np.log(1e8)
    if not (mj(lo)[0] > target > mj(hi)[0]):
        raise ParameterError(f"particle mass {particle_mass} Msun: no density between "
                             "1e-4 and 1e8 Msun/pc^3 has the wanted Jeans mass")
    for _ in range(200):               # bisection in ln rho to round-off
        mid = 0.5 * (lo + hi)
        if mj(mid)[0] > target:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-13:
            break
    rho = float(np.exp(0.5 * (lo + hi)))
    r_out = float((n_members * particle_mass / (4.0 / 3.0 * np.pi * rho)) ** (1.0 / 3.0))
    T = float(cooling.equilibrium_temperature(cooling.number_density(rho))[0])
    return {"rho_crit": rho, "n_crit": float(number_density(rho)), "r_out": r_out,
            "r_in": r_out * THESIS_R_IN / THESIS_R_OUT, "r_crit": r_out,
            "min_mass": n_members * particle_mass, "T_crit": T,
            "jeans_mass": float(mj(np.log(rho))[0]), "jeans_ratio": ratio}


# ------------------------------------------------------------------ geometry
def spiral_geometry(R0=DEFAULTS["R0"], shock_speed=None, potential=None):
    """Where the patch sits in the galaxy and how gas crosses the arm there.

    Parameters
    ----------
    R0 : float
        Galactocentric radius of the patch centre [pc].
    shock_speed : float, optional
        Normal velocity jump at the shock [km/s]; default derived,
        w sin(pitch) with w = v_c(R0) - |Omega_p| R0.
    potential : GalacticPotential, optional
        The potential's parameters (default `GalacticPotential()`); its frame
        settings are ignored.

    Returns
    -------
    dict
        ``theta0`` [rad], ``X0`` (3,) [pc], ``phase0`` [rad] (pattern phase
        putting the ridge through X0 at t = 0), ``v_circ`` [pc/Myr]
        (v_c(R0)), ``w`` [pc/Myr] (speed relative to the pattern),
        ``v_shock`` [pc/Myr] (normal jump), ``V_frame`` (3,) [pc/Myr]
        (galactic velocity of the post-shock gas at X0, the frame velocity),
        ``normal`` (3,) (the arm normal, +y) and ``potential_kwargs``
        (GalacticPotential arguments, code units, for the frame).
    """
    pot = GalacticPotential() if potential is None else potential
    pitch = float(cu.to_code(pot.pitch, u.rad, name="pitch"))
    omega = abs(pot.pattern_speed)
    if not pot.clockwise:
        raise ParameterError("spiral_geometry: the problem uses the sphNG (clockwise) "
                             "sense of rotation")
    r0 = float(cu.to_code(pot.r0, u.pc, name="r0"))
    theta0 = 0.5 * np.pi + pitch
    X0 = np.array([R0 * np.cos(theta0), R0 * np.sin(theta0), 0.0])
    n_arms = int(pot.n_arms)
    base = theta0 - np.log(R0 / r0) / np.tan(pitch)
    phase0 = base - 2.0 * np.pi / n_arms * np.round(base * n_arms / (2.0 * np.pi))
    axis = dataclasses.replace(pot, spiral=False, frame="translating",
                               frame_origin=np.zeros(3), frame_velocity=np.zeros(3))
    v_circ = float(axis.circular_speed(R0)[0])
    w = v_circ - omega * R0
    v_shock = w * np.sin(pitch) if shock_speed is None else shock_speed * KMS
    normal = np.array([np.cos(theta0 - pitch), np.sin(theta0 - pitch), 0.0])
    along = v_circ * np.array([np.sin(theta0), -np.cos(theta0), 0.0])
    V_frame = along - v_shock * normal
    kwargs = {"phase0": float(phase0), "frame": "translating",
              "frame_origin": X0.tolist(), "frame_velocity": V_frame.tolist(),
              "frame_t0": 0.0}
    return {"theta0": float(theta0), "X0": X0, "phase0": float(phase0),
            "v_circ": v_circ, "w": float(w), "v_shock": float(v_shock),
            "V_frame": V_frame, "normal": normal, "potential_kwargs": kwargs}


def spiral_potential(problem_or_info) -> GalacticPotential:
    """The `GalacticPotential` of a spiral problem (its frame and phase).

    Parameters
    ----------
    problem_or_info : Problem or dict
        A problem from `make_spiral` or its ``info``.
    """
    info = getattr(problem_or_info, "info", problem_or_info)
    kw = dict(info["galactic_potential"])
    kw["frame_origin"] = np.asarray(kw["frame_origin"], dtype=float) * u.pc
    kw["frame_velocity"] = np.asarray(kw["frame_velocity"], dtype=float) * (u.pc / u.Myr)
    return GalacticPotential(**kw)


# ------------------------------------------------------------------ fields
def _grid_shape(box, cells):
    cell = box[0] / cells
    shape = tuple(max(4, int(round(b / cell))) for b in box)
    return shape, cell


def gaussian_field(shape, cell, slope, rng):
    """Periodic Gaussian random field with power spectrum P(k) ~ k^-slope.

    Parameters
    ----------
    shape : tuple of 3 int
        Grid cells per axis.
    cell : float
        Cell size [pc].
    slope : float
        Spectral index of P(k) (3-D power; 11/3 Kolmogorov, 4 Burgers).
    rng : numpy.random.Generator

    Returns
    -------
    ndarray
        Field of zero mean and unit variance on the grid.
    """
    white = rng.standard_normal(shape)
    kx = np.fft.fftfreq(shape[0], d=cell)
    ky = np.fft.fftfreq(shape[1], d=cell)
    kz = np.fft.rfftfreq(shape[2], d=cell)
    k = np.sqrt(kx[:, None, None] ** 2 + ky[None, :, None] ** 2 + kz[None, None, :] ** 2)
    with np.errstate(divide="ignore"):
        amp = np.where(k > 0, k ** (-0.5 * slope), 0.0)
    f = np.fft.irfftn(np.fft.rfftn(white) * amp, s=shape, axes=(0, 1, 2))
    f -= f.mean()
    return f / f.std()


def taper_window(coord, lo, hi, width, floor):
    """Weight of the density field near the faces of one axis of the box.

    Parameters
    ----------
    coord : array_like
        Positions along the axis [pc].
    lo, hi : float
        The box's faces on that axis [pc].
    width : float
        Width of the taper as a fraction of the side (0: no taper, at most
        0.5).
    floor : float
        The weight at a face (0 < floor <= 1).

    Returns
    -------
    ndarray
        1 farther than ``width`` of the side from both faces; nearer, ``floor
        + (1 - floor) S(s / width)`` with s the distance from the nearer face
        per side and S(x) = x^2 (3 - 2x) (smoothstep: the weight and its slope
        are continuous).  Its mean over the side is ``1 - width (1 - floor)``
        (`taper_mean`).
    """
    c = np.asarray(coord, dtype=float)
    if width <= 0:
        return np.ones_like(c)
    s = np.minimum(c - lo, hi - c) / (hi - lo)
    x = np.clip(s / width, 0.0, 1.0)
    return floor + (1.0 - floor) * x * x * (3.0 - 2.0 * x)


def centred_field(g, sigma):
    """The periodic field ``g`` shifted so that the mass of exp(sigma g) is
    centred in the box.

    Parameters
    ----------
    g : ndarray
        A periodic field on a 3-D grid (`gaussian_field`).
    sigma : float
        Width of ln rho per unit of g (the denser phase's).

    Returns
    -------
    ndarray
        ``g`` rolled along each axis by a whole number of cells so that the
        circular mean of the mass exp(sigma g) along the axis falls in the
        middle of the grid: the box cut from the periodic field around its
        densest large-scale structure, as the thesis region was cut from the
        galaxy around the dense arm (thesis 3.2).  A translation of a
        stationary periodic field: its statistics are unchanged.
    """
    w = np.exp(sigma * (g - g.max()))
    shifts = []
    for d, n in enumerate(g.shape):
        marginal = w.sum(axis=tuple(a for a in range(g.ndim) if a != d))
        phase = np.angle(np.sum(marginal * np.exp(2j * np.pi * (np.arange(n) + 0.5) / n)))
        centre = (phase / (2 * np.pi)) % 1.0 * n - 0.5
        shifts.append(int(round(n / 2 - 0.5 - centre)) % n)
    return np.roll(g, shifts, axis=tuple(range(g.ndim)))


def taper_mean(width, floor):
    """Mean of `taper_window` over the side: 1 - width (1 - floor)."""
    return 1.0 - max(width, 0.0) * (1.0 - floor)


def _lognormal_density(g, pre, cell, masses, sigmas, rho_max, weight=None):
    """ln rho = ln rho_med(phase) + sigma(phase) g, each phase normalised to its
    mass, capped at rho_max (mass kept by rescaling the uncapped cells), and
    then multiplied by ``weight`` (the faces' taper; None: 1), so that the
    interior is the unweighted field and a realisation's clumps at a face
    are thinned, not moved inwards."""
    rho = np.empty_like(g)
    dv = cell ** 3
    for sel, mass, sig in ((pre, masses[0], sigmas[0]), (~pre, masses[1], sigmas[1])):
        r = np.exp(sig * g[sel])
        r *= mass / (r.sum() * dv)
        for _ in range(100):
            capped = r >= rho_max
            r = np.minimum(r, rho_max)
            free = mass - rho_max * capped.sum() * dv
            if free <= 0 or capped.all():
                raise ParameterError("rho_max too low for the phase's mass")
            s = free / (r[~capped].sum() * dv)
            if abs(s - 1.0) < 1e-12:
                break
            r[~capped] *= s
        if weight is not None:
            r *= weight[sel]
        rho[sel] = r
    return rho


def _sample_cells(rho, cell, n, rng, lo):
    """Exactly n equal-mass positions, cell k receiving floor or ceil of its
    expected count (systematic sampling), uniform within each cell."""
    w = rho.ravel()
    cum = np.cumsum(w)
    cum /= cum[-1]
    ticks = (np.arange(n) + rng.random()) / n
    idx = np.minimum(np.searchsorted(cum, ticks, side="right"), w.size - 1)
    ijk = np.column_stack(np.unravel_index(idx, rho.shape)).astype(float)
    pos = lo + (ijk + rng.random((n, 3))) * cell
    return pos[rng.permutation(n)]


def _interp(field_, pos, lo, cell):
    coords = ((pos - lo) / cell - 0.5).T
    return ndimage.map_coordinates(field_, coords, order=1, mode="grid-wrap")


# ------------------------------------------------------------------ problem
def make_spiral(n=None, seed=1, **options):
    """The spiral-arm patch: clumpy two-phase gas entering the arm shock.

    Parameters
    ----------
    n : int, optional
        Gas particles (default 56000).  The region mass stays ``mass``; the
        particle mass is mass / n and the sink parameters follow it.
    seed : int
        Seed of every random number (positions, density and velocity fields).
    **options
        Keys of `DEFAULTS` (defaults in brackets):

        ``mass`` [Msun] region gas mass (1.12e5); ``particle_mass`` [Msun]: if
        given, fixes the particle mass instead (then mass = n m, or
        n = mass / m when n is None); ``density`` mean density / the thesis
        region's (8); ``R0`` [pc] galactocentric radius of the patch (8000);
        ``thickness`` vertical extent / side (0.4); ``y_shock`` shock
        position / side (-0.05: 45 % of the box upstream); ``f_pre``
        pre-shock mass fraction (0.2); ``sigma_pre``, ``sigma_post``
        log-normal widths of ln rho (1.5, 2.5); ``rho_max`` density cap of
        the field / rho_crit (1); ``density_slope``, ``velocity_slope``
        spectral indices of the ln rho and velocity fields (11/3, 4);
        ``v_turb`` [km/s] 1-D turbulent dispersion (1); ``shock_speed``
        [km/s] normal velocity jump (default derived from the potential,
        20.5); ``cells`` grid cells along the side (128); ``t_end``,
        ``dt_out`` [Myr] (1.7, 0.05); ``n_members`` particles of a new sink at
        least and kernel neighbours (hfact from it; 32); ``jeans_ratio``
        M_J(rho_crit) / (n_members m) (1.5; None: the thesis run's 2.48);
        ``override_factor`` sinks form without the tests above this many
        times rho_crit (1000; `SinkParams.override_factor`, 0: never);
        ``taper`` width of the faces over which the density fades, as a
        fraction of the side (0: a block with sharp faces; `taper_window`),
        and ``taper_floor`` the density's weight at a face (0.01): the box
        is then stretched by 1 / `taper_mean` on every side, each phase's
        field is normalised to the untapered block's mean density, capped,
        and weighted, and n becomes the number of particles of mass m
        (= mass / n as given) that the weighted field holds;
        ``centre_field`` (False) shifts the periodic density field so that
        its mass is centred in the box (`centred_field`).

    Returns
    -------
    refsolver.problem_base.Problem
        ``name`` "spiral" (the `refsolver.problems` registry name),
        ``state`` (t = 0; SPH rho and h filled),
        ``params`` (`thesis_params` with the scaled sink parameters, cooling,
        galactic potential, t_end, dt_out and the seed) and ``info``: the
        geometry (``galactic_potential``: GalacticPotential keyword
        arguments for the frame, see `spiral_potential`), the sink scaling,
        the box, the velocities of the two phases relative to the centre of
        mass, and the comparison with the thesis region.

    Raises
    ------
    ParameterError
        Unknown option or inconsistent values.
    """
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise ParameterError(f"make_spiral: unknown option(s) {sorted(unknown)}; "
                             f"known: {sorted(DEFAULTS)}")
    o = {**DEFAULTS, **options}
    n, mass, m = _resolve_counts(n, o)
    rng = np.random.default_rng(seed)
    n_members = int(o["n_members"])
    if n_members < 8:
        raise ParameterError(f"make_spiral: n_members must be >= 8, got {o['n_members']!r}")
    params = thesis_params(n_members=n_members)
    cooling = KoyamaInutsukaCooling.from_params(params)
    sinks = scaled_sink_params(m, n_members=n_members, jeans_ratio=o["jeans_ratio"],
                               cooling=cooling, params=params)
    geo = spiral_geometry(o["R0"], o["shock_speed"])

    # the box: `density` x the thesis mean density,
    # side L = 250 pc (M / 1.71e6 Msun / density)^(1/3)
    if not o["density"] > 0:
        raise ParameterError(f"make_spiral: density must be > 0, got {o['density']!r}")
    L = THESIS_REGION_SIZE * (mass / (THESIS_REGION_MASS * o["density"])) ** (1.0 / 3.0)
    box = np.array([L, L, o["thickness"] * L])
    # faces that fade out (issue 18): every side is stretched by 1 / the
    # taper's mean weight, so that the weighted volume, and with it the mean
    # density of the undiminished interior, stay those of the untapered box
    taper, floor = float(o["taper"]), float(o["taper_floor"])
    if not (0.0 <= taper <= 0.5) or not (0.0 < floor <= 1.0):
        raise ParameterError(f"make_spiral: need 0 <= taper <= 0.5 and 0 < taper_floor <= 1, "
                             f"got taper={o['taper']!r}, taper_floor={o['taper_floor']!r}")
    box /= taper_mean(taper, floor)
    lo = -0.5 * box
    shape, cell = _grid_shape(box, int(o["cells"]))
    box = np.array(shape) * cell
    lo = -0.5 * box
    y_shock = o["y_shock"] * L
    yc = lo[1] + (np.arange(shape[1]) + 0.5) * cell
    pre = np.broadcast_to((yc < y_shock)[None, :, None], shape)
    if not (0 < pre.mean() < 1):
        raise ParameterError("y_shock must lie inside the box")

    # density: log-normal field, sampled with equal-mass particles
    g = gaussian_field(shape, cell, o["density_slope"], rng)
    if o["centre_field"]:
        g = centred_field(g, o["sigma_post"])
    weight = None
    phases = (o["f_pre"] * mass, (1 - o["f_pre"]) * mass)
    if taper > 0:
        wx, wy, wz = (taper_window(lo[d] + (np.arange(shape[d]) + 0.5) * cell,
                                   lo[d], -lo[d], taper, floor) for d in range(3))
        weight = wx[:, None, None] * wy[None, :, None] * wz[None, None, :]
        # the unweighted field of the stretched box holds each phase at the
        # untapered block's mean density (its share of the block upstream and
        # downstream of y_shock)
        xz = L * o["thickness"] * L
        cells_pre = np.count_nonzero(pre)
        phases = (phases[0] / (xz * (y_shock + 0.5 * L)) * cells_pre * cell ** 3,
                  phases[1] / (xz * (0.5 * L - y_shock)) * (pre.size - cells_pre) * cell ** 3)
    try:
        rho_grid = _lognormal_density(g, pre, cell, phases,
                                      (o["sigma_pre"], o["sigma_post"]),
                                      o["rho_max"] * sinks["rho_crit"], weight)
    except ParameterError as exc:
        raise ParameterError(
            f"make_spiral: {exc} (n = {n}, particle mass {m:.3g} Msun: the density cap "
            f"rho_max x rho_crit falls with the particle mass; use more particles, a "
            f"smaller mass= or particle_mass=)") from None
    if weight is not None:
        # the faces thin the block: as many particles of mass m as the
        # weighted field holds
        n = int(round(rho_grid.sum() * cell ** 3 / m))
        mass = n * m
    pos = _sample_cells(rho_grid, cell, n, rng, lo)
    is_pre = pos[:, 1] < y_shock

    # velocities: circular orbits from the potential, shock jump, turbulence
    vel = _velocities(pos, geo, is_pre)
    turb = np.stack([gaussian_field(shape, cell, o["velocity_slope"], rng)
                     for _ in range(3)])
    vel += o["v_turb"] * KMS * np.column_stack([_interp(turb[d], pos, lo, cell)
                                                for d in range(3)])

    # SPH density and the equilibrium internal energy
    pm = np.full(n, m)
    hfact = params.hydro.hfact
    cell_of = np.minimum(((pos - lo) / cell).astype(int), np.array(shape) - 1)
    rho_guess = rho_grid[tuple(cell_of.T)]
    rho, h, _, _ = sph_density(pos, pm, hfact * (m / rho_guess) ** (1 / 3), hfact=hfact,
                               tol=params.hydro.h_tol)
    uu = cooling.equilibrium_energy(rho)
    state = State(t=0.0, pos=pos, vel=vel, mass=pm, u=uu, h=h,
                  id=np.arange(1, n + 1, dtype=np.int64), rho=rho)

    for key in ("rho_crit", "r_in", "r_out", "r_crit", "min_mass"):
        setattr(params.sinks, key, sinks[key])
    params.sinks.override_factor = float(o["override_factor"])
    params.gravity.sink_softening = sinks["r_in"]
    pk = geo["potential_kwargs"]
    params.extpot.enabled = True
    params.extpot.phase0 = float(pk["phase0"])
    params.extpot.frame = pk["frame"]
    params.extpot.frame_origin = tuple(float(x) for x in pk["frame_origin"])
    params.extpot.frame_velocity = tuple(float(x) for x in pk["frame_velocity"])
    params.extpot.frame_t0 = float(pk["frame_t0"])
    params.output.t_end = float(o["t_end"])
    params.output.dt_out = float(o["dt_out"])
    params.output.seed = int(seed)
    params.output.prefix = "spiral"
    info = _info(o, n, mass, m, L, box, y_shock, geo, sinks, state, is_pre, cooling, seed)
    desc = (f"Spiral-arm patch at R = {o['R0'] / 1000:g} kpc: {n} particles of {m:.3g} Msun "
            f"({mass:.3g} Msun, {box[0]:.0f} x {box[1]:.0f} x {box[2]:.0f} pc), clumpy cooling "
            f"gas entering the arm shock at {geo['v_shock'] / KMS:.1f} km/s; cooling, galactic "
            f"potential, self-gravity, sinks (rho_crit {sinks['n_crit']:.3g} cm^-3, "
            f"r_out {sinks['r_out']:.3g} pc)")
    return Problem(name="spiral", description=desc, state=state, params=params, info=info)


def make_spiral_thesis(seed=1, **options):
    """The thesis-resolution configuration: 0.156 Msun particles, 1.71e6 Msun.

    About 1.1e7 particles in a 250 pc region; the sink parameters then equal
    the thesis ones (r_in 0.1 pc, r_out 0.25 pc, rho_crit 6.8e3 cm^-3, 70
    particles).  For large machines; not run by the tests.
    """
    o = {**THESIS_OPTIONS, "mass": THESIS_REGION_MASS,
         "particle_mass": THESIS_PARTICLE_MASS, "cells": 512, "t_end": 5.0,
         "dt_out": 0.1, **options}
    return make_spiral(None, seed, **o)


def _resolve_counts(n, o):
    mass, m = float(o["mass"]), o["particle_mass"]
    if m is None:
        n = DEFAULTS["n"] if n is None else int(n)
        m = mass / n
    else:
        m = float(m)
        if n is None:
            n = int(round(mass / m))
        else:
            n = int(n)
            mass = n * m
    if n < 100 or not m > 0:
        raise ParameterError(f"make_spiral: need n >= 100 particles of positive mass "
                             f"(got n={n}, m={m})")
    return n, n * m, m


def _velocities(pos, geo, is_pre):
    """Circular velocity of the potential at each galactic position, minus the
    frame velocity; post-shock gas without its normal velocity w.r.t. the arm."""
    X = pos + geo["X0"]
    R = np.hypot(X[:, 0], X[:, 1])
    pot = GalacticPotential(spiral=False)
    vc = pot.circular_speed(R)
    vel = np.column_stack([vc * X[:, 1] / R, -vc * X[:, 0] / R, np.zeros(len(R))])
    vel -= geo["V_frame"]
    vel[~is_pre] -= geo["v_shock"] * geo["normal"]
    return vel


def _info(o, n, mass, m, L, box, y_shock, geo, sinks, state, is_pre, cooling, seed):
    w = state.mass / state.mass.sum()
    vcom = (w[:, None] * state.vel).sum(0)
    T = cooling.temperature(state.u)
    ncm = number_density(state.rho)
    mj = jeans_mass(state.rho, state.u)
    below = state.rho < sinks["rho_crit"]
    k = int(o["n_members"])
    return {
        "scaling": {"length": 1.0, "mass": 1.0, "time": 1.0, "velocity": 1.0,
                    "density": 1.0,
                    "note": "physical code units (pc, Msun, Myr); the region is the thesis "
                            f"region scaled by 1/{THESIS_REGION_MASS / mass:.3g} in mass at "
                            f"{o['density']:g} x its mean density, particles "
                            f"{m / THESIS_PARTICLE_MASS:.3g} x the thesis mass"},
        "seed": int(seed), "n": n, "mass": mass, "particle_mass": m,
        "box": box.tolist(), "side": L, "y_shock": y_shock, "options": dict(o),
        "galactic_potential": geo["potential_kwargs"],
        "geometry": {"R0": o["R0"], "theta0_deg": float(np.degrees(geo["theta0"])),
                     "X0": geo["X0"].tolist(), "v_circ_kms": geo["v_circ"] / KMS,
                     "w_kms": geo["w"] / KMS, "v_shock_kms": geo["v_shock"] / KMS},
        "velocity_vs_com_kms": {
            "pre_vy": float((state.vel[is_pre, 1] - vcom[1]).mean() / KMS),
            "post_vy": float((state.vel[~is_pre, 1] - vcom[1]).mean() / KMS),
            "com": (vcom / KMS).tolist()},
        "sinks": sinks,
        "density": {"n_min": float(ncm.min()), "n_median": float(np.median(ncm)),
                    "n_max": float(ncm.max()),
                    "rho_max_over_crit": float(state.rho.max() / sinks["rho_crit"]),
                    "mass_fraction_n_gt_100": float(w[ncm > 100].sum()),
                    "mass_fraction_warm": float(w[T > 3000].sum()),
                    "mass_fraction_cold": float(w[T < 100].sum())},
        "jeans": {"min_MJ_below_rho_crit": float(mj[below].min()) if below.any() else None,
                  "min_MJ_over_members_m": (float(mj[below].min() / (k * m))
                                            if below.any() else None)},
        "thesis": {"mass": THESIS_REGION_MASS, "size": THESIS_REGION_SIZE,
                   "particle_mass": THESIS_PARTICLE_MASS,
                   "mass_ratio": THESIS_REGION_MASS / mass,
                   "particle_mass_ratio": m / THESIS_PARTICLE_MASS,
                   "n_thesis_equiv": THESIS_REGION_MASS / THESIS_PARTICLE_MASS},
        "rho_uniform_members_in_r_out": float(uniform_sphere_density(k, m, sinks["r_out"])),
    }
