"""Analytic tests of the chapter-6 per-object properties and the cluster tables."""
import numpy as np
import pandas as pd
import pytest
import astropy.constants as const
import astropy.units as u

from clustertrace import properties as pr
from clustertrace import property_tables as pt
from clustertrace.core import units as cu
from clustertrace.history import AccretionHistory
from clustertrace.core.snapshot import Snapshot
from samples import (ellipsoid, plummer, plummer_hmr, plummer_slope_fit,
                     uniform_sphere)


def test_half_mass_radius_plummer_and_uniform(rng):
    n = 40000
    m = np.full(n, 1.0 / n)
    p = plummer(rng, n, a=2.0, velocities=False)
    hmr = pr.half_mass_radius(p, m, centre=np.zeros(3))
    assert hmr == pytest.approx(plummer_hmr(2.0), rel=0.02)      # 2.6096 pc
    q = uniform_sphere(rng, n, radius=3.0)
    assert pr.half_mass_radius(q, m, centre=np.zeros(3)) == pytest.approx(
        3.0 * 0.5 ** (1 / 3), rel=0.01)
    # Lagrangian radius of a uniform sphere at 10 %
    assert pr.lagrangian_radius(q, m, 0.1, centre=np.zeros(3)) == pytest.approx(
        3.0 * 0.1 ** (1 / 3), rel=0.02)


def test_half_mass_radius_by_hand():
    r = np.array([3.0, 1.0, 2.0, 4.0])
    m = np.array([1.0, 1.0, 1.0, 1.0])
    assert pr.half_mass_radius(None, m, radii=r) == 2.0
    assert pr.lagrangian_radius(None, m, 0.75, radii=r) == 3.0
    assert np.isnan(pr.half_mass_radius(None, np.zeros(0), radii=np.zeros(0)))


def test_enclosed_mass_slope(rng):
    n = 40000
    m = np.full(n, 1.0)
    q = uniform_sphere(rng, n, radius=1.0)
    assert pr.enclosed_mass_slope(q, m, centre=np.zeros(3)) == pytest.approx(3.0, abs=0.03)
    p = plummer(rng, n, a=1.0, velocities=False)
    want = plummer_slope_fit(1.0)                                  # 1.106
    assert want == pytest.approx(1.106, abs=0.005)
    assert pr.enclosed_mass_slope(p, m, centre=np.zeros(3)) == pytest.approx(want, abs=0.03)


def test_sphericity_sphere_and_ellipsoid(rng):
    n = 40000
    m = np.full(n, 1.0)
    s = pr.sphericity(uniform_sphere(rng, n), m)
    assert 0.97 < s <= 1.0
    for rotate in (False, True):
        e = ellipsoid(rng, n, axes=(3.0, 2.0, 1.0), rotate=rotate) + 5.0
        assert pr.sphericity(e, m) == pytest.approx(1 / 3, abs=0.01)
        assert pr.sphericity(e, m, method="eigen") == pytest.approx(5 / 13, abs=0.01)
    # the thesis's printed sign (+sum m x y off the diagonal) is not rotation
    # invariant: its eigenvalues differ from the axis-aligned ones
    e = ellipsoid(rng, n, axes=(3.0, 2.0, 1.0), rotate=True)
    I = pr.inertia_tensor(e, m)
    Iplus = 2 * np.diag(np.diag(I)) - I
    ev, evp = np.linalg.eigvalsh(I), np.linalg.eigvalsh(Iplus)
    assert np.abs(evp / ev - 1).max() > 0.1
    # inertia tensor of a point pair by hand: masses 1 at (+-1, 0, 0)
    I = pr.inertia_tensor([[1, 0, 0], [-1, 0, 0]], [1, 1])
    assert np.allclose(I, np.diag([0.0, 2.0, 2.0]))
    # the off-diagonal sign: two masses at (1,1,0), (-1,-1,0): I_xy = -2
    I = pr.inertia_tensor([[1, 1, 0], [-1, -1, 0]], [1, 1])
    assert I[0, 1] == pytest.approx(-2.0)


