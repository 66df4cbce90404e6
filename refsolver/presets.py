"""Named parameter sets: the thesis run (Bonnell et al. 2013 "Gravity" run,
thesis 3.2 and 5.1.2) and the helpers that derive its sink densities.

The sink creation density of the thesis run is the density of 70 particles
of 0.156 Msun spread uniformly within the outer accretion radius,
rho_crit = 70 m / (4/3 pi r_out^3) (thesis 5.1.2).  Number densities quoted
in cm^-3 count one hydrogen mass per particle, n = rho / m_H (the convention
that reproduces the thesis numbers; `clustertrace.core.units.number_density_cgs`).

Measured (tests/test_presets.py): within r_out = 0.25 pc,
rho = 166.85 Msun pc^-3 = 1.129e-20 g cm^-3, n = 6.75e3 cm^-3 (thesis:
6.8e3); within r_in = 0.1 pc, n = 1.05e5 cm^-3.  The thesis prints 1.1e6
for the latter; 70 particles of 0.156 Msun within 0.1 pc give 1.05e5
(the ratio of the two densities is (0.25/0.1)^3 = 15.6, not 163), so the
printed exponent is taken to be a typo.  See docs/sinks.md.
"""
from __future__ import annotations

import numpy as np

from clustertrace.core import units as cu

from .params import SimParams

__all__ = ["THESIS_PARTICLE_MASS", "THESIS_N_MEMBERS", "THESIS_R_IN", "THESIS_R_OUT",
           "THESIS_T_END", "uniform_sphere_density", "number_density", "jeans_mass",
           "hfact_for_neighbours", "thesis_sink_densities", "thesis_params",
           "thesis_jeans_ratio"]

#: Gas particle mass of the thesis run [Msun] (thesis 3.2: 40 Msun split 256
#: times; 5.1.2: "the gas particle mass is 0.156 Msun").
THESIS_PARTICLE_MASS = 0.156
#: Particles in a new sink / neighbours of the kernel (thesis 2.7, 5.1.2).
THESIS_N_MEMBERS = 70
#: Inner and outer accretion radii of the thesis run [pc] (thesis 5.1.2).
THESIS_R_IN = 0.1
THESIS_R_OUT = 0.25
#: Duration of the Gravity run [Myr] (thesis 3.2: 350 Myr + "a further 5 Myr").
THESIS_T_END = 5.0


def uniform_sphere_density(n_particles, particle_mass, radius):
    """Density of ``n_particles`` of ``particle_mass`` spread uniformly in a sphere.

    Parameters
    ----------
    n_particles : float
        Number of particles.
    particle_mass : float
        Particle mass [Msun].
    radius : float or array_like
        Sphere radius [pc].

    Returns
    -------
    float or ndarray
        rho = n m / (4/3 pi r^3) [Msun pc^-3].
    """
    return n_particles * particle_mass / (4.0 / 3.0 * np.pi * np.asarray(radius) ** 3)


def number_density(rho, mu=1.0):
    """Number density n = rho / (mu m_H) [cm^-3] of a density [Msun pc^-3].

    ``mu = 1`` (default) is the convention of the thesis numbers (5.1.2).
    """
    return cu.number_density_cgs(rho, mu=mu)


def jeans_mass(rho, u, gamma=5.0 / 3.0, G=cu.G):
    """Jeans mass M_J = (pi^(5/2) / 6) c^3 / (G^(3/2) rho^(1/2)) [Msun].

    Parameters
    ----------
    rho : float or array_like
        Density [Msun pc^-3].
    u : float or array_like
        Specific internal energy [(pc/Myr)^2]; the isothermal sound speed is
        c^2 = (gamma - 1) u (the gas cools on a time short compared with the
        collapse, so the isothermal value is the relevant one).
    gamma : float
        Adiabatic index.
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].

    Returns
    -------
    float or ndarray
        M_J [Msun] (the mass of a sphere of diameter the Jeans length).
    """
    c = np.sqrt((gamma - 1.0) * np.asarray(u, dtype=float))
    return np.pi ** 2.5 / 6.0 * c ** 3 / (G ** 1.5 * np.sqrt(np.asarray(rho, dtype=float)))


def hfact_for_neighbours(n_neigh):
    """hfact giving ``n_neigh`` particles within 2h of a uniform distribution.

    N = (4/3) pi (2 hfact)^3, so hfact = (3 N / (32 pi))^(1/3)
    (58 neighbours for hfact = 1.2; 70 for 1.278).
    """
    return float((3.0 * n_neigh / (32.0 * np.pi)) ** (1.0 / 3.0))


