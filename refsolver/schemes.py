"""The two integration schemes of the solver, as the step formulae the
integrator calls: sphNG's Runge-Kutta-Fehlberg 1(2) (thesis eqs. 2.46-2.48)
and a kick-drift-kick leapfrog.

`refsolver.integrator.Integrator` owns the bins, the substeps, the hooks and
the evaluations; everything that differs between the schemes is a method
here, so the integrator holds no branch on the scheme's name.  The formulae
(docs/solver.md, "Time integration and the run driver"):

RKF 1(2), per particle and step dt, y = (x, v, u), f = (v, a, du/dt)::

    y_half = y0 + dt/2 f0                            (predictor, the half stage)
    y1     = y0 + dt (f0/256 + 255/256 f_half)       (eq. 2.46)
    TE     = dt/512 max_c |v1_c - v0_c| / h           (our reading of eq. 2.48)
    dt_new = dt sqrt(eps / TE)                       (eq. 2.47)

A step ended early by the neighbour limiter (woken, length L) has no
half-stage rate at L/2: it is predicted with f0 and corrected after the end
evaluation to the trapezoidal (Heun) v1 = v0 + L (a0 + a1)/2,
u1 = u0 + L ((du/dt)0 + (du/dt)1)/2.

Leapfrog (KDK): v_half = v0 + dt/2 a0, x1 = x0 + dt v_half,
v1 = v_half + dt/2 a1; u1 = cool(u0 + dt ((du/dt)0 + (du/dt)1)/2).

Code units: pc, Msun, Myr; u in (pc/Myr)^2.
"""
from __future__ import annotations

import numpy as np

from .timebins import woken_short

__all__ = ["W_START", "W_HALF", "TE_FACTOR", "RKF12", "Leapfrog", "SCHEMES", "scheme"]

#: Weights of eq. 2.46 (start and half-step rates) and the error factor of 2.48.
W_START, W_HALF, TE_FACTOR = 1.0 / 256.0, 255.0 / 256.0, 1.0 / 512.0


class RKF12:
    """sphNG's Runge-Kutta-Fehlberg 1(2): two evaluations per step (half and end)."""

    name = "rkf2"
    #: evaluates the gas at the half of its step and the sinks at the half substep
    half_stage = True
    #: memory keys only this scheme uses (see `refsolver.timebins.MEMORY_KEYS`)
    memory_only = frozenset({"g_acch", "g_dudth", "g_rhoh", "s_acch"})

    def store_half(self, mem, d, half, n_sinks, *, sinks):
        """Keep the half-stage rates of the ``half`` gas (and of the sinks)."""
        i = np.flatnonzero(half)    # indices: a boolean mask scans all N at every use
        if i.size:
            mem["g_acch"][i] = d.acc[i]
            mem["g_dudth"][i] = d.dudt[i]
            mem["g_rhoh"][i] = d.rho[i]
        if sinks and n_sinks:
            mem["s_acch"] = np.array(d.sink_acc, dtype=float)

    def gas_end(self, mem, end, dt, tick):
        """x1, v1, u1 of the ``end`` gas (eq. 2.46) before cooling, and the
        density the cooling uses (the half stage's)."""
        end = np.flatnonzero(end)
        x0, v0, a0 = mem["g_pos0"][end], mem["g_vel0"][end], mem["g_acc0"][end]
        u0, dudt0 = mem["g_u0"][end], mem["g_dudt0"][end]
        d2 = dt[:, None]
        vh = v0 + 0.5 * d2 * a0
        x1 = x0 + d2 * (W_START * v0 + W_HALF * vh)
        ah, duh = mem["g_acch"][end], mem["g_dudth"][end]
        rho = mem["g_rhoh"][end]
        short = woken_short(mem, end, tick)                  # woken: ended early
        if short.any():                                      # Euler predictor
            ah, duh = np.where(short[:, None], a0, ah), np.where(short, dudt0, duh)
            rho = np.where(short, mem["g_rho0"][end], rho)
        v1 = v0 + d2 * (W_START * a0 + W_HALF * ah)
        u1 = u0 + dt * (W_START * dudt0 + W_HALF * duh)
        return x1, v1, u1, rho

    def sinks_end(self, mem, sub_dt):
        """Sink positions and velocities at the end of the substep (eq. 2.46)."""
        x0, v0, a0 = mem["s_pos0"], mem["s_vel0"], mem["s_acc0"]
        vh = v0 + 0.5 * sub_dt * a0
        return (x0 + sub_dt * (W_START * v0 + W_HALF * vh),
                v0 + sub_dt * (W_START * a0 + W_HALF * mem["s_acch"]))

    def gas_correct(self, state, mem, d, end, dt, cooling):
        """After the end evaluation: the Heun correction of woken steps."""
        short = woken_short(mem, end, int(mem["tick"]))
        if short.any():
            e = np.flatnonzero(end)[short]
            L = dt[short]
            a0, du0 = mem["g_acc0"][e], mem["g_dudt0"][e]
            vel, u = state.vel.copy(), state.u.copy()
            vel[e] = mem["g_vel0"][e] + 0.5 * L[:, None] * (a0 + d.acc[e])
            u[e] = u[e] + 0.5 * L * (d.dudt[e] - du0)
            state.vel, state.u = vel, u

    def sinks_correct(self, state, mem, d, sub_dt):
        """Nothing to correct: eq. 2.46 is final."""

    def truncation_error(self, dt, v0, v1, h):
        """TE = dt/512 max_c |v1_c - v0_c| / h (eq. 2.48), per particle."""
        return TE_FACTOR * dt * np.abs(v1 - v0).max(axis=1) / h

    def error_limit(self, out, *, amag, h, eps, dt, te, first):
        """Cap the wanted timesteps ``out`` by the error condition (eq. 2.47)."""
        if first:  # TE of a step dt is |a| dt^2 / (512 h) to leading order
            est = np.sqrt(eps * h / (TE_FACTOR * amag))
            return np.minimum(out, np.where(amag > 0, est, np.inf))
        if te is not None:
            return np.minimum(out, np.where(te > 0, dt * np.sqrt(eps / te), np.inf))
        return out


