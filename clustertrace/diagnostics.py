"""Per-system diagnostics over a snapshot series (thesis chapter 7, Figs. 7.1-7.12).

A *system* is a fixed set of sink ids: a traced cluster (its members along
its main branch, `traced_systems`) or any list of sinks a user names.  The
set is followed through every snapshot, before and after its sinks form, as
the thesis follows "the association" (7.4: the conserved-mass half-mass
radius starts at t = 0).  At every snapshot:

* the member sinks formed so far, their centre of mass and its velocity;
* the *conserved mass*: the member sinks plus every gas particle still to be
  accreted by one of them (`clustertrace.reservoirs`; needs an
  `~clustertrace.history.AccretionHistory`);
* half-mass radii of both (7.4, Fig. 7.5), defined only by the thesis rule:
  at least three mass elements and none heavier than all the others together
  (`hmr_is_defined`);
* local densities of eq. 6.1 of every member (among all sinks of the
  snapshot) and their median over the members inside the sinks-only
  half-mass radius (7.5, Fig. 7.6);
* volume densities inside the half-mass radius, (M/2) / (4 pi r_h^3 / 3),
  sinks only and conserved (Figs. 7.7, 7.8);
* tidal forces on every member from the external sources
  (`clustertrace.tidal`; 7.6, Fig. 7.10) and their median ratio to the
  members' self-gravity;
* energies and binding ratios (`clustertrace.energies`; 7.7, eqs. 7.2-7.5,
  Figs. 7.11, 7.12).

`system_diagnostics` returns a `SystemDiagnostics`: the per-system table
(one row per system per snapshot), the per-member table (one row per member
per snapshot, with the protosink position of members not formed yet when
gas and a history are given: Figs. 7.1, 7.2, 7.6), the member sets and the
sinks of the last snapshot (Fig. 7.3).  `system_map_table` gives the
particles of chosen systems at chosen snapshots (Fig. 7.4).

Code units (pc, Msun, Myr; energies Msun (pc/Myr)^2).  Tables carry
``attrs["units"]``.  Definitions and choices: docs/associations.md.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .core import columns as cc
from .core import units as cu
from .energies import (binding_ratios, gravitational_energy_pairwise,
                       gravitational_energy_spherical, kinetic_energy,
                       tidal_energy_pairwise, tidal_energy_spherical, tidal_energy_vector)
from .properties import centre_of_mass, half_mass_radius, local_density
from .tidal import REFERENCES, tidal_forces

__all__ = ["SystemDiagnostics", "SYSTEM_UNITS", "MEMBER_UNITS", "MEMBERSHIPS",
           "traced_systems", "hmr_is_defined", "rule_half_mass_radius",
           "density_inside_half_mass", "system_diagnostics", "system_map_table"]


#: Units of the per-system table of `system_diagnostics`.
SYSTEM_UNITS = cc.schema("system_diagnostics")

#: Units of the per-member table of `system_diagnostics`.
MEMBER_UNITS = cc.schema("system_members")


#: Ways of turning a traced cluster into a fixed set of sinks.
MEMBERSHIPS = ("ever", "last", "peak")


@dataclass
class SystemDiagnostics:
    """Chapter-7 diagnostics of a set of systems over a snapshot series.

    Attributes
    ----------
    systems : pandas.DataFrame
        One row per system per snapshot, columns `SYSTEM_UNITS` (units in
        ``attrs["units"]``).
    members : pandas.DataFrame
        One row per member per snapshot, columns `MEMBER_UNITS`: formed
        members (``formed`` True) and, with gas and a history, the protosink
        of each member not formed yet (``formed`` False; position and
        velocity of that gas particle, the other columns NaN).
    member_sets : dict
        System -> sorted (K,) int64 array of its sink ids.
    final_sinks : pandas.DataFrame
        Every sink of the last snapshot (``sink_id, mass, x, y, z, vx, vy,
        vz``), for Fig. 7.3.
    parameters : dict
        The options the tables were made with.
    """

    systems: pd.DataFrame
    members: pd.DataFrame
    member_sets: dict
    final_sinks: pd.DataFrame
    parameters: dict = field(default_factory=dict)

    def of(self, system) -> pd.DataFrame:
        """Rows of one system, in time order."""
        if system not in self.member_sets:
            raise KeyError(f"system {system!r}: expected one of {list(self.member_sets)}")
        return self.systems[self.systems["system"] == system].sort_values("time")


# --------------------------------------------------------------------------
# systems
# --------------------------------------------------------------------------
def traced_systems(trace, *, membership="ever", clusters=None, min_members=3):
    """Fixed sink sets of the traced clusters of a `~clustertrace.TraceResult`.

    Parameters
    ----------
    trace : TraceResult
        Output of `clustertrace.trace` or `clustertrace.tracing.trace_labels`.
    membership : {"ever", "last", "peak"}
        ``"ever"`` (default): every sink labelled with the cluster at any
        snapshot (its main branch: the identity the tracer keeps), so that
        members that leave an expanding system stay in it; ``"last"``: the
        members at the cluster's last snapshot; ``"peak"``: the members at the
        snapshot of its peak sink mass.
    clusters : sequence of int, optional
        Only these traced cluster ids.
    min_members : int
        Drop sets with fewer sinks (3: the half-mass radius rule).

    Returns
    -------
    dict
        Traced cluster id -> sorted int64 array of sink ids.
    """
    if membership not in MEMBERSHIPS:
        raise ValueError(f"membership: expected one of {MEMBERSHIPS}, got {membership!r}")
    tracks = trace.tracks
    ids = sorted(int(c) for c in np.unique(tracks["cluster"])) if len(tracks) else []
    if clusters is not None:
        want = {int(c) for c in clusters}
        unknown = want - set(ids)
        if unknown:
            raise ValueError(f"clusters: {sorted(unknown)} are not traced clusters "
                             f"(traced: {ids})")
        ids = [c for c in ids if c in want]
    out = {}
    for c in ids:
        grp = tracks[tracks["cluster"] == c]
        if membership == "ever":
            snaps = grp["snapshot"].to_numpy(int)
        elif membership == "last":
            snaps = [int(grp["snapshot"].max())]
        else:
            snaps = [int(grp.loc[grp["mass"].idxmax(), "snapshot"])]
        sinks = [lab.index.to_numpy(np.int64)[lab.to_numpy() == c]
                 for lab in (trace.labels[k] for k in snaps)]
        mem = np.unique(np.concatenate(sinks)) if sinks else np.zeros(0, np.int64)
        if len(mem) >= min_members:
            out[c] = mem
    return out


def _check_systems(systems):
    if not isinstance(systems, Mapping) or not systems:
        raise ValueError("systems: expected a non-empty mapping name -> sink ids "
                         "(e.g. from traced_systems)")
    out = {}
    for name, ids in systems.items():
        a = np.unique(np.asarray(list(ids), dtype=np.int64)) if not np.isscalar(ids) \
            else None
        if a is None or a.size == 0:
            raise ValueError(f"systems[{name!r}]: expected a non-empty sequence of sink ids")
        out[name] = a
    return out


# --------------------------------------------------------------------------
# pure functions
# --------------------------------------------------------------------------
@cu.code_units(mass=cu.MASS)
def hmr_is_defined(mass):
    """The thesis rule for a half-mass radius (7.4, Fig. 7.5).

    Parameters
    ----------
    mass : (N,) array_like
        Masses of the mass elements [Msun] (sinks, or sinks and gas still to
        be accreted).

    Returns
    -------
    bool
        True when there are at least three elements and none is heavier than
        all the others together (max m <= M / 2).
    """
    m = np.asarray(mass, dtype=float).reshape(-1)
    if m.size < 3:
        return False
    total = m.sum()
    return bool(total > 0 and m.max() <= 0.5 * total)


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS)
def rule_half_mass_radius(pos, mass):
    """Half-mass radius about the centre of mass, NaN where the rule fails.

    Parameters
    ----------
    pos : (N, 3) array_like
        Positions [pc].
    mass : (N,) array_like
        Masses [Msun].

    Returns
    -------
    float
        `clustertrace.properties.half_mass_radius` [pc] if `hmr_is_defined`,
        else NaN.
    """
    if not hmr_is_defined(mass):
        return float("nan")
    return float(half_mass_radius(pos, mass))


@cu.code_units(mass=cu.MASS, r_half=cu.LENGTH)
def density_inside_half_mass(mass, r_half):
    """Mean volume density inside the half-mass radius (Figs. 7.7, 7.8).

    Parameters
    ----------
    mass : float or ndarray
        Total mass of the system [Msun].
    r_half : float or ndarray
        Its half-mass radius [pc].

    Returns
    -------
    float or ndarray
        (M / 2) / (4 pi r_half^3 / 3) [Msun pc^-3]; NaN where r_half is NaN
        or not positive.
    """
    r = np.asarray(r_half, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(r > 0, 0.5 * np.asarray(mass, float) / (4.0 / 3.0 * np.pi * r ** 3),
                       np.nan)
    return float(rho) if rho.ndim == 0 else rho


# --------------------------------------------------------------------------
# one snapshot
# --------------------------------------------------------------------------
@dataclass
class _Frame:
    """The arrays of one snapshot the diagnostics need (code units)."""

    time: float
    ids: np.ndarray            # sinks sorted by id
    pos: np.ndarray
    vel: np.ndarray
    mass: np.ndarray
    rho: np.ndarray            # eq. 6.1 among all sinks
    gas_sink: np.ndarray       # per remaining gas particle: sink it goes to
    gas_pos: np.ndarray
    gas_mass: np.ndarray
    gas_id: np.ndarray
    gas_vel: np.ndarray
    all_gas_pos: np.ndarray | None
    all_gas_mass: np.ndarray | None
    all_gas_sink: np.ndarray | None


def _read_frame(snap, history, neighbours, keep_all_gas):
    s = snap.sinks
    if len(s):
        for c in ("id", "pos", "vel", "mass"):
            if c not in s:
                raise ValueError(f"series: snapshot at t={snap.time} Myr has no sink "
                                 f"column {c!r}; the diagnostics need id, pos, vel, mass")
        ids = np.asarray(s["id"], np.int64)
        o = np.argsort(ids, kind="stable")
        ids, pos = ids[o], np.asarray(s["pos"], float)[o]
        vel, mass = np.asarray(s["vel"], float)[o], np.asarray(s["mass"], float)[o]
    else:
        ids, pos, vel, mass = (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)),
                               np.zeros(0))
    rho = local_density(pos, mass, neighbours) if len(ids) else np.zeros(0)
    z3, z1 = np.zeros((0, 3)), np.zeros(0)
    gsink, gpos, gmass, gid, gvel = np.zeros(0, np.int64), z3, z1, np.zeros(0, np.int64), z3
    all_pos = all_mass = all_sink = None
    if history is not None and len(snap.gas):
        gid_all = np.asarray(snap.gas["id"], np.int64)
        sid, tacc = history.lookup(gid_all)
        keep = (sid >= 0) & (tacc > snap.time)
        gp_all = np.asarray(snap.gas["pos"], float)
        gm_all = np.asarray(snap.gas["mass"], float)
        gv_all = np.asarray(snap.gas["vel"], float) if "vel" in snap.gas else \
            np.full(gp_all.shape, np.nan)
        gsink, gpos, gmass = sid[keep], gp_all[keep], gm_all[keep]
        gid, gvel = gid_all[keep], gv_all[keep]
        if keep_all_gas:
            all_pos, all_mass, all_sink = gp_all, gm_all, np.where(keep, sid, -1)
        snap.gas.release()
    return _Frame(float(snap.time), ids, pos, vel, mass, rho, gsink, gpos, gmass, gid, gvel,
                  all_pos, all_mass, all_sink)


def _protosinks(frame, history, members):
    """Protosink rows (sink id, gas position, velocity) of members not formed yet."""
    pending = members[~np.isin(members, frame.ids)]
    if history is None or not len(pending) or not len(frame.gas_id):
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    pid = history.protosink_ids(pending)
    o = np.argsort(frame.gas_id)
    j = np.clip(np.searchsorted(frame.gas_id[o], pid), 0, len(o) - 1)
    hit = frame.gas_id[o][j] == pid
    return pending[hit], frame.gas_pos[o[j[hit]]], frame.gas_vel[o[j[hit]]]


def _nan_energies():
    return {k: np.nan for k in ("n_external", "median_tidal_ratio", "fraction_tidal_above_1",
                                "e_kin", "e_grav_pair", "e_grav_sph", "e_tid_vec",
                                "e_tid_pair", "e_tid_sph", "q_kin_sph", "q_tid_sph",
                                "q_kin_pair", "q_tid_pair")}


def _energetics(mp, mv, mm, ep, em, *, r_half, opts):
    """Tidal forces, energies and binding ratios of one system (one snapshot).

    Returns (row dict, TidalForces).
    """
    kw = dict(softening=opts["softening"], external_softening=opts["softening"],
              radius=opts["external_radius"], reference=opts["reference"], G=cu.G)
    tf = tidal_forces(mp, mm, ep, em, method=opts["method"], **kw)
    e_kin = kinetic_energy(mm, mv)
    e_pair = gravitational_energy_pairwise(mp, mm, opts["softening"], method=opts["method"])
    e_sph = gravitational_energy_spherical(mp, mm, softening=opts["softening"])
    e_vec = tidal_energy_vector(mp, mm, ep, em, forces=tf).expansive
    e_tp = (tidal_energy_pairwise(mp, mm, ep, em, **kw).expansive if opts["pair_form"]
            else np.nan)
    if np.isfinite(r_half):
        e_ts = tidal_energy_spherical(mp, mm, ep, em, r_half=r_half,
                                      radius=opts["external_radius"]).expansive
        q_kin_sph, q_tid_sph = binding_ratios(e_kin, e_sph, e_ts)
    else:
        e_ts = np.nan
        q_kin_sph, q_tid_sph = binding_ratios(e_kin, e_sph)[0], np.nan
    q_kin_pair, q_tid_pair = binding_ratios(e_kin, e_pair, e_vec)
    ratio = tf.ratio[~np.isnan(tf.ratio)]
    row = {"n_external": int(tf.external_used.sum()), "median_tidal_ratio": tf.median_ratio,
           "fraction_tidal_above_1": float(np.mean(ratio > 1)) if ratio.size else np.nan,
           "e_kin": e_kin, "e_grav_pair": e_pair, "e_grav_sph": e_sph, "e_tid_vec": e_vec,
           "e_tid_pair": e_tp, "e_tid_sph": e_ts, "q_kin_sph": q_kin_sph,
           "q_tid_sph": q_tid_sph, "q_kin_pair": q_kin_pair, "q_tid_pair": q_tid_pair}
    return row, tf


def _external(frame, sel, gas_sel, opts):
    """External sources of a system: non-member sinks, optionally other gas."""
    ep, em = frame.pos[~sel], frame.mass[~sel]
    if opts["external_gas"] and frame.all_gas_pos is not None:
        ep = np.concatenate([ep, frame.all_gas_pos[gas_sel]])
        em = np.concatenate([em, frame.all_gas_mass[gas_sel]])
    return ep, em


def _system_rows(k, frame, name, members, history, opts):
    """(system row, member rows) of one system at one snapshot."""
    t = frame.time
    sel = np.isin(frame.ids, members)
    sp, sv, sm = frame.pos[sel], frame.vel[sel], frame.mass[sel]
    gsel = np.isin(frame.gas_sink, members)
    gp, gm = frame.gas_pos[gsel], frame.gas_mass[gsel]
    n = int(sel.sum())
    nan3 = np.full(3, np.nan)
    com = centre_of_mass(sp, sm) if n else nan3
    vcom = centre_of_mass(sv, sm) if n else nan3
    allp, allm = np.concatenate([sp, gp]), np.concatenate([sm, gm])
    com_c = centre_of_mass(allp, allm) if len(allm) else nan3
    hmr_s = rule_half_mass_radius(sp, sm) if n else np.nan
    hmr_c = rule_half_mass_radius(allp, allm) if len(allm) else np.nan
    r_com = np.linalg.norm(sp - com, axis=1) if n else np.zeros(0)
    inside = r_com <= hmr_s if np.isfinite(hmr_s) else np.zeros(n, bool)
    rho = frame.rho[sel]
    rho_in = rho[inside & np.isfinite(rho)]
    row = {"time": t, "snapshot": k, "system": name, "n_members": n, "n_gas": int(gsel.sum()),
           "m_sinks": float(sm.sum()), "m_gas": float(gm.sum()),
           "m_conserved": float(sm.sum() + gm.sum()),
           "x": com[0], "y": com[1], "z": com[2], "vx": vcom[0], "vy": vcom[1], "vz": vcom[2],
           "x_cons": com_c[0], "y_cons": com_c[1], "z_cons": com_c[2],
           "hmr_sinks": hmr_s, "hmr_conserved": hmr_c,
           "rho_hmr_sinks": density_inside_half_mass(sm.sum(), hmr_s),
           "rho_hmr_conserved": density_inside_half_mass(sm.sum() + gm.sum(), hmr_c),
           "n_inside_hmr": int(inside.sum()),
           "rho_local_median": float(np.median(rho_in)) if rho_in.size else np.nan}
    ratio = np.full(n, np.nan)
    radial = np.full(n, np.nan)
    if n >= 2:
        gas_ext = None
        if opts["external_gas"] and frame.all_gas_sink is not None:
            gas_ext = ~np.isin(frame.all_gas_sink, members)
        ep, em = _external(frame, sel, gas_ext, opts)
        r_half = hmr_s if opts["tidal_r_half"] == "sinks" else hmr_c
        energ, tf = _energetics(sp, sv, sm, ep, em, r_half=r_half, opts=opts)
        ratio, radial = tf.ratio, tf.radial
        row.update(energ)
    else:
        row.update(_nan_energies())
    mrows = {"time": t, "snapshot": k, "system": name, "sink_id": frame.ids[sel],
             "formed": np.ones(n, bool), "mass": sm, "x": sp[:, 0], "y": sp[:, 1],
             "z": sp[:, 2], "vx": sv[:, 0], "vy": sv[:, 1], "vz": sv[:, 2], "r_com": r_com,
             "rho_local": rho, "inside_hmr": inside, "tidal_ratio": ratio,
             "a_tid_radial": radial}
    parts = [pd.DataFrame(mrows)]
    pid, ppos, pvel = _protosinks(frame, history, members)
    if len(pid):
        nanp = np.full(len(pid), np.nan)
        parts.append(pd.DataFrame({
            "time": t, "snapshot": k, "system": name, "sink_id": pid,
            "formed": np.zeros(len(pid), bool), "mass": nanp, "x": ppos[:, 0],
            "y": ppos[:, 1], "z": ppos[:, 2], "vx": pvel[:, 0], "vy": pvel[:, 1],
            "vz": pvel[:, 2], "r_com": nanp, "rho_local": nanp,
            "inside_hmr": np.zeros(len(pid), bool), "tidal_ratio": nanp,
            "a_tid_radial": nanp}))
    return row, parts




def _options(external_gas, external_radius, reference, neighbours, tidal_r_half, softening,
             pair_form, method):
    if reference not in REFERENCES:
        raise ValueError(f"reference: expected one of {REFERENCES}, got {reference!r}")
    if tidal_r_half not in ("sinks", "conserved"):
        raise ValueError(f"tidal_r_half: expected 'sinks' or 'conserved', got {tidal_r_half!r}")
    if method not in ("direct", "tree"):
        raise ValueError(f"method: expected 'direct' or 'tree', got {method!r}")
    if external_radius is not None:
        external_radius = float(external_radius)
        if not external_radius > 0:
            raise ValueError(f"external_radius: expected a positive length [pc], "
                             f"got {external_radius}")
    soft = float(softening)
    if not soft >= 0:
        raise ValueError(f"softening: expected a length >= 0 [pc], got {softening}")
    return {"external_gas": bool(external_gas), "external_radius": external_radius,
            "reference": reference, "neighbours": tuple(int(x) for x in neighbours),
            "tidal_r_half": tidal_r_half, "softening": soft, "pair_form": bool(pair_form),
            "method": method}


@cu.code_units(external_radius=cu.LENGTH, softening=cu.LENGTH)
def system_diagnostics(series, systems, *, history=None, external_gas=False,
                       external_radius=None, reference="com", neighbours=(5, 6, 7),
                       tidal_r_half="sinks", softening=0.0, pair_form=True,
                       method="direct", progress=None) -> SystemDiagnostics:
    """Chapter-7 diagnostics of every system at every snapshot.

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
        Streamed one snapshot at a time; sink columns ``id, pos, vel, mass``
        (and gas ``id, pos, mass`` when ``history`` is given).
    systems : mapping
        System name (e.g. a traced cluster id from `traced_systems`, or any
        label a user chooses) -> sequence of sink ids.
    history : AccretionHistory, optional
        Accretion history: gives the conserved mass (sinks + gas still to be
        accreted by the member sinks) and the protosinks of members not
        formed yet.  Without it the conserved mass is the member sinks
        present (recorded in ``attrs["conserved_mass"]``).
    external_gas : bool
        Add every gas particle not to be accreted by the system to its
        external sources (thesis default: sinks only).  Needs ``history``.
    external_radius : float, optional
        Only external sources within this distance of the centre of mass
        [pc] (default all).
    reference : {"com", "mean", "force"}
        Reading of the subtracted mean pull (`clustertrace.tidal`).
    neighbours : sequence of int
        Neighbour ranks of the local density (eq. 6.1).
    tidal_r_half : {"sinks", "conserved"}
        Which half-mass radius enters eq. 7.4 (default the sinks-only one:
        the thesis's energies are those of the formed sinks).
    softening : float
        Cubic-spline softening length [pc] of every sink in the gravity sums
        (0: Newtonian, the thesis's sums).
    pair_form : bool
        Compute the eq.-7.3 tidal energy (O(members x sources)); False: NaN.
    method : {"direct", "tree"}
        Gravity solver of the tidal forces and pairwise energies.
    progress : callable, optional
        Called with (snapshots done, total).

    Returns
    -------
    SystemDiagnostics
        ``systems`` (one row per system per snapshot; columns and units in
        `SYSTEM_UNITS`: energies, ratios and tidal columns are NaN with fewer
        than two member sinks, half-mass radii and densities NaN where the
        half-mass rule fails, ``q_tid_sph`` NaN where the half-mass radius of
        eq. 7.4 is undefined), ``members`` (`MEMBER_UNITS`), ``member_sets``,
        ``final_sinks``, ``parameters``.
    """
    sets = _check_systems(systems)
    opts = _options(external_gas, external_radius, reference, neighbours, tidal_r_half,
                    softening, pair_form, method)
    if opts["external_gas"] and history is None:
        raise ValueError("external_gas=True needs the accretion history (history=) to "
                         "tell the system's gas from the rest")
    rows, mparts, final = [], [], None
    n = len(series)
    if n == 0:
        raise ValueError("series: expected at least one snapshot")
    prev_t = -np.inf
    for k in range(n):
        frame = _read_frame(series[k], history, opts["neighbours"], opts["external_gas"])
        if not frame.time > prev_t:
            raise ValueError("series: expected snapshots in strictly increasing time order")
        prev_t = frame.time
        for name, members in sets.items():
            row, parts = _system_rows(k, frame, name, members, history, opts)
            rows.append(row)
            mparts += parts
        if k == n - 1:
            final = pd.DataFrame({"sink_id": frame.ids, "mass": frame.mass,
                                  "x": frame.pos[:, 0], "y": frame.pos[:, 1],
                                  "z": frame.pos[:, 2], "vx": frame.vel[:, 0],
                                  "vy": frame.vel[:, 1], "vz": frame.vel[:, 2]})
        if progress:
            progress(k + 1, n)
    sys_df = cc.annotate(pd.DataFrame(rows, columns=list(SYSTEM_UNITS)), "system_diagnostics")
    mem_df = pd.concat(mparts, ignore_index=True) if mparts else \
        pd.DataFrame(columns=list(MEMBER_UNITS))
    mem_df = cc.annotate(mem_df[list(MEMBER_UNITS)], "system_members")
    conserved = ("sinks + gas still to be accreted" if history is not None
                 else "sinks only (no accretion history given)")
    params = dict(opts, conserved_mass=conserved)
    sys_df.attrs.update(conserved_mass=conserved, reference=reference)
    return SystemDiagnostics(sys_df, mem_df, sets, cc.annotate(final, "final_sinks"), params)


# --------------------------------------------------------------------------
# Fig. 7.4 particles
# --------------------------------------------------------------------------
MAP_UNITS = cc.schema("system_map")


def system_map_table(series, systems, snapshots, *, history=None, background=20000, seed=0):
    """Particles of chosen systems at chosen snapshots (Fig. 7.4).

    Parameters
    ----------
    series : SnapshotSeries or sequence of Snapshot
    systems : mapping
        System name -> sink ids (e.g. the association and its comparisons).
    snapshots : sequence of int
        Snapshot indices (the thesis: start, near maximum compactness, end).
    history : AccretionHistory, optional
        Needed for the gas still to be accreted by each system.
    background : int
        At most this many gas particles of the environment per snapshot,
        drawn without replacement with ``seed`` (all if fewer).
    seed : int
        Seed of the background subsample.

    Returns
    -------
    pandas.DataFrame
        ``snapshot, time, system`` (None for the environment), ``kind``
        (``"sink"``, ``"gas"`` still to be accreted by the system, or
        ``"environment"`` for other gas), ``x, y, z`` [pc].
    """
    sets = _check_systems(systems)
    rng = np.random.default_rng(seed)
    parts = []
    for k in snapshots:
        k = int(k)
        if not 0 <= k < len(series):
            raise ValueError(f"snapshots: index {k} outside 0..{len(series) - 1}")
        snap = series[k]
        t = float(snap.time)
        s = snap.sinks
        sid = np.asarray(s["id"], np.int64) if len(s) else np.zeros(0, np.int64)
        spos = np.asarray(s["pos"], float) if len(s) else np.zeros((0, 3))
        gpos = np.asarray(snap.gas["pos"], float) if len(snap.gas) else np.zeros((0, 3))
        gsink = np.full(len(gpos), -1, np.int64)
        if history is not None and len(gpos):
            sk, tacc = history.lookup(np.asarray(snap.gas["id"], np.int64))
            gsink = np.where((sk >= 0) & (tacc > t), sk, -1)
        if len(snap.gas):
            snap.gas.release()
        owned = np.zeros(len(gpos), bool)
        for name, mem in sets.items():
            ss, gs = np.isin(sid, mem), np.isin(gsink, mem)
            owned |= gs
            for kind, p in (("sink", spos[ss]), ("gas", gpos[gs])):
                parts.append(pd.DataFrame({"snapshot": k, "time": t, "system": [name] * len(p),
                                           "kind": kind, "x": p[:, 0], "y": p[:, 1],
                                           "z": p[:, 2]}))
        env = np.flatnonzero(~owned)
        if len(env) > background:
            env = np.sort(rng.choice(env, int(background), replace=False))
        p = gpos[env]
        parts.append(pd.DataFrame({"snapshot": k, "time": t, "system": [None] * len(p),
                                   "kind": "environment", "x": p[:, 0], "y": p[:, 1],
                                   "z": p[:, 2]}))
    out = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=list(MAP_UNITS))
    return cc.annotate(out, "system_map")
