"""SPH forces and the equation of state (thesis 2.4-2.5).

``sph_forces`` evaluates, in C (``csrc/hydro/forces.c``), the momentum
equation with grad-h terms (eq. 2.23) and Monaghan-Gingold viscosity
(eqs. 2.24-2.25, 2.28), the energy equation (eq. 2.42) with the viscous
heating that makes the total energy conserved, the signal speed for the
Courant condition and div v.  ``equation_of_state`` gives pressure and sound
speed (eqs. 2.37-2.40).  See docs/solver.md for the equations as implemented.
"""
from __future__ import annotations

import numpy as np

from ._lib import as_active, as_f64, check, dptr, lib, lptr
from .tree import Tree

#: Coefficient of the approach speed in the signal speed
#: vsig_ij = c_i + c_j - beta_sig min(0, v_ij . rhat_ij) (Monaghan 1997;
#: Price 2012 eq. 103 with beta = 3, as SWIFT's minimal SPH).
BETA_SIG = 3.0

EOS_NAMES = ("adiabatic", "isothermal")


def sph_forces(tree_or_positions, masses, vel, h, rho, omega, pressure, cs, *,
               alpha=1.0, beta=2.0, active=None, beta_sig=BETA_SIG, grav_coef=None):
    """SPH acceleration, du/dt, signal speed and div v.

    Sums run over all N particles j with r_ij < 2 max(h_i, h_j) (the pressure
    term of j uses W(r, h_j)); the results are for the targets (``active``).

    Parameters
    ----------
    tree_or_positions : refsolver.Tree or (N, 3) array_like
        A tree over the N particles, or their positions [pc] (a tree is then
        built).  A given tree's softening lengths are set to ``h``
        (`Tree.set_softening`), since the neighbour walk prunes with the
        per-node largest h.
    masses : (N,) array_like or None
        Particle masses [Msun] (> 0).  With a tree, the tree's own masses are
        used and ``masses`` may be None (if given, only its length is checked).
    vel : (N, 3) array_like
        Velocities [pc/Myr].
    h : (N,) array_like
        Smoothing lengths [pc] (> 0), kernel support 2h.
    rho : (N,) array_like
        SPH densities [Msun/pc^3] (> 0), e.g. from `refsolver.sph_density`.
    omega : (N,) array_like
        Grad-h terms Omega [1] (> 0), eq. 2.22.
    pressure : (N,) array_like
        Pressures [Msun/(pc Myr^2)] (>= 0), e.g. from `equation_of_state`.
    cs : (N,) array_like
        Sound speeds [pc/Myr] (>= 0).
    alpha, beta : float
        Monaghan-Gingold viscosity coefficients [1] (>= 0; thesis 1 and 2).
    active : array_like of int or (N,) array_like of bool, optional
        Target particles: distinct indices or a boolean mask.  Default all.
    beta_sig : float
        Signal-speed coefficient [1] (>= 0), see `BETA_SIG`.
    grav_coef : (N,) array_like, optional
        G zeta / (2 Omega) of every particle [pc^5 Msun^-1 Myr^-2]: the
        adaptive-softening correction of self-gravity (Price & Monaghan
        2007; `refsolver.gravity.softening_correction`), summed in the same
        pair loop as the pressure term and added to ``acc`` (not to du/dt).

    Returns
    -------
    acc : (K, 3) ndarray
        Pressure + viscous acceleration [pc/Myr^2] (+ the softening
        correction with ``grav_coef``).
    dudt : (K,) ndarray
        du/dt [pc^2/Myr^3]: eq. 2.42 plus the viscous heating
        (1/2) sum_j m_j Pi_ij v_ij . grad W_bar.
    vsig : (K,) ndarray
        Maximum signal speed over the neighbours, self included [pc/Myr]:
        max_j [c_i + c_j - beta_sig min(0, v_ij . rhat_ij)].
    divv : (K,) ndarray
        div v = -1/(Omega_i rho_i) sum_j m_j v_ij . grad_i W(r_ij, h_i) [1/Myr].

    K = N without ``active``; otherwise the arrays follow ``active`` (its
    index order, or ascending indices for a mask).

    Raises
    ------
    ValueError
        Wrong shapes or ``active``.
    RefsolverError
        Non-finite or out-of-range inputs.

    Notes
    -----
    Units are the code units pc, Msun, Myr as listed, or any consistent set.
    Every pair term is symmetric in i and j, so with all particles active
    sum_i m_i a_i = 0 and sum_i m_i (v_i . a_i + du_i/dt) = 0 to round-off.
    Equations and choices: docs/solver.md.
    """
    is_tree = isinstance(tree_or_positions, Tree)
    if is_tree:
        tree = tree_or_positions
        n = tree.n
        if masses is not None:
            as_f64("masses", masses, (n,))
    else:
        pos = as_f64("tree_or_positions", tree_or_positions, (None, 3))
        n = pos.shape[0]
        m = as_f64("masses", masses, (n,))
    hh = as_f64("h", h, (n,))
    v = as_f64("vel", vel, (n, 3))
    arrs = [as_f64(name, a, (n,)) for name, a in (("rho", rho), ("omega", omega),
                                                 ("pressure", pressure), ("cs", cs))]
    ag = None if grav_coef is None else as_f64("grav_coef", grav_coef, (n,))
    idx = as_active("active", active, n)
    k = n if idx is None else idx.size
    if k == 0:
        return np.empty((0, 3)), np.empty(0), np.empty(0), np.empty(0)
    if is_tree:
        tree.set_softening(hh)      # cheap (no rebuild); refreshes the node h_max
    else:
        tree = Tree(pos, m, hh)
    # uninitialised: the C code writes every target's entries, and only
    # those are returned
    acc, dudt, vsig, divv = np.empty((n, 3)), np.empty(n), np.empty(n), np.empty(n)
    check("rs_sph_forces",
          lib.rs_sph_forces(tree.handle, 0 if idx is None else idx.size, lptr(idx), dptr(v),
                            dptr(hh), *(dptr(a) for a in arrs),
                            dptr(ag), float(alpha), float(beta),
                            float(beta_sig), dptr(acc), dptr(dudt), dptr(vsig), dptr(divv)))
    if idx is None:
        return acc, dudt, vsig, divv
    return acc[idx], dudt[idx], vsig[idx], divv[idx]