class Leapfrog:
    """Kick-drift-kick leapfrog: one evaluation per step, no error estimate."""

    name = "leapfrog"
    half_stage = False
    memory_only = frozenset()

    def store_half(self, mem, d, half, n_sinks, *, sinks):
        """No half stage."""

    def gas_end(self, mem, end, dt, tick):
        """Drifted x1 and the predicted v1 (final kick with a0), u1 = u0 + dt
        (du/dt)0, before cooling; the start density for the cooling."""
        end = np.flatnonzero(end)
        x0, v0, a0 = mem["g_pos0"][end], mem["g_vel0"][end], mem["g_acc0"][end]
        d2 = dt[:, None]
        vh = v0 + 0.5 * d2 * a0
        return (x0 + d2 * vh, vh + 0.5 * d2 * a0,
                mem["g_u0"][end] + dt * mem["g_dudt0"][end], mem["g_rho0"][end])

    def sinks_end(self, mem, sub_dt):
        """Drifted sink positions, velocities predicted with a0."""
        x0, v0, a0 = mem["s_pos0"], mem["s_vel0"], mem["s_acc0"]
        vh = v0 + 0.5 * sub_dt * a0
        return x0 + sub_dt * vh, vh + 0.5 * sub_dt * a0

    def gas_correct(self, state, mem, d, end, dt, cooling):
        """The final kick with the new acceleration; u: trapezoidal heating
        from u0, then the step's cooling once (correcting the cooled
        prediction by dt (du1 - du0)/2 instead can drive cold gas negative:
        the correction ignores the cooling)."""
        end = np.flatnonzero(end)
        vh = mem["g_vel0"][end] + 0.5 * dt[:, None] * mem["g_acc0"][end]
        v1 = vh + 0.5 * dt[:, None] * d.acc[end]
        u1 = mem["g_u0"][end] + 0.5 * dt * (mem["g_dudt0"][end] + d.dudt[end])
        if cooling is not None and len(u1):
            u1 = np.asarray(cooling.cool(u1, mem["g_rho0"][end], dt),
                            dtype=float).reshape(u1.shape)
        state.vel[end], state.u[end] = v1, u1

    def sinks_correct(self, state, mem, d, sub_dt):
        """The sinks' final kick with the new acceleration."""
        vh = mem["s_vel0"] + 0.5 * sub_dt * mem["s_acc0"]
        state.sink_vel = vh + 0.5 * sub_dt * d.sink_acc

    def truncation_error(self, dt, v0, v1, h):
        """No error estimate (None)."""
        return None

    def error_limit(self, out, *, amag, h, eps, dt, te, first):
        """No error condition: ``out`` unchanged."""
        return out


#: The schemes by their ``integrator.scheme`` name.
SCHEMES = {s.name: s for s in (RKF12(), Leapfrog())}


def scheme(name):
    """The scheme object of ``integrator.scheme`` = ``name`` (KeyError if unknown)."""
    return SCHEMES[name]
