"""Run parameters of the reference solver: one dataclass per concern.

Every parameter is documented with its unit (code units: pc, Msun, Myr).  A
parameter set can be read from a TOML file with one table per section
(``[hydro]``, ``[gravity]``, ...) and changed with dotted ``section.key``
overrides, the form the command line's ``--set`` uses (parsed and type-checked
by `clustertrace.core.settings`, the parser the pipeline's configuration
uses too).  `SimParams.to_dict`
gives the plain dictionary stored in every snapshot's metadata, so a run can
be reproduced from its output.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from clustertrace.core import settings
from clustertrace.core.units import G as G_CODE


class ParameterError(settings.SettingError):
    """A parameter name or value is invalid."""


@dataclass
class HydroParams:
    """Gas physics (thesis 2.3-2.5).

    Attributes
    ----------
    enabled : bool
        Pressure and viscosity forces on (False: pressure-less gas).
    eos : str
        ``"adiabatic"`` (P = (gamma - 1) rho u, eq. 2.39, u evolved by eq.
        2.42) or ``"isothermal"`` (P = rho cs_iso^2, u fixed).
    gamma : float
        Adiabatic index [1] (5/3 in the thesis).
    cs_iso : float
        Isothermal sound speed [pc/Myr] (``eos = "isothermal"`` only).
    alpha, beta : float
        Monaghan-Gingold viscosity coefficients [1] (eq. 2.24; 1 and 2).
    hfact : float
        h = hfact (m/rho)^(1/3) [1] (1.2: about 58 neighbours).
    h_tol : float
        Relative tolerance of the h-rho iteration [1].
    box : tuple of float or None
        Periodic box side lengths (Lx, Ly, Lz) [pc] with the box
        [0, L) on each axis; ``None`` for open boundaries.  Periodicity
        applies to the hydrodynamics only (no periodic gravity).
    """

    enabled: bool = True
    eos: str = "adiabatic"
    gamma: float = 5.0 / 3.0
    cs_iso: float = 0.2
    alpha: float = 1.0
    beta: float = 2.0
    hfact: float = 1.2
    h_tol: float = 1e-6
    box: tuple | None = None


@dataclass
class GravityParams:
    """Self-gravity (thesis 2.4.3).

    Attributes
    ----------
    enabled : bool
        Gas self-gravity on.
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2]; the clustertrace value.
    theta : float
        Tree opening angle [1] (see docs/solver.md).
    method : str
        ``"tree"`` or ``"direct"`` (exact summation).
    sink_softening : float
        Softening length of sinks (their kernel h) [pc]; sink-gas pairs use
        the gas h where it is larger (docs/solver.md).
    grad_h_softening : bool
        Add the adaptive-softening correction terms of Price & Monaghan
        (2007) to the gas self-gravity (the softening is h, which changes
        with the density): without them the total energy is not conserved
        (1.6 % drift in the Evrard collapse, docs/solver.md).  False: fixed-h
        softened forces only (thesis eqs. 2.30-2.32 as printed).
    """

    enabled: bool = True
    G: float = G_CODE
    theta: float = 0.7
    method: str = "tree"
    sink_softening: float = 0.01
    grad_h_softening: bool = True


@dataclass
class IntegratorParams:
    """Time integration (thesis 2.6.2).

    Attributes
    ----------
    scheme : str
        ``"rkf2"`` (sphNG Runge-Kutta-Fehlberg, eqs. 2.46-2.48) or
        ``"leapfrog"`` (kick-drift-kick).
    tolerance : float
        Desired truncation error epsilon of eq. 2.47 [1].
    courant : float
        Courant factor C: dt <= C h / vsig [1].
    force_factor : float
        dt <= force_factor sqrt(h / |a|) [1] (0.3).
    dt_max : float
        Largest timestep [Myr] (bin 0).
    max_bins : int
        Number of power-of-two timestep bins: dt = dt_max / 2^k, k < max_bins.
    individual : bool
        Individual (binned) timesteps; False: everyone on the smallest one.
    limiter : int
        Neighbour timestep limiter (Saitoh & Makino 2009) for individual
        steps: a particle's step may exceed the step of any neighbour
        (distance < 2 h of either) by at most a factor 2^limiter, and a
        particle on a longer step is woken (its step ends at the next
        substep) when a neighbour starts a step that much shorter.  0 = off.
        Typical 2 (docs/solver.md); needed where shocks run into cold gas on
        long steps (sod, sedov).
    refresh : str
        After sink events (gas accreted or turned into a sink), how the
        start-of-step derivatives of the gas starting a step are brought up
        to date: ``"local"`` (default) evaluates only the gas whose SPH sums
        held the removed gas (and their neighbours) and corrects the gravity
        of the rest by direct sums, equal to ``"full"`` (evaluate all of
        them) to the tree's force error (docs/solver.md, "Hooks").
    """

    scheme: str = "rkf2"
    tolerance: float = 1e-3
    courant: float = 0.3
    force_factor: float = 0.3
    dt_max: float = 0.1
    max_bins: int = 24
    individual: bool = True
    limiter: int = 0
    refresh: str = "local"


@dataclass
class OutputParams:
    """Snapshots.

    Attributes
    ----------
    t_end : float
        End time [Myr].
    dt_out : float
        Interval between snapshots [Myr]; snapshots at t = k dt_out.
    prefix : str
        Snapshot file names: ``{prefix}_{k:05d}.h5``.
    seed : int
        Seed of the problem's random numbers.
    restart_every : int
        Every ``restart_every``-th snapshot (k = 0, restart_every,
        2 restart_every, ...) carries the full integrator memory as well,
        so that a run can be restarted exactly from it (``--restart SNAP``);
        0 (default): no snapshot does, they hold only what the analysis
        reads, and exact restarts come from the rolling restart file of the
        run, ``restart/{prefix}_restart.h5`` in the output folder, which
        always holds the state of the last complete snapshot
        (docs/solver.md, "Snapshots and restart files").  [1, a count of
        outputs]
    """

    t_end: float = 1.0
    dt_out: float = 0.1
    prefix: str = "snap"
    seed: int = 1
    restart_every: int = 0


@dataclass
class SinkParams:
    """Sink particles (thesis 2.7; values of the thesis run, 5.1.2).

    Attributes
    ----------
    enabled : bool
        Sink creation and accretion on.
    rho_crit : float
        Creation density threshold [Msun/pc^3].
    r_in : float
        Inner accretion radius [pc]: gas inside is accreted unconditionally.
    r_out : float
        Outer accretion radius [pc] (also the accretion radius of creation).
    r_crit : float
        No sink forms closer than this to an existing sink [pc].
    min_mass : float
        Minimum mass of a new sink [Msun]; 0 means no minimum.
    creation_frame : str
        Reference frame of the creation energies (`refsolver.sinks`):
        ``"com"`` (default): positions and velocities relative to the centre
        of mass of the gas within r_out; ``"candidate"``: relative to the
        candidate particle, as sphNG/Phantom do.  See docs/sinks.md.
    dt_eta : float
        Sink timestep factor eta [1]: gas-sink and sink-sink pairs get
        dt <= eta min(sqrt(r^3 / (G M)), r / |dv|)
        (`refsolver.sinks.sink_timestep_limit`).
    dt_radius : float
        Gas within ``dt_radius * r_out`` of a sink is timestep-limited by it
        [1, multiple of r_out].
    override_factor : float
        A candidate denser than ``override_factor * rho_crit`` becomes a sink
        without the activity, minimum-mass and energy tests, from the active
        gas within r_out [1]; 0 (default) switches this off.  Phantom's
        ``f_crit_override``: it stops a knot of a few particles that fails
        the tests (too light, or its neighbours never all on the same step)
        from collapsing without bound and stalling the run with ever
        shorter steps.
    """

    enabled: bool = False
    rho_crit: float = 1.0e3
    r_in: float = 0.1
    r_out: float = 0.25
    r_crit: float = 0.25
    min_mass: float = 0.0
    creation_frame: str = "com"
    dt_eta: float = 0.1
    dt_radius: float = 4.0
    override_factor: float = 0.0


@dataclass
class CoolingParams:
    """Koyama & Inutsuka (2002) cooling and heating (thesis 3.3).

    Attributes
    ----------
    enabled : bool
        Radiative cooling and heating on (adiabatic equation of state only).
    t_exp : float
        Temperature in the first exponential of the cooling function [K]
        (118400, the published value; the thesis and sphNG use 114800).
    heating : float
        Constant heating rate Gamma [erg/s].
    """

    enabled: bool = False
    t_exp: float = 118400.0
    heating: float = 2e-26


@dataclass
class ExtPotParams:
    """External galactic potential (thesis 3.1, `refsolver.GalacticPotential`).

    The potential's shape parameters keep their `GalacticPotential` defaults
    (sphNG values); what a run sets is where the simulated patch sits in the
    galaxy and how its frame moves.

    Attributes
    ----------
    enabled : bool
        Add the galactic potential's acceleration to gas and sinks.
    phase0 : float
        Spiral pattern phase at t = 0 [rad].
    frame : str
        ``"translating"`` (Galilean frame moving with ``frame_velocity``) or
        ``"free-fall"`` (the frame of an origin falling in the galaxy: only
        the tidal field acts).
    frame_origin : tuple of float
        Galactic position (x, y, z) of the frame origin at ``frame_t0`` [pc].
    frame_velocity : tuple of float
        Galactic velocity of the frame [pc/Myr].
    frame_t0 : float
        Time at which the origin is at ``frame_origin`` [Myr].
    """

    enabled: bool = False
    phase0: float = 0.0
    frame: str = "translating"
    frame_origin: tuple = (0.0, 0.0, 0.0)
    frame_velocity: tuple = (0.0, 0.0, 0.0)
    frame_t0: float = 0.0

    def potential(self, G=G_CODE):
        """The `refsolver.GalacticPotential` these parameters describe."""
        import numpy as np

        from .extpot import GalacticPotential
        return GalacticPotential(phase0=float(self.phase0), frame=self.frame,
                                 frame_origin=np.asarray(self.frame_origin, dtype=float),
                                 frame_velocity=np.asarray(self.frame_velocity, dtype=float),
                                 frame_t0=float(self.frame_t0), G=G)


_SECTIONS = {"hydro": HydroParams, "gravity": GravityParams,
             "integrator": IntegratorParams, "output": OutputParams,
             "sinks": SinkParams, "cooling": CoolingParams, "extpot": ExtPotParams}


@dataclass
class SimParams:
    """All parameters of a run, one attribute per section."""

    hydro: HydroParams = field(default_factory=HydroParams)
    gravity: GravityParams = field(default_factory=GravityParams)
    integrator: IntegratorParams = field(default_factory=IntegratorParams)
    output: OutputParams = field(default_factory=OutputParams)
    sinks: SinkParams = field(default_factory=SinkParams)
    cooling: CoolingParams = field(default_factory=CoolingParams)
    extpot: ExtPotParams = field(default_factory=ExtPotParams)

    def to_dict(self) -> dict:
        """Nested plain dictionary (JSON/TOML-compatible)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict, *, source="<dict>") -> "SimParams":
        """Parameters from a nested dictionary; unknown keys are an error."""
        return cls().updated(_flatten(d, source), source=source)

    @classmethod
    def from_toml(cls, path) -> "SimParams":
        """Parameters from a TOML file with one table per section."""
        return cls().updated(settings.read_sections(path, error=ParameterError),
                             source=str(path))

    def updated(self, overrides: dict, *, source="<overrides>") -> "SimParams":
        """A copy with ``{"section.key": value}`` overrides applied."""
        new = dataclasses.replace(self, **{s: dataclasses.replace(getattr(self, s))
                                           for s in _SECTIONS})
        for key, value in overrides.items():
            sec, _, name = key.partition(".")
            if sec not in _SECTIONS or not name:
                raise ParameterError(f"{source}: unknown parameter {key!r}; expected "
                                     f"section.key with section one of {sorted(_SECTIONS)}")
            obj = getattr(new, sec)
            known = {f.name: f for f in dataclasses.fields(obj)}
            if name not in known:
                raise ParameterError(f"{source}: unknown parameter {key!r}; "
                                     f"{sec} has {sorted(known)}")
            setattr(obj, name, _coerce(source, key, value, getattr(obj, name)))
        return new


def _flatten(d, source):
    out = {}
    for sec, table in d.items():
        if not isinstance(table, dict):
            raise ParameterError(f"{source}: {sec!r} must be a table of parameters")
        for k, v in table.items():
            out[f"{sec}.{k}"] = v
    return out


_VECTORS = ("extpot.frame_origin", "extpot.frame_velocity")


def _coerce(source, key, value, current):
    if key in _VECTORS:
        try:
            vec = tuple(float(x) for x in value)
        except (TypeError, ValueError):
            vec = ()
        if len(vec) != 3:
            raise ParameterError(f"{source}: {key} must be three numbers, got {value!r}")
        return vec
    if key == "hydro.box":
        if value is None or value == "none" or value == []:
            return None
        try:
            box = tuple(float(x) for x in value)
        except (TypeError, ValueError):
            box = ()
        if len(box) != 3 or min(box) <= 0:
            raise ParameterError(f"{source}: {key} must be three positive lengths [pc], "
                                 f"got {value!r}")
        return box
    return settings.coerce(key, value, current, where=source, error=ParameterError)