def equation_of_state(rho, u, *, eos="adiabatic", gamma=5.0 / 3.0, cs_iso=0.2):
    """Pressure and sound speed of the gas (thesis eqs. 2.37-2.40).

    Parameters
    ----------
    rho : array_like
        Density [Msun/pc^3] (>= 0).
    u : array_like
        Specific internal energy [pc^2/Myr^2] (>= 0; unused when isothermal),
        broadcast against ``rho``.
    eos : {"adiabatic", "isothermal"}
        ``"adiabatic"``: P = (gamma - 1) rho u (eq. 2.39), cs = sqrt(gamma P/rho)
        (eq. 2.40).  ``"isothermal"``: P = rho cs_iso^2, cs = cs_iso (eqs.
        2.33 / 2.38 with a fixed sound speed).
    gamma : float
        Adiabatic index [1] (> 1).
    cs_iso : float
        Isothermal sound speed [pc/Myr] (>= 0).

    Returns
    -------
    P : ndarray
        Pressure [Msun/(pc Myr^2)].
    cs : ndarray
        Sound speed [pc/Myr].
    """
    rho = np.asarray(rho, dtype=float)
    if np.any(~np.isfinite(rho)) or np.any(rho < 0):
        raise ValueError("rho: expected finite densities >= 0 [Msun/pc^3]")
    if eos == "adiabatic":
        if not (np.isfinite(gamma) and gamma > 1.0):
            raise ValueError(f"gamma: expected an adiabatic index > 1, got {gamma!r}")
        u = np.asarray(u, dtype=float)
        if np.any(~np.isfinite(u)) or np.any(u < 0):
            raise ValueError("u: expected finite specific internal energies >= 0 "
                             "[pc^2/Myr^2]")
        rho, u = np.broadcast_arrays(rho, u)
        P = (gamma - 1.0) * rho * u
        cs = np.sqrt(gamma * (gamma - 1.0) * u)    # = sqrt(gamma P / rho), also at rho = 0
        return P, cs
    if eos == "isothermal":
        if not (np.isfinite(cs_iso) and cs_iso >= 0):
            raise ValueError(f"cs_iso: expected a sound speed >= 0 [pc/Myr], got {cs_iso!r}")
        return rho * cs_iso**2, np.full(rho.shape, float(cs_iso))
    raise ValueError(f"eos: expected one of {EOS_NAMES}, got {eos!r}")
