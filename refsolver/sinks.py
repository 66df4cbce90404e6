"""Sink particles: creation and accretion (thesis 2.7; Bate, Bonnell & Price 1995).

`SinkModule` is a hook ``hook(state, derivs, t)`` that the integrator calls
after each completed smallest-bin substep.  In one call it

1. **accretes** gas onto the existing sinks (BBP95 section 2.2.3, as sphNG):
   gas inside ``r_in`` of a sink unconditionally; gas between ``r_in`` and
   ``r_out`` if it is bound to the sink (e = |dv|^2/2 - G M/r < 0), more
   bound to it than to any other sink, and its specific angular momentum
   about the sink is below that of a circular orbit at ``r_out``
   (j^2 < G M r_out).  All tests use the sink properties from before the
   call, so the order of the gas does not matter.  The sink takes the mass,
   momentum and angular momentum (as spin) and moves to the centre of mass;
2. **creates** sinks (BBP95 section 2.2.2, the six conditions of thesis
   2.7.1, as sphNG): candidates in order of decreasing density with
   rho > rho_crit, 2h < r_out, farther than r_crit from every sink, all gas
   within r_out of the candidate active; over that gas: mass >= min_mass,
   div a < 0, alpha = E_th/|E_grav| <= 1/2, alpha + beta <= 1 with
   beta = |E_rot|/|E_grav|, E_grav + E_kin + E_th < 0.  The new sink takes
   the mass, centre-of-mass position and velocity and the angular momentum
   about the centre of mass (spin) of that gas; its id is the candidate's
   gas id;
3. removes the accreted and the sink-forming gas (one call of the
   ``remove_gas`` function), appends the new sinks (one call of
   ``add_sinks``) and reports every event through ``record(kind, **fields)``.

The clump energies of the creation tests are computed by
`refsolver.sink_energies.clump_energies`.  `sink_timestep_limit` gives the
timestep limits of gas near sinks and of sinks.  `refsolver.events.EventRecorder` collects the records into a
`clustertrace.core.snapshot.EventLog`.  Units: clustertrace code units (pc, Msun,
Myr, G = `clustertrace.core.units.G`).  See docs/sinks.md.
"""
from __future__ import annotations

import functools
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from clustertrace.core import units as cu

from . import particle_edits
from .events import dispatch_record
from .sink_energies import FRAMES, clump_energies
from .params import ParameterError, SimParams, SinkParams

__all__ = ["SinkModule", "SinkStepReport", "sink_timestep_limit", "remove_gas", "add_sinks", "GAS_FIELDS",
           "FAIL_REASONS"]

#: State attributes of length N (gas), in the order `remove_gas` filters them.
GAS_FIELDS = ("pos", "vel", "mass", "u", "h", "id", "rho")
#: Reasons a creation candidate is rejected, in the order they are tested
#: (keys of `SinkModule.stats`, together with ``"created"``).
FAIL_REASONS = ("near_sink", "inactive", "min_mass", "div_a", "alpha", "alpha_beta",
                "energy")
_THERMAL = ("u", "pressure")
#: Pairs (gas x sinks) handled per block in the accretion test (memory bound).
_BLOCK = 1 << 20


# ---------------------------------------------------------------------------
# state edits: the two functions the integrator may replace
# ---------------------------------------------------------------------------
def remove_gas(state, mask):
    """Remove the gas particles where ``mask`` is True.

    The one place where `SinkModule` removes gas.  Delegates to
    `refsolver.particle_edits.remove_gas`, which also filters the integrator's
    per-particle memory (``g_`` arrays) and has the integrator re-index the
    hook's derivatives after the hook returns.

    Parameters
    ----------
    state : refsolver.state.State
        Modified in place.
    mask : (N,) ndarray of bool
        True for the particles to remove.
    """
    particle_edits.remove_gas(state, mask)


