"""The thesis parameter set (refsolver.presets; thesis 2.7, 3.1-3.3, 5.1.2)."""
import numpy as np
import pytest

from clustertrace.core import units as cu
from refsolver.cooling import T_EXP_KI02, KoyamaInutsukaCooling
from refsolver.params import SimParams
from refsolver.presets import (hfact_for_neighbours, jeans_mass, thesis_jeans_ratio,
                               thesis_params, thesis_sink_densities, uniform_sphere_density)


def test_thesis_sink_densities_reproduce_5_1_2():
    d = thesis_sink_densities()
    # 70 x 0.156 Msun within r_out = 0.25 pc: the creation threshold
    assert d["rho_out"] == pytest.approx(70 * 0.156 / (4 / 3 * np.pi * 0.25**3), rel=1e-14)
    assert d["rho_out"] == pytest.approx(166.845, rel=1e-5)
    assert d["rho_out"] * cu.DENSITY_CGS == pytest.approx(1.1292e-20, rel=1e-4)
    assert d["n_out"] == pytest.approx(6.8e3, rel=0.01)              # thesis: 6.8e3 cm^-3
    assert round(d["n_out"], -2) == 6800
    # within r_in = 0.1 pc: (0.25 / 0.1)^3 = 15.625 times denser
    assert d["n_in"] / d["n_out"] == pytest.approx(15.625, rel=1e-14)
    assert d["n_in"] == pytest.approx(1.055e5, rel=1e-3)
    # the thesis prints 1.1e6 for this density: a factor 10.4 more than the
    # stated rule gives (taken to be a typo for 1.1e5; docs/sinks.md)
    assert 1.1e6 / d["n_in"] == pytest.approx(10.43, rel=1e-3)
    assert round(d["n_in"], -4) == 1.1e5


def test_thesis_params_values_and_sources():
    p = thesis_params()
    s = p.sinks
    assert s.enabled and s.r_in == 0.1 and s.r_out == 0.25 and s.r_crit == 0.25
    assert s.rho_crit == pytest.approx(uniform_sphere_density(70, 0.156, 0.25), rel=1e-15)
    assert s.min_mass == pytest.approx(10.92, rel=1e-14)           # thesis: 10.9 Msun
    assert p.cooling.enabled and p.cooling.t_exp == T_EXP_KI02 and p.cooling.heating == 2e-26
    assert p.extpot.enabled and p.gravity.enabled
    assert p.hydro.eos == "adiabatic" and p.hydro.gamma == pytest.approx(5 / 3, rel=1e-15)
    assert (p.hydro.alpha, p.hydro.beta) == (1.0, 2.0)
    # 70 neighbours within 2h (thesis 2.7)
    assert 32 * np.pi / 3 * p.hydro.hfact**3 == pytest.approx(70.0, rel=1e-12)
    assert p.integrator.scheme == "rkf2" and p.output.t_end == 5.0
    # a different particle mass moves the threshold with it
    p2 = thesis_params(particle_mass=0.5)
    assert p2.sinks.rho_crit / s.rho_crit == pytest.approx(0.5 / 0.156, rel=1e-14)
    assert p2.sinks.min_mass == pytest.approx(35.0, rel=1e-14)
    # round trip through the metadata dictionary
    assert SimParams.from_dict(p.to_dict()) == p


def test_hfact_for_neighbours():
    assert hfact_for_neighbours(70) == pytest.approx(1.27832, rel=1e-5)
    assert 32 * np.pi / 3 * 1.2**3 == pytest.approx(57.9, rel=1e-3)


def test_jeans_mass_formula_and_thesis_ratio():
    cool = KoyamaInutsukaCooling()
    # 10 K isothermal gas at 1e-19 g/cm^3, by hand in cgs
    rho_cgs, T = 1e-19, 10.0
    u_code = cool.internal_energy(T)[0]
    c2 = (2 / 3) * u_code * cu.POTENTIAL_CGS                  # cm^2/s^2
    G_cgs = 6.6743e-8
    mj_cgs = np.pi**2.5 / 6 * c2**1.5 / (G_cgs**1.5 * rho_cgs**0.5) / 1.98841e33
    assert jeans_mass(rho_cgs / cu.DENSITY_CGS, u_code) == pytest.approx(mj_cgs, rel=1e-4)
    # the thesis run resolves M_J at rho_crit by 2.48 x 70 particles
    ratio = thesis_jeans_ratio(cool)
    assert ratio == pytest.approx(2.483, rel=1e-3)
    rho = thesis_params().sinks.rho_crit
    T_crit = cool.equilibrium_temperature(cool.number_density(rho))[0]
    assert T_crit == pytest.approx(16.14, abs=0.01)
