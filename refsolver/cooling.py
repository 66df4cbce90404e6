"""Koyama & Inutsuka (2002) cooling with the implicit update of
Vazquez-Semadeni et al. (2007): thesis section 3.3, eqs. 3.4-3.8.

The C core (``csrc/cooling/koyama_inutsuka.c``) works in cgs and converts the
particle arrays with the factors of `clustertrace.core.units`, so everything here is
in clustertrace code units unless a name says otherwise:

=================  =====================================  ==================
quantity           unit here                              in the C core
=================  =====================================  ==================
density rho        Msun pc^-3 (or a Quantity)             g cm^-3
specific energy u  (pc/Myr)^2 (or a Quantity)             erg g^-1
time dt, tau       Myr (or a Quantity)                    s
du/dt              (pc/Myr)^2 / Myr                       erg g^-1 s^-1
number density n   cm^-3 (thesis unit)                    cm^-3
temperature T      K                                      K
Lambda(T)          erg cm^3 s^-1                          erg cm^3 s^-1
=================  =====================================  ==================

See docs/cooling.md for the equations and the choice of constants.
"""
from __future__ import annotations

import astropy.constants as const
import astropy.units as u
import numpy as np

from clustertrace.core import units as cu

from ._lib import as_f64, check, dptr, ffi, lib

__all__ = ["KoyamaInutsukaCooling", "T_EXP_KI02", "T_EXP_THESIS",
           "HEATING_KI02", "MU_ATOMIC"]

#: Constant of the first exponential of eq. 3.4 as published by Koyama &
#: Inutsuka (2002, eq. 4) [K]; used by Phantom, Athena and most other codes.
T_EXP_KI02 = 118400.0
#: The same constant as printed in thesis eq. 3.4 and used in sphNG [K].
T_EXP_THESIS = 114800.0
#: Constant photoelectric heating rate per particle Gamma [erg s^-1] (KI02).
HEATING_KI02 = 2.0e-26
#: Mass per particle in units of m_H for neutral atomic gas with He
#: (n_He/n_H = 0.1); equal to sphNG's 14/11 "atom" mass used for the spiral
#: amplitude rho_0 (1.2727 vs Vazquez-Semadeni et al.'s 1.27).
MU_ATOMIC = 14.0 / 11.0

_MYR_S = float((1.0 * u.Myr).to_value(u.s))
_K_B = float(const.k_B.cgs.value)


def _arr(name, value, unit):
    return np.atleast_1d(np.asarray(cu.to_code(value, unit, name=name), dtype=float))