def add_sinks(state, pos, vel, mass, ids, t_form, spin=None):
    """Append K sinks: the one place where `SinkModule` adds sinks.

    Delegates to `refsolver.particle_edits.add_sinks` (same signature), which
    also extends the integrator's ``s_`` memory.

    Parameters
    ----------
    state : refsolver.state.State
        Modified in place.
    pos, vel : (K, 3) array_like
        Positions [pc] and velocities [pc/Myr].
    mass, t_form : (K,) array_like
        Masses [Msun] and formation times [Myr].
    ids : (K,) array_like of int
        Sink ids (the protosink gas ids).
    spin : (K, 3) array_like, optional
        Spins [Msun pc^2/Myr]; default 0.
    """
    particle_edits.add_sinks(state, pos, vel, mass, ids, t_form, spin=spin)


# ---------------------------------------------------------------------------
# the hook
# ---------------------------------------------------------------------------
@dataclass
class SinkStepReport:
    """What one `SinkModule` call did.

    Attributes
    ----------
    accreted_ids : ndarray of int64
        Gas ids accreted onto existing sinks.
    accreted_by : ndarray of int64
        The sink id that took each of them.
    created_ids : ndarray of int64
        Ids of the new sinks.
    member_ids : list of ndarray
        Gas ids that formed each new sink (the protosink included).
    """

    accreted_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    accreted_by: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    created_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    member_ids: list = field(default_factory=list)

    @property
    def n_accreted(self) -> int:
        """Number of gas particles accreted onto existing sinks."""
        return len(self.accreted_ids)

    @property
    def n_created(self) -> int:
        """Number of sinks created."""
        return len(self.created_ids)


