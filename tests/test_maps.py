"""Column-density maps: projected kernel, mass conservation, selections."""
import numpy as np
import pandas as pd
import pytest
from scipy.integrate import quad

from clustertrace import maps
from clustertrace.history import AccretionHistory
from clustertrace.core.snapshot import Snapshot


def _w(q):
    return (1 - 1.5 * q**2 + 0.75 * q**3 if q < 1 else 0.25 * (2 - q) ** 3 if q < 2 else 0) / np.pi


def test_projected_kernel_normalised_and_exact():
    q = np.linspace(0, 2, 20001)
    F = maps.projected_kernel(q)
    assert np.trapezoid(F * 2 * np.pi * q, q) == pytest.approx(1.0, abs=1e-6)
    for R in (0.0, 0.5, 1.3):
        zmax = np.sqrt(4 - R**2)
        want = 2 * quad(lambda z: _w(np.hypot(R, z)), 0, zmax, points=[np.sqrt(max(1 - R**2, 0))]
                        if R < 1 else None)[0]
        assert maps.projected_kernel(R) == pytest.approx(want, rel=1e-5)
    assert maps.projected_kernel(2.5) == 0.0


def test_mass_conserved_for_all_particle_sizes(rng):
    n = 20000
    pos = rng.uniform(2, 8, size=(n, 3))
    dx = 10.0 / 200
    h = dx * 10 ** rng.uniform(-2, 1.3, n)          # 0.01 to 20 pixels
    h[:50] = 0.0                                     # point masses too
    m = rng.uniform(0.5, 2.0, n)
    mp = maps.column_density(pos, m, h, axes=(0, 2), extent=(0, 10, 0, 10), npix=200)
    err = abs(mp.sigma.sum() * mp.pixel_area - m.sum()) / m.sum()
    assert err < 1e-12
    assert mp.mass_in == pytest.approx(mp.mass_total, rel=1e-12)
    assert (mp.sigma >= 0).all()


def test_single_particle_profile_and_edges():
    h, m = 1.0, 3.0
    mp = maps.column_density(np.array([[0.0, 0.0, 0.0]]), [m], h, extent=(-2.5, 2.5, -2.5, 2.5),
                             npix=101)
    # centre pixel = m F(0) / h^2 (sampling is at the centre pixel's centre)
    assert mp.sigma[50, 50] == pytest.approx(m * maps.projected_kernel(0.0) / h**2, rel=2e-3)
    # a particle on the map edge puts half its mass on the map
    mp2 = maps.column_density(np.array([[0.0, 0.0, 0.0]]), [m], 0.5, extent=(0.0, 4.0, -2, 2),
                              npix=(400, 400))
    assert mp2.mass_in == pytest.approx(m / 2, rel=1e-3)
    assert mp2.mass_total == m


def test_uniform_sphere_central_column(rng):
    """Column through the centre of a uniform sphere = rho * 2R (kernel smoothing
    small against R)."""
    n = 200000
    R, M = 1.0, 100.0
    r = R * rng.random(n) ** (1 / 3)
    v = rng.normal(size=(n, 3))
    p = r[:, None] * v / np.linalg.norm(v, axis=1)[:, None]
    mp = maps.column_density(p, np.full(n, M / n), 0.05, extent=(-0.2, 0.2, -0.2, 0.2), npix=8)
    rho = M / (4 / 3 * np.pi * R**3)
    g = np.linspace(-0.2, 0.2, 401)
    bx, by = np.meshgrid(g, g)
    want = rho * np.mean(2 * np.sqrt(R**2 - bx**2 - by**2))   # chord length averaged
    assert mp.sigma.mean() == pytest.approx(want, rel=0.02)


def test_snapshot_map_selection_and_weighted_values(rng):
    n = 500
    pos = rng.uniform(-1, 1, size=(n, 3))
    vel = np.zeros((n, 3))
    vel[:, 1] = 2.0
    gas = {"id": np.arange(1, n + 1), "pos": pos, "vel": vel, "mass": np.full(n, 0.1),
           "h": np.full(n, 0.05), "u": np.zeros(n), "rho": np.ones(n)}
    snap = Snapshot(0.0, gas=gas)
    table = pd.DataFrame({"gas_id": np.arange(1, 101), "sink_id": np.r_[np.ones(60), 2 * np.ones(40)],
                          "time": 1.0, "mass": 0.1})
    h = AccretionHistory(table)
    mp = maps.snapshot_map(snap, axes=(0, 2), centre=np.zeros(3), width=4.0, npix=64,
                           history=h, sink_ids=[1], values="vy")
    assert mp.mass_in == pytest.approx(6.0, rel=1e-12)
    assert np.nanmax(np.abs(mp.mean_value - 2.0)) < 1e-12
    sc = maps.gas_scatter_table(snap, h, sink_to_cluster={1: 5, 2: 6}, cluster_mass={5: 10.0})
    assert sc["accreted"].sum() == 100
    assert (sc.loc[sc["sink_id"] == 1, "cluster_id"] == 5).all()
    assert np.isnan(sc.loc[sc["sink_id"] == 2, "cluster_mass"]).all()
    assert sc["vy"].abs().max() < 1e-12        # relative to the centre of mass