class KoyamaInutsukaCooling:
    """Heating/cooling of Koyama & Inutsuka (2002) with a T_eq(n) table.

    Parameters
    ----------
    t_exp : float
        Constant of the first exponential of thesis eq. 3.4 [K].  Default
        `T_EXP_KI02` = 118400 (the published value); `T_EXP_THESIS` = 114800
        reproduces the thesis text and sphNG.
    heating : float
        Gamma, heating rate per particle [erg s^-1].  Default 2e-26.
    mu : float
        Mean molecular weight used to turn u into T:
        T = (gamma - 1) mu m_H u / k_B.  Default `MU_ATOMIC` (14/11).
    mu_n : float, optional
        Mass per particle of the number density n in units of m_H:
        n = rho / (mu_n m_H) [cm^-3].  Default: equal to ``mu`` (the
        convention of Vazquez-Semadeni et al. 2007).
    gamma : float
        Adiabatic index.  Default 5/3.
    n_min, n_max : float
        Range of the equilibrium table [cm^-3].  Densities outside it are
        solved exactly (slower), never clamped.
    nbins : int
        Number of log-spaced table points.  The default (16384 over 16
        decades; built in ~30 ms) interpolates T_eq to a relative error
        below 1e-5 everywhere (largest at the sharp bend near n = 1 cm^-3;
        99th percentile 4e-7).

    Notes
    -----
    m_H is `clustertrace.core.units.M_H_CGS` (the proton mass), k_B astropy's CODATA
    value.  The table is a C object owned by this instance (freed by cffi's
    garbage-collection hook); it is read-only, so one instance can serve
    any number of threads.
    """

    @classmethod
    def from_params(cls, params):
        """The cooling a run's parameters ask for: ``params.cooling.t_exp``,
        ``heating`` and the gas's ``params.hydro.gamma`` (a `SimParams`)."""
        return cls(t_exp=params.cooling.t_exp, heating=params.cooling.heating,
                   gamma=params.hydro.gamma)

    def __init__(self, t_exp=T_EXP_KI02, heating=HEATING_KI02, mu=MU_ATOMIC,
                 mu_n=None, gamma=5.0 / 3.0, n_min=1.0e-6, n_max=1.0e10,
                 nbins=16384):
        p = ffi.new("rs_cooling_params *")
        p.heating = float(heating)
        p.t_exp = float(t_exp)
        p.mu = float(mu)
        p.mu_n = float(mu if mu_n is None else mu_n)
        p.gamma = float(gamma)
        p.m_h = cu.M_H_CGS
        p.k_b = _K_B
        p.n_min = float(n_min)
        p.n_max = float(n_max)
        p.nbins = int(nbins)
        p.rho_unit = cu.DENSITY_CGS
        p.u_unit = cu.POTENTIAL_CGS
        p.t_unit = _MYR_S
        out = ffi.new("rs_cooling_table **")
        check("rs_cooling_table_create", lib.rs_cooling_table_create(p, out))
        self._table = ffi.gc(out[0], lib.rs_cooling_table_free)
        self._p = p

    # -- parameters ---------------------------------------------------------
    @property
    def t_exp(self) -> float:
        """Constant of the first exponential of eq. 3.4 [K]."""
        return self._p.t_exp

    @property
    def heating(self) -> float:
        """Gamma [erg s^-1]."""
        return self._p.heating

    @property
    def mu(self) -> float:
        """Mean molecular weight of the u <-> T conversion."""
        return self._p.mu

    @property
    def mu_n(self) -> float:
        """Mass per particle of n, in m_H."""
        return self._p.mu_n

    @property
    def gamma(self) -> float:
        """Adiabatic index."""
        return self._p.gamma

    def __repr__(self):
        return (f"KoyamaInutsukaCooling(t_exp={self.t_exp:g}, heating={self.heating:g}, "
                f"mu={self.mu:g}, mu_n={self.mu_n:g}, gamma={self.gamma:g})")

    # -- conversions --------------------------------------------------------
    def number_density(self, rho):
        """Number density n = rho / (mu_n m_H) [cm^-3].

        Parameters
        ----------
        rho : array_like or Quantity
            Mass density [Msun pc^-3].

        Returns
        -------
        ndarray
            n [cm^-3].
        """
        return _arr("rho", rho, cu.DENSITY) * cu.DENSITY_CGS / (self.mu_n * cu.M_H_CGS)

    def temperature(self, u_code):
        """Temperature T = (gamma - 1) mu m_H u / k_B [K].

        Parameters
        ----------
        u_code : array_like or Quantity
            Specific internal energy [(pc/Myr)^2].

        Returns
        -------
        ndarray
            T [K].
        """
        uu = _arr("u", u_code, cu.ENERGY_PER_MASS)
        return (self.gamma - 1.0) * self.mu * cu.M_H_CGS * uu * cu.POTENTIAL_CGS / _K_B

    def internal_energy(self, T):
        """Specific internal energy of gas at temperature T [(pc/Myr)^2].

        Parameters
        ----------
        T : array_like
            Temperature [K].

        Returns
        -------
        ndarray
            u [(pc/Myr)^2].
        """
        T = np.atleast_1d(np.asarray(T, dtype=float))
        return T * _K_B / ((self.gamma - 1.0) * self.mu * cu.M_H_CGS) / cu.POTENTIAL_CGS

    # -- eq. 3.4 / 3.5 --------------------------------------------------------
    def cooling_function(self, T):
        """Lambda(T) of thesis eq. 3.4 [erg cm^3 s^-1].

        Parameters
        ----------
        T : array_like
            Temperature [K], >= 0.

        Returns
        -------
        ndarray
            Lambda = Gamma [1e7 exp(-t_exp/(T+1000)) + 0.014 sqrt(T) exp(-92/T)].
        """
        T = as_f64("T", np.atleast_1d(T))
        out = np.empty_like(T)
        check("rs_ki_lambda", lib.rs_ki_lambda(self._p, T.size, dptr(T), dptr(out)))
        return out

    def equilibrium_temperature(self, n, exact=False):
        """Equilibrium temperature T_eq(n), root of Gamma = n Lambda(T) (eq. 3.5).

        Parameters
        ----------
        n : array_like or Quantity
            Number density [cm^-3], > 0.
        exact : bool
            False (default): the table (log-log interpolation), as used by
            `cool`; True: bisection to round-off.

        Returns
        -------
        ndarray
            T_eq [K].
        """
        nn = as_f64("n", _arr("n", n, u.cm**-3))
        out = np.empty_like(nn)
        if exact:
            check("rs_cooling_teq_exact",
                  lib.rs_cooling_teq_exact(self._p, nn.size, dptr(nn), dptr(out)))
        else:
            check("rs_cooling_teq",
                  lib.rs_cooling_teq(self._table, nn.size, dptr(nn), dptr(out)))
        return out

    def equilibrium_energy(self, rho):
        """Equilibrium specific energy u_eq(rho) from the table [(pc/Myr)^2].

        Parameters
        ----------
        rho : array_like or Quantity
            Mass density [Msun pc^-3].

        Returns
        -------
        ndarray
            u_eq [(pc/Myr)^2].
        """
        return self.internal_energy(self.equilibrium_temperature(self.number_density(rho)))

    # -- rates and the update -------------------------------------------------
    def cooling_rate(self, u_code, rho):
        """Explicit net radiative rate (Gamma - n Lambda(T)) / (mu_n m_H).

        Parameters
        ----------
        u_code : array_like or Quantity
            Specific internal energy [(pc/Myr)^2], >= 0.
        rho : array_like or Quantity
            Mass density [Msun pc^-3], > 0; broadcast against ``u_code``.

        Returns
        -------
        ndarray
            du/dt [(pc/Myr)^2 Myr^-1]; positive = net heating.
        """
        uu, rr = np.broadcast_arrays(_arr("u", u_code, cu.ENERGY_PER_MASS),
                                     _arr("rho", rho, cu.DENSITY))
        uu, rr = as_f64("u", uu), as_f64("rho", rr)
        out = np.empty_like(uu)
        check("rs_cooling_dudt",
              lib.rs_cooling_dudt(self._table, uu.size, dptr(rr), dptr(uu), dptr(out)))
        return out

    def cool(self, u_code, rho, dt, du_hydro=None, return_tau=False):
        """Implicit update of u over dt (thesis eqs. 3.6-3.8).

        ``u_new = u_eq + (u - u_eq) exp(-dt / tau)`` with
        ``tau = |u - u_eq| / |(n Lambda(T) - Gamma)/(mu_n m_H) - du_hydro|``
        and u_eq from the T_eq(n) table.

        Parameters
        ----------
        u_code : array_like or Quantity
            Specific internal energy [(pc/Myr)^2], >= 0.
        rho : array_like or Quantity
            Mass density [Msun pc^-3], > 0.
        dt : float, array_like or Quantity
            Time step [Myr], >= 0 (one value or one per particle).
        du_hydro : array_like or Quantity, optional
            (du/dt)_hydro [(pc/Myr)^2 Myr^-1]; enters tau only (eq. 3.7).
            Default 0.
        return_tau : bool
            Also return the cooling time tau [Myr].

        Returns
        -------
        u_new : ndarray
            [(pc/Myr)^2].
        tau : ndarray
            [Myr], only if ``return_tau``.

        Notes
        -----
        The update replaces the whole energy change over dt when the hydro
        rate is passed: like the thesis/sphNG scheme it relaxes u towards the
        *radiative* equilibrium u_eq(n), the hydro rate only changing the
        time-scale.  See docs/cooling.md.
        """
        uu = _arr("u", u_code, cu.ENERGY_PER_MASS)
        arrays = [uu, _arr("rho", rho, cu.DENSITY), _arr("dt", dt, cu.TIME)]
        if du_hydro is not None:
            arrays.append(_arr("du_hydro", du_hydro, cu.ENERGY_PER_MASS / cu.TIME))
        b = [as_f64("arg", a) for a in np.broadcast_arrays(*arrays)]
        shape = b[0].shape
        out = np.empty(shape)
        tau = np.empty(shape) if return_tau else None
        check("rs_cooling_update",
              lib.rs_cooling_update(self._table, out.size, dptr(b[1]), dptr(b[0]),
                                    dptr(b[3]) if du_hydro is not None else ffi.NULL,
                                    dptr(b[2]), dptr(out), dptr(tau)))
        return (out, tau) if return_tau else out