class SinkModule:
    """Sink creation and accretion as an integrator hook.

    Parameters
    ----------
    params : refsolver.params.SinkParams
        Radii [pc], rho_crit [Msun/pc^3], min_mass [Msun], creation frame.
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    record : callable, optional
        ``record(kind, **fields)``, called once per call with accretions
        (``kind="accretion"``, arrays named as
        `clustertrace.core.snapshot.ACCRETION_COLUMNS`) and once per new sink
        (``kind="creation"``: ``sink_id``, ``protosink_id``, ``time``,
        ``n_members``, ``member_ids`` and the sink's ``mass``, ``pos``,
        ``vel``, ``spin``); e.g. a `refsolver.events.EventRecorder`.
    remove_gas : callable, optional
        ``remove_gas(state, mask)`` removing the gas where ``mask`` is True;
        default `remove_gas` (the integrator's helper).
    add_sinks : callable, optional
        ``add_sinks(state, pos, vel, mass, ids, t_form, spin=None)``; default
        `add_sinks` (the integrator's helper).
    active : {"auto", "all"}
        Which gas counts as active when the caller passes no mask:
        ``"auto"`` (default) the gas synchronised at ``state.t``
        (`refsolver.timebins.synchronised`: integrated values, not
        predictions) once the integrator memory is initialised, else all;
        ``"all"``: all gas.
    thermal : {"u", "pressure"}
        Specific thermal energy of the creation test: ``"u"`` (state.u, the
        adiabatic gas) or ``"pressure"`` (3/2 P/rho from the derivatives, the
        isothermal convention of sphNG/Phantom).

    Attributes
    ----------
    stats : collections.Counter
        Candidates rejected per reason (`FAIL_REASONS`) and ``"created"``.
    last_rejections : list of dict
        Candidates rejected in the last call: gas id, reason and the
        energies when they were computed (for tuning).
    """

    def __init__(self, params: SinkParams, G=cu.G, *, record=None, remove_gas=remove_gas,
                 add_sinks=add_sinks, thermal="u", active="auto"):
        _validate(params)
        if thermal not in _THERMAL:
            raise ParameterError(f"thermal must be one of {_THERMAL}, got {thermal!r}")
        if active not in ("auto", "all"):
            raise ParameterError(f"active must be 'auto' or 'all', got {active!r}")
        self.active = active
        self.params = params
        self.G = float(G)
        self.record = record
        self.remove_gas = remove_gas
        self.add_sinks = add_sinks
        self.thermal = thermal
        self.stats = Counter()
        self.last_rejections = []

    def attach(self, recorder):
        """Send the records to ``recorder``: anything with ``accretion(time,
        gas_id, sink_id, pos, vel, mass)`` and ``creation(time, sink_id,
        protosink_id, member_ids)``, e.g. the run's
        `refsolver.events.EventRecorder` (`refsolver.events.dispatch_record`).

        Called by `refsolver.simulation.run` for hooks that have it.
        """
        self.record = functools.partial(dispatch_record, recorder)

    # -- hook -----------------------------------------------------------------
    def __call__(self, state, derivs, t, active=None) -> SinkStepReport:
        """Accrete, create, then remove the gas that went into sinks.

        Parameters
        ----------
        state : refsolver.state.State
            Modified in place (gas removed, sinks updated and appended).
        derivs : refsolver.state.Derivs or None
            Derivatives of the current gas (``acc``, ``rho``, ``h``, and
            ``pressure`` for ``thermal="pressure"``); arrays of length N.
            None: only accretion is done (creation needs accelerations).
            Not used after the gas removal; `refsolver.particle_edits.remove_gas`
            has the integrator re-index it once the hook returns.
        t : float
            Time [Myr] of the records and of ``t_form``.
        active : (N,) ndarray of bool, optional
            Gas updated on this substep.  Only active gas is tested for
            accretion, and all gas within r_out of a creation candidate must
            be active.  Default: see the ``active`` option of the module.

        Returns
        -------
        SinkStepReport
        """
        report = SinkStepReport()
        self.last_rejections = []
        if not self.params.enabled or state.n_gas == 0:
            return report
        n = state.n_gas
        if active is None and self.active == "auto" and state.integrator.get("initialized"):
            from .timebins import synchronised
            active = synchronised(state)
        if active is not None:
            active = np.asarray(active, dtype=bool)
            if active.shape != (n,):
                raise ValueError(f"active: expected shape ({n},), got {active.shape}")
        if derivs is not None and len(derivs.acc) != n:
            raise ValueError(f"derivs: arrays of length {len(derivs.acc)} for {n} gas "
                             "particles")
        removed = np.zeros(n, dtype=bool)
        # 1. accretion onto the existing sinks (their properties before the call)
        gi, si = self.find_accretion(state, active)
        if len(gi):
            self._record_accretion(state, gi, si, t)
            self.apply_accretion(state, gi, si)
            removed[gi] = True
            report.accreted_ids = state.id[gi].copy()
            report.accreted_by = state.sink_id[si].copy()
        # 2. creation
        if derivs is not None:
            new = self.find_creations(state, derivs, removed, active)
            for members, sink in new:
                removed[members] = True
                report.member_ids.append(state.id[members].copy())
                self._record_creation(sink, state.id[members], t)
            if new:
                sinks = [s for _, s in new]
                ids = np.array([s["id"] for s in sinks], dtype=np.int64)
                self.add_sinks(state, np.array([s["pos"] for s in sinks]),
                               np.array([s["vel"] for s in sinks]),
                               np.array([s["mass"] for s in sinks]), ids,
                               np.full(len(ids), float(t)),
                               spin=np.array([s["spin"] for s in sinks]))
                report.created_ids = ids
        # 3. removal of everything that went into sinks
        if removed.any():
            self.remove_gas(state, removed)
        return report

    # -- accretion --------------------------------------------------------------
    def find_accretion(self, state, active=None):
        """Which gas particles the existing sinks accrete, and onto which sink.

        Parameters
        ----------
        state : refsolver.state.State
        active : (N,) ndarray of bool, optional
            Only these gas particles are tested (default all).

        Returns
        -------
        gas_index, sink_index : ndarray of int64
            Pairs (gas particle, sink), gas indices ascending, each gas
            particle at most once.

        Notes
        -----
        For gas within r_out of at least one sink, against every sink s:
        e_s = |v - V_s|^2/2 - G M_s/|x - X_s| (specific two-body energy with
        the sink as a fixed point mass, sphNG) and
        j_s^2 = |(x - X_s) x (v - V_s)|^2.  Inside r_in of some sink: accreted
        by the most bound of the sinks within r_in.  Otherwise by the most
        bound sink s* (lowest e over all sinks) if |x - X_s*| < r_out,
        e_s* < 0 and j_s*^2 < G M_s* r_out.
        """
        p = self.params
        m = state.n_sinks
        empty = np.zeros(0, dtype=np.int64)
        if m == 0 or state.n_gas == 0:
            return empty, empty
        cand = np.arange(state.n_gas) if active is None else np.flatnonzero(active)
        if not len(cand):
            return empty, empty
        d, _ = cKDTree(state.sink_pos).query(state.pos[cand], k=1,
                                             distance_upper_bound=p.r_out)
        cand = cand[d < p.r_out]
        if not len(cand):
            return empty, empty
        owner = np.full(len(cand), -1, dtype=np.int64)
        block = max(1, _BLOCK // m)
        for a in range(0, len(cand), block):
            idx = cand[a:a + block]
            owner[a:a + block] = self._owners(state.pos[idx], state.vel[idx], state)
        ok = owner >= 0
        return cand[ok].astype(np.int64), owner[ok]

    def _owners(self, x, v, state):
        p, G = self.params, self.G
        dx = x[:, None, :] - state.sink_pos[None, :, :]
        dv = v[:, None, :] - state.sink_vel[None, :, :]
        r = np.sqrt(np.einsum("ijk,ijk->ij", dx, dx))
        v2 = np.einsum("ijk,ijk->ij", dv, dv)
        with np.errstate(divide="ignore"):
            e = 0.5 * v2 - G * state.sink_mass[None, :] / r
        rows = np.arange(len(x))
        inner = r < p.r_in
        has_in = inner.any(axis=1)
        s_in = np.argmin(np.where(inner, e, np.inf), axis=1)
        s_best = np.argmin(e, axis=1)
        jv = np.cross(dx[rows, s_best], dv[rows, s_best])
        j2 = np.einsum("ij,ij->i", jv, jv)
        ok = ((r[rows, s_best] < p.r_out) & (e[rows, s_best] < 0.0)
              & (j2 < G * state.sink_mass[s_best] * p.r_out))
        return np.where(has_in, s_in, np.where(ok, s_best, -1))

    @staticmethod
    def apply_accretion(state, gas_index, sink_index):
        """Add accreted gas to the sinks, conserving mass, momentum and spin.

        For each sink s with accreted set A (sink mass M, position X,
        velocity V, spin S before):
        M' = M + sum_A m, X' = X + sum_A m (x - X)/M',
        V' = V + sum_A m (v - V)/M',
        S' = S + M (X - X') x (V - V') + sum_A m (x - X') x (v - V'),
        i.e. the total angular momentum of sink and gas about the new centre
        of mass, so that M X x V + S + sum m x x v is unchanged.

        Parameters
        ----------
        state : refsolver.state.State
            Its sink mass, position, velocity and spin arrays are replaced by
            new arrays; the gas is not removed here.
        gas_index, sink_index : (K,) ndarray of int
            Accretion pairs (`find_accretion`).
        """
        g = np.asarray(gas_index, dtype=np.int64)
        s = np.asarray(sink_index, dtype=np.int64)
        if not len(g):
            return
        msk = state.n_sinks
        mg = state.mass[g]
        M0 = state.sink_mass.copy()
        X0, V0 = state.sink_pos.copy(), state.sink_vel.copy()
        dM = np.bincount(s, weights=mg, minlength=msk)
        M1 = M0 + dM
        dpx = np.zeros((msk, 3))
        dpv = np.zeros((msk, 3))
        np.add.at(dpx, s, mg[:, None] * (state.pos[g] - X0[s]))
        np.add.at(dpv, s, mg[:, None] * (state.vel[g] - V0[s]))
        hit = dM > 0
        X1, V1 = X0.copy(), V0.copy()
        X1[hit] += dpx[hit] / M1[hit, None]
        V1[hit] += dpv[hit] / M1[hit, None]
        spin = state.sink_spin.copy()
        spin[hit] += M0[hit, None] * np.cross(X0[hit] - X1[hit], V0[hit] - V1[hit])
        np.add.at(spin, s, mg[:, None] * np.cross(state.pos[g] - X1[s],
                                                  state.vel[g] - V1[s]))
        state.sink_mass, state.sink_pos = M1, X1
        state.sink_vel, state.sink_spin = V1, spin

    # -- creation -------------------------------------------------------------
    def candidates(self, state, derivs, removed=None, active=None):
        """Creation candidates passing the density, h and r_crit tests.

        Parameters
        ----------
        state : refsolver.state.State
        derivs : refsolver.state.Derivs
            ``rho`` and ``h`` of the gas.
        removed : (N,) ndarray of bool, optional
            Gas already taken this call.
        active : (N,) ndarray of bool, optional
            Only active gas can be a candidate.

        Returns
        -------
        ndarray of int64
            Gas indices with rho > rho_crit, 2h < r_out and distance > r_crit
            to every existing sink, in order of decreasing density (ties by
            id).
        """
        p = self.params
        ok = (derivs.rho > p.rho_crit) & (2.0 * derivs.h < p.r_out)
        if removed is not None:
            ok &= ~removed
        if active is not None:
            ok &= active
        cand = np.flatnonzero(ok)
        if len(cand) and state.n_sinks:
            d, _ = cKDTree(state.sink_pos).query(state.pos[cand], k=1)
            far = d > p.r_crit
            for i in cand[~far]:
                self._reject(state, i, "near_sink")
            cand = cand[far]
        order = np.lexsort((state.id[cand], -derivs.rho[cand]))
        return cand[order].astype(np.int64)

    def find_creations(self, state, derivs, removed=None, active=None):
        """Test the candidates in order and build the new sinks.

        Parameters
        ----------
        state : refsolver.state.State
            Not modified.
        derivs : refsolver.state.Derivs
            ``acc``, ``rho``, ``h`` (and ``pressure`` for
            ``thermal="pressure"``).
        removed : (N,) ndarray of bool, optional
            Gas already accreted this call (not available to new sinks).
        active : (N,) ndarray of bool, optional
            Active gas (default all).

        Returns
        -------
        list of (members, sink)
            ``members``: gas indices of the new sink (candidate included);
            ``sink``: dict with ``id``, ``mass``, ``pos``, ``vel``, ``spin``.

        Notes
        -----
        Only the densest candidate of each r_crit neighbourhood is tested in
        one call: candidates within r_crit of a tested one are deferred to
        the next call (counted as ``stats["deferred"]``).  A success would
        forbid them anyway (r_crit); after a failure they are retried on the
        next substep.  This bounds the cost of a dense region that is not
        yet bound (Phantom tests only the single densest particle per step).
        """
        p = self.params
        n = state.n_gas
        taken = np.zeros(n, dtype=bool) if removed is None else removed.copy()
        cand = self.candidates(state, derivs, taken, active)
        out = []
        if not len(cand):
            return out
        # neighbour structure over the available gas near the candidates
        lo = state.pos[cand].min(0) - p.r_out
        hi = state.pos[cand].max(0) + p.r_out
        inside = ~taken     # axis by axis: np.all(..., axis=1) over (N, 3) took 5-8x longer
        for k in range(3):
            x = state.pos[:, k]
            inside &= (x >= lo[k]) & (x <= hi[k])
        near = np.flatnonzero(inside)
        tree = cKDTree(state.pos[near])
        ctree = cKDTree(state.pos[cand])
        deferred = np.zeros(len(cand), dtype=bool)
        new_pos = []
        for k, i in enumerate(cand):
            if taken[i]:
                continue
            if deferred[k]:
                self.stats["deferred"] += 1
                continue
            if new_pos and np.min(np.linalg.norm(np.array(new_pos) - state.pos[i],
                                                 axis=1)) <= p.r_crit:
                self._reject(state, i, "near_sink")
                continue
            # one test per r_crit neighbourhood and call: the densest candidate
            deferred[ctree.query_ball_point(state.pos[i], p.r_crit)] = True
            members = near[tree.query_ball_point(state.pos[i], p.r_out)]
            members = members[~taken[members]]
            members = members[np.linalg.norm(state.pos[members] - state.pos[i], axis=1)
                              < p.r_out]
            members.sort()
            sink = self._test_clump(state, derivs, i, members, active)
            if sink is None:
                continue
            members = sink.pop("members", members)
            taken[members] = True
            new_pos.append(sink["pos"])
            out.append((members, sink))
            self.stats["created"] += 1
        return out

    def _reject(self, state, i, reason, energies=None):
        self.stats[reason] += 1
        self.last_rejections.append({"gas_id": int(state.id[i]), "reason": reason,
                                     "energies": energies})

    def _test_clump(self, state, derivs, i, members, active):
        p = self.params
        if p.override_factor > 0 and derivs.rho[i] > p.override_factor * p.rho_crit:
            return self._override(state, i, members, active)
        if active is not None and not active[members].all():
            self._reject(state, i, "inactive")
            return None
        mass = state.mass[members]
        mtot = float(mass.sum())
        if mtot < p.min_mass or len(members) < 2:
            self._reject(state, i, "min_mass")
            return None
        if self.thermal == "u":
            eth = state.u[members]
        else:
            eth = 1.5 * derivs.pressure[members] / derivs.rho[members]
        ci = int(np.searchsorted(members, i))
        en = clump_energies(state.pos[members], state.vel[members], mass, eth,
                            derivs.h[members], G=self.G, acc=derivs.acc[members],
                            frame=p.creation_frame, centre_index=ci)
        for reason, fail in (("div_a", not en.div_a < 0.0), ("alpha", en.alpha > 0.5),
                             ("alpha_beta", en.alpha + en.beta > 1.0),
                             ("energy", not en.e_total < 0.0)):
            if fail:
                self._reject(state, i, reason, en)
                return None
        return dict(_new_sink(state, i, members), energies=en)

    # -- records --------------------------------------------------------------
    def _override(self, state, i, members, active):
        """A sink from the active gas within r_out, no tests (``override_factor``)."""
        if active is not None:
            members = members[active[members]]
        self.stats["override"] += 1
        return dict(_new_sink(state, i, members), energies=None, members=members)

    def _record_accretion(self, state, gi, si, t):
        if self.record is None:
            return
        x, v = state.pos[gi], state.vel[gi]
        self.record("accretion", gas_id=state.id[gi].copy(),
                    sink_id=state.sink_id[si].copy(), time=np.full(len(gi), float(t)),
                    x=x[:, 0].copy(), y=x[:, 1].copy(), z=x[:, 2].copy(),
                    vx=v[:, 0].copy(), vy=v[:, 1].copy(), vz=v[:, 2].copy(),
                    mass=state.mass[gi].copy())

    def _record_creation(self, sink, member_ids, t):
        if self.record is None:
            return
        self.record("creation", sink_id=sink["id"], protosink_id=sink["id"],
                    time=float(t), n_members=len(member_ids),
                    member_ids=np.asarray(member_ids, dtype=np.int64).copy(),
                    mass=sink["mass"], pos=sink["pos"].copy(), vel=sink["vel"].copy(),
                    spin=sink["spin"].copy())


def _new_sink(state, i, members):
    """Mass, centre of mass, velocity and spin of the gas ``members`` (sorted
    indices, candidate ``i`` among them), relative to the candidate for
    round-off; the sink's id is the candidate's."""
    mass = state.mass[members]
    mtot = float(mass.sum())
    ci = int(np.searchsorted(members, i))
    x, v = state.pos[members], state.vel[members]
    X = x[ci] + (mass[:, None] * (x - x[ci])).sum(0) / mtot
    V = v[ci] + (mass[:, None] * (v - v[ci])).sum(0) / mtot
    spin = (mass[:, None] * np.cross(x - X, v - V)).sum(0)
    return {"id": int(state.id[i]), "mass": mtot, "pos": X, "vel": V, "spin": spin}


def _validate(p):
    if p.creation_frame not in FRAMES:
        raise ParameterError(f"sinks.creation_frame must be one of {FRAMES}, "
                             f"got {p.creation_frame!r}")
    for name in ("r_in", "r_out", "dt_eta", "dt_radius"):
        if not getattr(p, name) > 0:
            raise ParameterError(f"sinks.{name} must be > 0, got {getattr(p, name)!r}")
    if p.r_in > p.r_out:
        raise ParameterError(f"sinks.r_in ({p.r_in} pc) must not exceed sinks.r_out "
                             f"({p.r_out} pc)")
    for name in ("r_crit", "rho_crit", "min_mass", "override_factor"):
        if not getattr(p, name) >= 0:
            raise ParameterError(f"sinks.{name} must be >= 0, got {getattr(p, name)!r}")


# ---------------------------------------------------------------------------
# timesteps
# ---------------------------------------------------------------------------
def sink_timestep_limit(state, params, G=cu.G, *, softening=None, k_nearest=16,
                        gas=None):
    """Timestep limits from sinks for the gas near them and for the sinks.

    For a pair at separation r with relative speed |dv| and total mass M:

        dt <= eta min( sqrt(r_e^3 / (G M)), r_e / |dv| ),

    the first term a fraction eta / (2 pi) of the circular orbital period,
    the second the time to cross a fraction eta of the separation.

    * gas-sink pairs: gas within ``dt_radius * r_out`` of a sink, against
      its ``k_nearest`` nearest sinks in that range; M = M_sink + m_gas and
      r_e = max(r, r_in) (gas inside r_in is accreted at the end of the
      substep).  The pair limit applies to the gas particle and to the sink.
    * sink-sink pairs: all pairs; M = M_1 + M_2 and r_e = max(r, softening).

    Parameters
    ----------
    state : refsolver.state.State
    params : refsolver.params.SinkParams or SimParams
        ``dt_eta``, ``dt_radius``, ``r_in``, ``r_out``; with a SimParams the
        sink-sink softening is ``gravity.sink_softening``.
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2].
    softening : float, optional
        Sink-sink softening length [pc] (overrides the SimParams value;
        default 0 for a SinkParams).
    k_nearest : int
        Sinks considered per gas particle (the limit is exact whenever fewer
        sinks lie within ``dt_radius * r_out``).
    gas : (N,) array_like of bool, optional
        Evaluate only these gas particles (e.g. those choosing a new
        timestep); the others get inf and do not limit the sinks.

    Returns
    -------
    dt_gas : (N,) ndarray
        Largest allowed gas timestep [Myr]; inf far from sinks.
    dt_sink : (M,) ndarray
        Largest allowed sink timestep [Myr]; inf for a lone sink.
    """
    if isinstance(params, SimParams):
        sp = params.sinks
        soft = params.gravity.sink_softening if softening is None else softening
    else:
        sp = params
        soft = 0.0 if softening is None else softening
    n, m = state.n_gas, state.n_sinks
    dt_gas = np.full(n, np.inf)
    dt_sink = np.full(m, np.inf)
    if m == 0:
        return dt_gas, dt_sink
    eta = sp.dt_eta
    sel = np.arange(n) if gas is None else np.flatnonzero(np.asarray(gas, dtype=bool))
    if len(sel):
        reach = sp.dt_radius * sp.r_out
        tree = cKDTree(state.sink_pos)
        d1, _ = tree.query(state.pos[sel], k=1, distance_upper_bound=reach)
        sel = sel[np.isfinite(d1)]
    if len(sel):
        k = int(min(m, k_nearest))
        d, j = tree.query(state.pos[sel], k=k, distance_upper_bound=reach)
        d, j = d.reshape(len(sel), k), j.reshape(len(sel), k)
        row, col = np.nonzero(np.isfinite(d))
        if len(row):
            gi, si = sel[row], j[row, col]
            dtp = _pair_dt(state.pos[gi] - state.sink_pos[si],
                           state.vel[gi] - state.sink_vel[si],
                           state.mass[gi] + state.sink_mass[si], sp.r_in, G, eta)
            np.minimum.at(dt_gas, gi, dtp)
            np.minimum.at(dt_sink, si, dtp)
    if m > 1:
        a, b = np.triu_indices(m, k=1)
        dtp = _pair_dt(state.sink_pos[a] - state.sink_pos[b],
                       state.sink_vel[a] - state.sink_vel[b],
                       state.sink_mass[a] + state.sink_mass[b], soft, G, eta)
        np.minimum.at(dt_sink, a, dtp)
        np.minimum.at(dt_sink, b, dtp)
    return dt_gas, dt_sink


def _pair_dt(dx, dv, mtot, r_min, G, eta):
    r = np.maximum(np.sqrt(np.einsum("ij,ij->i", dx, dx)), r_min)
    vr = np.sqrt(np.einsum("ij,ij->i", dv, dv))
    with np.errstate(divide="ignore"):
        t_orb = np.sqrt(r ** 3 / (G * mtot))
        t_cross = np.where(vr > 0, r / vr, np.inf)
    return eta * np.minimum(t_orb, t_cross)
