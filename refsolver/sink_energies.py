"""Energies of a gas clump, for the sink-creation tests (thesis 2.7.1;
Bate, Bonnell & Price 1995, section 2.2.2).

`clump_energies` gives, for the gas within r_out of a creation candidate,
the thermal, kinetic, rotational and gravitational energies and the
divergence of the acceleration that `refsolver.sinks.SinkModule` tests:
alpha = E_th/|E_grav| <= 1/2, alpha + beta <= 1 with beta = |E_rot|/|E_grav|,
E_grav + E_kin + E_th < 0, div a < 0.  Code units: pc, Msun, Myr, energies
in Msun (pc/Myr)^2, G = `clustertrace.core.units.G`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clustertrace.core import units as cu

from .gravity import direct_gravity
from .params import ParameterError

__all__ = ["FRAMES", "ClumpEnergies", "clump_energies", "acceleration_divergence",
           "rotational_energy_vector"]

#: Frames the clump's kinetic and rotational energies are measured in.
FRAMES = ("com", "candidate")


@dataclass
class ClumpEnergies:
    """Energies of the gas within r_out of a creation candidate.

    Attributes
    ----------
    e_grav : float
        Gravitational energy [Msun (pc/Myr)^2], < 0.
    e_kin : float
        Kinetic energy in the chosen frame [Msun (pc/Myr)^2].
    e_th : float
        Thermal energy [Msun (pc/Myr)^2].
    e_rot_vec : (3,) ndarray
        Rotational energy about each axis (sphNG form) [Msun (pc/Myr)^2].
    e_rot : float
        Its magnitude |e_rot_vec|.
    alpha, beta : float
        E_th/|E_grav| and E_rot/|E_grav| [1].
    e_total : float
        E_grav + E_kin + E_th.
    div_a : float
        Divergence of the acceleration [Myr^-2]; NaN when not computed.
    """

    e_grav: float
    e_kin: float
    e_th: float
    e_rot_vec: np.ndarray
    e_rot: float
    alpha: float
    beta: float
    e_total: float
    div_a: float = float("nan")


def rotational_energy_vector(dx, dv, mass):
    """Rotational energy about the three coordinate axes, as sphNG computes it.

    E_rot,x = 1/2 sum_j m_j (dx_j x dv_j)_x^2 / (dy_j^2 + dz_j^2) and
    likewise for y and z (terms whose distance from the axis is 0 are
    skipped).  For rigid rotation about one axis that component is the exact
    rotational energy; the other two are not zero unless the gas lies in the
    plane perpendicular to the axis.

    Parameters
    ----------
    dx : (n, 3) ndarray
        Positions relative to the chosen centre [pc].
    dv : (n, 3) ndarray
        Velocities relative to the chosen centre [pc/Myr].
    mass : (n,) ndarray
        Masses [Msun].

    Returns
    -------
    (3,) ndarray
        (E_rot,x, E_rot,y, E_rot,z) [Msun (pc/Myr)^2]; its norm is E_rot.
    """
    lz = np.cross(dx, dv)
    perp2 = np.column_stack([dx[:, 1] ** 2 + dx[:, 2] ** 2,
                             dx[:, 0] ** 2 + dx[:, 2] ** 2,
                             dx[:, 0] ** 2 + dx[:, 1] ** 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(perp2 > 0.0, lz ** 2 / perp2, 0.0)
    return 0.5 * (mass[:, None] * terms).sum(axis=0)


def acceleration_divergence(pos, acc, mass):
    """Divergence of the acceleration field of a group of particles.

    The mass-weighted least-squares linear fit a(x) ~ a_0 + A (x - x_cm):
    A = B C^-1 with C = sum_j m_j dx_j dx_j^T and
    B = sum_j m_j (a_j - <a>) dx_j^T (dx about the centre of mass, <a> the
    mass-weighted mean); div a = trace(A).  Exact for any linear field (for
    example -4 pi G rho inside a uniform sphere); with fewer than four
    non-coplanar particles the pseudo-inverse of C is used.

    Parameters
    ----------
    pos : (n, 3) ndarray
        Positions [pc].
    acc : (n, 3) ndarray
        Accelerations [pc/Myr^2].
    mass : (n,) ndarray
        Masses [Msun].

    Returns
    -------
    float
        div a [Myr^-2].
    """
    w = mass / mass.sum()
    dx = pos - (w[:, None] * pos).sum(0)
    da = acc - (w[:, None] * acc).sum(0)
    c = (w[:, None, None] * dx[:, :, None] * dx[:, None, :]).sum(0)
    b = (w[:, None, None] * da[:, :, None] * dx[:, None, :]).sum(0)
    return float(np.trace(b @ np.linalg.pinv(c, hermitian=True)))


def clump_energies(pos, vel, mass, eth, h, *, G=cu.G, acc=None, frame="com",
                   centre_index=0):
    """Energies of a group of gas particles (the sink creation tests).

    Parameters
    ----------
    pos, vel : (n, 3) ndarray
        Positions [pc] and velocities [pc/Myr].
    mass : (n,) ndarray
        Masses [Msun].
    eth : (n,) ndarray
        Specific thermal energy [(pc/Myr)^2] (u for the adiabatic gas).
    h : (n,) ndarray
        Smoothing lengths [pc]: the softening of the gravitational energy.
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    acc : (n, 3) ndarray, optional
        Accelerations [pc/Myr^2]; if given, ``div_a`` is computed.
    frame : {"com", "candidate"}
        Positions and velocities of E_kin and E_rot are taken relative to the
        centre of mass (``"com"``) or to particle ``centre_index``
        (``"candidate"``, as sphNG).
    centre_index : int
        Index of the candidate within the group.

    Returns
    -------
    ClumpEnergies

    Notes
    -----
    E_grav = 1/2 sum_j m_j phi_j with phi_j the softened potential of the
    other members at j (pairs only, no self term; a pair uses the mean of the
    two cubic-spline kernel laws of h_i and h_j, as the solver's gravity);
    E_kin = 1/2 sum_j m_j |dv_j|^2; E_th = sum_j m_j eth_j; E_rot from
    `rotational_energy_vector`.
    """
    if frame not in FRAMES:
        raise ParameterError(f"creation_frame must be one of {FRAMES}, got {frame!r}")
    mtot = mass.sum()
    if frame == "com":
        x0 = pos[centre_index] + (mass[:, None] * (pos - pos[centre_index])).sum(0) / mtot
        v0 = vel[centre_index] + (mass[:, None] * (vel - vel[centre_index])).sum(0) / mtot
    else:
        x0, v0 = pos[centre_index], vel[centre_index]
    dx, dv = pos - x0, vel - v0
    if len(mass) > 1:
        phi, _ = direct_gravity(dx, mass, h, G=G)
        e_grav = 0.5 * float(np.dot(mass, phi))
    else:
        e_grav = 0.0
    e_kin = 0.5 * float(np.dot(mass, np.einsum("ij,ij->i", dv, dv)))
    e_th = float(np.dot(mass, eth))
    erv = rotational_energy_vector(dx, dv, mass)
    e_rot = float(np.linalg.norm(erv))
    ag = abs(e_grav)
    alpha = e_th / ag if ag > 0 else np.inf
    beta = e_rot / ag if ag > 0 else np.inf
    div_a = float("nan") if acc is None else acceleration_divergence(pos, acc, mass)
    return ClumpEnergies(e_grav=e_grav, e_kin=e_kin, e_th=e_th, e_rot_vec=erv,
                         e_rot=e_rot, alpha=alpha, beta=beta,
                         e_total=e_grav + e_kin + e_th, div_a=div_a)
