"""Test fixture: a small reference-solver run in which several sinks form and accrete.

A cold, turbulent, self-gravitating isothermal sphere (the set-up of Bate,
Bonnell & Bromm 2003, scaled down): a uniform glass sphere of mass ``mass``
and radius ``radius`` with a seeded Gaussian random velocity field of power
spectrum |v_k|^2 ~ k^-4 (wavenumbers ``kmin``..``kmax`` of the sphere's
box), scaled to E_kin = ``alpha_vir`` |E_grav| / 2.  The turbulence makes
filaments and cores; sinks (`refsolver.sinks.SinkModule`) form in them and
accrete, several of them in groups whose accretion radii overlap, which is
what makes the accretion history hard to reconstruct from snapshots alone.
The run writes many snapshots (fine cadence) in our format, each with the
exact event log of its interval: the answer against which
`clustertrace.reconstruct_validation.validate_reconstruction` scores the
reconstruction (issue #6; tests/test_reconstruct_solver.py,
benchmarks/bench_reconstruction.py).

Code units: pc, Msun, Myr (G = `clustertrace.core.units.G`).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from clustertrace.core import units as cu

__all__ = ["turbulent_velocity", "turbulent_sphere", "sink_run_params", "write_sink_series"]


def turbulent_velocity(pos, seed=1, *, slope=-4.0, kmin=1, kmax=8, ngrid=32, box=None):
    """A seeded Gaussian random velocity field sampled at ``pos``.

    Each Cartesian component is an independent Gaussian random field on a
    periodic ``ngrid``^3 grid of side ``box`` with amplitude |v_k| ~ k^(slope/2)
    (so |v_k|^2 ~ k^slope) for integer wavenumbers ``kmin <= |k| <= kmax`` (in
    units of 2 pi / box) and 0 elsewhere; the grid values are interpolated
    trilinearly to the positions.  Not normalised (see `turbulent_sphere`).

    Parameters
    ----------
    pos : (N, 3) ndarray
        Positions [pc].
    seed : int
        Seed of the Fourier amplitudes.
    slope : float
        Power-spectrum index of |v_k|^2 [1] (-4: Burgers-like, Bate et al. 2003).
    kmin, kmax : int
        Wavenumber range [2 pi / box].
    ngrid : int
        Grid cells per side.
    box : float, optional
        Grid side [pc]; default 2.2 max|pos|.

    Returns
    -------
    (N, 3) ndarray
        Velocities [arbitrary scale].
    """
    pos = np.asarray(pos, float)
    rng = np.random.default_rng(seed)
    L = float(box) if box is not None else 2.2 * float(np.abs(pos).max())
    k1 = np.fft.fftfreq(ngrid, d=1.0 / ngrid)
    kx, ky, kz = np.meshgrid(k1, k1, k1, indexing="ij")
    k = np.sqrt(kx**2 + ky**2 + kz**2)
    band = (k >= kmin) & (k <= kmax) & (k > 0)
    amp = np.zeros_like(k)
    amp[band] = k[band] ** (0.5 * slope)
    grid = np.stack([np.real(np.fft.ifftn(amp * (rng.normal(size=k.shape)
                                                 + 1j * rng.normal(size=k.shape))))
                     for _ in range(3)], axis=-1)
    x = (pos / L + 0.5) * ngrid
    i0 = np.floor(x).astype(np.int64)
    f = x - i0
    out = np.zeros((len(pos), 3))
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = ((f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
                     * (f[:, 2] if dz else 1 - f[:, 2]))
                out += w[:, None] * grid[(i0[:, 0] + dx) % ngrid, (i0[:, 1] + dy) % ngrid,
                                         (i0[:, 2] + dz) % ngrid]
    return out


def turbulent_sphere(n=2500, *, mass=50.0, radius=0.3, alpha_vir=1.0, cs=0.1, seed=1,
                     slope=-4.0, kmin=1, kmax=8):
    """Initial state of the cold turbulent sphere.

    Parameters
    ----------
    n : int
        Gas particles (equal masses ``mass / n``, ids 1..n).
    mass : float
        Total mass [Msun].
    radius : float
        Radius [pc] (a uniform glass sphere, `refsolver.distributions.uniform_sphere`).
    alpha_vir : float
        Virial parameter 2 E_kin / |E_grav| [1], with E_grav = -3/5 G M^2 / R.
    cs : float
        Isothermal sound speed [pc/Myr]; u = 3/2 cs^2 (stored for the creation
        energies of an isothermal run use 3/2 P/rho anyway).
    seed : int
        Seed of the glass and of the velocity field.
    slope, kmin, kmax
        Velocity spectrum (`turbulent_velocity`).

    Returns
    -------
    state : refsolver.state.State
    info : dict
        ``rho0`` [Msun/pc^3], ``t_ff`` [Myr] (of the uniform sphere),
        ``alpha_th`` = E_th / |E_grav| [1], ``m_gas`` [Msun], ``h0`` [pc].
    """
    from refsolver.distributions import uniform_sphere
    from refsolver.state import State

    pos = uniform_sphere(n, radius, seed)
    pos = pos - pos.mean(axis=0)
    vel = turbulent_velocity(pos, seed, slope=slope, kmin=kmin, kmax=kmax)
    vel -= vel.mean(axis=0)
    m = mass / n
    e_grav = 0.6 * cu.G * mass**2 / radius
    vel *= math.sqrt(0.5 * alpha_vir * e_grav / (0.5 * m * float((vel**2).sum())))
    rho0 = mass / (4.0 / 3.0 * math.pi * radius**3)
    h0 = 1.2 * (m / rho0) ** (1.0 / 3.0)
    state = State(t=0.0, pos=pos, vel=vel, mass=np.full(n, m), u=np.full(n, 1.5 * cs**2),
                  h=np.full(n, h0), id=np.arange(1, n + 1, dtype=np.int64))
    t_ff = math.sqrt(3.0 * math.pi / (32.0 * cu.G * rho0))
    info = {"rho0": rho0, "t_ff": t_ff, "alpha_th": 1.5 * mass * cs**2 / e_grav,
            "alpha_vir": alpha_vir, "m_gas": m, "h0": h0, "n": n, "mass": mass,
            "radius": radius, "cs": cs, "seed": seed}
    return state, info


def sink_run_params(info, *, t_end=1.4, n_out=64, rho_crit=30.0, r_out=0.03,
                    r_in_frac=0.4, sink_softening=0.005):
    """Run parameters for `turbulent_sphere`: isothermal, tree gravity, sinks.

    Parameters
    ----------
    info : dict
        From `turbulent_sphere`.
    t_end : float
        End time [t_ff].
    n_out : int
        Snapshots after the initial one (dt_out = t_end / n_out).
    rho_crit : float
        Sink creation density [initial density rho0].
    r_out : float
        Outer accretion radius, also r_crit [pc]; should exceed 2 h at
        rho_crit (the creation condition 2h < r_out).
    r_in_frac : float
        r_in / r_out [1].
    sink_softening : float
        Sink gravitational softening [pc].

    Returns
    -------
    refsolver.params.SimParams
    """
    from refsolver.params import SimParams

    p = SimParams()
    p.hydro.eos = "isothermal"
    p.hydro.cs_iso = float(info["cs"])
    p.gravity.sink_softening = float(sink_softening)
    p.sinks.enabled = True
    p.sinks.rho_crit = float(rho_crit * info["rho0"])
    p.sinks.r_out = float(r_out)
    p.sinks.r_in = float(r_in_frac * r_out)
    p.sinks.r_crit = float(r_out)
    p.output.t_end = float(t_end * info["t_ff"])
    p.output.dt_out = float(t_end * info["t_ff"] / n_out)
    p.output.seed = int(info["seed"])
    p.integrator.dt_max = p.output.dt_out
    return p


def write_sink_series(folder, *, n=2500, seed=1, t_end=1.3, n_out=64, progress=False,
                      sphere=None, params=None):
    """Run the turbulent sphere with sinks and write its snapshots into ``folder``.

    The sink module and its timestep limiter are passed to
    `refsolver.simulation.run` explicitly (``thermal="pressure"``: the
    isothermal creation energies), so the run does not depend on the
    driver adding them.

    Parameters
    ----------
    folder : str or os.PathLike
        Output folder (existing snapshots are replaced).
    n, seed : int
        Particles and seed of `turbulent_sphere`.
    t_end : float
        End time [t_ff].
    n_out : int
        Snapshots after the initial one.
    progress : bool
        Progress bar on stderr.
    sphere : dict, optional
        Other keyword arguments of `turbulent_sphere`.
    params : dict, optional
        Other keyword arguments of `sink_run_params`.

    Returns
    -------
    result : refsolver.simulation.RunResult
    info : dict
        `turbulent_sphere`'s info plus ``dt_out`` [Myr], ``params`` (the
        sinks section), ``sink_stats`` (creation test counters) and
        ``cpu_s`` (process time of the run [s]).
    """
    import time

    from refsolver.simulation import run
    from refsolver.sinks import SinkModule, sink_timestep_limit

    state, info = turbulent_sphere(n, seed=seed, **(sphere or {}))
    p = sink_run_params(info, t_end=t_end, n_out=n_out, **(params or {}))
    module = SinkModule(p.sinks, p.gravity.G, thermal="pressure")
    cpu0 = time.process_time()
    res = run(state, p, folder, hooks=[module],
              dt_limiters=[functools.partial(sink_timestep_limit, params=p)],
              overwrite=True, progress=progress, energies=False)
    info = dict(info, dt_out=p.output.dt_out, params=p.to_dict()["sinks"],
                sink_stats=dict(module.stats), cpu_s=time.process_time() - cpu0)
    return res, info
