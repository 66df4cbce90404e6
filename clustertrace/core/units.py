"""Code units of clustertrace: parsec, solar mass, megayear.

Every array inside the library is in these units; astropy Quantities are
accepted and returned only at the public API.  The gravitational constant in
code units is stated here once, derived from astropy's CODATA value, and every
other module imports it from here.

=============  =====================  ===============================
quantity       code unit              in cgs
=============  =====================  ===============================
length         pc                     3.0857e18 cm
mass           Msun                   1.9884e33 g
time           Myr                    3.1558e13 s
velocity       pc / Myr               0.97779 km/s
potential      (pc / Myr)^2           9.5608e9 cm^2 s^-2
energy / mass  (pc / Myr)^2           9.5608e9 erg g^-1
density        Msun / pc^3            6.7679e-23 g cm^-3
=============  =====================  ===============================
"""
from __future__ import annotations

import functools
import inspect

import numpy as np
import astropy.constants as const
import astropy.units as u

LENGTH = u.pc
MASS = u.Msun
TIME = u.Myr
VELOCITY = u.pc / u.Myr
ENERGY_PER_MASS = (u.pc / u.Myr) ** 2
DENSITY = u.Msun / u.pc**3
ANGMOM = u.Msun * u.pc**2 / u.Myr

#: Gravitational constant in pc^3 Msun^-1 Myr^-2 (about 4.4985e-3).
G = float(const.G.to(u.pc**3 / (u.Msun * u.Myr**2)).value)

#: One (pc/Myr)^2 expressed in cm^2 s^-2: multiply a code potential by this.
POTENTIAL_CGS = float(ENERGY_PER_MASS.to(u.cm**2 / u.s**2))

#: One Msun/pc^3 in g cm^-3.
DENSITY_CGS = float(DENSITY.to(u.g / u.cm**3))

#: Hydrogen mass in g, and the mean mass per particle used to turn a mass
#: density into a number density n = rho / (mu m_H) (thesis quotes cm^-3).
M_H_CGS = float(const.m_p.cgs.value)
MU_DEFAULT = 1.0


def to_code(value, unit, *, name="value"):
    """Strip units from ``value`` after converting it to ``unit``.

    Parameters
    ----------
    value : float, array_like or `~astropy.units.Quantity`
        A Quantity is converted to ``unit``; a plain number or array is taken
        to be in ``unit`` already (the documented code unit).
    unit : `~astropy.units.UnitBase`
        The code unit wanted.
    name : str
        Name used in the error message when the units are incompatible.

    Returns
    -------
    float or numpy.ndarray
        The value in ``unit`` with no units attached.
    """
    if isinstance(value, u.Quantity):
        try:
            out = value.to_value(unit)
        except u.UnitConversionError as exc:
            raise u.UnitConversionError(
                f"{name}: cannot convert {value.unit} to {unit}") from exc
        return out
    if np.isscalar(value):
        return float(value)
    return np.asarray(value, dtype=float)


def code_units(**units):
    """Decorator: convert the named arguments of a public function to code units.

    ``@code_units(pos=LENGTH, mass=MASS)`` makes ``f(pos, mass, ...)`` accept
    for ``pos`` and ``mass`` either plain numbers/arrays (taken to be in code
    units) or astropy Quantities in any compatible unit (km, AU, kg, yr, ...),
    converted by `to_code` before ``f`` runs; an incompatible unit raises
    `~astropy.units.UnitConversionError` naming the argument.  ``None`` and
    plain values are passed through unchanged.  The mapping is kept as
    ``f.code_units`` (tests/test_units_api.py calls every public function
    with Quantities in other units through it).

    A unit may also be given as a string (``"pc"``) or, for a cgs argument
    such as a potential in cm^2 s^-2, any unit: the value is converted to it.
    """
    wanted = {name: u.Unit(unit) for name, unit in units.items()}

    def wrap(fn):
        sig = inspect.signature(fn)
        missing = set(wanted) - set(sig.parameters)
        if missing:
            raise TypeError(f"{fn.__qualname__}: code_units names unknown "
                            f"arguments {sorted(missing)}")

        @functools.wraps(fn)
        def inner(*args, **kwargs):
            bound = sig.bind_partial(*args, **kwargs)
            for name, unit in wanted.items():
                value = bound.arguments.get(name)
                if isinstance(value, u.Quantity):
                    bound.arguments[name] = to_code(value, unit, name=name)
            return fn(*bound.args, **bound.kwargs)

        inner.code_units = dict(wanted)
        return inner

    return wrap


def positions(value, name="pos"):
    """An (N, 3) float array of positions [pc] from an array or a Quantity.

    Raises ValueError naming ``name`` for another shape; an empty input gives
    shape (0, 3).
    """
    a = np.asarray(to_code(value, LENGTH, name=name), float)
    if a.size == 0:
        return a.reshape(0, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {a.shape}")
    return a


def per_particle(value, n, unit, name="value", default=None):
    """An (n,) float array in ``unit`` from a scalar, an array or a Quantity.

    A scalar (or one-element input) is broadcast to all n; ``None`` gives
    ``default`` broadcast (an error when ``default`` is None too); another
    length raises ValueError naming ``name``.
    """
    if value is None:
        if default is None:
            raise ValueError(f"{name}: a value is required")
        value = default
    a = np.asarray(to_code(value, unit, name=name), float).reshape(-1)
    if a.size == 1 and n != 1:
        a = np.full(n, a[0])
    if a.shape != (n,):
        raise ValueError(f"{name}: expected {n} values, got {a.shape}")
    return a


def potential_to_cgs(phi_code):
    """Convert a potential from (pc/Myr)^2 to cm^2 s^-2 (thesis units)."""
    return np.asarray(phi_code) * POTENTIAL_CGS


def potential_from_cgs(phi_cgs):
    """Convert a potential from cm^2 s^-2 to (pc/Myr)^2."""
    return np.asarray(phi_cgs) / POTENTIAL_CGS


def number_density_cgs(rho_code, mu=MU_DEFAULT):
    """Number density in cm^-3 of a mass density given in Msun pc^-3."""
    return np.asarray(rho_code) * DENSITY_CGS / (mu * M_H_CGS)


def freefall_time(rho_code):
    """Free-fall time sqrt(3 pi / (32 G rho)) in Myr of a density in Msun pc^-3."""
    rho = np.asarray(rho_code, dtype=float)
    with np.errstate(divide="ignore"):
        return np.sqrt(3.0 * np.pi / (32.0 * G * rho))