def thesis_sink_densities(particle_mass=THESIS_PARTICLE_MASS, n_members=THESIS_N_MEMBERS,
                          r_in=THESIS_R_IN, r_out=THESIS_R_OUT):
    """The sink densities of thesis 5.1.2: n_members particles within r_out, r_in.

    Parameters
    ----------
    particle_mass : float
        Gas particle mass [Msun].
    n_members : int
        Particles per sink.
    r_in, r_out : float
        Inner and outer accretion radii [pc].

    Returns
    -------
    dict
        ``rho_out``, ``rho_in`` [Msun pc^-3] and ``n_out``, ``n_in`` [cm^-3,
        n = rho/m_H]: the densities within r_out (the creation threshold)
        and within r_in.
    """
    rho_out = float(uniform_sphere_density(n_members, particle_mass, r_out))
    rho_in = float(uniform_sphere_density(n_members, particle_mass, r_in))
    return {"rho_out": rho_out, "rho_in": rho_in,
            "n_out": float(number_density(rho_out)), "n_in": float(number_density(rho_in))}


def thesis_params(particle_mass=THESIS_PARTICLE_MASS, n_members=THESIS_N_MEMBERS) -> SimParams:
    """Parameters of the thesis run (Bonnell et al. 2013 Gravity run).

    Parameters
    ----------
    particle_mass : float
        Gas particle mass [Msun] that the sink threshold refers to (thesis:
        0.156).
    n_members : int
        Particles per new sink and neighbours per kernel (thesis: 70).

    Returns
    -------
    SimParams
        Each value's source is given in the code (thesis section numbers).
    """
    p = SimParams()
    # -- gas: sphNG as described in thesis chapter 2
    p.hydro.eos = "adiabatic"                 # thesis 2.5, eq. 2.39 (and 3.3: u evolved)
    p.hydro.gamma = 5.0 / 3.0                 # thesis 2.5 (monatomic ideal gas)
    p.hydro.alpha, p.hydro.beta = 1.0, 2.0    # thesis 2.4.2: Monaghan & Gingold (1983)
    p.hydro.hfact = hfact_for_neighbours(n_members)  # thesis 2.7: 70 kernel neighbours
    # -- self-gravity, tree (thesis 2.4.3 and 3.2: the Gravity run has self-gravity)
    p.gravity.enabled = True
    # gravity.sink_softening: not stated in the thesis; the solver default is kept.
    # -- integration: RKF2 with individual timesteps (thesis 2.6.2)
    p.integrator.scheme = "rkf2"
    p.integrator.individual = True
    # -- sinks (thesis 2.7 and 5.1.2)
    dens = thesis_sink_densities(particle_mass, n_members)
    p.sinks.enabled = True
    p.sinks.r_in = THESIS_R_IN                # thesis 5.1.2: inner accretion radius
    p.sinks.r_out = THESIS_R_OUT              # thesis 5.1.2: outer accretion radius
    p.sinks.r_crit = THESIS_R_OUT             # thesis 2.7.2: r_crit "usually the same" as r_out
    p.sinks.rho_crit = dens["rho_out"]        # thesis 5.1.2: 70 particles within r_out
    p.sinks.min_mass = n_members * particle_mass  # thesis 5.1.2: 70 particles (10.9 Msun)
    # -- cooling: Koyama & Inutsuka (2002), thesis 3.3; t_exp keeps the documented
    #    default 118400 K (docs/cooling.md; the thesis prints 114800)
    p.cooling.enabled = True
    p.cooling.heating = 2.0e-26               # thesis 3.3: Gamma of KI02
    # -- galactic potential: disc + halo + spiral (thesis 3.1)
    p.extpot.enabled = True
    # -- duration of the Gravity run (thesis 3.2)
    p.output.t_end = THESIS_T_END
    return p


def thesis_jeans_ratio(cooling=None, params=None):
    """Jeans mass at the thesis creation threshold over the minimum sink mass.

    M_J(rho_crit, u_eq(rho_crit)) / (70 m) with u_eq the Koyama & Inutsuka
    equilibrium energy at rho_crit: how well the thesis run resolves the
    Jeans mass at the density where sinks may form.  Used to scale the sink
    parameters of lower-resolution problems (`refsolver.spiral`).

    Parameters
    ----------
    cooling : refsolver.cooling.KoyamaInutsukaCooling, optional
        Default: built from ``params.cooling``.
    params : SimParams, optional
        Default `thesis_params()`.

    Returns
    -------
    float
        The ratio [1] (about 2.2 with the default cooling constants).
    """
    from .cooling import KoyamaInutsukaCooling

    params = thesis_params() if params is None else params
    if cooling is None:
        cooling = KoyamaInutsukaCooling.from_params(params)
    rho = params.sinks.rho_crit
    mj = jeans_mass(rho, cooling.equilibrium_energy(rho)[0], params.hydro.gamma)
    return float(mj / params.sinks.min_mass)
