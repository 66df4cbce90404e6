"""Tidal force on the members of a stellar system (thesis 7.6, Figs. 7.9-7.10).

For each external source j (a sink that is not a member, optionally gas) the
pull on member i is a_ij = G m_j (x_j - x_i) / |x_j - x_i|^3.  The tidal
acceleration of member i is that pull minus the pull's reference value over
the members, summed over the external sources:

    a_tid,i = sum_j ( a_ij - <a_.j> ) = a_ext,i - <a_ext>,

where a_ext,i = sum_j a_ij is the total external acceleration of member i
(the mean is linear, so one direct-summation call over all external sources
gives the whole sum; there is no loop over members or sources).  The tidal
*force* is m_i a_tid,i; the ratio to the self-gravity force m_i a_self,i (the
pull of the other members) does not depend on m_i, so everything here works
with accelerations [pc Myr^-2].

The reference ``<a_.j>`` (the thesis's "mean force ... the zero-force of the
cluster") has three readings, chosen by ``reference``:

``"com"`` (default)
    the mass-weighted mean, sum_i m_i a_ij / M = the acceleration of the
    centre of mass.  Tidal forces then sum to zero over members
    (sum_i m_i a_tid,i = 0) and are measured in the centre-of-mass frame, the
    frame of the energies of thesis 7.7 (`clustertrace.energies`).
``"mean"``
    the unweighted mean of the accelerations, (1/N) sum_i a_ij: the pull on
    the member centroid, to first order.
``"force"``
    the thesis's eq. 7.2 taken literally as forces: F_tid,i = m_i a_ij -
    (1/N) sum_k m_k a_kj, returned divided by m_i.  For unequal masses this
    leaves a spurious uniform-field term (m_i - <m>) a / m_i, so it is
    offered only to reproduce the literal reading.

All three coincide for equal member masses.

The expansive part (thesis 7.6-7.7, Fig. 7.9) is the radial component of the
tidal acceleration relative to the system's centre of mass,
a_r,i = a_tid,i . (x_i - x_com) / |x_i - x_com|: positive = expansive (pointing
away from the centre, on the axis towards an external mass), negative =
compressive (at 90 degrees to it).

Gravity goes through `clustertrace.gravity.system_gravity`, the analysis's
one door to the solver's direct summation and octree.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import astropy.units as u

from .core import columns as cc
from .core import units as cu
from .gravity import system_gravity
from .properties import centre_of_mass

__all__ = ["TidalForces", "TidalTable", "REFERENCES", "external_sources",
           "system_arrays", "tidal_forces", "tidal_table"]

#: Readings of the "mean pull" subtracted from the external pull.
REFERENCES = ("com", "mean", "force")



# --------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------
@cu.code_units(member_pos=cu.LENGTH, member_mass=cu.MASS, softening=cu.LENGTH,
               external_pos=cu.LENGTH, external_mass=cu.MASS,
               external_softening=cu.LENGTH)
def system_arrays(member_pos, member_mass, softening, external_pos, external_mass,
                  external_softening):
    """Checked code-unit arrays of a system and its external sources.

    Returns ``(mp, mm, mh, ep, em, eh)``: member positions [pc], masses
    [Msun] and softenings [pc], then the same for the external sources.
    """
    mp = cu.positions(member_pos, "member_pos")
    n = mp.shape[0]
    ep = cu.positions(external_pos, "external_pos")
    ne = ep.shape[0]
    return (mp, cu.per_particle(member_mass, n, cu.MASS, "member_mass"),
            cu.per_particle(softening, n, cu.LENGTH, "softening", default=0.0),
            ep, cu.per_particle(external_mass, ne, cu.MASS, "external_mass"),
            cu.per_particle(external_softening, ne, cu.LENGTH, "external_softening",
                            default=0.0))


@cu.code_units(sink_pos=cu.LENGTH, sink_mass=cu.MASS, sink_softening=cu.LENGTH,
               gas_pos=cu.LENGTH, gas_mass=cu.MASS, gas_softening=cu.LENGTH)
def external_sources(sink_pos, sink_mass, members, *, sink_softening=0.0,
                     gas_pos=None, gas_mass=None, gas_softening=0.0):
    """Positions, masses and softenings of the external sources of a system.

    Parameters
    ----------
    sink_pos : (N, 3) array_like or Quantity
        All sink positions [pc].
    sink_mass : (N,) array_like or Quantity
        All sink masses [Msun].
    members : (N,) bool array or index array
        Which sinks belong to the system.
    sink_softening : float or (N,) array_like
        Sink smoothing lengths [pc].
    gas_pos, gas_mass, gas_softening : optional
        Gas particles to add as external sources (thesis default: sinks only)
        [pc, Msun, pc].  Gas belonging to the system should be removed by the
        caller.

    Returns
    -------
    pos : (K, 3) ndarray [pc]
    mass : (K,) ndarray [Msun]
    softening : (K,) ndarray [pc]
        The non-member sinks, followed by the gas if given.
    """
    sp = cu.positions(sink_pos, "sink_pos")
    sm = cu.per_particle(sink_mass, sp.shape[0], cu.MASS, "sink_mass")
    sh = cu.per_particle(sink_softening, sp.shape[0], cu.LENGTH, "sink_softening", default=0.0)
    sel = np.asarray(members)
    if sel.dtype != bool:
        mask = np.zeros(sp.shape[0], bool)
        mask[sel.astype(int)] = True
        sel = mask
    keep = ~sel
    pos, mass, soft = [sp[keep]], [sm[keep]], [sh[keep]]
    if gas_pos is not None:
        gp = cu.positions(gas_pos, "gas_pos")
        pos.append(gp)
        mass.append(cu.per_particle(gas_mass, gp.shape[0], cu.MASS, "gas_mass"))
        soft.append(cu.per_particle(gas_softening, gp.shape[0], cu.LENGTH, "gas_softening", default=0.0))
    return np.concatenate(pos), np.concatenate(mass), np.concatenate(soft)


# --------------------------------------------------------------------------
# tidal forces
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class TidalForces:
    """Per-member tidal and self-gravity accelerations of one system.

    Attributes
    ----------
    tidal : (N, 3) ndarray
        Tidal acceleration a_tid,i [pc Myr^-2] (force / m_i).
    self_gravity : (N, 3) ndarray
        Acceleration from the other members [pc Myr^-2].
    ratio : (N,) ndarray
        |a_tid,i| / |a_self,i| (never negative; inf where the self-gravity
        is zero but the tidal acceleration is not, nan where both are zero).
    radial : (N,) ndarray
        a_tid,i . r_hat_i, r_i = x_i - x_com [pc Myr^-2]; > 0 expansive,
        < 0 compressive (0 for a member at the centre of mass).
    offset : (N, 3) ndarray
        r_i = x_i - x_com [pc].
    com : (3,) ndarray
        Centre of mass of the members [pc].
    external_used : (K,) bool ndarray
        Which external sources were used (inside ``radius``).
    reference : str
        The reading of the subtracted mean pull (see module docstring).
    """

    tidal: np.ndarray
    self_gravity: np.ndarray
    ratio: np.ndarray
    radial: np.ndarray
    offset: np.ndarray
    com: np.ndarray
    external_used: np.ndarray
    reference: str

    @property
    def median_ratio(self) -> float:
        """Median over members of the force ratio (thesis Fig. 7.10)."""
        r = self.ratio[~np.isnan(self.ratio)]
        return float(np.median(r)) if r.size else float("nan")

    @property
    def expansive(self) -> np.ndarray:
        """(N,) bool: members whose tidal acceleration points outwards."""
        return self.radial > 0


def _ratio(num, den):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0),
                        np.where(num > 0, np.inf, np.nan))


def _reference(acc, mass, reference):
    """Per-member subtracted term (N, 3) for the chosen reading."""
    if reference == "com":
        return np.broadcast_to((mass[:, None] * acc).sum(axis=0) / mass.sum(), acc.shape)
    if reference == "mean":
        return np.broadcast_to(acc.mean(axis=0), acc.shape)
    if reference == "force":
        mean_force = (mass[:, None] * acc).mean(axis=0)
        return mean_force[None, :] / mass[:, None]
    raise ValueError(f"reference must be one of {REFERENCES}, not {reference!r}")


def select_within(external_pos, centre, radius):
    """Bool mask of the external sources within ``radius`` [pc] of ``centre``."""
    if radius is None:
        return np.ones(external_pos.shape[0], bool)
    d2 = ((external_pos - centre) ** 2).sum(axis=1)
    return d2 <= float(radius) ** 2


@cu.code_units(member_pos=cu.LENGTH, member_mass=cu.MASS, external_pos=cu.LENGTH,
               external_mass=cu.MASS, softening=cu.LENGTH, external_softening=cu.LENGTH,
               radius=cu.LENGTH, G=cu.G_UNIT)
def tidal_forces(member_pos, member_mass, external_pos, external_mass, *,
                 softening=0.0, external_softening=0.0, radius=None,
                 reference="com", G=cu.G, method="direct"):
    """Tidal acceleration, self-gravity and their ratio on every member.

    Parameters
    ----------
    member_pos : (N, 3) array_like or Quantity
        Member positions [pc].
    member_mass : (N,) array_like or Quantity
        Member masses [Msun].
    external_pos : (K, 3) array_like or Quantity
        External source positions [pc] (non-member sinks; add gas with
        `external_sources` if wanted).
    external_mass : (K,) array_like or Quantity
        External source masses [Msun].
    softening : float or (N,) array_like
        Member smoothing lengths [pc] (cubic spline, as in the solver).
    external_softening : float or (K,) array_like
        External source smoothing lengths [pc].
    radius : float or Quantity, optional
        Use only external sources within this distance of the system's
        centre of mass [pc]; default all.
    reference : {"com", "mean", "force"}
        Reading of the subtracted mean pull (module docstring).
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    method : {"direct", "tree"}
        Gravity solver (`clustertrace.gravity.system_gravity`).

    Returns
    -------
    TidalForces
        Accelerations in pc Myr^-2; see its attributes.
    """
    mp, mm, mh, ep, em, eh = system_arrays(
        member_pos, member_mass, softening, external_pos, external_mass,
        external_softening)
    n = mp.shape[0]
    if radius is not None:
        radius = cu.to_code(radius, u.pc, name="radius")
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {REFERENCES}, not {reference!r}")

    com = centre_of_mass(mp, mm)
    offset = mp - com
    used = select_within(ep, com, radius)
    if n == 0:
        z = np.zeros((0, 3))
        return TidalForces(z, z, np.zeros(0), np.zeros(0), z, com, used, reference)

    _, a_self = system_gravity(mp, mm, mh, G=G, method=method)
    _, a_ext = system_gravity(ep[used], em[used], eh[used], targets=mp,
                              target_softening=mh, G=G, method=method)
    a_tid = a_ext - _reference(a_ext, mm, reference)

    r = np.sqrt((offset ** 2).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        radial = np.where(r > 0, (a_tid * offset).sum(axis=1) / np.where(r > 0, r, 1.0), 0.0)
    ratio = _ratio(np.sqrt((a_tid ** 2).sum(axis=1)), np.sqrt((a_self ** 2).sum(axis=1)))
    return TidalForces(a_tid, a_self, ratio, radial, offset, com, used, reference)


@dataclass(frozen=True)
class TidalTable:
    """Per-member rows and a one-system summary (thesis Fig. 7.10).

    Attributes
    ----------
    members : pandas.DataFrame
        One row per member: ``id, mass, r_com, a_tid_x, a_tid_y, a_tid_z,
        a_tid, a_self, ratio, a_tid_radial, expansive``.  Units in
        ``members.attrs["units"]``.
    summary : dict
        ``n_members, n_external, median_ratio, mean_ratio, max_ratio,
        fraction_ratio_above_1, fraction_expansive, reference``.
    forces : TidalForces
        The arrays the table was made from.
    """

    members: pd.DataFrame
    summary: dict
    forces: TidalForces


@cu.code_units(member_pos=cu.LENGTH, member_mass=cu.MASS, external_pos=cu.LENGTH,
               external_mass=cu.MASS, softening=cu.LENGTH, external_softening=cu.LENGTH,
               radius=cu.LENGTH, G=cu.G_UNIT)
def tidal_table(member_pos, member_mass, external_pos, external_mass, *, ids=None,
                **kwargs):
    """Tidal forces on one system at one snapshot as a tidy table.

    Parameters
    ----------
    member_pos, member_mass, external_pos, external_mass
        As in `tidal_forces` [pc, Msun].
    ids : (N,) array_like of int, optional
        Member identifiers for the ``id`` column; default 0..N-1.
    **kwargs
        Passed to `tidal_forces` (``softening, external_softening, radius,
        reference, G, method``).

    Returns
    -------
    TidalTable
        ``members`` (per-member DataFrame), ``summary`` (dict, median ratio of
        Fig. 7.10) and the underlying `TidalForces`.
    """
    tf = tidal_forces(member_pos, member_mass, external_pos, external_mass, **kwargs)
    n = tf.tidal.shape[0]
    mm = cu.per_particle(member_mass, n, cu.MASS, "member_mass")
    ids = np.arange(n) if ids is None else np.asarray(ids)
    df = pd.DataFrame({
        "id": ids,
        "mass": mm,
        "r_com": np.sqrt((tf.offset ** 2).sum(axis=1)),
        "a_tid_x": tf.tidal[:, 0], "a_tid_y": tf.tidal[:, 1], "a_tid_z": tf.tidal[:, 2],
        "a_tid": np.sqrt((tf.tidal ** 2).sum(axis=1)),
        "a_self": np.sqrt((tf.self_gravity ** 2).sum(axis=1)),
        "ratio": tf.ratio,
        "a_tid_radial": tf.radial,
        "expansive": tf.expansive,
    })
    cc.annotate(df, "tidal_members")
    df.attrs["reference"] = tf.reference
    finite = tf.ratio[np.isfinite(tf.ratio)]
    summary = {
        "n_members": int(n),
        "n_external": int(tf.external_used.sum()),
        "median_ratio": tf.median_ratio,
        "mean_ratio": float(finite.mean()) if finite.size else float("nan"),
        "max_ratio": float(np.nanmax(tf.ratio)) if n else float("nan"),
        "fraction_ratio_above_1": float(np.mean(tf.ratio > 1)) if n else float("nan"),
        "fraction_expansive": float(np.mean(tf.expansive)) if n else float("nan"),
        "reference": tf.reference,
    }
    return TidalTable(df, summary, tf)
