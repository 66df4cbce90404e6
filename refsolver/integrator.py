"""Time integration: sphNG's Runge-Kutta-Fehlberg 1(2) and a KDK leapfrog,
with individual power-of-two timestep bins (thesis 2.6.2, eqs. 2.46-2.48).

Code units throughout: pc, Msun, Myr; u in (pc/Myr)^2.  docs/solver.md,
section "Time integration and the run driver", describes the scheme; in short:

* **RKF 1(2)** (``integrator.scheme = "rkf2"``), state y = (x, v, u) with
  rate f = (v, a, du/dt), per particle and step dt::

      y_half = y0 + dt/2 f0                            (predictor)
      y1     = y0 + dt (f0/256 + 255/256 f_half)       (eq. 2.46)
      f1     = f(y1)                                   (next step's f0: FSAL)

  The embedded second-order solution y0 + dt (f0/512 + 255/256 f_half +
  f1/512) differs from y1 by dt/512 (f1 - f0); its position part defines the
  dimensionless truncation error (our reading of eq. 2.48)::

      TE = dt/512 * max_c |v1_c - v0_c| / h

  i.e. the position error of the step in units of the smoothing length.
  The next step is dt_new = dt sqrt(eps / TE) (eq. 2.47), limited by the
  Courant condition C h / vsig, the force condition f_F sqrt(h / |a|), a
  growth of at most 2 per step and ``dt_max``.  Two derivative evaluations
  per step (half step and end).
* **Leapfrog** (``"leapfrog"``): kick-drift-kick, one evaluation per step;
  the timestep uses the Courant and force conditions only.  With cooling,
  u1 = cool(u0 + dt ((du/dt)0 + (du/dt)1) / 2) over the step.
* **Bins**: dt = Delta / 2^k, k = 0 .. max_bins-1, where Delta = dt_max
  except in the last block before an output time, which is clipped so the
  output falls on a block end.  Time inside a block is an integer tick count
  (2^max_bins ticks per block), so synchronisation is exact.  A particle
  picks a new bin only at the end of its own step: any smaller bin, or a
  larger one only if the current tick is a multiple of that bin's step.
  Particles not active in an evaluation are predicted (drifted) to its time.
* **Sinks** share one bin, the finest bin in use ("substep"): they are
  synchronised at the end of every substep, when the event hooks run.
* **Neighbour limiter** (``integrator.limiter = k > 0``, Saitoh & Makino
  2009): a starting step may exceed no neighbour's step by more than 2^k,
  and a particle in the middle of a step longer than 2^k times that of a
  neighbour starting a step is *woken*: its step ends early, at the end of
  the next substep (see `Integrator` and docs/solver.md).

The integrator memory lives in ``state.integrator`` (see
`refsolver.timebins.MEMORY_KEYS`): keys starting ``g_`` are arrays over gas
(first axis N), ``s_`` arrays over sinks (first axis M), other keys are
scalars; keys starting ``_`` are transient (never written to restart files).
Use `refsolver.particle_edits` (`remove_gas`, `add_sinks`, `remove_sinks`)
to change the particle set so this memory stays consistent.

The module holds the integrator (bins, substeps, evaluations, hooks); the
step formulae of the two schemes are in `refsolver.schemes`, the memory and
the bins in `refsolver.timebins`.
"""
from __future__ import annotations

import numpy as np

from ._lib import check, dptr, lib, lptr
from .params import ParameterError, SimParams
from .particle_edits import reindex_derivs
from .schemes import SCHEMES, scheme
from .state import State
from .timebins import MEMORY_KEYS, SNAP_TOL, IntegratorError, align_bin, bins_for

__all__ = ["Integrator", "MAX_GROWTH", "LIMITER_NEIGHBOURS"]

#: Largest growth of a particle's timestep from one step to the next.
MAX_GROWTH = 2.0
#: Nearest particles searched by the neighbour timestep limiter; those within
#: 2 h are its neighbours (about 58 for hfact 1.2, so this leaves a margin).
LIMITER_NEIGHBOURS = 80


