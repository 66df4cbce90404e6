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
energy         Msun (pc / Myr)^2      1.9011e43 erg
density        Msun / pc^3            6.7679e-23 g cm^-3
=============  =====================  ===============================
"""
from __future__ import annotations

import functools
import inspect
from collections.abc import Mapping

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
ENERGY = u.Msun * (u.pc / u.Myr) ** 2
ACCELERATION = u.pc / u.Myr**2
#: Unit of G in code units, pc^3 Msun^-1 Myr^-2.
G_UNIT = u.pc**3 / (u.Msun * u.Myr**2)
#: The cgs units the API documents for potentials (``phi_bg``, thesis
#: figures) and for number densities (the tables' x axes).
POTENTIAL_CGS_UNIT = u.cm**2 / u.s**2
NUMBER_DENSITY_CGS_UNIT = u.cm**-3

#: Gravitational constant in pc^3 Msun^-1 Myr^-2 (about 4.4985e-3).
G = float(const.G.to(G_UNIT).value)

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


def _convert(value, unit, name):
    """`to_code` for one argument value of `code_units`.

    ``unit`` is a unit or a tuple of alternative units (the first one the
    value's unit converts to is used).  A list or tuple holding Quantities is
    converted element by element (``None`` and plain numbers kept), a mapping
    holding Quantities value by value; anything without a Quantity in it is
    returned unchanged (the same object).
    """
    if isinstance(value, u.Quantity):
        if isinstance(unit, tuple):
            for alt in unit:
                if value.unit.is_equivalent(alt):
                    return to_code(value, alt, name=name)
            raise u.UnitConversionError(
                f"{name}: cannot convert {value.unit} to any of "
                f"{', '.join(str(a) for a in unit)}")
        return to_code(value, unit, name=name)
    if isinstance(value, (list, tuple)):
        if any(isinstance(v, (u.Quantity, list, tuple)) for v in value):
            out = [_convert(v, unit, name) for v in value]
            if any(a is not b for a, b in zip(out, value)):
                return type(value)(out) if type(value) in (list, tuple) else tuple(out)
        return value
    if isinstance(value, Mapping) and not isinstance(value, (str, bytes)):
        if any(isinstance(v, u.Quantity) for v in value.values()):
            return {k: _convert(v, unit, name) for k, v in value.items()}
    return value


def code_units(**units):
    """Decorator: convert the named arguments of a public function to code units.

    ``@code_units(pos=LENGTH, mass=MASS)`` makes ``f(pos, mass, ...)`` accept
    for ``pos`` and ``mass`` either plain numbers/arrays (taken to be in code
    units) or astropy Quantities in any compatible unit (km, AU, kg, yr, ...),
    converted by `to_code` before ``f`` runs; an incompatible unit raises
    `~astropy.units.UnitConversionError` naming the function and the
    argument.  ``None`` and plain values are passed through unchanged (the
    same objects, so the code-unit path is untouched).

    Parameters
    ----------
    **units : unit, str or tuple of units
        Argument name -> the code unit it is converted to.  A string
        (``"pc"``) is parsed by astropy; a cgs argument such as a potential in
        cm^2 s^-2 names that unit.  A tuple lists alternatives (``pos=(LENGTH,
        VELOCITY)`` for a function that takes positions or velocities): a
        Quantity is converted to the first one its unit is equivalent to.

    Notes
    -----
    - Positional, keyword and keyword-only arguments are all handled; a name
      that is not a parameter of ``f`` is looked up in its ``**kwargs`` (e.g.
      the finder parameters passed through `clustertrace.find_clusters`), and
      is an error when ``f`` takes no ``**kwargs``.
    - A list or tuple of Quantities (``centre=(1 * u.km, 0 * u.km, 0 * u.km)``,
      ``extent=(x0, x1, y0, y1)``, ``r_range=(None, 3 * u.AU)``) is converted
      element-wise; a mapping with Quantity values (``{cluster: mass}``) value
      by value.
    - Applied to a class, it converts the arguments of ``__init__`` (put it
      above ``@dataclass``).
    - The mapping is kept as ``f.code_units`` (name -> unit or tuple of
      units); tests/test_units_api.py calls every public function with
      Quantities in other units through it.
    """
    def _unit(spec):
        if isinstance(spec, tuple):
            return tuple(u.Unit(x) for x in spec)
        return u.Unit(spec)

    wanted = {name: _unit(unit) for name, unit in units.items()}

    def wrap(target):
        if inspect.isclass(target):
            target.__init__ = _wrap_function(target.__init__, wanted,
                                             target.__qualname__)
            target.code_units = dict(wanted)
            return target
        return _wrap_function(target, wanted, target.__qualname__)

    return wrap


def _wrap_function(fn, wanted, qualname):
    sig = inspect.signature(fn)
    params = sig.parameters
    var_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    missing = set(wanted) - set(params)
    if missing and not var_kw:
        raise TypeError(f"{qualname}: code_units names unknown arguments {sorted(missing)}")
    positional = [n for n, p in params.items()
                  if p.kind in (inspect.Parameter.POSITIONAL_ONLY,
                                inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    # argument name -> (index in *args or None, unit)
    slots = [(name, positional.index(name) if name in positional else None, unit,
              f"{qualname}: {name}") for name, unit in wanted.items()]

    @functools.wraps(fn)
    def inner(*args, **kwargs):
        new_args = None
        for name, index, unit, label in slots:
            if name in kwargs:
                value = kwargs[name]
                conv = _convert(value, unit, label)
                if conv is not value:
                    kwargs[name] = conv
            elif index is not None and index < len(args):
                value = args[index]
                conv = _convert(value, unit, label)
                if conv is not value:
                    if new_args is None:
                        new_args = list(args)
                    new_args[index] = conv
        return fn(*(args if new_args is None else new_args), **kwargs)

    inner.code_units = dict(wanted)
    return inner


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
