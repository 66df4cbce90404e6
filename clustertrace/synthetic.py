"""Synthetic sink populations and a small direct N-body integrator.

These generators make the known-answer tests of the cluster finder and the
tracer (thesis chapter 4) and are meant to be reused by later tests.  All
inputs and outputs are in code units (pc, Msun, Myr; velocities in pc/Myr);
every generator takes a ``seed`` and is deterministic.

Functions
---------
plummer_sphere
    Positions and isotropic virial velocities of a (truncated) Plummer sphere.
uniform_field
    Sinks spread uniformly in a box.
filament
    Sinks spread uniformly in a long thin cylinder.
plummer_potential
    The analytic Plummer potential (to check that a sphere is deep enough).
nbody_leapfrog
    Softened direct-summation kick-drift-kick integrator (numpy vectorised).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from .core import units as cu

__all__ = ["SinkSet", "plummer_sphere", "uniform_field", "filament", "clumpy_population",
           "plummer_potential", "nbody_leapfrog", "concat"]


@dataclass
class SinkSet:
    """A set of synthetic sinks (code units).

    Attributes
    ----------
    pos : ndarray, shape (N, 3)
        Positions [pc].
    vel : ndarray, shape (N, 3)
        Velocities [pc/Myr].
    mass : ndarray, shape (N,)
        Masses [Msun].
    tag : ndarray of int, shape (N,)
        Which component each sink was drawn from (-1 for a field population,
        otherwise the number given to the generator); the ground truth of the
        known-answer tests.
    """

    pos: np.ndarray
    vel: np.ndarray
    mass: np.ndarray
    tag: np.ndarray

    def __len__(self):
        return len(self.mass)

    def sinks(self, ids=None):
        """Columns for `clustertrace.Snapshot` (``id``, ``pos``, ``vel``, ``mass``)."""
        ids = np.arange(len(self), dtype=np.int64) if ids is None else np.asarray(ids, np.int64)
        return {"id": ids, "pos": self.pos, "vel": self.vel, "mass": self.mass}


def concat(*sets: SinkSet) -> SinkSet:
    """Join several `SinkSet` into one (order kept)."""
    return SinkSet(np.vstack([s.pos for s in sets]), np.vstack([s.vel for s in sets]),
                   np.concatenate([s.mass for s in sets]),
                   np.concatenate([s.tag for s in sets]))


def _unit_vectors(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


@cu.code_units(r=cu.LENGTH, mass=cu.MASS, a=cu.LENGTH)
def plummer_potential(r, mass, a):
    """Plummer potential -G M / sqrt(r^2 + a^2).

    Parameters
    ----------
    r : float or ndarray
        Radius [pc].
    mass : float
        Total mass [Msun].
    a : float
        Plummer scale radius [pc].

    Returns
    -------
    ndarray
        Potential [(pc/Myr)^2]; multiply by `clustertrace.core.units.POTENTIAL_CGS`
        for cm^2 s^-2.
    """
    return -cu.G * mass / np.sqrt(np.asarray(r, float) ** 2 + a * a)


@cu.code_units(mass=cu.MASS, a=cu.LENGTH, centre=cu.LENGTH, bulk_velocity=cu.VELOCITY)
def plummer_sphere(n, mass, a, *, centre=(0.0, 0.0, 0.0), bulk_velocity=(0.0, 0.0, 0.0),
                   r_max=5.0, virial=True, mass_spread=0.0, tag=0, seed=0):
    """Draw a Plummer sphere of sinks.

    Parameters
    ----------
    n : int
        Number of sinks.
    mass : float
        Total mass [Msun], shared equally unless ``mass_spread`` > 0.
    a : float
        Plummer scale radius [pc].
    centre, bulk_velocity : sequence of 3 floats
        Centre [pc] and velocity of the whole sphere [pc/Myr].
    r_max : float
        Truncation radius in units of ``a`` (radii are drawn from the Plummer
        cumulative mass profile restricted to r < r_max a).
    virial : bool
        If True, velocities are drawn from the isotropic Plummer distribution
        function (rejection sampling, Aarseth, Henon & Wielen 1974), so the
        sphere is in virial equilibrium; otherwise all internal velocities
        are zero.
    mass_spread : float
        Standard deviation of ln(m) about equal masses (0 for equal masses);
        masses are renormalised to sum to ``mass``.
    tag : int
        Ground-truth label stored in `SinkSet.tag`.
    seed : int
        Seed of `numpy.random.default_rng`.

    Returns
    -------
    SinkSet
        Positions [pc], velocities [pc/Myr], masses [Msun].
    """
    rng = np.random.default_rng(seed)
    n = int(n)
    xmax = r_max ** 3 / (1.0 + r_max ** 2) ** 1.5      # mass fraction within r_max a
    x = rng.uniform(0.0, xmax, n)
    r = a / np.sqrt(x ** (-2.0 / 3.0) - 1.0)
    pos = r[:, None] * _unit_vectors(rng, n)
    vel = np.zeros((n, 3))
    if virial:
        # q = v / v_esc with g(q) ~ q^2 (1 - q^2)^3.5, max 0.1 at q^2 = 2/9
        q = np.empty(n)
        todo = np.arange(n)
        while len(todo):
            qq = rng.uniform(0, 1, len(todo))
            yy = rng.uniform(0, 0.1, len(todo))
            ok = yy < qq ** 2 * (1 - qq ** 2) ** 3.5
            q[todo[ok]] = qq[ok]
            todo = todo[~ok]
        vesc = np.sqrt(2.0 * cu.G * mass / np.sqrt(r ** 2 + a ** 2))
        vel = (q * vesc)[:, None] * _unit_vectors(rng, n)
    m = np.full(n, mass / n)
    if mass_spread > 0:
        m = np.exp(rng.normal(0.0, mass_spread, n))
        m *= mass / m.sum()
    # put the sampled sphere's own centre of mass (and momentum) where asked
    pos -= np.average(pos, axis=0, weights=m)
    vel -= np.average(vel, axis=0, weights=m)
    pos += np.asarray(centre, float)
    vel += np.asarray(bulk_velocity, float)
    return SinkSet(pos, vel, m, np.full(n, int(tag)))


@cu.code_units(box=cu.LENGTH, mass=cu.MASS, sigma_v=cu.VELOCITY, origin=cu.LENGTH)
def uniform_field(n, box, *, mass=1.0, sigma_v=0.0, origin=(0.0, 0.0, 0.0), tag=-1, seed=0):
    """Sinks spread uniformly in a cube.

    Parameters
    ----------
    n : int
        Number of sinks.
    box : float
        Side of the cube [pc].
    mass : float
        Mass of each sink [Msun].
    sigma_v : float
        One-dimensional Gaussian velocity dispersion [pc/Myr].
    origin : sequence of 3 floats
        Lower corner of the cube [pc].
    tag : int
        Ground-truth label (-1: not a cluster).
    seed : int
        Seed of `numpy.random.default_rng`.

    Returns
    -------
    SinkSet
    """
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, box, (int(n), 3)) + np.asarray(origin, float)
    vel = rng.normal(0.0, sigma_v, (int(n), 3)) if sigma_v > 0 else np.zeros((int(n), 3))
    return SinkSet(pos, vel, np.full(int(n), float(mass)), np.full(int(n), int(tag)))


@cu.code_units(length=cu.LENGTH, radius=cu.LENGTH, mass=cu.MASS, sigma_v=cu.VELOCITY,
               centre=cu.LENGTH)
def filament(n, length, radius, *, mass=1.0, sigma_v=0.0, centre=(0.0, 0.0, 0.0),
             axis=(1.0, 0.0, 0.0), tag=-1, seed=0):
    """Sinks spread uniformly in a cylinder (a filament).

    Parameters
    ----------
    n : int
        Number of sinks.
    length : float
        Length of the cylinder [pc].
    radius : float
        Radius of the cylinder [pc].
    mass : float
        Mass of each sink [Msun].
    sigma_v : float
        One-dimensional Gaussian velocity dispersion [pc/Myr].
    centre, axis : sequence of 3 floats
        Centre of the cylinder [pc] and direction of its axis.
    tag : int
        Ground-truth label (-1 by default: a filament is not a cluster).
    seed : int
        Seed of `numpy.random.default_rng`.

    Returns
    -------
    SinkSet
        The number density is ``n / (pi radius^2 length)`` [pc^-3].
    """
    rng = np.random.default_rng(seed)
    n = int(n)
    ax = np.asarray(axis, float)
    ax /= np.linalg.norm(ax)
    # two unit vectors perpendicular to the axis
    helper = np.array([0.0, 0.0, 1.0]) if abs(ax[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(ax, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ax, e1)
    s = rng.uniform(-0.5 * length, 0.5 * length, n)
    rr = radius * np.sqrt(rng.uniform(0, 1, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    pos = (np.asarray(centre, float) + s[:, None] * ax
           + (rr * np.cos(ph))[:, None] * e1 + (rr * np.sin(ph))[:, None] * e2)
    vel = rng.normal(0.0, sigma_v, (n, 3)) if sigma_v > 0 else np.zeros((n, 3))
    return SinkSet(pos, vel, np.full(n, float(mass)), np.full(n, int(tag)))


@cu.code_units(sink_mass=cu.MASS, a=cu.LENGTH, spacing=cu.LENGTH, field_mass=cu.MASS)
def clumpy_population(n, *, clump_size=50, clump_fraction=0.6, sink_mass=10.0,
                      a=0.05, spacing=5.0, field_mass=1.0, seed=0):
    """Many Plummer clumps in a uniform field, at a density independent of n.

    The fixed clustering pattern of the benchmark and of the thesis-scale
    tests: ``clump_fraction * n`` sinks in clumps of ``clump_size`` (Plummer,
    scale radius ``a``, virial velocities) whose centres are uniform in a cube
    of side ``spacing * K**(1/3)`` (K clumps, so one clump per ``spacing**3``
    on average), the other sinks uniform in the same cube.

    Parameters
    ----------
    n : int
        Total number of sinks.
    clump_size : int
        Sinks per clump.
    clump_fraction : float
        Fraction of the sinks in clumps.
    sink_mass : float
        Mass of a clump sink [Msun].
    a : float
        Plummer scale radius of the clumps [pc].
    spacing : float
        Mean distance between clump centres [pc].
    field_mass : float
        Mass of a field sink [Msun].
    seed : int
        Seed of `numpy.random.default_rng`.

    Returns
    -------
    SinkSet
        ``tag`` is the clump number, -1 for the field.
    """
    rng = np.random.default_rng(seed)
    k = max(1, int(round(clump_fraction * n / clump_size)))
    k = min(k, n // clump_size)
    side = spacing * k ** (1.0 / 3.0)
    centres = rng.uniform(0.0, side, (k, 3))
    sets = [plummer_sphere(clump_size, clump_size * sink_mass, a, centre=centres[c],
                           tag=c, seed=int(rng.integers(2 ** 31)))
            for c in range(k)]
    nf = n - k * clump_size
    sets.append(uniform_field(nf, side, mass=field_mass, sigma_v=1.0,
                              seed=int(rng.integers(2 ** 31))))
    return concat(*sets)


def _accelerations(pos, mass, soft2):
    """a_i = G sum_j m_j (x_j - x_i) / (r_ij^2 + s^2)^1.5, as one matrix product."""
    r2 = cdist(pos, pos, "sqeuclidean") + soft2
    np.fill_diagonal(r2, np.inf)          # no self-force, even unsoftened
    w = mass[None, :] / (r2 * np.sqrt(r2))
    return cu.G * (w @ pos - w.sum(axis=1)[:, None] * pos)


@cu.code_units(pos=cu.LENGTH, vel=cu.VELOCITY, mass=cu.MASS, t_end=cu.TIME, dt=cu.TIME,
               softening=cu.LENGTH, out_times=cu.TIME)
def nbody_leapfrog(pos, vel, mass, *, t_end, dt, softening=0.01, n_out=None,
                   out_times=None):
    """Integrate a self-gravitating set of point masses (direct summation).

    Kick-drift-kick leapfrog with Plummer softening, all pairs at every step
    (O(N^2) memory and time: for the few hundred bodies of the tests).

    Parameters
    ----------
    pos, vel : ndarray, shape (N, 3)
        Initial positions [pc] and velocities [pc/Myr].
    mass : ndarray, shape (N,)
        Masses [Msun].
    t_end : float
        End time [Myr] (the start is t = 0).
    dt : float
        Time step [Myr].
    softening : float
        Plummer softening length [pc].
    n_out : int, optional
        Number of equally spaced outputs from 0 to ``t_end`` (inclusive).
    out_times : array_like, optional
        Output times [Myr] instead of ``n_out``; each is rounded to the
        nearest step.

    Returns
    -------
    times : ndarray, shape (K,)
        Output times [Myr].
    positions, velocities : ndarray, shape (K, N, 3)
        State at each output [pc, pc/Myr].
    """
    pos = np.array(pos, float)
    vel = np.array(vel, float)
    mass = np.asarray(mass, float)
    nsteps = int(round(t_end / dt))
    if out_times is None:
        n_out = 2 if n_out is None else int(n_out)
        out_steps = np.unique(np.round(np.linspace(0, nsteps, n_out)).astype(int))
    else:
        out_steps = np.unique(np.round(np.asarray(out_times, float) / dt).astype(int))
    soft2 = float(softening) ** 2
    acc = _accelerations(pos, mass, soft2)
    out_pos, out_vel = [], []
    want = set(out_steps.tolist())
    for step in range(nsteps + 1):
        if step in want:
            out_pos.append(pos.copy())
            out_vel.append(vel.copy())
        if step == nsteps:
            break
        vel += 0.5 * dt * acc
        pos += dt * vel
        acc = _accelerations(pos, mass, soft2)
        vel += 0.5 * dt * acc
    return out_steps * dt, np.array(out_pos), np.array(out_vel)
