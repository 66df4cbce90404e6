"""Gravity of softened masses: potential and acceleration at any points.

``direct_gravity`` sums every pair exactly (C, OpenMP over targets);
``tree_gravity`` uses the solver's octree (monopole + quadrupole, see
`refsolver.tree.Tree` and docs/solver.md) or, with ``method="direct"``, the
exact sum.  ``softening_zeta`` and ``softening_correction`` give the
adaptive-softening correction terms of Price & Monaghan (2007) used by
`refsolver.physics.Physics` when the softening is the smoothing length.
"""
from __future__ import annotations

import numpy as np

from ._lib import as_f64, as_i64, check, dptr, lib, lptr
from .hydro import sph_forces
from .tree import DEFAULT_LEAF, DEFAULT_THETA, Tree


def direct_gravity(positions, masses, softening=None, *, targets=None,
                   target_softening=None, G=1.0, self_index=None):
    """Potential and acceleration by direct summation.

    Parameters
    ----------
    positions : (N, 3) array_like
        Source positions [length].
    masses : (N,) array_like
        Source masses [mass].
    softening : (N,) array_like or float, optional
        Smoothing length h of each source [length] (cubic spline, support
        2h); 0 means an unsoftened point mass.  Default 0.
    targets : (M, 3) array_like, optional
        Where to evaluate; default the sources themselves, each skipping its
        own term.
    target_softening : (M,) array_like or float, optional
        Softening length of each target; default ``softening`` when the
        targets are the sources, else 0.
    G : float
        Gravitational constant in the units of the inputs (e.g.
        `clustertrace.core.units.G` for pc, Msun, Myr).
    self_index : (M,) array_like of int, optional
        For explicit targets, the source index each target is (its own term is
        skipped), or -1.

    Returns
    -------
    phi : (M,) ndarray
        Potential [G mass / length].
    acc : (M, 3) ndarray
        Acceleration [G mass / length^2].

    Notes
    -----
    A pair softened by h_i and h_j uses the mean of the two kernel laws (the
    one non-zero law if only one is softened), which keeps the pair force
    antisymmetric: total momentum is conserved to round-off.
    """
    pos = as_f64("positions", positions, (None, 3))
    n = pos.shape[0]
    m = as_f64("masses", masses, (n,))
    h = as_f64("softening", np.broadcast_to(0.0 if softening is None else softening,
                                            (n,)), (n,))
    if targets is None:
        tpos, th = pos, h
        skip = np.arange(n, dtype=np.int64)
    else:
        tpos = as_f64("targets", targets, (None, 3))
        nt = tpos.shape[0]
        th = as_f64("target_softening", np.broadcast_to(
            0.0 if target_softening is None else target_softening, (nt,)), (nt,))
        skip = None if self_index is None else as_i64("self_index", self_index, (nt,))
    nt = tpos.shape[0]
    phi = np.empty(nt)
    acc = np.empty((nt, 3))
    check("rs_direct_gravity",
          lib.rs_direct_gravity(n, dptr(pos), dptr(m), dptr(h), nt, dptr(tpos),
                                dptr(th), lptr(skip), float(G), dptr(phi), dptr(acc)))
    return phi, acc


def tree_gravity(positions, masses, softening=None, *, targets=None,
                 target_softening=None, theta=DEFAULT_THETA, G=1.0, method="tree",
                 self_index=None, leaf_size=DEFAULT_LEAF):
    """Potential and acceleration of softened masses, by octree or exactly.

    Parameters
    ----------
    positions : (N, 3) array_like
        Source positions [length].
    masses : (N,) array_like
        Source masses [mass].
    softening : (N,) array_like or float, optional
        Smoothing length h of each source [length] (cubic spline, support
        2h; 0 = point mass).  Default 0.
    targets : (M, 3) array_like, optional
        Evaluation points [length]; default the sources, each skipping its
        own term and softened by its own h.
    target_softening : (M,) array_like or float, optional
        Softening length of each explicit target [length]; default 0.
    theta : float
        Opening angle.  A node (cube side l, centre of mass offset delta from
        the cube centre) acts as a monopole + quadrupole on a group of targets
        only if the distance d from its centre of mass to the group's bounding
        box satisfies d > l/theta + delta, and no target lies within 2h of the
        node's particles; otherwise it is opened (down to softened
        particle-particle terms).  The default 0.7 gives a 99th-percentile
        relative force error below 1e-2 on uniform and Plummer spheres.
    G : float
        Gravitational constant in the units of the inputs (e.g.
        `clustertrace.core.units.G` for pc, Msun, Myr).
    method : {"tree", "direct"}
        ``"direct"`` sums all pairs exactly (`direct_gravity`).
    self_index : (M,) array_like of int, optional
        For explicit targets, the source index each target is (skipped), or -1.
    leaf_size : int
        Tree leaf / target group size (tree method only).

    Returns
    -------
    phi : (M,) ndarray
        Potential [G mass / length].
    acc : (M, 3) ndarray
        Acceleration [G mass / length^2].

    Notes
    -----
    Pair softening is the mean of the two kernel laws, as in `direct_gravity`,
    so the near field agrees with the direct sum to round-off.  Far-field
    terms (accepted multipoles, Newtonian particles) are summed in single
    precision, relative to each target group's centre and in units of the
    root cell and the total mass, where that keeps each separation exact to
    about 1e-6 (docs/solver.md); elsewhere, and for every softened pair, in
    double.  This rounding (~1e-7 relative) is far below the multipole error
    at any useful ``theta`` and does not depend on the position of the origin
    or the units of the inputs.  Tree forces
    are not exactly antisymmetric (a node's multipole acting on a particle is
    not the reverse of that particle acting on the node), so total momentum
    is conserved only to the level of the force error.
    """
    if method == "direct":
        return direct_gravity(positions, masses, softening, targets=targets,
                              target_softening=target_softening, G=G,
                              self_index=self_index)
    if method != "tree":
        raise ValueError(f"method must be 'tree' or 'direct', not {method!r}")
    tree = Tree(positions, masses, softening, leaf_size=leaf_size)
    return tree.gravity(targets, target_softening, theta=theta, G=G,
                        self_index=self_index)


