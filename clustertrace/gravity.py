"""The analysis's one door to the solver's gravity.

Every gravitational sum of the analysis (reservoir binding energies, tidal
forces, the energies of OB-association candidates) goes through this module,
which calls the C routines of :mod:`refsolver` (direct summation and the
octree) and the solver's softening law.  Nothing else in
:mod:`clustertrace` imports :mod:`refsolver` (checked by
tests/test_architecture.py; docs/architecture.md).

Softening is the solver's: a cubic-spline kernel of smoothing length h
(support 2h, thesis eqs. 2.30-2.31); h = 0 means a Newtonian point mass.
Code units: pc, Msun, Myr, G = `clustertrace.core.units.G`.
"""
from __future__ import annotations

import numpy as np

import refsolver

from .core import units as cu

__all__ = ["TREE_THETA", "SERIAL_BELOW", "system_gravity", "potential_energy",
           "inv_r", "force_law"]

#: Opening angle of the analysis's tree sums of potential energy.
TREE_THETA = 0.5

#: Sums over fewer sources than this run on one thread: OpenMP start-up and
#: spinning dominate below a few thousand particles (50 ms per call on a
#: loaded 2-core machine against 0.05 ms single-threaded).
SERIAL_BELOW = 4096


class _one_thread_if_small:
    """Context manager: one OpenMP thread while summing ``n`` < SERIAL_BELOW sources."""

    def __init__(self, n):
        self.serial = n < SERIAL_BELOW
        self.prev = None

    def __enter__(self):
        if self.serial:
            self.prev = refsolver.max_threads()
            refsolver.set_threads(1)

    def __exit__(self, *exc):
        if self.serial:
            refsolver.set_threads(self.prev)
        return False


@cu.code_units(source_pos=cu.LENGTH, source_mass=cu.MASS, source_softening=cu.LENGTH,
               targets=cu.LENGTH, target_softening=cu.LENGTH, G=cu.G_UNIT)
def system_gravity(source_pos, source_mass, source_softening=0.0, *, targets=None,
                   target_softening=None, G=cu.G, method="direct", theta=None):
    """Potential and acceleration of softened masses, exact or by tree.

    Parameters
    ----------
    source_pos : (N, 3) array_like
        Source positions [pc].
    source_mass : (N,) array_like
        Source masses [Msun].
    source_softening : float or (N,) array_like
        Cubic-spline smoothing length of each source [pc] (0 = point mass).
    targets : (M, 3) array_like, optional
        Evaluation points [pc]; default the sources, each skipping itself.
    target_softening : float or (M,) array_like, optional
        Smoothing length of each target [pc].
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    method : {"direct", "tree"}
        ``"direct"``: `refsolver.direct_gravity` (exact C summation);
        ``"tree"``: `refsolver.tree_gravity` (octree, monopole + quadrupole,
        opening angle ``theta``).
    theta : float, optional
        Tree opening angle (``method="tree"`` only); default the solver's
        (`refsolver.tree.DEFAULT_THETA`).

    Returns
    -------
    phi : (M,) ndarray
        Potential [(pc/Myr)^2] (negative; multiply by
        `clustertrace.core.units.POTENTIAL_CGS` for cm^2 s^-2).
    acc : (M, 3) ndarray
        Acceleration [pc Myr^-2].
    """
    if method not in ("direct", "tree"):
        raise ValueError(f"method must be 'direct' or 'tree', not {method!r}")
    src = np.ascontiguousarray(np.asarray(source_pos, float).reshape(-1, 3))
    mass = np.ascontiguousarray(np.broadcast_to(np.asarray(source_mass, float),
                                                (src.shape[0],)))
    soft = np.ascontiguousarray(np.broadcast_to(
        np.asarray(0.0 if source_softening is None else source_softening, float),
        (src.shape[0],)))
    nt = src.shape[0] if targets is None else np.asarray(targets).reshape(-1, 3).shape[0]
    if src.shape[0] == 0 or nt == 0:
        return np.zeros(nt), np.zeros((nt, 3))
    with _one_thread_if_small(src.shape[0]):
        if method == "direct":
            return refsolver.direct_gravity(src, mass, soft, targets=targets,
                                            target_softening=target_softening, G=G)
        kw = {} if theta is None else {"theta": theta}
        return refsolver.tree_gravity(src, mass, soft, targets=targets,
                                      target_softening=target_softening, G=G,
                                      method="tree", **kw)


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, h=cu.LENGTH, G=cu.G_UNIT)
def potential_energy(pos, mass, h=None, *, method="tree", theta=TREE_THETA, G=cu.G):
    """Gravitational potential energy 0.5 sum_i m_i phi_i of a set of particles.

    Parameters
    ----------
    pos : (N, 3) array_like
        Positions [pc].
    mass : (N,) array_like
        Masses [Msun].
    h : (N,) array_like or float, optional
        Softening lengths [pc]; default 0 (point masses).
    method : {"tree", "direct"}
        See `system_gravity`.
    theta : float
        Tree opening angle.
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].

    Returns
    -------
    float
        E_grav [Msun (pc/Myr)^2], <= 0; 0 for fewer than two particles.
    """
    m = np.asarray(mass, dtype=float)
    if m.size < 2:
        return 0.0
    phi, _ = system_gravity(pos, m, 0.0 if h is None else h, G=G, method=method,
                            theta=theta)
    return 0.5 * float(np.dot(m, phi))


@cu.code_units(r=cu.LENGTH, h=cu.LENGTH)
def inv_r(r, h):
    """1/r of point masses, or the solver's softened -phi kernel where h > 0.

    Parameters
    ----------
    r : ndarray
        Separations [pc].
    h : ndarray
        Softening lengths [pc], same shape.

    Returns
    -------
    ndarray
        [pc^-1]; -phi / (G m) of a unit kernel-smoothed mass (7/(5h) at r = 0).
    """
    return _pair_law(r, h, lambda x: 1.0 / x, lambda x, hh: -refsolver.soft_phi(x, hh))


@cu.code_units(r=cu.LENGTH, h=cu.LENGTH)
def force_law(r, h):
    """|acceleration| per unit G m: 1/r^2, or the softened law where h > 0.

    Parameters
    ----------
    r : ndarray
        Separations [pc].
    h : ndarray
        Softening lengths [pc], same shape.

    Returns
    -------
    ndarray
        [pc^-2]; M(<r)/r^2 of a unit kernel-smoothed mass (0 at r = 0).
    """
    return _pair_law(r, h, lambda x: 1.0 / x**2, refsolver.soft_force)


def _pair_law(r, h, point, softened):
    """``point(r)`` where h = 0, ``softened(r, h)`` where h > 0 (elementwise)."""
    r = np.asarray(r, dtype=float)
    h = np.broadcast_to(np.asarray(h, dtype=float), r.shape)
    out = np.empty_like(r)
    soft = h > 0
    with np.errstate(divide="ignore"):
        out[~soft] = point(r[~soft])
    if soft.any():
        out[soft] = softened(r[soft], h[soft])
    return out