def predict_gas(mem, tick, dtick):
    """Every gas particle drifted from the start of its step to ``tick`` (C, threaded).

    Parameters
    ----------
    mem : dict
        Integrator memory: ``g_pos0``, ``g_vel0``, ``g_acc0`` (N, 3),
        ``g_u0``, ``g_dudt0``, ``g_h0``, ``g_divv0`` (N,), ``g_tstart``
        (N,) int64 [ticks].
    tick : int
        The evaluation's tick.
    dtick : float
        Length of one tick [Myr].

    Returns
    -------
    pos, vel : (N, 3) ndarray
        x0 + v0 tau + a0 tau^2 / 2 [pc], v0 + a0 tau [pc/Myr], tau = (tick -
        tstart) dtick.
    u, h : (N,) ndarray
        u0 + (du/dt)0 tau [pc^2/Myr^2], h0 exp((div v)0 tau / 3) [pc]: bitwise
        the numpy expressions of the same names (`rs_predict_gas`).
    """
    arrs = [np.ascontiguousarray(mem[k], dtype=float) for k in
            ("g_pos0", "g_vel0", "g_acc0", "g_u0", "g_dudt0", "g_h0", "g_divv0")]
    ts = np.ascontiguousarray(mem["g_tstart"], dtype=np.int64)
    n = len(ts)
    pos, vel = np.empty((n, 3)), np.empty((n, 3))
    u, h = np.empty(n), np.empty(n)
    check("rs_predict_gas", lib.rs_predict_gas(
        n, *(dptr(a) for a in arrs), lptr(ts), int(tick), float(dtick),
        dptr(pos), dptr(vel), dptr(u), dptr(h)))
    return pos, vel, u, h


