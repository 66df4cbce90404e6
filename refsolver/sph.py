"""SPH density with the grad-h formalism (thesis 2.3, 2.4.1), in C.

``sph_density`` solves h_i = hfact (m_i / rho_i)^(1/3) together with the
density summation rho_i = sum_j m_j W(r_ij, h_i) per particle by safeguarded
Newton-Raphson, with neighbours from the octree (`refsolver.Tree`), and
returns the grad-h correction Omega_i (eq. 2.22).  An ``active`` subset
recomputes only some particles (individual time steps), the sums still
running over all of them.
"""
from __future__ import annotations

import numpy as np

from ._lib import RefsolverError, as_active, as_f64, check, dptr, lib, lptr
from .tree import Tree

#: hfact of the thesis (about 58 neighbours in 2h for the cubic spline).
HFACT = 1.2
_ENOCONV = int(lib.RS_ENOCONV)


def sph_density(positions, masses, h_guess=None, *, hfact=HFACT, tol=1e-6, maxiter=100,
                tree=None, active=None, with_zeta=False):
    """Grad-h SPH density, smoothing length and Omega of every (or each active) particle.

    Parameters
    ----------
    positions : (N, 3) array_like
        Particle positions [length].
    masses : (N,) array_like
        Particle masses (> 0) [mass].
    h_guess : (N,) array_like or float, optional
        Starting smoothing lengths (> 0) [length]; default
        hfact (m / rho_mean)^(1/3) with rho_mean the mean density of the
        bounding box.
    hfact : float
        h = hfact (m / rho)^(1/3); 1.2 gives ~58 neighbours within 2h.
    tol : float
        Relative tolerance on h of the Newton-Raphson iteration.
    maxiter : int
        Iteration limit per particle.
    tree : refsolver.Tree, optional
        A tree already built on exactly these positions and masses.
    active : array_like of int or (N,) array_like of bool, optional
        The particles to evaluate: distinct indices, or a boolean mask.
        Default all.  Neighbour sums always run over all N particles.
    with_zeta : bool
        Also return zeta (below).

    Returns
    -------
    rho : (K,) ndarray
        Density [mass / length^3] (summation including the self term).
    h : (K,) ndarray
        Smoothing length [length], consistent with rho to ``tol``.
    omega : (K,) ndarray
        Grad-h term Omega = 1 + h/(3 rho) sum_j m_j dW_ij/dh [dimensionless].
    nneigh : (K,) ndarray of int64
        Number of particles within 2h (self included).
    zeta : (K,) ndarray
        Only with ``with_zeta``: the softening-gradient term of
        `refsolver.gravity.softening_zeta` [length^2] at the converged h and
        rho (G not included), from the same
        neighbour gather (one extra pass over the neighbours instead of a
        second tree walk).

    K = N without ``active``; otherwise the arrays follow ``active`` (its
    index order, or ascending indices for a mask).

    Raises
    ------
    RefsolverError
        On invalid input or if some particle did not converge.
    """
    pos = as_f64("positions", positions, (None, 3))
    n = pos.shape[0]
    m = as_f64("masses", masses, (n,))
    if h_guess is None:
        span = np.ptp(pos, axis=0)
        vol = float(np.prod(np.maximum(span, 1e-12 * max(span.max(), 1e-300))))
        h_guess = hfact * (m * n / m.sum() * vol / n) ** (1 / 3)
    hg = as_f64("h_guess", np.broadcast_to(h_guess, (n,)), (n,))
    if tree is None:
        tree = Tree(pos, m)
    elif tree.n != n:
        raise ValueError("tree: built on a different number of particles")
    idx = as_active("active", active, n)
    if idx is not None and idx.size == 0:
        e = np.empty(0)
        out = (e, e.copy(), e.copy(), np.empty(0, dtype=np.int64))
        return out + (e.copy(),) if with_zeta else out
    # uninitialised: the C code writes every target's entries, and only
    # those are returned (zeroing all N cost more than a small subset's sums)
    rho, h, omega = np.empty(n), np.empty(n), np.empty(n)
    nn = np.empty(n, dtype=np.int64)
    zeta = np.empty(n) if with_zeta else None
    st = lib.rs_sph_density(tree.handle, 0 if idx is None else idx.size, lptr(idx), dptr(hg),
                            float(hfact), float(tol), int(maxiter),
                            dptr(rho), dptr(h), dptr(omega), lptr(nn), dptr(zeta))
    if st == _ENOCONV:
        raise _noconv()
    check("rs_sph_density", st)
    out = (rho, h, omega, nn) + ((zeta,) if with_zeta else ())
    if idx is None:
        return out
    return tuple(a[idx] for a in out)


def _noconv():
    err = RuntimeError.__new__(RefsolverError)
    RuntimeError.__init__(err, "rs_sph_density: h iteration did not converge "
                               f"(status {_ENOCONV}); raise maxiter or check h_guess")
    err.func, err.status = "rs_sph_density", _ENOCONV
    return err