def test_specific_angular_momentum_rigid_sphere(rng):
    n = 40000
    R, omega = 2.0, 0.7
    p = uniform_sphere(rng, n, R)
    w = np.array([0.0, 0.0, omega])
    v = np.cross(w, p) + np.array([3.0, -1.0, 2.0])      # bulk motion removed
    m = np.full(n, 0.5)
    j = pr.specific_angular_momentum(p + 10.0, v, m)
    assert j == pytest.approx(0.4 * R**2 * omega, rel=0.02)     # 1.12 pc^2/Myr
    L = pr.angular_momentum(p + 10.0, v, m)
    assert L[2] / np.linalg.norm(L) == pytest.approx(1.0, abs=1e-3)


def test_local_density_uniform_cloud(rng):
    n, box = 30000, 10.0
    p = rng.random((n, 3)) * box
    m = np.full(n, 2.0)
    rho_true = n * 2.0 / box**3
    rho = pr.local_density(p, m, boxsize=box)
    bias = pr.local_density_bias()
    assert bias == pytest.approx((2 / 3) * (1 / 4 + 1 / 5 + 1 / 6))   # 0.4111
    assert rho.mean() / rho_true == pytest.approx(bias, rel=0.02)
    # by hand: 8 sinks of mass 1 on a line, spacing 1; sink 0's 5th-7th neighbours
    # are at 5, 6, 7
    line = np.c_[np.arange(8.0), np.zeros(8), np.zeros(8)]
    r0 = pr.local_density(line, np.ones(8))[0]
    want = np.mean([3 * 2 / (4 * np.pi * d**3) for d in (5, 6, 7)])
    assert r0 == pytest.approx(want, rel=1e-12)


def test_density_profile_slope(rng):
    # rho ~ r^-2 cluster: M(<r) ~ r, r uniform in (0, R)
    n = 20000
    r = 5.0 * rng.random(n)
    v = rng.normal(size=(n, 3))
    p = r[:, None] * v / np.linalg.norm(v, axis=1)[:, None]
    m = np.ones(n)
    tab = pd.DataFrame({"sink_id": np.arange(n), "x": p[:, 0], "y": p[:, 1],
                        "z": p[:, 2], "rho_local": pr.local_density(p, m)})
    prof, slope = pt.density_profile(tab, np.zeros(3), r_range=(0.3, 3.0))
    assert slope == pytest.approx(-2.0, abs=0.15)
    assert (np.diff(prof["r"]) >= 0).all()


def test_iso_lines():
    phi = 1e11 * u.cm**2 / u.s**2
    R = 2.0 * u.pc
    want = (phi * R / const.G).to_value(u.Msun)               # 4650 Msun
    assert pr.iso_potential_mass(2.0, 1e11) == pytest.approx(want, rel=1e-9)
    assert pr.iso_density_mass(2.0, 10.0) == pytest.approx(4 / 3 * np.pi * 8 * 10)


def _snap(t, sinks, gas):
    return Snapshot(t, gas=gas, sinks=sinks)


def _sinks(ids, pos, vel, mass):
    ids = np.asarray(ids, np.int64)
    k = len(ids)
    return {"id": ids, "pos": np.asarray(pos, float).reshape(k, 3),
            "vel": np.asarray(vel, float).reshape(k, 3), "mass": np.asarray(mass, float),
            "t_form": np.zeros(k), "r_acc": np.full(k, 0.1), "r_in": np.full(k, 0.05),
            "spin": np.zeros((k, 3))}


def _gas(ids, pos, mass):
    ids = np.asarray(ids, np.int64)
    k = len(ids)
    return {"id": ids, "pos": np.asarray(pos, float).reshape(k, 3), "vel": np.zeros((k, 3)),
            "mass": np.asarray(mass, float), "h": np.full(k, 0.1), "u": np.zeros(k),
            "rho": np.ones(k)}