# ----------------------------------------------------------------- integrator
class Integrator:
    """Advance a `State` with a `refsolver.physics.Physics`-like object.

    Parameters
    ----------
    physics : object
        Provides ``derivatives(state, active=None, sink_active=None) ->
        Derivs`` (fresh values for the active gas and all sinks; other gas
        entries are ignored here), ``wrap(pos) -> pos`` (optional; periodic
        wrap) and ``energies(state)`` (not used here).
    params : SimParams
        Uses ``params.integrator``, ``params.cooling`` (with
        ``params.hydro.gamma``) and ``params.gravity.sink_softening`` (the h
        of sinks in their timestep conditions) [pc].
    cooling : object, optional
        Anything with ``cool(u, rho, dt)``; default a
        `refsolver.cooling.KoyamaInutsukaCooling` built from
        ``params.cooling`` when ``params.cooling.enabled``.
    dt_limiters : sequence of callables, optional
        Extra timestep conditions ``limiter(state, gas=mask) -> (dt_gas,
        dt_sink)`` [Myr] (shapes (N,), (M,); inf = no limit), called when
        particles choose their next step: at the end of every substep (after
        the hooks) for the gas in ``mask`` (those starting a step) and for
        all sinks, and once at the start.  E.g.
        ``functools.partial(refsolver.sinks.sink_timestep_limit, params=params)``.

    Notes
    -----
    The integration is deterministic: the same state, memory, parameters and
    physics give bitwise the same result, which is what makes restarts from
    snapshots exact.
    """

    def __init__(self, physics, params: SimParams, *, cooling=None, dt_limiters=()):
        ip = params.integrator
        if ip.scheme not in SCHEMES:
            raise ParameterError(f"integrator.scheme must be one of {tuple(SCHEMES)}, "
                                 f"got {ip.scheme!r}")
        for name in ("tolerance", "courant", "force_factor", "dt_max"):
            if not getattr(ip, name) > 0:
                raise ParameterError(f"integrator.{name} must be > 0, got "
                                     f"{getattr(ip, name)!r}")
        if not 1 <= ip.max_bins <= 52:
            raise ParameterError(f"integrator.max_bins must be in 1..52, got {ip.max_bins}")
        self.physics = physics
        self.params = params
        self.scheme = ip.scheme
        self.formulae = scheme(ip.scheme)        # the step formulae (refsolver.schemes)
        self.K = int(ip.max_bins)
        self.nticks = 1 << self.K
        self.eps = float(ip.tolerance)
        self.courant = float(ip.courant)
        self.force = float(ip.force_factor)
        self.dt_max = float(ip.dt_max)
        self.individual = bool(ip.individual)
        if isinstance(ip.limiter, bool) or not 0 <= int(ip.limiter) < ip.max_bins:
            raise ParameterError(f"integrator.limiter must be an integer in 0..max_bins-1 "
                                 f"(levels; 0 = off), got {ip.limiter!r}")
        self.limiter = int(ip.limiter) if self.individual else 0
        if ip.refresh not in ("local", "full"):
            raise ParameterError(f"integrator.refresh must be 'local' or 'full', "
                                 f"got {ip.refresh!r}")
        self.refresh = ip.refresh
        self.box = None if params.hydro.box is None else np.asarray(params.hydro.box, float)
        self.sink_h = float(params.gravity.sink_softening)
        self._wrap = getattr(physics, "wrap", None)
        self.dt_limiters = list(dt_limiters)
        self.cooling = cooling
        if cooling is None and params.cooling.enabled:
            if params.hydro.eos != "adiabatic":
                raise ParameterError("cooling.enabled needs hydro.eos = 'adiabatic', "
                                     f"got {params.hydro.eos!r}")
            from .cooling import KoyamaInutsukaCooling
            self.cooling = KoyamaInutsukaCooling.from_params(params)

    # ---------------------------------------------------------------- memory
    def initialize(self, state: State) -> None:
        """Make ``state.integrator`` ready: first evaluation, or a check.

        A state with empty memory gets one derivative evaluation of all
        particles and initial timesteps (Courant, force and, for rkf2, the
        TE estimate |a| dt^2 / (512 h) = eps).  A state with memory (from a
        snapshot) is checked against the scheme, ``max_bins`` and the
        particle counts.
        """
        mem = state.integrator
        if mem.get("initialized"):
            self._check_memory(state)
            return
        if self.sink_h <= 0 and state.n_sinks:
            raise ParameterError("gravity.sink_softening must be > 0 when sinks exist")
        mem.clear()
        mem.update(scheme=self.scheme, max_bins=self.K, initialized=1, tick=0,
                   block_t0=float(state.t), block_t1=float(state.t), block_index=0,
                   interval_t0=float(state.t), interval_t1=float(state.t), sub_bin=0,
                   n_eval=0, n_updates=0)
        n, m = state.n_gas, state.n_sinks
        for key, (kind, _) in MEMORY_KEYS.items():
            if kind == "s" or self._unused(key):
                continue
            shape = (n if kind == "g" else m,) + ((3,) if key.endswith(
                ("pos0", "vel0", "acc0", "acch")) else ())
            dtype = np.int64 if key in ("g_bin", "g_tstart", "g_wake") else float
            mem[key] = np.zeros(shape, dtype=dtype)
        d = self._call(state, None)
        self._absorb(state, d, np.ones(n, bool))
        self._start_gas(state, d, np.arange(n))
        self._start_sinks(state, d)
        h = state.h
        mem["g_dtnext"] = self._dt_limits(h, d.acc, d.vsig, first=True)
        if m:
            mem["s_dtnext"] = self._dt_limits(np.full(m, self.sink_h), d.sink_acc,
                                              None, first=True)
        self._apply_limiters(state, np.ones(n, bool))

    def _unused(self, key):
        """True for a memory key that only another scheme uses."""
        return any(key in other.memory_only for other in SCHEMES.values()
                   if other is not self.formulae)

    def _check_memory(self, state):
        mem = state.integrator
        if "g_wake" not in mem and "g_bin" in mem:   # memory written before the limiter
            mem["g_wake"] = np.zeros(len(mem["g_bin"]), dtype=np.int64)
        if mem.get("scheme") != self.scheme or int(mem.get("max_bins", -1)) != self.K:
            raise IntegratorError(
                f"the state's integrator memory is for scheme {mem.get('scheme')!r} with "
                f"max_bins={mem.get('max_bins')}, but the parameters ask for "
                f"{self.scheme!r} with max_bins={self.K}; restart with the same "
                "integrator.scheme and integrator.max_bins")
        for key, (kind, _) in MEMORY_KEYS.items():
            if self._unused(key):
                continue
            if key not in mem:
                raise IntegratorError(f"integrator memory lacks {key!r} ({MEMORY_KEYS[key][1]})")
            if kind in "gk":
                want = state.n_gas if kind == "g" else state.n_sinks
                if len(mem[key]) != want:
                    raise IntegratorError(f"integrator memory {key!r} has {len(mem[key])} "
                                          f"rows, expected {want}")

    # ------------------------------------------------------------- advancing
    def advance(self, state: State, t_target: float, hooks=(), callback=None) -> State:
        """Integrate until ``state.t == t_target`` exactly (all synchronised).

        Parameters
        ----------
        state : State
            Changed in place (and returned).
        t_target : float
            End time [Myr], >= ``state.t``.
        hooks : sequence of callables
            ``hook(state, derivs, t)``, called in order after every completed
            substep (see docs/solver.md for what a hook may change).
        callback : callable, optional
            ``callback(state, info)`` after every substep, for progress
            display; ``info`` has ``n_active`` (gas + sinks evaluated).

        Returns
        -------
        State
        """
        self.initialize(state)
        mem = state.integrator
        t_target = float(t_target)
        if t_target < state.t:
            raise IntegratorError(f"cannot integrate backwards: t={state.t} Myr, "
                                  f"target {t_target} Myr")
        if mem["tick"] == 0 and self._changed_outside(state):
            self._refresh(state)
        while mem["tick"] != 0 or state.t < t_target:
            if mem["tick"] == 0:
                self._start_block(state, t_target)
            self._substep(state, hooks, callback)
            if mem["tick"] == self.nticks:
                state.t = float(mem["block_t1"])
                mem["tick"] = 0
                mem["block_index"] = int(mem["block_index"]) + 1
        return state

    def _changed_outside(self, state):
        """True if, between two calls, the caller changed positions,
        velocities, u or h of gas or sinks, or called a helper."""
        mem = state.integrator
        if mem.pop("_pending", None):
            return True
        pairs = [(state.pos, "g_pos0"), (state.vel, "g_vel0"), (state.u, "g_u0"),
                 (state.h, "g_h0"), (state.sink_pos, "s_pos0"), (state.sink_vel, "s_vel0")]
        return not all(np.array_equal(arr, mem[key]) for arr, key in pairs)

    def _start_block(self, state, t_target):
        mem = state.integrator
        if mem["interval_t1"] != t_target or state.t < mem["interval_t0"]:
            mem["interval_t0"], mem["interval_t1"] = float(state.t), t_target
            mem["block_index"] = 0
        t0 = float(state.t)
        t1 = mem["interval_t0"] + (int(mem["block_index"]) + 1) * self.dt_max
        if t1 >= t_target - SNAP_TOL * self.dt_max:
            t1 = t_target
        mem["block_t0"], mem["block_t1"] = t0, float(t1)
        delta = t1 - t0
        mem["g_bin"] = bins_for(mem["g_dtnext"], delta, self.K, state.id)
        if not self.individual and state.n_gas:
            mem["g_bin"][:] = mem["g_bin"].max()
        mem["g_tstart"] = np.zeros(state.n_gas, dtype=np.int64)
        mem["g_wake"] = np.zeros(state.n_gas, dtype=np.int64)
        self._neighbour_limit(state, np.ones(state.n_gas, bool))

    def _sub_bin(self, state, tick):
        mem = state.integrator
        delta = mem["block_t1"] - mem["block_t0"]
        k = align_bin(tick, self.K)
        if state.n_gas:
            k = max(k, int(mem["g_bin"].max()))
        if state.n_sinks:
            k = max(k, int(bins_for(mem["s_dtnext"], delta, self.K, state.sink_id).max()))
        return k

    def _substep(self, state, hooks, callback):
        mem = state.integrator
        T = int(mem["tick"])
        ks = self._sub_bin(state, T)
        mem["sub_bin"] = ks
        n = 1 << (self.K - ks)
        dtick = (mem["block_t1"] - mem["block_t0"]) / self.nticks
        bins, ts = mem["g_bin"], mem["g_tstart"]
        steps = np.left_shift(1, self.K - bins)
        n_active = 0
        if self.formulae.half_stage:  # half substep: finest-bin gas and the sinks
            tm = T + n // 2
            half = ts + steps // 2 == tm
            d = self._evaluate(state, tm, half, np.zeros_like(half), n * dtick, True)
            self._store_half(state, d, half, sinks=True)
            n_active += int(half.sum()) + state.n_sinks
        te = T + n
        woken = mem["g_wake"] != 0
        end = (ts + steps == te) | woken
        half = ((ts + steps // 2 == te) & ~end if self.formulae.half_stage
                else np.zeros_like(end))
        d = self._evaluate(state, te, half, end, n * dtick, False)
        n_active += int((half | end).sum()) + state.n_sinks
        self._store_half(state, d, half, sinks=False)
        dt_end = ((te - ts) * dtick)[end]     # = the bin's step unless woken
        mem["tick"] = te
        mem["g_wake"][end] = 0
        self._finish_gas(state, d, end, dt_end)
        self._finish_sinks(state, d, n * dtick)
        state.t = (float(mem["block_t1"]) if te == self.nticks
                   else mem["block_t0"] + te * dtick)
        state.step += 1
        self._run_hooks(state, d, hooks)
        started = (mem["g_tstart"] == te if te < self.nticks
                   else np.ones(state.n_gas, bool))
        self._apply_limiters(state, started)
        if te < self.nticks:
            self._assign_bins(state, started, te)
            self._neighbour_limit(state, started)
        if callback is not None:
            callback(state, {"n_active": n_active, "tick": te, "sub_bin": ks})

    def _apply_limiters(self, state, started):
        """Cap dt_next of the ``started`` gas and of all sinks by the limiters."""
        mem = state.integrator
        n, m = state.n_gas, state.n_sinks
        for limiter in self.dt_limiters:
            dg, ds = limiter(state, gas=started)
            dg, ds = np.asarray(dg, dtype=float), np.asarray(ds, dtype=float)
            if dg.shape != (n,) or ds.shape != (m,):
                raise IntegratorError(f"timestep limiter {limiter!r} returned shapes "
                                      f"{dg.shape}, {ds.shape}; expected ({n},), ({m},)")
            mem["g_dtnext"][started] = np.minimum(mem["g_dtnext"][started], dg[started])
            if m:
                mem["s_dtnext"] = np.minimum(mem["s_dtnext"], ds)

    def _assign_bins(self, state, started, tick):
        mem = state.integrator
        if not started.any():
            return
        delta = mem["block_t1"] - mem["block_t0"]
        k = bins_for(mem["g_dtnext"][started], delta, self.K, state.id[started])
        k = np.maximum(k, align_bin(tick, self.K))
        if not self.individual:
            k[:] = k.max()
        mem["g_bin"][started] = k

    def _neighbour_limit(self, state, started):
        """Saitoh & Makino (2009) limiter (``integrator.limiter`` = k).

        With S the steps in ticks (S_i of the gas ``started`` at ``tick`` as
        just assigned) and neighbours of a particle f the gas within 2 h_f
        of it (positions and h at ``tick``, minimum image in a periodic box):

        1. a neighbour j of f that starts a step now gets S_j <= 2^k S_f (it
           moves to a finer bin; repeated from the particles so moved, so
           the limit spreads outwards by one kernel per round);
        2. a neighbour j of a starting f that is in the middle of a step
           with S_j > 2^k S_f is woken (``g_wake = 1``): its step ends at
           the end of the next substep, at most S_f later, and its next bin
           is chosen (and limited) as for any other particle.

        Only particles that can impose a limit are searched from: those more
        than k bins finer than the coarsest starting particle (rule 1) and
        the starting particles more than k bins finer than the coarsest
        particle in mid-step (rule 2).  The search takes the
        `LIMITER_NEIGHBOURS` nearest particles and keeps those within 2 h_f
        (a converged h has ~58 particles within 2 h for hfact 1.2).
        Deterministic (maxima over neighbour sets, independent of the search
        order).  Cost: a scipy cKDTree of all gas per call and a k-nearest
        query per such particle.
        """
        if self.limiter <= 0 or state.n_gas < 2 or not started.any():
            return
        mem = state.integrator
        k = self.limiter
        n = state.n_gas
        bins = mem["g_bin"]
        mid = ~started
        lo_start = int(bins[started].min())
        lo_mid = int(bins[mid].min()) if mid.any() else self.K
        src = (bins > lo_start + k) | (started & (bins > lo_mid + k))
        if not src.any():
            return
        from scipy.spatial import cKDTree

        pos = np.asarray(state.pos, dtype=float)
        h2 = 2.0 * np.asarray(state.h, dtype=float)
        if self.box is not None:
            pos = np.mod(pos, self.box)
            pos = np.where(pos >= self.box, 0.0, pos)
            kd = cKDTree(pos, boxsize=self.box, balanced_tree=False, compact_nodes=False)
        else:
            kd = cKDTree(pos, balanced_tree=False, compact_nodes=False)
        kn = min(n, LIMITER_NEIGHBOURS)
        while src.any():
            f = np.flatnonzero(src)
            dist, nb = kd.query(pos[f], k=kn)
            inside = dist < h2[f][:, None]
            ii = np.broadcast_to(f[:, None], nb.shape)[inside]
            jj = nb[inside]
            limit = bins[ii] - k                   # finest bin a neighbour may lag to
            low = bins[jj] < limit
            wake = low & mid[jj] & started[ii]
            if wake.any():
                mem["g_wake"][jj[wake]] = 1
            lift = low & started[jj]
            src = np.zeros(n, dtype=bool)
            if lift.any():
                need = np.full(n, -1, dtype=np.int64)
                np.maximum.at(need, jj[lift], limit[lift])
                up = need > bins
                bins[up] = need[up]
                src = up                            # they may limit their own neighbours

    # -------------------------------------------------------------- stages
    def _evaluate(self, state, tick, half, end, sub_dt, sink_half):
        """Set every particle to its value at ``tick`` and evaluate.

        ``half``: gas at its half step (RKF stage); ``end``: gas at the end of
        its step (eq. 2.46 / KDK drift); others predicted from the start of
        their step.  Sinks: the half stage (``sink_half``) or the end of the
        substep of length ``sub_dt`` [Myr].
        """
        mem = state.integrator
        dtick = (mem["block_t1"] - mem["block_t0"]) / self.nticks
        steps = np.left_shift(1, self.K - mem["g_bin"])
        x0, v0, a0 = mem["g_pos0"], mem["g_vel0"], mem["g_acc0"]
        u0, dudt0 = mem["g_u0"], mem["g_dudt0"]
        pos, vel, u, h = predict_gas(mem, tick, dtick)
        if half.any():  # RKF predictor stage y0 + dt/2 f0
            th = (0.5 * steps[half] * dtick)[:, None]
            pos[half] = x0[half] + th * v0[half]
            vel[half] = v0[half] + th * a0[half]
            u[half] = u0[half] + th[:, 0] * dudt0[half]
        if end.any():
            dt = (tick - mem["g_tstart"][end]) * dtick   # = steps[end] * dtick unless woken
            pos[end], vel[end], u[end] = self._end_stage(state, end, dt, tick)
        state.pos = self._wrapped(pos)
        state.vel, state.u, state.h = vel, u, h
        # the physics sees the evaluation time (time-dependent external
        # potential); the same expression as the time set after the substep
        state.t = (float(mem["block_t1"]) if tick == self.nticks
                   else mem["block_t0"] + tick * dtick)
        self._sink_stage(state, sub_dt, sink_half)
        active = half | end
        d = self._call(state, None if active.all() else active)
        self._absorb(state, d, active)
        return d

    def _end_stage(self, state, end, dt, tick):
        """Positions, velocities and u at the end of the step (before f1).

        ``dt`` [Myr] is the step actually taken: the bin's step, or less for
        particles woken by the neighbour limiter.  A woken rkf2 step of
        length L < dt_bin has no half-step rate at L/2: it is predicted with
        f0 (x0 + v0 L + a0 L^2/2 to the 255/256 weight, v0 + a0 L, u0 +
        (du/dt)0 L) and corrected after the end evaluation by `_finish_gas`
        to the trapezoidal (Heun) values v1 = v0 + L (a0 + a1)/2, u1 = u0 +
        L ((du/dt)0 + (du/dt)1)/2 (second order, like the leapfrog's final
        kick).
        """
        x1, v1, u1, rho = self.formulae.gas_end(state.integrator, end, dt, tick)
        if self.cooling is not None and len(u1):
            u1 = np.asarray(self.cooling.cool(u1, rho, dt), dtype=float).reshape(u1.shape)
        return x1, v1, u1

    def _sink_stage(self, state, sub_dt, sink_half):
        if not state.n_sinks:
            return
        mem = state.integrator
        x0, v0, a0 = mem["s_pos0"], mem["s_vel0"], mem["s_acc0"]
        if sink_half:  # RKF predictor y0 + dt/2 f0
            th = 0.5 * sub_dt
            state.sink_pos = self._wrapped(x0 + th * v0)
            state.sink_vel = v0 + th * a0
            return
        pos, vel = self.formulae.sinks_end(mem, sub_dt)
        state.sink_pos, state.sink_vel = self._wrapped(pos), vel

    def _store_half(self, state, d, half, *, sinks):
        """Keep the half-step rates of ``half`` gas (and of the sinks)."""
        self.formulae.store_half(state.integrator, d, half, state.n_sinks, sinks=sinks)

    def _finish_gas(self, state, d, end, dt):
        """End of step for the ``end`` particles: final values, TE, next dt."""
        mem = state.integrator
        e = np.flatnonzero(end)     # indices for the gathers below
        if not e.size:
            return
        v0 = mem["g_vel0"][e]
        self.formulae.gas_correct(state, mem, d, end, dt, self.cooling)
        self._check_finite(state, e)
        h = d.h[e]
        te = self.formulae.truncation_error(dt, v0, state.vel[e], h)
        dt_new = self._dt_limits(h, d.acc[e], d.vsig[e], dt=dt, te=te)
        self._start_gas(state, d, e)
        mem["g_dtnext"][e] = dt_new

    def _finish_sinks(self, state, d, sub_dt):
        m = state.n_sinks
        if not m:
            return
        mem = state.integrator
        v0 = mem["s_vel0"]
        self.formulae.sinks_correct(state, mem, d, sub_dt)
        h = np.full(m, self.sink_h)
        te = self.formulae.truncation_error(sub_dt, v0, state.sink_vel, h)
        mem["s_dtnext"] = self._dt_limits(h, d.sink_acc, None, dt=np.full(m, sub_dt), te=te)
        self._start_sinks(state, d)

    def _start_gas(self, state, d, i):
        """Gas ``i`` (indices: a boolean mask would scan all N at every
        access) starts a step now: y0 = current state, f0 = d."""
        mem = state.integrator
        mem["g_pos0"][i] = state.pos[i]
        mem["g_vel0"][i] = state.vel[i]
        mem["g_u0"][i] = state.u[i]
        mem["g_h0"][i] = state.h[i]
        mem["g_rho0"][i] = state.rho[i]
        mem["g_acc0"][i] = d.acc[i]
        mem["g_dudt0"][i] = d.dudt[i]
        mem["g_divv0"][i] = d.divv[i]
        mem["g_tstart"][i] = int(mem["tick"]) if mem["tick"] != self.nticks else 0

    def _start_sinks(self, state, d):
        if not state.n_sinks:
            return
        mem = state.integrator
        mem["s_pos0"] = state.sink_pos.copy()
        mem["s_vel0"] = state.sink_vel.copy()
        mem["s_acc0"] = np.array(d.sink_acc, dtype=float)

    def _dt_limits(self, h, acc, vsig, *, dt=None, te=None, first=False):
        """Wanted next timestep [Myr] from the TE, Courant and force limits."""
        n = len(h)
        out = np.full(n, self.dt_max)
        if n == 0:
            return out
        amag = np.sqrt((np.asarray(acc) ** 2).sum(axis=1))
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.minimum(out, np.where(amag > 0, self.force * np.sqrt(h / amag), np.inf))
            if vsig is not None:
                out = np.minimum(out, np.where(vsig > 0, self.courant * h / vsig, np.inf))
            out = self.formulae.error_limit(out, amag=amag, h=h, eps=self.eps, dt=dt,
                                            te=te, first=first)
        if dt is not None:
            out = np.minimum(out, MAX_GROWTH * dt)
        return out

    # -------------------------------------------------------------- hooks
    def _run_hooks(self, state, d, hooks):
        mem = state.integrator
        mem.pop("_pending", None)
        if not hooks:
            return
        before = (state.n_gas, state.sink_pos.copy(), state.sink_vel.copy(),
                  state.sink_mass.copy(), state.sink_id.copy())
        gas_before = (state.pos, state.mass, state.h)  # replaced, not changed, by removals
        kept = np.arange(state.n_gas)
        modified = False
        for hook in hooks:
            hook(state, d, state.t)
            ops = mem.pop("_pending", [])
            modified |= bool(ops)
            for op, arg in ops:
                reindex_derivs(d, op, arg)
                if op == "gas":
                    kept = kept[arg]
        if not modified:
            n0, p0, v0, m0, _ = before
            modified = (state.n_gas != n0 or not np.array_equal(state.sink_pos, p0)
                        or not np.array_equal(state.sink_vel, v0)
                        or not np.array_equal(state.sink_mass, m0))
        if modified:
            gone = np.ones(len(gas_before[1]), dtype=bool)
            gone[kept] = False
            self._refresh(state, removed=tuple(np.asarray(a)[gone] for a in gas_before),
                          sinks_before=(before[1], before[3], before[4]))

    def _refresh(self, state, *, removed=None, sinks_before=None):
        """Re-evaluate f0 of the sinks and of gas starting a step now
        (all gas when synchronised), from the state's current values.

        After the hooks (``removed``: (pos, mass, h) of the gas they
        removed; ``sinks_before``: (pos, mass, id) of the sinks before them)
        and with
        ``integrator.refresh = "local"``, only the starting gas whose hydro
        sums held removed gas, and their neighbours
        (`Physics.removal_neighbours`), are evaluated again; the gravity of
        the other starting gas is corrected by direct sums for the change of
        the sinks and the removed gas (`Physics.gravity_change`).  The
        result equals a new evaluation of all the starting gas to the tree's
        force error (to round-off with direct gravity), at the cost of a
        small evaluation instead of a large one.
        """
        mem = state.integrator
        tick = int(mem["tick"])
        started = (np.ones(state.n_gas, bool) if tick in (0, self.nticks)
                   else mem["g_tstart"] == tick)
        if self.sink_h <= 0 and state.n_sinks:
            raise ParameterError("gravity.sink_softening must be > 0 when sinks exist")
        for key in ("s_pos0", "s_vel0"):
            mem[key] = (state.sink_pos if key == "s_pos0" else state.sink_vel).copy()
        local = None
        if (self.refresh == "local" and removed is not None
                and hasattr(self.physics, "gravity_change")):
            local = self.physics.removal_neighbours(state, started, removed[0], removed[2])
        if local is None:
            d = self._call(state, None if started.all() else started)
            self._absorb(state, d, started)
        else:
            d = self._call(state, local)
            self._absorb(state, d, local)
            self.physics.gravity_change(state, d, np.flatnonzero(started & ~local),
                                        removed[0], removed[1], removed[2], sinks_before)
        self._start_gas(state, d, np.flatnonzero(started))
        self._start_sinks(state, d)
        lim = self._dt_limits(state.h[started], d.acc[started], d.vsig[started])
        mem["g_dtnext"][started] = np.minimum(mem["g_dtnext"][started], lim)
        if state.n_sinks:
            lim = self._dt_limits(np.full(state.n_sinks, self.sink_h), d.sink_acc, None)
            mem["s_dtnext"] = np.minimum(mem["s_dtnext"], lim)

    # ------------------------------------------------------------- physics
    def _call(self, state, active):
        mem = state.integrator
        d = self.physics.derivatives(state, active=active, sink_active=None)
        n, m = state.n_gas, state.n_sinks
        for name in ("acc", "dudt", "rho", "h", "vsig", "divv"):
            arr = np.asarray(getattr(d, name))
            want = (n, 3) if name == "acc" else (n,)
            if arr.shape != want:
                raise IntegratorError(f"physics.derivatives returned {name} of shape "
                                      f"{arr.shape}, expected {want}")
        if np.asarray(d.sink_acc).shape != (m, 3):
            raise IntegratorError(f"physics.derivatives returned sink_acc of shape "
                                  f"{np.asarray(d.sink_acc).shape}, expected ({m}, 3)")
        sel = slice(None) if active is None else np.flatnonzero(active)
        for name in ("acc", "dudt", "rho", "h"):
            arr = np.asarray(getattr(d, name))[sel]
            if not np.all(np.isfinite(arr)):
                bad = np.flatnonzero(~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1))
                ids = state.id[sel][bad[:5]]
                raise IntegratorError(f"physics.derivatives returned non-finite {name} "
                                      f"for active gas id(s) {ids.tolist()}")
        mem["n_eval"] = int(mem["n_eval"]) + 1
        mem["n_updates"] = int(mem["n_updates"]) + (n if active is None else
                                                      int(active.sum())) + m
        return d

    def _absorb(self, state, d, active):
        """Take the new density and h of the active gas (new arrays: the
        state's may be read-only views)."""
        if active.any():
            state.rho = np.where(active, d.rho, state.rho)
            state.h = np.where(active, d.h, state.h)

    def _wrapped(self, pos):
        return pos if self._wrap is None else np.asarray(self._wrap(pos), dtype=float)

    def _check_finite(self, state, end):
        """Raise if the gas ``end`` (indices) has a non-finite state or u < 0."""
        bad = ~(np.isfinite(state.pos[end]).all(axis=1) & np.isfinite(state.vel[end]).all(axis=1)
                & np.isfinite(state.u[end]) & (state.u[end] >= 0))
        if bad.any():
            ids = state.id[end][bad]
            raise IntegratorError(f"non-finite position/velocity or negative u after the "
                                  f"step of gas id(s) {ids[:5].tolist()} at t={state.t} Myr;"
                                  " lower integrator.courant / tolerance")
