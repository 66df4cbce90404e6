"""Tests of the synthetic generators and the direct N-body integrator."""
import numpy as np
import pytest

from clustertrace import synthetic as sy
from clustertrace.core import units as cu
from clustertrace.finder import is_bound


def test_plummer_is_seeded_centred_and_virial():
    a = sy.plummer_sphere(2000, 1000.0, 0.2, centre=(1, 2, 3), seed=4)
    b = sy.plummer_sphere(2000, 1000.0, 0.2, centre=(1, 2, 3), seed=4)
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_allclose(np.average(a.pos, axis=0, weights=a.mass), [1, 2, 3], atol=1e-12)
    assert a.mass.sum() == pytest.approx(1000.0)
    # median radius of a Plummer sphere truncated at 5 a: M(<r)/M(<5a) = 1/2
    x = 0.5 * 125 / 26 ** 1.5
    r_half = 0.2 / np.sqrt(x ** (-2 / 3) - 1)
    r = np.linalg.norm(a.pos - [1, 2, 3], axis=1)
    assert np.median(r) == pytest.approx(r_half, rel=0.05)
    assert r.max() <= 5 * 0.2 + 0.05
    bound, q = is_bound(a.pos, a.vel, a.mass, epsilon=0.0)
    # virial equilibrium: T / |W| = 0.5 within sampling noise (truncation, N=2000)
    assert bound and 0.4 < q < 0.6, q


def test_field_and_filament_geometry():
    f = sy.uniform_field(500, 10.0, origin=(5, 5, 5), seed=1)
    assert f.pos.min() >= 5 and f.pos.max() <= 15 and (f.tag == -1).all()
    fil = sy.filament(1000, 20.0, 0.1, axis=(0, 1, 1), seed=2)
    ax = np.array([0, 1, 1]) / np.sqrt(2)
    s = fil.pos @ ax
    perp = np.linalg.norm(fil.pos - s[:, None] * ax, axis=1)
    assert np.abs(s).max() <= 10.0 and perp.max() <= 0.1
    assert np.ptp(s) > 19.0


def test_nbody_circular_binary_keeps_separation_and_period():
    # a circular binary: separation 1 pc, masses 100 + 100 Msun
    m = np.array([100.0, 100.0])
    v = np.sqrt(cu.G * 200.0 / 1.0) / 2
    pos = np.array([[-0.5, 0, 0], [0.5, 0, 0]])
    vel = np.array([[0, -v, 0], [0, v, 0]])
    period = 2 * np.pi * np.sqrt(1.0 / (cu.G * 200.0))
    ts, P, V = sy.nbody_leapfrog(pos, vel, m, t_end=period, dt=period / 2000, softening=0.0,
                                 n_out=3)
    sep = np.linalg.norm(P[:, 0] - P[:, 1], axis=1)
    np.testing.assert_allclose(sep, 1.0, rtol=1e-4)
    np.testing.assert_allclose(P[-1], pos, atol=1e-3)   # back after one period


def test_clumpy_population_density_is_fixed():
    a = sy.clumpy_population(5000, seed=1)
    b = sy.clumpy_population(40000, seed=1)
    vol = [np.prod(np.ptp(x.pos[x.tag == -1], axis=0)) for x in (a, b)]
    assert len(a) == 5000 and len(b) == 40000
    assert 40000 / vol[1] == pytest.approx(5000 / vol[0], rel=0.15)
