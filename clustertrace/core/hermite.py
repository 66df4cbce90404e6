"""Cubic Hermite paths: a body's position between two states (position and
velocity at both ends), the one interpolation of sink paths used by the
readers of sink time series and by the accretion reconstruction.

With s = (t - t0) / dt in [0, 1] the path is

    x(s) = h00 x0 + h10 dt v0 + h01 x1 + h11 dt v1,
    h00 = 2s^3 - 3s^2 + 1, h10 = s^3 - 2s^2 + s, h01 = -2s^3 + 3s^2, h11 = s^3 - s^2,

third order in dt, exact for constant acceleration, and its velocity is
dx/dt = (h00' x0 + h10' dt v0 + h01' x1 + h11' dt v1) / dt.  Code units.
"""
from __future__ import annotations

import numpy as np

__all__ = ["hermite_position", "hermite_velocity", "sample_track"]


def hermite_position(p0, v0, p1, v1, dt, s):
    """Positions on the cubic Hermite path at fractions ``s`` of the interval.

    Parameters
    ----------
    p0, v0, p1, v1 : ndarray
        Positions [pc] and velocities [pc/Myr] at the two ends, broadcasting
        against ``s``.
    dt : float or ndarray
        Interval length [Myr], broadcasting likewise.
    s : ndarray
        Fractions of the interval, 0 = start, 1 = end.

    Returns
    -------
    ndarray
        Positions [pc].
    """
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    return h00 * p0 + h10 * dt * v0 + h01 * p1 + h11 * dt * v1


def hermite_velocity(p0, v0, p1, v1, dt, s):
    """Velocities [pc/Myr] of the path of `hermite_position` at fractions ``s``."""
    d00 = 6 * s**2 - 6 * s
    d10 = 3 * s**2 - 4 * s + 1
    d01 = -6 * s**2 + 6 * s
    d11 = 3 * s**2 - 2 * s
    return (d00 * p0 + d10 * dt * v0 + d01 * p1 + d11 * dt * v1) / dt


def sample_track(t, p, v, times):
    """Positions of a sampled track at ``times``: (K, 3).

    Parameters
    ----------
    t : (M,) ndarray
        Sample times [Myr], increasing.
    p, v : (M, 3) ndarray
        Positions [pc] and velocities [pc/Myr] at the samples.
    times : (K,) array_like
        Where to evaluate [Myr].

    Returns
    -------
    (K, 3) ndarray
        Cubic Hermite between consecutive samples; held at the first/last
        sample outside the sampled range (and everywhere for one sample).
    """
    times = np.asarray(times, dtype=float)
    if len(t) == 1:
        return np.repeat(p[:1], len(times), axis=0)
    tc = np.clip(times, t[0], t[-1])
    i = np.clip(np.searchsorted(t, tc, side="right") - 1, 0, len(t) - 2)
    h = (t[i + 1] - t[i])[:, None]
    s = ((tc - t[i])[:, None]) / h
    return hermite_position(p[i], v[i], p[i + 1], v[i + 1], h, s)
