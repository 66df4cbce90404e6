"""Changing the particle set during a run, keeping the integrator's memory
consistent: remove gas (accreted), add sinks (created), remove sinks (merged).

Event hooks (sink creation, accretion, mergers) call these; each records the
edit in the state's pending list, and the integrator re-indexes the
derivatives the hooks hold (`reindex_derivs`) and re-evaluates what
changed.  Memory layout: `refsolver.timebins.MEMORY_KEYS`.
"""
from __future__ import annotations

import numpy as np

from .state import Derivs, State
from .timebins import substep_dt

__all__ = ["pending_edits", "mark_modified", "remove_gas", "add_sinks", "remove_sinks",
           "reindex_derivs"]


def pending_edits(state):
    """The list of particle-set edits made since the integrator last looked
    (``(op, arg)`` pairs, op in "modified", "gas", "sinks_add", "sinks_keep")."""
    return state.integrator.setdefault("_pending", [])


def mark_modified(state: State) -> None:
    """Tell the integrator that a hook changed sinks in place.

    Call it after changing ``state.sink_pos``, ``sink_vel`` or ``sink_mass``
    directly (the integrator also compares them before and after the hooks).
    `remove_gas`, `add_sinks` and `remove_sinks` call it themselves.  The
    integrator then re-evaluates the start-of-step derivatives of the sinks
    and of the gas starting a new step.
    """
    pending_edits(state).append(("modified", None))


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
    pending_edits(state).append(("gas", keep))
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
    sub_dt = substep_dt(mem) if mem.get("initialized") else np.inf
    new = {"s_pos0": pos, "s_vel0": vel, "s_acc0": np.zeros((k, 3)),
           "s_acch": np.zeros((k, 3)), "s_dtnext": np.full(k, sub_dt)}
    for key, val in list(mem.items()):
        if key.startswith("s_"):
            mem[key] = np.concatenate([val, new[key]])
    pending_edits(state).append(("sinks_add", k))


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
    pending_edits(state).append(("sinks_keep", keep))
    return keep


def reindex_derivs(d: Derivs, op, arg):
    """Re-index the derivatives ``d`` a hook holds after the edit ``(op, arg)``."""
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
