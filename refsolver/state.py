"""The solver's state and the result of one derivative evaluation.

These two containers are the contract between the physics
(`refsolver.physics`: density, equation of state, forces, gravity), the time
integrator (`refsolver.integrator`), the sink module (`refsolver.sinks`) and
the snapshot writer (`refsolver.simulation`).  All values are in clustertrace
code units: pc, Msun, Myr (G = `clustertrace.core.units.G`), specific internal
energy in pc^2 Myr^-2.

Gas arrays have length N (live gas only: accreted gas is removed and logged),
sink arrays length M (possibly 0).  Ids are persistent int64 across the run.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np


def _owned(value, shape):
    """A writable float array of ``shape`` (scalars broadcast, arrays kept)."""
    a = np.asarray(value, dtype=float)
    if a.shape != shape or not a.flags.writeable or not a.flags.c_contiguous:
        a = np.array(np.broadcast_to(a, shape), dtype=float)
    return a


def _z(*shape, dtype=float):
    return np.zeros(shape, dtype=dtype)


@dataclass
class State:
    """Everything needed to continue a run exactly.

    Attributes
    ----------
    t : float
        Simulation time [Myr].
    pos, vel : (N, 3) ndarray
        Gas positions [pc] and velocities [pc/Myr].
    mass : (N,) ndarray
        Gas particle masses [Msun].
    u : (N,) ndarray
        Specific internal energy [pc^2/Myr^2].
    h : (N,) ndarray
        Smoothing length [pc] (kernel support 2h); the current value, or the
        guess for the next density evaluation.
    id : (N,) ndarray of int64
        Persistent gas ids.
    rho : (N,) ndarray
        SPH density [Msun/pc^3] of the last evaluation (0 before the first).
    sink_pos, sink_vel : (M, 3) ndarray
        Sink positions [pc] and velocities [pc/Myr].
    sink_mass : (M,) ndarray
        Sink masses [Msun].
    sink_spin : (M, 3) ndarray
        Sink spin angular momentum [Msun pc^2/Myr].
    sink_id : (M,) ndarray of int64
        Persistent sink ids (the id of the protosink gas particle).
    sink_t_form : (M,) ndarray
        Formation times [Myr].
    step : int
        Number of (smallest-bin) steps taken since t = 0.
    integrator : dict
        Integrator memory needed to restart exactly (e.g. timestep bins,
        derivatives at the start of the step); arrays of length N or M, or
        scalars.  Written into the restart files and full-state snapshots
        (`refsolver.simulation`), not into ordinary snapshots.
    """

    t: float
    pos: np.ndarray
    vel: np.ndarray
    mass: np.ndarray
    u: np.ndarray
    h: np.ndarray
    id: np.ndarray
    rho: np.ndarray = None
    sink_pos: np.ndarray = field(default_factory=lambda: _z(0, 3))
    sink_vel: np.ndarray = field(default_factory=lambda: _z(0, 3))
    sink_mass: np.ndarray = field(default_factory=lambda: _z(0))
    sink_spin: np.ndarray = field(default_factory=lambda: _z(0, 3))
    sink_id: np.ndarray = field(default_factory=lambda: _z(0, dtype=np.int64))
    sink_t_form: np.ndarray = field(default_factory=lambda: _z(0))
    step: int = 0
    integrator: dict = field(default_factory=dict)

    def __post_init__(self):
        self.pos = np.ascontiguousarray(self.pos, dtype=float).reshape(-1, 3)
        n = len(self.pos)
        self.vel = np.ascontiguousarray(self.vel, dtype=float).reshape(n, 3)
        self.mass = _owned(self.mass, (n,))
        self.u = _owned(self.u, (n,))
        self.h = _owned(self.h, (n,))
        self.id = np.ascontiguousarray(self.id, dtype=np.int64).reshape(n)
        self.rho = (np.zeros(n) if self.rho is None
                    else np.ascontiguousarray(self.rho, dtype=float).reshape(n))
        self.sink_pos = np.ascontiguousarray(self.sink_pos, dtype=float).reshape(-1, 3)
        m = len(self.sink_pos)
        for name, shape in (("sink_vel", (m, 3)), ("sink_mass", (m,)),
                            ("sink_spin", (m, 3)), ("sink_t_form", (m,))):
            setattr(self, name, np.ascontiguousarray(getattr(self, name),
                                                     dtype=float).reshape(shape))
        self.sink_id = np.ascontiguousarray(self.sink_id, dtype=np.int64).reshape(m)

    @property
    def n_gas(self) -> int:
        """Number of live gas particles N."""
        return len(self.pos)

    @property
    def n_sinks(self) -> int:
        """Number of sinks M."""
        return len(self.sink_pos)

    def copy(self) -> "State":
        """A deep copy (arrays and integrator memory copied)."""
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v = v.copy()
            elif f.name == "integrator":
                v = {k: (a.copy() if isinstance(a, np.ndarray) else a) for k, a in v.items()}
            kw[f.name] = v
        return State(**kw)


@dataclass
class Derivs:
    """Result of one derivative evaluation (`refsolver.physics.Physics`).

    Entries of gas particles that were not active in the evaluation hold the
    values passed in (stale); see ``Physics.derivatives``.

    Attributes
    ----------
    acc : (N, 3) ndarray
        Gas acceleration [pc/Myr^2]: pressure, viscosity, self-gravity, sinks,
        external potential.
    dudt : (N,) ndarray
        du/dt [pc^2/Myr^3] from the energy equation (adiabatic; 0 for the
        isothermal equation of state; cooling is applied separately).
    rho, h, omega : (N,) ndarray
        Density [Msun/pc^3], smoothing length [pc], grad-h term [1].
    pressure, cs : (N,) ndarray
        Pressure [Msun/(pc Myr^2)] and sound speed [pc/Myr].
    vsig : (N,) ndarray
        Maximum signal speed over neighbours [pc/Myr] (Courant condition).
    divv : (N,) ndarray
        Velocity divergence [1/Myr].
    phi : (N,) ndarray
        Gravitational potential [pc^2/Myr^2] (self-gravity + sinks +
        external; 0 where gravity is off).
    sink_acc : (M, 3) ndarray
        Sink accelerations [pc/Myr^2].
    sink_phi : (M,) ndarray
        Potential at the sinks [pc^2/Myr^2].
    """

    acc: np.ndarray
    dudt: np.ndarray
    rho: np.ndarray
    h: np.ndarray
    omega: np.ndarray
    pressure: np.ndarray
    cs: np.ndarray
    vsig: np.ndarray
    divv: np.ndarray
    phi: np.ndarray
    sink_acc: np.ndarray = field(default_factory=lambda: _z(0, 3))
    sink_phi: np.ndarray = field(default_factory=lambda: _z(0))
