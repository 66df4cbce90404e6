"""What every test problem of the solver is made of: the `Problem` a builder
returns, the registry entry `ProblemSpec`, the error type, and the checks of
builder arguments (sizes, seeds, boxes, numbers) with their seeded random
streams.

Used by `refsolver.problems` (the registry and the textbook builders),
`refsolver.distributions` (particle distributions) and `refsolver.spiral`
(the default problem), none of which needs another's module for these.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from clustertrace.core.errors import ClustertraceError

from .params import SimParams
from .state import State

__all__ = ["Problem", "ProblemSpec", "ProblemError", "check_count", "check_seed",
           "check_positive", "check_fraction", "check_gamma", "check_box", "stream_rng",
           "subseed", "wrap_box"]


class ProblemError(ClustertraceError, ValueError):
    """A problem name, size, seed or option is invalid."""


# ------------------------------------------------------------ containers
@dataclass
class Problem:
    """A test problem ready to run.

    Attributes
    ----------
    name : str
        Registry name (`PROBLEMS`).
    description : str
        One line on what the problem is and its scaling.
    state : State
        Initial state, t = 0 (code units).
    params : SimParams
        Run parameters suited to the problem (box, gamma, physics switches,
        ``output.t_end``, ``output.dt_out``, ``integrator.dt_max``,
        ``output.seed``).
    info : dict
        Reference values of the validation, in code units, plus
        ``"scaling"`` (the code-unit values of the problem's length, mass,
        time, ... units) and ``"options"`` (the options used).
    """

    name: str
    description: str
    state: State
    params: SimParams
    info: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of gas particles."""
        return self.state.n_gas

    def __repr__(self):
        return (f"Problem(name={self.name!r}, n={self.n}, t_end={self.params.output.t_end:.6g}"
                f" Myr, gravity={self.params.gravity.enabled}, hydro={self.params.hydro.enabled})")


@dataclass(frozen=True)
class ProblemSpec:
    """Registry entry of a problem.

    Attributes
    ----------
    name, description : str
        Name and one-line description.
    build : callable
        ``build(n, seed, **options) -> Problem``.
    default_n : int or None
        Particle number when ``n`` is not given (None: the builder decides).
    min_n : int
        Smallest accepted ``n``.
    options : dict or None
        Option names and defaults; None means the options are passed
        through unchecked (lazy ``spiral``).
    """

    name: str
    description: str
    build: Callable
    default_n: int | None
    min_n: int
    options: dict | None


def check_count(name, value, minimum):
    """An integer >= ``minimum`` (integral floats accepted), or ProblemError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ProblemError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ProblemError(f"{name}: expected an integer >= {minimum}, got {value}")
    return int(value)


def check_seed(seed):
    """A seed: an integer >= 0, or ProblemError."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ProblemError(f"seed: expected an integer >= 0, got {seed!r}")
    return int(seed)


def check_positive(name, value):
    """A positive finite float, or ProblemError naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ProblemError(f"{name}: expected a positive number, got {value!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise ProblemError(f"{name}: expected a positive number, got {value!r}")
    return v


def check_fraction(name, value, lo=0.0, hi=1.0):
    """A float in [lo, hi], or ProblemError naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not lo <= v <= hi:
        raise ProblemError(f"{name}: expected a number in [{lo}, {hi}], got {value!r}")
    return v


def check_gamma(value):
    """An adiabatic index 1 < gamma < 3, or ProblemError."""
    try:
        g = float(value)
    except (TypeError, ValueError):
        g = float("nan")
    if not 1.0 < g < 3.0:
        raise ProblemError(f"gamma: expected an adiabatic index 1 < gamma < 3, got {value!r}")
    return g


def check_box(name, box):
    """Three positive side lengths [pc] (a scalar is broadcast), or ProblemError naming ``name``."""
    try:
        b = np.array(np.broadcast_to(np.asarray(box, dtype=float), (3,)))
    except (TypeError, ValueError):
        raise ProblemError(f"{name}: expected three positive side lengths [pc], "
                           f"got {box!r}") from None
    if not np.all((b > 0) & np.isfinite(b)):
        raise ProblemError(f"{name}: expected three positive side lengths [pc], got {box!r}")
    return b


def stream_rng(seed, stream):
    """Independent generator for one purpose (``stream``) of a seeded problem."""
    return np.random.default_rng([int(seed), int(stream)])


def subseed(seed, stream):
    """A seed for a sub-generator (e.g. a second glass) derived from (seed, stream)."""
    return int(np.random.SeedSequence([int(seed), int(stream)]).generate_state(1)[0])


def wrap_box(x, box):
    """Positions into [0, L) on each axis (x may be (N, 3) or (3, N) with box
    broadcast accordingly)."""
    y = np.mod(x, box)
    return np.where(y >= box, 0.0, y)        # mod can round up to exactly L
