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

The integrator memory lives in ``state.integrator`` (see `MEMORY_KEYS`):
keys starting ``g_`` are arrays over gas (first axis N), ``s_`` arrays over
sinks (first axis M), other keys are scalars; keys starting ``_`` are
transient (never written to snapshots).  Use `remove_gas`, `add_sinks` and
`remove_sinks` to change the particle set so this memory stays consistent.
"""
from __future__ import annotations

import numpy as np

from clustertrace.core.errors import ClustertraceError

from .params import ParameterError, SimParams
from .state import Derivs, State

__all__ = ["Integrator", "IntegratorError", "add_sinks", "mark_modified",
           "remove_gas", "remove_sinks", "synchronised", "timesteps",
           "MEMORY_KEYS", "SCHEMES"]

#: Weights of eq. 2.46 (start and half-step rates) and the error factor of 2.48.
W_START, W_HALF, TE_FACTOR = 1.0 / 256.0, 255.0 / 256.0, 1.0 / 512.0
#: Largest growth of a particle's timestep from one step to the next.
MAX_GROWTH = 2.0
#: Relative tolerance (in units of dt_max) under which a block end is snapped
#: onto the target time instead of leaving a sliver block.
SNAP_TOL = 1e-9
SCHEMES = ("rkf2", "leapfrog")
#: Nearest particles searched by the neighbour timestep limiter; those within
#: 2 h are its neighbours (about 58 for hfact 1.2, so this leaves a margin).
LIMITER_NEIGHBOURS = 80

#: The integrator memory: key -> (kind, meaning).  kind "s" scalar, "g" gas
#: array, "k" sink array.  Units in brackets.
MEMORY_KEYS = {
    "scheme": ("s", "'rkf2' or 'leapfrog' (the scheme the memory belongs to)"),
    "max_bins": ("s", "number of bins K; a block has 2^K ticks"),
    "initialized": ("s", "1 once the first derivative evaluation is done"),
    "tick": ("s", "current tick inside the block, 0 .. 2^K (0 = synchronised)"),
    "block_t0": ("s", "start time of the current block [Myr]"),
    "block_t1": ("s", "end time of the current block [Myr]"),
    "block_index": ("s", "blocks completed since interval_t0"),
    "interval_t0": ("s", "time the blocks towards interval_t1 are counted from [Myr]"),
    "interval_t1": ("s", "target time of the current advance [Myr]"),
    "sub_bin": ("s", "bin of the current substep (the sinks' bin)"),
    "n_eval": ("s", "derivative evaluations so far"),
    "n_updates": ("s", "sum over evaluations of the active particles (gas + sinks)"),
    "g_pos0": ("g", "position at the start of the particle's step [pc]"),
    "g_vel0": ("g", "velocity at the start of the step [pc/Myr]"),
    "g_u0": ("g", "u at the start of the step [pc^2/Myr^2]"),
    "g_h0": ("g", "h at the start of the step [pc]"),
    "g_rho0": ("g", "density at the start of the step [Msun/pc^3]"),
    "g_acc0": ("g", "acceleration at the start of the step [pc/Myr^2]"),
    "g_dudt0": ("g", "du/dt at the start of the step [pc^2/Myr^3]"),
    "g_divv0": ("g", "div v at the start of the step [1/Myr] (h prediction)"),
    "g_acch": ("g", "rkf2: acceleration at the half step [pc/Myr^2]"),
    "g_dudth": ("g", "rkf2: du/dt at the half step [pc^2/Myr^3]"),
    "g_rhoh": ("g", "rkf2: density at the half step [Msun/pc^3] (cooling)"),
    "g_bin": ("g", "timestep bin k (dt = (block_t1 - block_t0) / 2^k)"),
    "g_tstart": ("g", "tick at which the particle's current step started"),
    "g_dtnext": ("g", "timestep wanted for the next step [Myr]"),
    "g_wake": ("g", "1: step ends at the end of the next substep (woken by the limiter)"),
    "s_pos0": ("k", "sink position at the start of the substep [pc]"),
    "s_vel0": ("k", "sink velocity at the start of the substep [pc/Myr]"),
    "s_acc0": ("k", "sink acceleration at the start of the substep [pc/Myr^2]"),
    "s_acch": ("k", "rkf2: sink acceleration at the half substep [pc/Myr^2]"),
    "s_dtnext": ("k", "timestep the sink wants [Myr]"),
}
_RKF_ONLY = {"g_acch", "g_dudth", "g_rhoh", "s_acch"}


class IntegratorError(ClustertraceError, RuntimeError):
    """The integration cannot continue (bad memory, timestep, physics output)."""


# ------------------------------------------------------- particle-set helpers
def _pending(state):
    return state.integrator.setdefault("_pending", [])


def mark_modified(state: State) -> None:
    """Tell the integrator that a hook changed sinks in place.

    Call it after changing ``state.sink_pos``, ``sink_vel`` or ``sink_mass``
    directly (the integrator also compares them before and after the hooks).
    `remove_gas`, `add_sinks` and `remove_sinks` call it themselves.  The
    integrator then re-evaluates the start-of-step derivatives of the sinks
    and of the gas starting a new step.
    """
    _pending(state).append(("modified", None))


def remove_gas(state: State, mask) -> np.ndarray:
    """Remove gas particles (accreted or merged into a sink), keeping order.

    Parameters
    ----------
    state : State
        Modified in place: every gas field and every ``g_`` integrator array.
    mask : (N,) array_like of bool
        True for the particles to remove.

    Returns
    -------
    keep : ndarray of int64
        Indices (into the old arrays) of the particles kept.

    Notes
    -----
    Inside an event hook, the `Derivs` the hook received is re-indexed the
    same way by the integrator after the hook returns, so later hooks see
    consistent arrays; a hook that keeps using ``derivs`` after removing gas
    must index it with ``keep`` itself.
    """
    n = state.n_gas
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (n,):
        raise ValueError(f"remove_gas: mask must have shape ({n},), got {mask.shape}")
    keep = np.flatnonzero(~mask)
    for name in ("pos", "vel", "mass", "u", "h", "id", "rho"):
        setattr(state, name, np.ascontiguousarray(getattr(state, name)[keep]))
    for key, val in state.integrator.items():
        if key.startswith("g_"):
            state.integrator[key] = np.ascontiguousarray(val[keep])
    _pending(state).append(("gas", keep))
    return keep


def add_sinks(state: State, pos, vel, mass, ids, t_form, spin=None) -> None:
    """Append sinks, with integrator memory for them.

    Parameters
    ----------
    state : State
        Modified in place.
    pos, vel : (K, 3) array_like
        Positions [pc] and velocities [pc/Myr].
    mass : (K,) array_like
        Masses [Msun].
    ids : (K,) array_like of int
        Persistent sink ids (unique among the sinks).
    t_form : (K,) array_like or float
        Formation times [Myr].
    spin : (K, 3) array_like, optional
        Spin angular momenta [Msun pc^2/Myr]; default 0.

    Notes
    -----
    Hooks run when the sinks are synchronised, so a new sink starts its
    step at once: its start-of-step state is ``pos``/``vel`` and its
    acceleration is evaluated by the integrator right after the hooks.  Its
    wanted timestep is that of the substep just completed.
    """
    pos = np.asarray(pos, dtype=float).reshape(-1, 3)
    k = len(pos)
    vel = np.asarray(vel, dtype=float).reshape(k, 3)
    mass = np.asarray(np.broadcast_to(mass, (k,)), dtype=float)
    ids = np.asarray(ids, dtype=np.int64).reshape(k)
    t_form = np.asarray(np.broadcast_to(t_form, (k,)), dtype=float)
    spin = np.zeros((k, 3)) if spin is None else np.asarray(spin, float).reshape(k, 3)
    if np.intersect1d(ids, state.sink_id).size or len(np.unique(ids)) != k:
        raise ValueError(f"add_sinks: sink ids must be new and unique, got {ids.tolist()}")
    state.sink_pos = np.concatenate([state.sink_pos, pos])
    state.sink_vel = np.concatenate([state.sink_vel, vel])
    state.sink_mass = np.concatenate([state.sink_mass, mass])
    state.sink_spin = np.concatenate([state.sink_spin, spin])
    state.sink_id = np.concatenate([state.sink_id, ids])
    state.sink_t_form = np.concatenate([state.sink_t_form, t_form])
    mem = state.integrator
    sub_dt = _substep_dt(mem) if mem.get("initialized") else np.inf
    new = {"s_pos0": pos, "s_vel0": vel, "s_acc0": np.zeros((k, 3)),
           "s_acch": np.zeros((k, 3)), "s_dtnext": np.full(k, sub_dt)}
    for key, val in list(mem.items()):
        if key.startswith("s_"):
            mem[key] = np.concatenate([val, new[key]])
    _pending(state).append(("sinks_add", k))


def remove_sinks(state: State, mask) -> np.ndarray:
    """Remove sinks (e.g. after a merger), keeping order.

    Parameters
    ----------
    state : State
        Modified in place: sink fields and ``s_`` integrator arrays.
    mask : (M,) array_like of bool
        True for the sinks to remove.

    Returns
    -------
    keep : ndarray of int64
        Indices of the sinks kept.
    """
    m = state.n_sinks
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (m,):
        raise ValueError(f"remove_sinks: mask must have shape ({m},), got {mask.shape}")
    keep = np.flatnonzero(~mask)
    for name in ("sink_pos", "sink_vel", "sink_mass", "sink_spin", "sink_id",
                 "sink_t_form"):
        setattr(state, name, np.ascontiguousarray(getattr(state, name)[keep]))
    for key, val in state.integrator.items():
        if key.startswith("s_"):
            state.integrator[key] = np.ascontiguousarray(val[keep])
    _pending(state).append(("sinks_keep", keep))
    return keep


def synchronised(state: State) -> np.ndarray:
    """Gas particles at the start of a step at ``state.t`` (bool (N,)).

    Their position, velocity and u are integrated values; the others hold
    predictions (or, for particles at their half step, the RKF stage).
    """
    mem = state.integrator
    tick = int(mem.get("tick", 0))
    if not mem.get("initialized") or tick in (0, 1 << int(mem["max_bins"])):
        return np.ones(state.n_gas, dtype=bool)
    return mem["g_tstart"] == tick


def timesteps(state: State) -> np.ndarray:
    """Current timestep of every gas particle [Myr] (block length / 2^bin)."""
    mem = state.integrator
    if not mem.get("initialized"):
        raise IntegratorError("timesteps: the integrator memory is not initialised")
    delta = mem["block_t1"] - mem["block_t0"]
    if delta <= 0:  # between blocks: the bins of the coming block are not chosen
        return np.asarray(mem["g_dtnext"], dtype=float).copy()
    return np.ldexp(delta, -np.asarray(mem["g_bin"], dtype=np.int64).astype(int))


def _substep_dt(mem):
    delta = mem["block_t1"] - mem["block_t0"]
    return float(np.ldexp(delta, -int(mem["sub_bin"]))) if delta > 0 else np.inf


def _align_bin(tick, K):
    """Smallest (coarsest) bin whose steps start at ``tick`` (0 at tick 0)."""
    if tick == 0:
        return 0
    tz = (tick & -tick).bit_length() - 1
    return K - tz


def _bins_for(dt_want, delta, K, ids):
    """Smallest k with delta / 2^k <= dt_want (1 + SNAP_TOL) (vectorised).

    The tolerance keeps a block that is an ulp longer than dt_max (block
    ends are computed as interval_t0 + j dt_max) in bin 0.
    """
    raw = np.asarray(dt_want, dtype=float)
    dt_want = raw * (1.0 + SNAP_TOL)
    if dt_want.size == 0:
        return np.zeros(0, dtype=np.int64)
    if not np.all(dt_want > 0):
        bad = np.flatnonzero(~(dt_want > 0))
        raise IntegratorError(f"non-positive or NaN timestep for particle id(s) "
                              f"{ids[bad[:5]].tolist()}")
    with np.errstate(divide="ignore", over="ignore"):
        k = np.ceil(np.log2(delta / dt_want))
    k = np.clip(np.nan_to_num(k, posinf=K + 1.0, neginf=0.0), 0, K + 1).astype(np.int64)
    # exact corrections of the logarithm's rounding
    too_big = np.ldexp(delta, -k.astype(int)) > dt_want
    k[too_big] += 1
    ok_up = (k > 0) & (np.ldexp(delta, -(k - 1).astype(int)) <= dt_want)
    k[ok_up] -= 1
    if np.any(k > K - 1):
        bad = np.flatnonzero(k > K - 1)
        raise IntegratorError(
            f"timestep {raw[bad[0]]:.3e} Myr of particle id {int(ids[bad[0]])} "
            f"({len(bad)} particle(s) in all) is below the smallest bin "
            f"{np.ldexp(delta, -(K - 1)):.3e} Myr = block / 2^(max_bins-1); raise "
            f"integrator.max_bins (now {K}) or let sinks replace the densest gas")
    return k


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
            raise ParameterError(f"integrator.scheme must be one of {SCHEMES}, "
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
            self.cooling = KoyamaInutsukaCooling(t_exp=params.cooling.t_exp,
                                                 heating=params.cooling.heating,
                                                 gamma=params.hydro.gamma)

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
            if kind == "s" or (key in _RKF_ONLY and self.scheme != "rkf2"):
                continue
            shape = (n if kind == "g" else m,) + ((3,) if key.endswith(
                ("pos0", "vel0", "acc0", "acch")) else ())
            dtype = np.int64 if key in ("g_bin", "g_tstart", "g_wake") else float
            mem[key] = np.zeros(shape, dtype=dtype)
        d = self._call(state, None)
        self._absorb(state, d, np.ones(n, bool))
        self._start_gas(state, d, np.ones(n, bool))
        self._start_sinks(state, d)
        h = state.h
        mem["g_dtnext"] = self._dt_limits(h, d.acc, d.vsig, first=True)
        if m:
            mem["s_dtnext"] = self._dt_limits(np.full(m, self.sink_h), d.sink_acc,
                                              None, first=True)
        self._apply_limiters(state, np.ones(n, bool))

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
            if key in _RKF_ONLY and self.scheme != "rkf2":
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
        mem["g_bin"] = _bins_for(mem["g_dtnext"], delta, self.K, state.id)
        if not self.individual and state.n_gas:
            mem["g_bin"][:] = mem["g_bin"].max()
        mem["g_tstart"] = np.zeros(state.n_gas, dtype=np.int64)
        mem["g_wake"] = np.zeros(state.n_gas, dtype=np.int64)
        self._neighbour_limit(state, np.ones(state.n_gas, bool))

    def _sub_bin(self, state, tick):
        mem = state.integrator
        delta = mem["block_t1"] - mem["block_t0"]
        k = _align_bin(tick, self.K)
        if state.n_gas:
            k = max(k, int(mem["g_bin"].max()))
        if state.n_sinks:
            k = max(k, int(_bins_for(mem["s_dtnext"], delta, self.K, state.sink_id).max()))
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
        if self.scheme == "rkf2":  # half substep: finest-bin gas and the sinks
            tm = T + n // 2
            half = ts + steps // 2 == tm
            d = self._evaluate(state, tm, half, np.zeros_like(half), n * dtick, True)
            self._store_half(state, d, half, sinks=True)
            n_active += int(half.sum()) + state.n_sinks
        te = T + n
        woken = mem["g_wake"] != 0
        end = (ts + steps == te) | woken
        half = ((ts + steps // 2 == te) & ~end if self.scheme == "rkf2"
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
        k = _bins_for(mem["g_dtnext"][started], delta, self.K, state.id[started])
        k = np.maximum(k, _align_bin(tick, self.K))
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
        tau = (tick - mem["g_tstart"]) * dtick
        x0, v0, a0 = mem["g_pos0"], mem["g_vel0"], mem["g_acc0"]
        u0, dudt0 = mem["g_u0"], mem["g_dudt0"]
        t2 = tau[:, None]
        pos = x0 + v0 * t2 + 0.5 * a0 * t2 * t2
        vel = v0 + a0 * t2
        u = u0 + dudt0 * tau
        h = mem["g_h0"] * np.exp(mem["g_divv0"] * tau / 3.0)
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
        mem = state.integrator
        x0, v0, a0 = mem["g_pos0"][end], mem["g_vel0"][end], mem["g_acc0"][end]
        u0, dudt0 = mem["g_u0"][end], mem["g_dudt0"][end]
        d2 = dt[:, None]
        if self.scheme == "rkf2":
            vh = v0 + 0.5 * d2 * a0
            x1 = x0 + d2 * (W_START * v0 + W_HALF * vh)
            ah, duh = mem["g_acch"][end], mem["g_dudth"][end]
            rho = mem["g_rhoh"][end]
            short = self._woken_short(mem, end, tick)        # woken: ended early
            if short.any():                                  # Euler predictor
                ah, duh = np.where(short[:, None], a0, ah), np.where(short, dudt0, duh)
                rho = np.where(short, mem["g_rho0"][end], rho)
            v1 = v0 + d2 * (W_START * a0 + W_HALF * ah)
            u1 = u0 + dt * (W_START * dudt0 + W_HALF * duh)
        else:  # KDK: kick dt/2, drift dt, predicted final kick with a0
            vh = v0 + 0.5 * d2 * a0
            x1 = x0 + d2 * vh
            v1 = vh + 0.5 * d2 * a0
            u1 = u0 + dt * dudt0
            rho = mem["g_rho0"][end]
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
        if self.scheme == "rkf2":
            vh = v0 + 0.5 * sub_dt * a0
            state.sink_pos = self._wrapped(x0 + sub_dt * (W_START * v0 + W_HALF * vh))
            state.sink_vel = v0 + sub_dt * (W_START * a0 + W_HALF * mem["s_acch"])
        else:
            vh = v0 + 0.5 * sub_dt * a0
            state.sink_pos = self._wrapped(x0 + sub_dt * vh)
            state.sink_vel = vh + 0.5 * sub_dt * a0

    def _store_half(self, state, d, half, *, sinks):
        """Keep the half-step rates of ``half`` gas (and of the sinks)."""
        mem = state.integrator
        if self.scheme != "rkf2":
            return
        if half.any():
            mem["g_acch"][half] = d.acc[half]
            mem["g_dudth"][half] = d.dudt[half]
            mem["g_rhoh"][half] = d.rho[half]
        if sinks and state.n_sinks:
            mem["s_acch"] = np.array(d.sink_acc, dtype=float)

    @staticmethod
    def _woken_short(mem, end, tick):
        """Among the ``end`` gas: steps ended before their bin's end (woken)."""
        steps = np.left_shift(1, int(mem["max_bins"]) - mem["g_bin"][end])
        return tick - mem["g_tstart"][end] < steps

    def _finish_gas(self, state, d, end, dt):
        """End of step for the ``end`` particles: final values, TE, next dt."""
        mem = state.integrator
        if not end.any():
            return
        v0 = mem["g_vel0"][end]
        if self.scheme == "leapfrog":  # final kick with the new acceleration
            vh = v0 + 0.5 * dt[:, None] * mem["g_acc0"][end]
            v1 = vh + 0.5 * dt[:, None] * d.acc[end]
            # u: trapezoidal heating from u0, then the step's cooling once
            # (correcting the cooled prediction by dt (du1 - du0) / 2 instead
            # can drive cold gas negative: the correction ignores the cooling)
            u1 = mem["g_u0"][end] + 0.5 * dt * (mem["g_dudt0"][end] + d.dudt[end])
            if self.cooling is not None and len(u1):
                u1 = np.asarray(self.cooling.cool(u1, mem["g_rho0"][end], dt),
                                dtype=float).reshape(u1.shape)
            state.vel[end], state.u[end] = v1, u1
        else:
            short = self._woken_short(mem, end, int(mem["tick"]))
            if short.any():   # woken rkf2 step: Heun correction of the Euler predictor
                e = np.flatnonzero(end)[short]
                L = dt[short]
                a0, du0 = mem["g_acc0"][e], mem["g_dudt0"][e]
                vel, u = state.vel.copy(), state.u.copy()
                vel[e] = mem["g_vel0"][e] + 0.5 * L[:, None] * (a0 + d.acc[e])
                u[e] = u[e] + 0.5 * L * (d.dudt[e] - du0)
                state.vel, state.u = vel, u
        self._check_finite(state, end)
        h = d.h[end]
        te = None
        if self.scheme == "rkf2":
            dv = np.abs(state.vel[end] - v0).max(axis=1)
            te = TE_FACTOR * dt * dv / h
        dt_new = self._dt_limits(h, d.acc[end], d.vsig[end], dt=dt, te=te)
        self._start_gas(state, d, end)
        mem["g_dtnext"][end] = dt_new

    def _finish_sinks(self, state, d, sub_dt):
        m = state.n_sinks
        if not m:
            return
        mem = state.integrator
        v0 = mem["s_vel0"]
        if self.scheme == "leapfrog":
            vh = v0 + 0.5 * sub_dt * mem["s_acc0"]
            state.sink_vel = vh + 0.5 * sub_dt * d.sink_acc
        te = None
        h = np.full(m, self.sink_h)
        if self.scheme == "rkf2":
            te = TE_FACTOR * sub_dt * np.abs(state.sink_vel - v0).max(axis=1) / h
        mem["s_dtnext"] = self._dt_limits(h, d.sink_acc, None, dt=np.full(m, sub_dt), te=te)
        self._start_sinks(state, d)

    def _start_gas(self, state, d, mask):
        """Gas in ``mask`` starts a step now: y0 = current state, f0 = d."""
        mem = state.integrator
        mem["g_pos0"][mask] = state.pos[mask]
        mem["g_vel0"][mask] = state.vel[mask]
        mem["g_u0"][mask] = state.u[mask]
        mem["g_h0"][mask] = state.h[mask]
        mem["g_rho0"][mask] = state.rho[mask]
        mem["g_acc0"][mask] = d.acc[mask]
        mem["g_dudt0"][mask] = d.dudt[mask]
        mem["g_divv0"][mask] = d.divv[mask]
        mem["g_tstart"][mask] = int(mem["tick"]) if mem["tick"] != self.nticks else 0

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
            if self.scheme == "rkf2":
                if first:  # TE of a step dt is |a| dt^2 / (512 h) to leading order
                    est = np.sqrt(self.eps * h / (TE_FACTOR * amag))
                    out = np.minimum(out, np.where(amag > 0, est, np.inf))
                elif te is not None:  # eq. 2.47
                    out = np.minimum(out, np.where(te > 0, dt * np.sqrt(self.eps / te),
                                                   np.inf))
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
                  state.sink_mass.copy())
        modified = False
        for hook in hooks:
            hook(state, d, state.t)
            ops = mem.pop("_pending", [])
            modified |= bool(ops)
            for op, arg in ops:
                _reindex_derivs(d, op, arg)
        if not modified:
            n0, p0, v0, m0 = before
            modified = (state.n_gas != n0 or not np.array_equal(state.sink_pos, p0)
                        or not np.array_equal(state.sink_vel, v0)
                        or not np.array_equal(state.sink_mass, m0))
        if modified:
            self._refresh(state)

    def _refresh(self, state):
        """Re-evaluate f0 of the sinks and of gas starting a step now
        (all gas when synchronised), from the state's current values."""
        mem = state.integrator
        tick = int(mem["tick"])
        started = (np.ones(state.n_gas, bool) if tick in (0, self.nticks)
                   else mem["g_tstart"] == tick)
        if self.sink_h <= 0 and state.n_sinks:
            raise ParameterError("gravity.sink_softening must be > 0 when sinks exist")
        for key in ("s_pos0", "s_vel0"):
            mem[key] = (state.sink_pos if key == "s_pos0" else state.sink_vel).copy()
        d = self._call(state, None if started.all() else started)
        self._absorb(state, d, started)
        self._start_gas(state, d, started)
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
        sel = slice(None) if active is None else active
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
        bad = ~(np.isfinite(state.pos[end]).all(axis=1) & np.isfinite(state.vel[end]).all(axis=1)
                & np.isfinite(state.u[end]) & (state.u[end] >= 0))
        if bad.any():
            ids = state.id[end][bad]
            raise IntegratorError(f"non-finite position/velocity or negative u after the "
                                  f"step of gas id(s) {ids[:5].tolist()} at t={state.t} Myr;"
                                  " lower integrator.courant / tolerance")


def _reindex_derivs(d: Derivs, op, arg):
    if op == "gas":
        for name in ("acc", "dudt", "rho", "h", "omega", "pressure", "cs", "vsig",
                     "divv", "phi"):
            arr = getattr(d, name)
            if arr is not None:
                setattr(d, name, np.asarray(arr)[arg])
    elif op == "sinks_add":
        d.sink_acc = np.concatenate([np.asarray(d.sink_acc), np.zeros((arg, 3))])
        d.sink_phi = np.concatenate([np.asarray(d.sink_phi), np.zeros(arg)])
    elif op == "sinks_keep":
        d.sink_acc = np.asarray(d.sink_acc)[arg]
        d.sink_phi = np.asarray(d.sink_phi)[arg]
