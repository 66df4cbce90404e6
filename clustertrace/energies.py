"""Energies and binding ratios of a stellar system (thesis 7.7, Figs. 7.11-7.12).

Sign conventions
----------------
* Energies are in Msun (pc/Myr)^2 (1 Msun (pc/Myr)^2 = 1.901e43 erg).
* ``E_kin >= 0``: kinetic energy relative to the centre-of-mass velocity.
* ``E_grav <= 0``: gravitational energy, negative for a self-bound system.
* ``E_tid >= 0``: the *expansive* part of the tidal energy (thesis: "In further
  analysis I use only the expansive component"); the compressive part is
  reported separately as a number <= 0.
* Binding ratios are ratios of magnitudes,
  ``q_kin = E_kin / |E_grav|`` and ``q_tid = (E_kin + E_tid) / |E_grav|``
  (eq. 7.5 with and without E_tid), so a system is bound when the ratio is
  below one (the dashed line of Figs. 7.11-7.12) and a virialised system has
  ``q_kin = 0.5`` with the pairwise E_grav.

Formulas (r_i = x_i - x_com, M = sum_i m_i, D_j = |x_j - x_com|)
--------------------------------------------------------------------
* kinetic: E_kin = 1/2 sum_i m_i |v_i - v_com|^2.
* pairwise gravitational: E_grav = -G sum_{i<j} m_i m_j / r_ij (softened with
  the solver's cubic-spline pair law) = 1/2 sum_i m_i phi_i.
* spherical gravitational (thesis 7.7: "the whole cluster mass is placed in the
  cluster centre of mass and individual member distances are used to the
  centre of mass"): E_grav,sph = -G sum_i m_i M / |r_i|, no factor 1/2, M the
  whole member mass including m_i (``exclude_self=True`` uses M - m_i).  For a
  Plummer sphere of scale a this is -G M^2 / a (<1/r> = 1/a), 3.40 times the
  pairwise -3 pi G M^2 / (32 a).
* eq. 7.2 (vector form): E_tid = sum_i |r_i . F_tid,i| with F_tid,i = m_i
  a_tid,i from `clustertrace.tidal.tidal_forces`; expansive part:
  sum_i max(0, m_i r_i . a_tid,i) (per member, after summing the sources).
* eq. 7.3 (pair form): E_tid = G sum_i sum_j m_i m_j |r_i| / R_ij^2; the
  expansive part keeps the (i, j) pairs whose own tidal force
  m_i (a_ij - <a_.j>) has r_i . (...) > 0.
* eq. 7.4 (spherical form): E_tid = G sum_j M m_j R_half / D_j^2; every term
  is positive and represents the stretching of a sphere of radius R_half
  along the line to j, so the whole sum is taken as the expansive part.

See docs/associations.md for the ambiguities and the readings chosen.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import astropy.units as u

from .core import columns as cc
from .core import units as cu
from .properties import centre_of_mass
from .gravity import force_law, inv_r, system_gravity
from .tidal import REFERENCES, select_within, system_arrays, tidal_forces

__all__ = ["TidalEnergy", "ENERGETICS_UNITS", "kinetic_energy",
           "gravitational_energy_pairwise", "gravitational_energy_spherical",
           "tidal_energy_vector", "tidal_energy_pairwise", "tidal_energy_spherical",
           "binding_ratios", "system_energetics"]


#: Units of the numeric entries of a `system_energetics` row.
ENERGETICS_UNITS = cc.schema("energetics")


class TidalEnergy(NamedTuple):
    """A tidal energy split into its parts [Msun (pc/Myr)^2].

    Attributes
    ----------
    expansive : float
        Sum of the expansive terms (>= 0): the E_tid used in binding ratios.
    compressive : float
        Minus the sum of the magnitudes of the compressive terms (<= 0).
    absolute : float
        The thesis's equation as written, every term counted positive
        (= expansive - compressive).
    """

    expansive: float
    compressive: float
    absolute: float


def _vel(v, n, name):
    a = np.asarray(cu.to_code(v, cu.VELOCITY, name=name), float)
    if a.size == 0:
        a = a.reshape(0, 3)
    if a.shape != (n, 3):
        raise ValueError(f"{name}: expected shape ({n}, 3), got {a.shape}")
    return a


# --------------------------------------------------------------------------
# kinetic and gravitational
# --------------------------------------------------------------------------
@cu.code_units(mass=cu.MASS, vel=cu.VELOCITY)
def kinetic_energy(mass, vel):
    """Kinetic energy relative to the centre-of-mass velocity.

    Parameters
    ----------
    mass : (N,) array_like or Quantity
        Masses [Msun].
    vel : (N, 3) array_like or Quantity
        Velocities [pc/Myr] (a Quantity in km/s is converted).

    Returns
    -------
    float
        E_kin = 1/2 sum_i m_i |v_i - v_com|^2 [Msun (pc/Myr)^2], >= 0.
    """
    m = np.asarray(cu.to_code(mass, u.Msun, name="mass"), float).reshape(-1)
    v = _vel(vel, m.size, "vel")
    if m.size == 0:
        return 0.0
    dv = v - centre_of_mass(v, m)
    return float(0.5 * (m * (dv ** 2).sum(axis=1)).sum())


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, softening=cu.LENGTH, G=cu.G_UNIT)
def gravitational_energy_pairwise(pos, mass, softening=0.0, *, G=cu.G, method="direct"):
    """Gravitational energy summed over all member pairs.

    Parameters
    ----------
    pos : (N, 3) array_like or Quantity
        Positions [pc].
    mass : (N,) array_like or Quantity
        Masses [Msun].
    softening : float or (N,) array_like
        Cubic-spline smoothing lengths [pc] (0 = Newtonian).
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    method : {"direct", "tree"}
        Gravity solver (`clustertrace.gravity.system_gravity`).

    Returns
    -------
    float
        E_grav = -G sum_{i<j} m_i m_j / r_ij = 1/2 sum_i m_i phi_i
        [Msun (pc/Myr)^2], <= 0.
    """
    p = cu.positions(pos, "pos")
    m = cu.per_particle(mass, p.shape[0], cu.MASS, "mass")
    if p.shape[0] < 2:
        return 0.0
    phi, _ = system_gravity(p, m, cu.per_particle(softening, p.shape[0], cu.LENGTH, "softening", default=0.0), G=G,
                            method=method)
    return float(0.5 * (m * phi).sum())


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, softening=cu.LENGTH, G=cu.G_UNIT)
def gravitational_energy_spherical(pos, mass, *, softening=0.0, exclude_self=False,
                                   G=cu.G):
    """Spherical gravitational energy: all mass at the centre of mass (thesis 7.7).

    Parameters
    ----------
    pos : (N, 3) array_like or Quantity
        Positions [pc].
    mass : (N,) array_like or Quantity
        Masses [Msun].
    softening : float or (N,) array_like
        Cubic-spline smoothing length of each member [pc]; with h > 0,
        1/|r_i| becomes the solver's softened kernel (finite -7/(5h) at the
        centre).  Default 0: a member exactly at the centre of mass gives
        -inf.
    exclude_self : bool
        Use M - m_i instead of M for member i (not the thesis's wording).
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].

    Returns
    -------
    float
        E_grav,sph = -G sum_i m_i M / |x_i - x_com| [Msun (pc/Myr)^2], <= 0.
        No factor 1/2: each member meets the whole mass once.
    """
    p = cu.positions(pos, "pos")
    m = cu.per_particle(mass, p.shape[0], cu.MASS, "mass")
    if p.shape[0] < 2:
        return 0.0
    h = cu.per_particle(softening, p.shape[0], cu.LENGTH, "softening", default=0.0)
    r = np.sqrt(((p - centre_of_mass(p, m)) ** 2).sum(axis=1))
    inv = inv_r(r, h)
    mcen = m.sum() - m if exclude_self else m.sum()
    return float(-G * (m * mcen * inv).sum())


# --------------------------------------------------------------------------
# tidal energies
# --------------------------------------------------------------------------
def _split(w):
    """TidalEnergy from signed per-term energies w (> 0 expansive)."""
    exp = float(w[w > 0].sum())
    comp = float(w[w < 0].sum())
    return TidalEnergy(exp, comp, exp - comp)


@cu.code_units(member_pos=cu.LENGTH, member_mass=cu.MASS, external_pos=cu.LENGTH,
               external_mass=cu.MASS, softening=cu.LENGTH, external_softening=cu.LENGTH,
               radius=cu.LENGTH, G=cu.G_UNIT)
def tidal_energy_vector(member_pos, member_mass, external_pos, external_mass, *,
                        forces=None, **kwargs):
    """Tidal energy in the vector form of eq. 7.2, split into its parts.

    Parameters
    ----------
    member_pos, member_mass, external_pos, external_mass
        As in `clustertrace.tidal.tidal_forces` [pc, Msun].
    forces : TidalForces, optional
        Precomputed `tidal_forces` result for these members (skips gravity).
    **kwargs
        Passed to `tidal_forces` (``softening, external_softening, radius,
        reference, G, method``).

    Returns
    -------
    TidalEnergy
        Terms w_i = m_i r_i . a_tid,i [Msun (pc/Myr)^2]; ``expansive`` =
        sum of w_i > 0 (the E_tid used), ``absolute`` = sum |w_i| (eq. 7.2 as
        written).
    """
    mp = cu.positions(member_pos, "member_pos")
    mm = cu.per_particle(member_mass, mp.shape[0], cu.MASS, "member_mass")
    if forces is None:
        forces = tidal_forces(mp, mm, external_pos, external_mass, **kwargs)
    w = mm * (forces.offset * forces.tidal).sum(axis=1)
    return _split(w)


def _pair_pulls(mp, mh, ep, eh, em, G):
    """Per-pair pull a_ij (N, K, 3) [pc Myr^-2] with the solver's pair law."""
    d = ep[None, :, :] - mp[:, None, :]
    r = np.sqrt((d ** 2).sum(axis=2))
    hi = np.broadcast_to(mh[:, None], r.shape).ravel()
    hj = np.broadcast_to(eh[None, :], r.shape).ravel()
    rr = r.ravel()
    fi = force_law(rr, hi)
    fj = force_law(rr, hj)
    both = (hi > 0) & (hj > 0)
    law = np.where(both, 0.5 * (fi + fj), np.where(hi > 0, fi, fj)).reshape(r.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(r[..., None] > 0, d / np.where(r > 0, r, 1.0)[..., None], 0.0)
    return G * em[None, :, None] * law[..., None] * unit


@cu.code_units(member_pos=cu.LENGTH, member_mass=cu.MASS, external_pos=cu.LENGTH,
               external_mass=cu.MASS, softening=cu.LENGTH, external_softening=cu.LENGTH,
               radius=cu.LENGTH, G=cu.G_UNIT)
def tidal_energy_pairwise(member_pos, member_mass, external_pos, external_mass, *,
                          softening=0.0, external_softening=0.0, radius=None,
                          reference="com", G=cu.G, max_pairs=2_000_000):
    """Tidal energy in the member-source pair form of eq. 7.3.

    Parameters
    ----------
    member_pos, member_mass, external_pos, external_mass
        As in `clustertrace.tidal.tidal_forces` [pc, Msun].
    softening, external_softening : float or array_like
        Smoothing lengths [pc]; 1/R_ij^2 becomes the solver's softened pair
        law (mean of the two cubic-spline laws).
    radius : float or Quantity, optional
        Use only external sources within this distance of the centre of mass.
    reference : {"com", "mean", "force"}
        Reading of the mean pull used to decide which pairs are expansive.
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    max_pairs : int
        Pairs evaluated per vectorised block (memory bound; blocks run over
        external sources, never over members).

    Returns
    -------
    TidalEnergy
        Terms e_ij = G m_i m_j |r_i| / R_ij^2 [Msun (pc/Myr)^2];
        ``expansive`` = sum over the pairs with r_i . (a_ij - <a_.j>) > 0,
        ``compressive`` = minus the sum over the others, ``absolute`` = eq. 7.3
        as written (all pairs).
    """
    mp, mm, mh, ep, em, eh = system_arrays(
        member_pos, member_mass, softening, external_pos, external_mass,
        external_softening)
    n = mp.shape[0]
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {REFERENCES}, not {reference!r}")
    if n == 0 or ep.shape[0] == 0:
        return TidalEnergy(0.0, 0.0, 0.0)
    com = centre_of_mass(mp, mm)
    used = select_within(ep, com, None if radius is None
                         else cu.to_code(radius, u.pc, name="radius"))
    ep, em, eh = ep[used], em[used], eh[used]
    off = mp - com
    rmag = np.sqrt((off ** 2).sum(axis=1))
    exp = comp = 0.0
    step = max(1, int(max_pairs) // n)
    for s in range(0, ep.shape[0], step):          # blocks of sources
        a = _pair_pulls(mp, mh, ep[s:s + step], eh[s:s + step], em[s:s + step], G)
        if reference == "com":
            ref = np.einsum("i,ijk->jk", mm, a)[None] / mm.sum()
        elif reference == "mean":
            ref = a.mean(axis=0)[None]
        else:
            ref = np.einsum("i,ijk->jk", mm, a)[None] / n / mm[:, None, None]
        sign = np.einsum("ik,ijk->ij", off, a - ref)
        e = mm[:, None] * rmag[:, None] * np.sqrt((a ** 2).sum(axis=2))
        exp += float(e[sign > 0].sum())
        comp -= float(e[sign <= 0].sum())
    return TidalEnergy(exp, comp, exp - comp)


@cu.code_units(member_pos=cu.LENGTH, member_mass=cu.MASS, external_pos=cu.LENGTH,
               external_mass=cu.MASS, r_half=cu.LENGTH, radius=cu.LENGTH, G=cu.G_UNIT)
def tidal_energy_spherical(member_pos, member_mass, external_pos, external_mass, *,
                           r_half, radius=None, G=cu.G):
    """Tidal energy in the spherical form of eq. 7.4 (used for Fig. 7.12).

    Parameters
    ----------
    member_pos : (N, 3) array_like or Quantity
        Member positions [pc] (for the centre of mass).
    member_mass : (N,) array_like or Quantity
        Member masses [Msun] (M_clust is their sum).
    external_pos, external_mass
        External sources [pc, Msun].
    r_half : float or Quantity
        Half-mass radius of the system R_clust-half [pc] (computed by the
        caller, e.g. with the chapter-5 properties).
    radius : float or Quantity, optional
        Use only external sources within this distance of the centre of mass.
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].

    Returns
    -------
    TidalEnergy
        E_tid = G M R_half sum_j m_j / D_j^2 [Msun (pc/Myr)^2] in
        ``expansive`` and ``absolute``; ``compressive`` is 0 (every term of
        eq. 7.4 is the stretching along the line to j; see module notes).
    """
    mp = cu.positions(member_pos, "member_pos")
    mm = cu.per_particle(member_mass, mp.shape[0], cu.MASS, "member_mass")
    ep = cu.positions(external_pos, "external_pos")
    em = cu.per_particle(external_mass, ep.shape[0], cu.MASS, "external_mass")
    rh = cu.to_code(r_half, u.pc, name="r_half")
    if mp.shape[0] == 0 or ep.shape[0] == 0:
        return TidalEnergy(0.0, 0.0, 0.0)
    com = centre_of_mass(mp, mm)
    used = select_within(ep, com, None if radius is None
                         else cu.to_code(radius, u.pc, name="radius"))
    d2 = ((ep[used] - com) ** 2).sum(axis=1)
    e = float(G * mm.sum() * rh * (em[used] / d2).sum())
    return TidalEnergy(e, 0.0, e)


# --------------------------------------------------------------------------
# binding ratios and the one-call row
# --------------------------------------------------------------------------
@cu.code_units(e_kin=cu.ENERGY, e_grav=cu.ENERGY, e_tid=cu.ENERGY)
def binding_ratios(e_kin, e_grav, e_tid=0.0):
    """Binding ratios of eq. 7.5, as ratios of magnitudes.

    Parameters
    ----------
    e_kin : float
        Kinetic energy (>= 0) [Msun (pc/Myr)^2].
    e_grav : float
        Gravitational energy (<= 0) [Msun (pc/Myr)^2].
    e_tid : float
        Expansive tidal energy (>= 0) [Msun (pc/Myr)^2]; 0 gives eq. 7.5
        without tides.

    Returns
    -------
    q_kin : float
        E_kin / |E_grav| (Fig. 7.11).
    q_tid : float
        (E_kin + E_tid) / |E_grav| (Fig. 7.12).  Both > 1 means unbound;
        inf when E_grav = 0 and the numerator is positive.
    """
    e_kin, e_grav, e_tid = float(e_kin), float(e_grav), float(e_tid)
    if e_grav > 0:
        raise ValueError(f"e_grav must be <= 0 (bound-negative convention), got {e_grav}")
    if e_kin < 0 or e_tid < 0:
        raise ValueError("e_kin and e_tid must be >= 0")
    g = abs(e_grav)

    def q(x):
        if g == 0:
            return float("inf") if x > 0 else float("nan")
        return x / g

    return q(e_kin), q(e_kin + e_tid)


@cu.code_units(member_pos=cu.LENGTH, member_vel=cu.VELOCITY, member_mass=cu.MASS,
               external_pos=cu.LENGTH, external_mass=cu.MASS, r_half=cu.LENGTH,
               softening=cu.LENGTH, external_softening=cu.LENGTH, radius=cu.LENGTH,
               G=cu.G_UNIT)
def system_energetics(member_pos, member_vel, member_mass, external_pos, external_mass,
                      *, r_half, softening=0.0, external_softening=0.0, radius=None,
                      reference="com", G=cu.G, method="direct", pair_form=True):
    """All chapter-7 energies and binding ratios of one system at one snapshot.

    Parameters
    ----------
    member_pos : (N, 3) array_like or Quantity
        Member positions [pc].
    member_vel : (N, 3) array_like or Quantity
        Member velocities [pc/Myr].
    member_mass : (N,) array_like or Quantity
        Member masses [Msun].
    external_pos, external_mass
        External sources [pc, Msun] (non-member sinks, optionally gas: see
        `clustertrace.tidal.external_sources`).
    r_half : float, Quantity or None
        Half-mass radius [pc] for eq. 7.4; None gives nan for the eq.-7.4
        quantities.
    softening, external_softening : float or array_like
        Smoothing lengths [pc] of members and external sources.  The member
        softening also softens E_grav (pairwise and spherical).
    radius : float or Quantity, optional
        Only external sources within this distance of the centre of mass.
    reference : {"com", "mean", "force"}
        Reading of the subtracted mean pull (`clustertrace.tidal`).
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    method : {"direct", "tree"}
        Gravity solver.
    pair_form : bool
        Compute eq. 7.3 (O(N K) pairs); False gives nan for it.

    Returns
    -------
    dict
        One row: ``n_members, n_external, mass, com_x, com_y, com_z, r_half,
        e_kin, e_grav_pair, e_grav_sph, e_tid_vec, e_tid_vec_compressive,
        e_tid_vec_abs`` (eq. 7.2), ``e_tid_pair, e_tid_pair_compressive,
        e_tid_pair_abs`` (eq. 7.3), ``e_tid_sph`` (eq. 7.4), ``q_kin_sph``
        (E_kin/|E_grav,sph|, Fig. 7.11), ``q_tid_sph`` ((E_kin +
        E_tid,7.4)/|E_grav,sph|, Fig. 7.12), ``q_kin_pair, q_tid_pair``
        (pairwise E_grav with E_tid,7.2), ``bound_kin, bound_tid`` (the
        spherical ratios below 1), ``median_tidal_ratio`` (Fig. 7.10).
        Units in `ENERGETICS_UNITS`.
    """
    mp, mm, mh, ep, em, eh = system_arrays(
        member_pos, member_mass, softening, external_pos, external_mass,
        external_softening)
    n = mp.shape[0]
    mv = _vel(member_vel, n, "member_vel")
    rad = None if radius is None else cu.to_code(radius, u.pc, name="radius")

    tf = tidal_forces(mp, mm, ep, em, softening=mh, external_softening=eh, radius=rad,
                      reference=reference, G=G, method=method)
    com = tf.com
    e_kin = kinetic_energy(mm, mv)
    e_pair = gravitational_energy_pairwise(mp, mm, mh, G=G, method=method)
    e_sph = gravitational_energy_spherical(mp, mm, softening=mh, G=G)
    t_vec = tidal_energy_vector(mp, mm, ep, em, forces=tf)
    nan = float("nan")
    if pair_form:
        t_pair = tidal_energy_pairwise(mp, mm, ep, em, softening=mh, external_softening=eh,
                                       radius=rad, reference=reference, G=G)
    else:
        t_pair = TidalEnergy(nan, nan, nan)
    if r_half is None or not np.isfinite(cu.to_code(r_half, u.pc, name="r_half")):
        rh, e_tsph = nan, nan
    else:
        rh = cu.to_code(r_half, u.pc, name="r_half")
        e_tsph = tidal_energy_spherical(mp, mm, ep, em, r_half=rh, radius=rad, G=G).expansive

    if n >= 2:
        q_kin_sph, q_tid_sph = binding_ratios(e_kin, e_sph, 0.0 if np.isnan(e_tsph) else e_tsph)
        if np.isnan(e_tsph):
            q_tid_sph = nan
        q_kin_pair, q_tid_pair = binding_ratios(e_kin, e_pair, t_vec.expansive)
    else:
        q_kin_sph = q_tid_sph = q_kin_pair = q_tid_pair = nan
    return {
        "n_members": int(n), "n_external": int(tf.external_used.sum()),
        "mass": float(mm.sum()),
        "com_x": float(com[0]), "com_y": float(com[1]), "com_z": float(com[2]),
        "r_half": float(rh),
        "e_kin": e_kin, "e_grav_pair": e_pair, "e_grav_sph": e_sph,
        "e_tid_vec": t_vec.expansive, "e_tid_vec_compressive": t_vec.compressive,
        "e_tid_vec_abs": t_vec.absolute,
        "e_tid_pair": t_pair.expansive, "e_tid_pair_compressive": t_pair.compressive,
        "e_tid_pair_abs": t_pair.absolute,
        "e_tid_sph": float(e_tsph),
        "q_kin_sph": q_kin_sph, "q_tid_sph": q_tid_sph,
        "q_kin_pair": q_kin_pair, "q_tid_pair": q_tid_pair,
        "bound_kin": bool(q_kin_sph < 1), "bound_tid": bool(q_tid_sph < 1),
        "median_tidal_ratio": tf.median_ratio,
        "reference": reference,
    }