def test_cluster_tables_by_hand():
    """Three sinks formed at t=0.5 from 1-Msun gas; gas 10, 11 accreted later."""
    table = pd.DataFrame({
        "gas_id": [1, 2, 3, 10, 11],
        "sink_id": [1, 2, 3, 1, 2],
        "time": [0.5, 0.5, 0.5, 1.5, 2.5],
        "mass": [1.0, 1.0, 1.0, 1.0, 1.0]})
    creation = pd.DataFrame({"sink_id": [1, 2, 3], "protosink_id": [1, 2, 3],
                             "time": [0.5, 0.5, 0.5]})
    h = AccretionHistory(table, creation)
    sp = [[-1, 0, 0], [1, 0, 0], [0, 3, 0]]
    sv = [[0, -1, 0], [0, 1, 0], [0, 0, 0]]
    snaps = [
        _snap(1.0, _sinks([1, 2, 3], sp, sv, [1, 1, 1]),
              _gas([10, 11, 99], [[0, 0, 2], [0, 0, -2], [50, 0, 0]], [1, 1, 1])),
        _snap(2.0, _sinks([1, 2, 3], sp, sv, [2, 1, 1]),
              _gas([11, 99], [[0, 0, -2], [50, 0, 0]], [1, 1])),
        _snap(3.0, _sinks([1, 2, 3], sp, sv, [2, 2, 1]), _gas([99], [[50, 0, 0]], [1])),
    ]
    labels = [{1: 7, 2: 7, 3: -1}, {1: 7, 2: 7, 3: -1}, {1: 7, 2: 7, 3: -1}]
    ct = pt.cluster_table(snaps, h, labels)
    assert list(ct["cluster_id"]) == [7, 7, 7]
    assert list(ct["m_sinks"]) == [2.0, 3.0, 4.0]
    assert list(ct["m_conserved"]) == [4.0, 4.0, 4.0]          # sinks + gas to accrete
    assert list(ct["m_gas"]) == [2.0, 1.0, 0.0]
    # accreted while clustered: gas 10 (1.0 -> 2.0) and gas 11 (2.0 -> 3.0)
    assert list(ct["m_acc_clustered"]) == [0.0, 1.0, 2.0]
    assert ct["f_acc_clustered"].iloc[2] == pytest.approx(0.5)
    # L about the com of sinks 1, 2 at t=1: each m=1, r=1, v=1 -> Lz = 2, j = 1
    assert ct["Lz"].iloc[0] == pytest.approx(2.0)
    assert ct["j_spec"].iloc[0] == pytest.approx(1.0)
    # star formation ages at t=3: sink 1 holds t_acc 0.5, 1.5 -> mean 1.0 -> age 2.0;
    # sink 2 holds 0.5, 2.5 -> age 1.5; cluster mean 1.75; dispersion of
    # {0.5, 1.5, 0.5, 2.5} = std = 0.8292
    assert ct["sf_age_mean"].iloc[2] == pytest.approx(1.75)
    assert ct["sf_age_dispersion"].iloc[2] == pytest.approx(np.std([0.5, 1.5, 0.5, 2.5]))
    # conserved HMR at t=1: 4 masses at distances 1, 1, 2, 2 from com (0,0,0) -> 1
    assert ct["hmr_conserved"].iloc[0] == pytest.approx(1.0)
    assert ct["hmr_sinks"].iloc[0] == pytest.approx(1.0)
    assert ct.attrs["units"]["m_sinks"] == "Msun"

    st = pt.sink_table(snaps, h, labels)
    assert len(st) == 9
    s3 = st[(st["time"] == 3.0) & (st["sink_id"] == 1)].iloc[0]
    assert s3["sf_age"] == pytest.approx(2.0) and s3["cluster_id"] == 7
    assert s3["d_cluster"] == pytest.approx(1.0)
    assert s3["age"] == pytest.approx(2.5)
    tot = pt.totals_table(st, ct)
    assert list(tot["m_sinks_total"]) == [3.0, 4.0, 5.0]
    assert list(tot["n_clusters"]) == [1, 1, 1]
    assert list(tot["m_cluster_max"]) == [2.0, 3.0, 4.0]

    # fixed membership {sinks 1, 2} followed as a reservoir: conserved mass constant
    rt = pt.cluster_reservoir_table(snaps, h, {0: [1, 2]})
    assert np.allclose(rt["m_conserved"], 4.0)

    track = ct[["time", "x", "y", "z"]]
    ad = pt.accretion_distance_table(h, [1, 2], track)
    assert len(ad) == 4
