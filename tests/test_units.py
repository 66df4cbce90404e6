"""Code units and the one G."""
import numpy as np
import pytest
import astropy.constants as const
import astropy.units as u

from clustertrace.core import units as cu


def test_G_in_code_units():
    g = (const.G * u.Msun * u.Myr**2 / u.pc**3).decompose().value
    assert cu.G == pytest.approx(g, rel=1e-12)
    assert cu.G == pytest.approx(4.4985e-3, rel=1e-4)


def test_potential_conversion_round_trip():
    # the thesis background threshold -1e11 cm^2 s^-2 is about -10.46 (pc/Myr)^2
    assert cu.potential_from_cgs(-1e11) == pytest.approx(-10.4594, rel=1e-4)
    assert cu.potential_to_cgs(cu.potential_from_cgs(-3e10)) == pytest.approx(-3e10)


def test_freefall_time_at_known_density():
    # n = 1e4 cm^-3 of hydrogen (mu = 1): rho = 1.6726e-20 g cm^-3, and in cgs
    # t_ff = sqrt(3 pi / (32 * 6.674e-8 * 1.6726e-20)) s = 1.6243e13 s = 0.5147 Myr
    rho = 1e4 * const.m_p.cgs.value / cu.DENSITY_CGS
    assert cu.freefall_time(rho) == pytest.approx(0.5147, rel=2e-4)
    assert cu.number_density_cgs(rho) == pytest.approx(1e4)


def test_to_code_rejects_wrong_dimension():
    with pytest.raises(u.UnitConversionError, match="radius"):
        cu.to_code(3 * u.s, cu.LENGTH, name="radius")
    assert cu.to_code(1 * u.kpc, cu.LENGTH) == pytest.approx(1000)
    np.testing.assert_array_equal(cu.to_code([1, 2], cu.LENGTH), [1.0, 2.0])
