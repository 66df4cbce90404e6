"""The integrator's memory and its power-of-two timestep bins (thesis 2.6.2).

A block of length Delta (= dt_max, or less before an output time) holds
2^K ticks (K = ``integrator.max_bins``); a particle in bin k takes steps of
Delta / 2^k = 2^(K-k) ticks.  The memory the integrator keeps between steps
lives in ``state.integrator`` and is described, key by key, by
`MEMORY_KEYS`; `refsolver.integrator` and `refsolver.particle_edits` use it,
and snapshots store it so that restarts are exact.
"""
from __future__ import annotations

import numpy as np

from clustertrace.core.errors import ClustertraceError

from .state import State

__all__ = ["IntegratorError", "MEMORY_KEYS", "SNAP_TOL", "align_bin", "bins_for",
           "substep_dt", "synchronised", "timesteps", "woken_short"]

#: Relative tolerance (in units of dt_max) under which a block end is snapped
#: onto the target time instead of leaving a sliver block.
SNAP_TOL = 1e-9


class IntegratorError(ClustertraceError, RuntimeError):
    """The integration cannot continue (bad memory, timestep, physics output)."""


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


def substep_dt(mem):
    """Length of the current substep (the sinks' bin) [Myr]; inf between blocks."""
    delta = mem["block_t1"] - mem["block_t0"]
    return float(np.ldexp(delta, -int(mem["sub_bin"]))) if delta > 0 else np.inf


def align_bin(tick, K):
    """Smallest (coarsest) bin whose steps start at ``tick`` (0 at tick 0)."""
    if tick == 0:
        return 0
    tz = (tick & -tick).bit_length() - 1
    return K - tz


def bins_for(dt_want, delta, K, ids):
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


def woken_short(mem, end, tick):
    """Among the ``end`` gas: steps ended before their bin's end (woken by the
    neighbour limiter), as a bool array over ``end``'s True entries."""
    steps = np.left_shift(1, int(mem["max_bins"]) - mem["g_bin"][end])
    return tick - mem["g_tstart"][end] < steps
