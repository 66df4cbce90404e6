"""Analytic particle samples for the chapter 5-6 analysis tests (seeded, numpy only)."""
import numpy as np

from clustertrace.core import units as cu


def unit_vectors(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def uniform_sphere(rng, n, radius=1.0):
    """Positions uniform in a sphere of ``radius``."""
    r = radius * rng.random(n) ** (1.0 / 3.0)
    return r[:, None] * unit_vectors(rng, n)


def plummer(rng, n, a=1.0, mass=1.0, velocities=True, G=cu.G):
    """Plummer sphere (untruncated): positions, and optionally isotropic Gaussian
    velocities with the Jeans dispersion sigma^2 = G M / (6 sqrt(r^2 + a^2)),
    which makes the sphere virialised on average (2K = |W|)."""
    x = rng.random(n)
    r = a / np.sqrt(x ** (-2.0 / 3.0) - 1.0)
    pos = r[:, None] * unit_vectors(rng, n)
    if not velocities:
        return pos
    sig = np.sqrt(G * mass / (6.0 * np.sqrt(r**2 + a**2)))
    vel = rng.normal(size=(n, 3)) * sig[:, None]
    return pos, vel


def rotation_matrix(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def ellipsoid(rng, n, axes=(3.0, 2.0, 1.0), rotate=False):
    """Homogeneous ellipsoid with the given semi-axes, optionally randomly rotated."""
    p = uniform_sphere(rng, n) * np.asarray(axes, dtype=float)
    if rotate:
        p = p @ rotation_matrix(rng).T
    return p


def plummer_hmr(a=1.0):
    """Analytic half-mass radius of a Plummer sphere, a / sqrt(2^(2/3) - 1) = 1.3048 a."""
    return a / np.sqrt(2.0 ** (2.0 / 3.0) - 1.0)


def plummer_slope_fit(a=1.0, mass_range=(0.1, 0.9), n=200001):
    """Least-squares log-log slope of M(<r) of a Plummer sphere over the mass
    fractions in ``mass_range``, points uniform in mass fraction (as equal-mass
    particles are) -- the analytic target of `enclosed_mass_slope`."""
    q = np.linspace(mass_range[0], mass_range[1], n)
    r = a / np.sqrt(q ** (-2.0 / 3.0) - 1.0)
    return float(np.polyfit(np.log10(r), np.log10(q), 1)[0])
