"""Koyama & Inutsuka (2002) cooling, implicit update of Vazquez-Semadeni et
al. (2007) (thesis 3.3, eqs. 3.4-3.8): refsolver.cooling."""
import astropy.units as u
import numpy as np
import pytest
from scipy.optimize import brentq

from clustertrace.core import units as cu
from refsolver._lib import RefsolverError
from refsolver.cooling import (HEATING_KI02, T_EXP_KI02, T_EXP_THESIS,
                               KoyamaInutsukaCooling)

K_B = 1.380649e-16      # erg/K (CODATA 2018, exact)
MYR_S = 3.15576e13      # s


def lambda_py(T, t_exp=T_EXP_KI02, heating=HEATING_KI02):
    """Thesis eq. 3.4 written independently of the C code [erg cm^3 s^-1]."""
    T = np.asarray(T, dtype=float)
    return heating * (1e7 * np.exp(-t_exp / (T + 1000.0))
                      + 0.014 * np.sqrt(T) * np.exp(-92.0 / T))


def teq_py(n, t_exp=T_EXP_KI02):
    """Root of Gamma = n Lambda(T) (eq. 3.5) with scipy's brentq."""
    f = lambda lnT: n * lambda_py(np.exp(lnT), t_exp) / HEATING_KI02 - 1.0
    return np.exp(brentq(f, np.log(1.0), np.log(1e7), xtol=1e-14, rtol=1e-14))


@pytest.fixture(scope="module")
def ki():
    return KoyamaInutsukaCooling()


def test_lambda_matches_eq_3_4(ki):
    T = np.logspace(0, 8, 97)
    np.testing.assert_allclose(ki.cooling_function(T), lambda_py(T), rtol=1e-13)
    th = KoyamaInutsukaCooling(t_exp=T_EXP_THESIS)
    np.testing.assert_allclose(th.cooling_function(T), lambda_py(T, T_EXP_THESIS),
                               rtol=1e-13)
    # the constant only matters on the warm side: < 1e-6 relative in 10-100 K
    cold = (T > 10) & (T < 100)
    assert np.all(np.abs(th.cooling_function(T[cold]) / ki.cooling_function(T[cold]) - 1)
                  < 1e-6)


@pytest.mark.parametrize("t_exp", [T_EXP_KI02, T_EXP_THESIS])
def test_table_equals_root_of_heating_equals_cooling(t_exp):
    c = KoyamaInutsukaCooling(t_exp=t_exp)
    n = np.logspace(-4, 8, 61) * 1.0137   # off the table nodes
    ref = np.array([teq_py(x, t_exp) for x in n])
    # table (log-log interpolation, 16384 points): rel. error < 2e-5
    np.testing.assert_allclose(c.equilibrium_temperature(n), ref, rtol=2e-5)
    # exact solver: to round-off; and n Lambda(T_eq) = Gamma
    teq = c.equilibrium_temperature(n, exact=True)
    np.testing.assert_allclose(teq, ref, rtol=1e-11)
    np.testing.assert_allclose(n * c.cooling_function(teq), HEATING_KI02, rtol=1e-10)
    # outside the table range the exact root is used, not a clamp
    far = np.array([3e-7, 5e11])
    np.testing.assert_allclose(c.equilibrium_temperature(far),
                               [teq_py(x, t_exp) for x in far], rtol=1e-11)


def test_equilibrium_temperatures_at_thesis_densities(ki):
    n = np.array([0.1, 1.0, 10.0, 100.0, 1e3])
    # measured values (KI02 constant 118400), 1e-4 relative
    np.testing.assert_allclose(ki.equilibrium_temperature(n),
                               [7491.72, 5006.25, 160.526, 41.7696, 21.9870], rtol=1e-4)
    th = KoyamaInutsukaCooling(t_exp=T_EXP_THESIS)
    np.testing.assert_allclose(th.equilibrium_temperature(n),
                               [7234.94, 4912.56, 160.526, 41.7696, 21.9870], rtol=1e-4)


def test_two_phase_branches(ki):
    n = np.logspace(-3, 4, 7001)
    T = ki.equilibrium_temperature(n)
    # warm branch ~1e4 K, cold branch 10-100 K
    assert np.all((T[n <= 0.3] > 6000) & (T[n <= 0.3] < 2e4))
    assert np.all((T[(n >= 30) & (n <= 3000)] > 10) & (T[(n >= 30) & (n <= 3000)] < 100))
    # thermally unstable range where P = n T_eq falls with n: one interval,
    # from n ~ 1 (P/k = 5.0e3 K cm^-3) to n ~ 8.7 (P/k = 1.6e3 K cm^-3)
    P = n * T
    slope = np.gradient(np.log(P), np.log(n))
    bad = np.where(slope < 0)[0]
    assert np.all(np.diff(bad) == 1)
    assert n[bad[0]] == pytest.approx(0.994, rel=0.01)
    assert n[bad[-1]] == pytest.approx(8.69, rel=0.01)
    assert P[bad[0]] == pytest.approx(5007, rel=0.01)
    assert P[bad[-1]] == pytest.approx(1597, rel=0.01)
    # at P/k = 3000 K cm^-3 two stable phases coexist: a warm and a cold one
    crossings = np.where(np.diff(np.sign(P - 3000.0)) != 0)[0]
    assert len(crossings) == 3
    t_warm, t_cold = T[crossings[0]], T[crossings[2]]
    assert 5000 < t_warm < 1e4 and 10 < t_cold < 100