def softening_zeta(tree, positions, masses, h, rho, active=None):
    """The softening-gradient term zeta of Price & Monaghan (2007).

    zeta_i = (dh_i/drho_i) sum_{j != i, r_ij < 2 h_i} m_j dphi(r_ij, h_i)/dh_i,
    with dh/drho = -h / (3 rho) (from h = hfact (m/rho)^(1/3)) and dphi/dh of
    the M4 softening (`refsolver.kernel.soft_dphidh`).  The self term j = i
    is left out, as the potential energy of `refsolver.physics.Physics`
    (sum over pairs, no self-energy) leaves it out; zeta is the h-derivative
    of that energy.  zeta <= 0.

    Parameters
    ----------
    tree : Tree
        Octree over ``positions`` (used for the neighbour search only).
    positions : (N, 3) array_like
        Particle positions [pc] (the tree's sources, original order).
    masses : (N,) array_like
        Masses [Msun].
    h : (N,) array_like
        Smoothing lengths (= softening lengths) [pc].
    rho : (N,) array_like
        SPH densities [Msun/pc^3] (> 0 at the targets).
    active : (K,) array_like of int, optional
        Particles to evaluate (indices); default all.

    Returns
    -------
    (K,) ndarray
        zeta at the active particles [pc^2].

    Notes
    -----
    Evaluated by the C routine ``rs_grav_zeta`` (per-leaf neighbour gather,
    as the density).
    """
    pos = np.asarray(positions, dtype=float)
    n = len(pos)
    h = as_f64("h", h, (n,))
    rho = as_f64("rho", rho, (n,))
    idx = None if active is None else as_i64("active", active, (None,))
    if idx is not None and idx.size == 0:
        return np.zeros(0)
    out = np.zeros(n)
    check("rs_grav_zeta", lib.rs_grav_zeta(tree.handle, 0 if idx is None else idx.size,
                                           lptr(idx), dptr(h), dptr(rho), dptr(out)))
    return out if idx is None else out[idx]


def softening_correction(tree, vel, h, rho, omega, zeta, G, active=None):
    """Acceleration of the adaptive-softening correction terms [pc/Myr^2].

    The zeta terms of Price & Monaghan (2007, MNRAS 374, 1347; also used by
    Phantom, Price et al. 2018):

        a_i = -(G/2) sum_j m_j [zeta_i/Omega_i grad_i W(r_ij, h_i)
                                + zeta_j/Omega_j grad_i W(r_ij, h_j)],

    which makes the softened gravity with h = h(rho) conservative: it
    balances sum_i (dE_pot/dh_i) dh_i/dt, the change of the potential energy
    through the smoothing lengths that the fixed-h forces miss.  The sum has
    the form of the grad-h SPH pressure term with P_i/(Omega_i rho_i^2)
    replaced by G zeta_i / (2 Omega_i), so it is evaluated by
    `refsolver.hydro.sph_forces` with the "pressure" -G zeta rho^2 / 2 >= 0,
    no sound speed and no viscosity, and the sign flipped (the sum is linear
    in the pressure).  Pair terms are antisymmetric and central, so linear
    and angular momentum are conserved as by the hydro forces.

    Parameters
    ----------
    tree : Tree
        Octree over the particles (its softening is set to ``h``).
    vel : (N, 3) array_like
        Velocities [pc/Myr] (only used by the unused div v output).
    h, rho, omega : (N,) array_like
        Smoothing length [pc], density [Msun/pc^3] and grad-h term Omega [1]
        of every particle (stored values for the inactive ones).
    zeta : (N,) array_like
        `softening_zeta` of every particle [pc^2].
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    active : array_like of int or bool, optional
        Targets (as for `sph_forces`); default all.

    Returns
    -------
    (K, 3) ndarray
        Correction acceleration at the targets [pc/Myr^2].
    """
    zero = np.zeros(len(np.asarray(rho)))
    acc, _, _, _ = sph_forces(tree, None, vel, h, rho, omega, zero, zero, alpha=0.0,
                              beta=0.0, active=active, beta_sig=0.0,
                              grav_coef=softening_coefficient(zeta, omega, G))
    return acc


def softening_coefficient(zeta, omega, G):
    """G zeta / (2 Omega), the per-particle factor of the softening correction
    [pc^5 Msun^-1 Myr^-2] (``grav_coef`` of `refsolver.hydro.sph_forces`)."""
    return 0.5 * G * np.asarray(zeta, dtype=float) / np.asarray(omega, dtype=float)