def test_units_roundtrip(ki):
    T = np.array([10.0, 100.0, 8000.0])
    np.testing.assert_allclose(ki.temperature(ki.internal_energy(T)), T, rtol=1e-14)
    # u = k T / ((gamma-1) mu m_H) in erg/g, by hand
    u_cgs = K_B * T / ((2.0 / 3.0) * ki.mu * cu.M_H_CGS)
    np.testing.assert_allclose(ki.internal_energy(T) * cu.POTENTIAL_CGS, u_cgs, rtol=1e-6)
    rho = 1.0 * u.g / u.cm**3 * cu.M_H_CGS * ki.mu_n * 10.0     # n = 10 cm^-3
    assert ki.number_density(rho)[0] == pytest.approx(10.0, rel=1e-12)


def _tau_py(ki, u0, rho, du_hydro=0.0):
    """Eq. 3.7 by hand in cgs, returned in Myr."""
    n = rho * cu.DENSITY_CGS / (ki.mu_n * cu.M_H_CGS)
    T = ki.temperature(u0)
    ueq = ki.internal_energy(ki.equilibrium_temperature(n)) * cu.POTENTIAL_CGS
    net = (n * lambda_py(T) - HEATING_KI02) / (ki.mu_n * cu.M_H_CGS)
    net = net - du_hydro * cu.POTENTIAL_CGS / MYR_S
    tau = np.abs(u0 * cu.POTENTIAL_CGS - ueq) / np.abs(net) / MYR_S
    return float(tau[0]), float(ueq[0] / cu.POTENTIAL_CGS)


@pytest.mark.parametrize("n_cgs, T0", [(0.5, 300.0), (0.5, 3e4), (50.0, 1000.0),
                                       (50.0, 12.0)])
def test_relaxation_follows_eq_3_8(ki, n_cgs, T0):
    rho = n_cgs * ki.mu_n * cu.M_H_CGS / cu.DENSITY_CGS        # Msun/pc^3
    u0 = ki.internal_energy(T0)[0]
    tau_ref, ueq = _tau_py(ki, u0, rho)
    dt = tau_ref * np.array([0.0, 0.1, 0.5, 1.0, 2.0, 5.0, 20.0])
    unew, tau = ki.cool(np.full(dt.size, u0), rho, dt, return_tau=True)
    np.testing.assert_allclose(tau, tau_ref, rtol=1e-4)     # table u_eq vs exact: 1e-5
    # exponential law: ln((u_new - u_eq)/(u0 - u_eq)) = -dt/tau, exactly
    ueq_tab = ki.equilibrium_energy(rho)[0]
    # (1e-6 absolute: round-off of u_new - u_eq after 20 tau, offset ~2e-9)
    np.testing.assert_allclose(np.log((unew - ueq_tab) / (u0 - ueq_tab)), -dt / tau[0],
                               rtol=1e-10, atol=1e-6)
    # never overshoots, reaches u_eq after 20 tau to 1e-8 of the offset
    assert np.all(np.sign(unew - ueq_tab) == np.sign(u0 - ueq_tab))
    assert abs(unew[-1] - ueq) / abs(u0 - ueq) < 1e-5
    # repeated steps of half the current tau converge monotonically on u_eq
    # (tau itself changes as u moves: it tends to the linearised time-scale)
    uu, off = u0, abs(u0 - ueq_tab)
    for _ in range(100):
        _, tau_now = ki.cool(uu, rho, 0.0, return_tau=True)
        uu = ki.cool(uu, rho, 0.5 * tau_now[0])[0]
        assert abs(uu - ueq_tab) <= off
        off = abs(uu - ueq_tab)
    assert uu == pytest.approx(ueq_tab, rel=1e-12)


def test_hydro_term_enters_tau(ki):
    rho = 5.0 * ki.mu_n * cu.M_H_CGS / cu.DENSITY_CGS
    u0 = ki.internal_energy(2000.0)[0]                 # above u_eq: cooling
    rate = -ki.cooling_rate(u0, rho)[0]                # net cooling, > 0
    assert rate > 0
    for f in (0.0, 0.5, -1.0):                         # hydro heating/cooling
        tau_ref, _ = _tau_py(ki, u0, rho, du_hydro=f * rate)
        _, tau = ki.cool(u0, rho, 0.01, du_hydro=f * rate, return_tau=True)
        assert tau[0] == pytest.approx(tau_ref, rel=1e-4)
    # compressional heating of half the cooling rate doubles tau
    _, t0 = ki.cool(u0, rho, 0.01, return_tau=True)
    _, t1 = ki.cool(u0, rho, 0.01, du_hydro=0.5 * rate, return_tau=True)
    assert t1[0] / t0[0] == pytest.approx(2.0, rel=1e-12)


def test_cooling_rate_and_quantities(ki):
    rho = np.array([0.01, 1.0, 100.0])
    T = np.array([8000.0, 100.0, 20.0])
    uu = ki.internal_energy(T)
    n = ki.number_density(rho)
    ref = (HEATING_KI02 - n * lambda_py(T)) / (ki.mu_n * cu.M_H_CGS)   # erg/g/s
    np.testing.assert_allclose(ki.cooling_rate(uu, rho) * cu.POTENTIAL_CGS / MYR_S, ref,
                               rtol=1e-6)
    # Quantities are accepted and give the same numbers as code units
    a = ki.cool(uu * (u.pc / u.Myr) ** 2, (rho * cu.DENSITY_CGS) * u.g / u.cm**3,
                1.0 * u.kyr)
    np.testing.assert_allclose(a, ki.cool(uu, rho, 1e-3), rtol=1e-12)


def test_invalid_input(ki):
    with pytest.raises(RefsolverError):
        ki.cool([1.0], [-1.0], 1.0)
    with pytest.raises(RefsolverError):
        ki.cool([1.0], [1.0], -1.0)
    with pytest.raises(RefsolverError):
        ki.equilibrium_temperature([np.nan])
    with pytest.raises(RefsolverError):
        KoyamaInutsukaCooling(gamma=1.0)
