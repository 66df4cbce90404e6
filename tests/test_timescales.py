"""Timescales of eqs. 5.1-5.4 and the SFE per free-fall time of eq. 5.5."""
import numpy as np
import pandas as pd
import pytest
import astropy.constants as const
import astropy.units as u

from clustertrace import timescales as ts
from clustertrace.core import units as cu
from clustertrace.history import AccretionHistory
from clustertrace.core.snapshot import Snapshot


def test_t_clump_at_known_density():
    rho_cgs = 1e-20 * u.g / u.cm**3
    want = np.sqrt(3 * np.pi / (32 * const.G * rho_cgs)).to_value(u.Myr)   # 0.666 Myr
    rho_code = rho_cgs.to_value(u.Msun / u.pc**3)
    assert ts.t_clump(rho_code) == pytest.approx(want, rel=1e-10)
    assert want == pytest.approx(0.6658, rel=1e-3)


def test_t_core_and_flow_formulae():
    # d = 1 pc, M = 1/G Msun -> t_core = 1 Myr
    assert ts.t_core(1.0, 1.0 / cu.G) == pytest.approx(1.0)
    assert ts.t_flow(2.0, 4.0) == 0.5
    assert ts.t_flow(2.0, -1.0) == np.inf and ts.t_flow(2.0, 0.0) == np.inf


def _one_reservoir():
    """Protosink (id 1) at the origin at rest; gas 2, 3, 4 on the x axis, all
    to be accreted by sink 1; gas 5 never accreted."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 3, 0], [9, 9, 9]], float)
    vel = np.array([[0, 0, 0], [-2, 5, 0], [1, 0, 0], [0, -3, 0], [0, 0, 0]], float)
    rho = np.array([100.0, 10.0, 1.0, 0.1, 5.0])
    gas = {"id": np.arange(1, 6), "pos": pos, "vel": vel, "mass": np.full(5, 2.0),
           "h": np.full(5, 0.1), "u": np.zeros(5), "rho": rho}
    snap = Snapshot(0.0, gas=gas)
    table = pd.DataFrame({"gas_id": [1, 2, 3, 4], "sink_id": 1,
                          "time": [0.5, 1.0, 2.0, 4.0], "mass": 2.0})
    h = AccretionHistory(table, pd.DataFrame({"sink_id": [1], "protosink_id": [1],
                                              "time": [0.5]}))
    return snap, h


def test_timescale_table_by_hand():
    snap, h = _one_reservoir()
    t = ts.timescale_table(snap, h).set_index("gas_id")
    assert list(t.index) == [1, 2, 3, 4]                 # gas 5 is not accreted
    assert t.loc[1, "centre"] and np.isnan(t.loc[1, "t_core"])
    # gas 2: d = 1, M(<=1) = protosink + itself = 4, v_flow = 2 towards the sink
    assert t.loc[2, "m_enc"] == 4.0
    assert t.loc[2, "t_core"] == pytest.approx(np.sqrt(1 / (cu.G * 4.0)))
    assert t.loc[2, "v_flow"] == pytest.approx(2.0)
    assert t.loc[2, "t_flow"] == pytest.approx(0.5)
    assert t.loc[2, "t_depl"] == 1.0 and t.loc[2, "r_flow"] == pytest.approx(0.5)
    # gas 3 recedes: t_flow = inf
    assert t.loc[3, "receding"] and t.loc[3, "t_flow"] == np.inf
    assert t.loc[3, "m_enc"] == 6.0
    # gas 4: d = 3, approaching at 3, M = 8
    assert t.loc[4, "t_flow"] == pytest.approx(1.0)
    assert t.loc[4, "t_core"] == pytest.approx(np.sqrt(27 / (cu.G * 8.0)))
    assert t.loc[4, "t_clump"] == pytest.approx(cu.freefall_time(0.1))
    assert t.attrs["units"]["t_core"] == "Myr"
    # binned means: one bin containing 2, 3 (n from rho 10, 1)
    n2, n3 = t.loc[2, "n"], t.loc[3, "n"]
    b = ts.binned_ratios(t.reset_index(), bins=[n3 * 0.5, n2 * 2])
    row = b.iloc[0]
    assert row["count"] == 2
    assert row["mean_flow"] == pytest.approx(0.5)           # receding one left out
    assert row["frac_receding"] == 0.5
    assert row["median_flow"] == np.inf or row["median_flow"] > 0.5
    assert row["mean_clump"] == pytest.approx(np.mean([t.loc[2, "r_clump"], t.loc[3, "r_clump"]]))


def test_sfe_of_a_constructed_history():
    """Two density bins; in bin A half the mass is accreted at t=0.3 and a quarter
    at t=1.5; bin B has 10 % accreted at 3 Myr."""
    nA, nB = 1e3, 1e1
    rho_A = nA * cu.M_H_CGS / cu.DENSITY_CGS
    rho_B = nB * cu.M_H_CGS / cu.DENSITY_CGS
    ids = np.arange(1, 31)
    rho = np.r_[np.full(20, rho_A), np.full(10, rho_B)]
    gas = {"id": ids, "pos": np.zeros((30, 3)), "vel": np.zeros((30, 3)),
           "mass": np.ones(30), "h": np.ones(30), "u": np.zeros(30), "rho": rho}
    snap = Snapshot(0.0, gas=gas)
    tacc = {**{i: 0.3 for i in range(1, 11)}, **{i: 1.5 for i in range(11, 16)}, 21: 3.0}
    table = pd.DataFrame({"gas_id": list(tacc), "sink_id": 1, "time": list(tacc.values()),
                          "mass": 1.0})
    h = AccretionHistory(table)
    bins = [nB / np.sqrt(10), nB * np.sqrt(10), nA / np.sqrt(10), nA * np.sqrt(10)]
    d = ts.density_mass_table(snap, h, times=(0.5, 2.0, 5.0), bins=bins)
    A, B = d.iloc[2], d.iloc[0]
    assert A["m_all"] == 20 and B["m_all"] == 10 and d.iloc[1]["m_all"] == 0
    assert (A["m_acc_0.5"], A["m_acc_2"], A["m_acc_5"], A["m_acc"]) == (10, 15, 15, 15)
    assert (B["m_acc_0.5"], B["m_acc_2"], B["m_acc_5"]) == (0, 0, 1)
    tffA = cu.freefall_time(rho_A)
    assert A["t_ff"] == pytest.approx(tffA)
    assert A["sfe_ff_0.5"] == pytest.approx(0.5 / (0.5 / tffA))
    assert A["sfe_ff_2"] == pytest.approx(0.75 / (2.0 / tffA))
    assert B["sfe_ff_5"] == pytest.approx(0.1 / (5.0 / cu.freefall_time(rho_B)))
    assert np.isnan(d.iloc[1]["sfe_ff_5"])
    assert ts.sfe_per_freefall(1.0, 4.0, 2.0, 1.0) == pytest.approx(0.125)


def test_density_mass_windows_longer_than_the_run_are_not_mis_normalised():
    """A run of 1.7 Myr: the 2 and 5 Myr windows are dropped and one window of
    the 1.7 Myr covered takes their place, normalised by 1.7 Myr (before, the
    5 Myr curve was 0.4 times the 2 Myr one)."""
    rng = np.random.default_rng(3)
    n = 200
    rho = 10 ** rng.uniform(-22, -19, n) / cu.DENSITY_CGS
    gas = {"id": np.arange(1, n + 1), "pos": np.zeros((n, 3)), "vel": np.zeros((n, 3)),
           "mass": np.ones(n), "h": np.ones(n), "u": np.zeros(n), "rho": rho}
    snap = Snapshot(0.1, gas=gas)
    acc_ids = np.arange(1, 151)
    table = pd.DataFrame({"gas_id": acc_ids, "sink_id": 1,
                          "time": 0.1 + rng.uniform(0.05, 1.7, len(acc_ids)), "mass": 1.0})
    h = AccretionHistory(table)
    bins = np.geomspace(1e1, 1e6, 11)
    d = ts.density_mass_table(snap, h, times=(0.5, 1.0, 2.0, 5.0), bins=bins, t_end=1.8)
    cov = 1.8 - 0.1
    assert d.attrs["t_covered"] == pytest.approx(cov)
    assert d.attrs["times"] == pytest.approx((0.5, 1.0, cov))
    assert d.attrs["times_dropped"] == (2.0, 5.0)
    assert d.attrs["window_run_end"] == pytest.approx(cov)
    assert all(T <= cov * (1 + 1e-9) for T in d.attrs["times"])
    assert "m_acc_2" not in d and "sfe_ff_5" not in d
    col = f"{cov:g}"
    np.testing.assert_allclose(d[f"m_acc_{col}"], d["m_acc"])      # all later accretion
    ok = d["m_all"] > 0
    np.testing.assert_allclose(d.loc[ok, f"sfe_ff_{col}"],
                               d.loc[ok, "m_acc"] / d.loc[ok, "m_all"]
                               / (cov / d.loc[ok, "t_ff"]))
    # a window equal to the covered time is kept and nothing is added
    d2 = ts.density_mass_table(snap, h, times=(0.5, cov, 5.0), bins=bins, t_end=1.8)
    assert d2.attrs["times"] == pytest.approx((0.5, cov))
    assert np.isnan(d2.attrs["window_run_end"])
    # no end given: the windows as asked
    d3 = ts.density_mass_table(snap, h, times=(0.5, 5.0), bins=bins)
    assert d3.attrs["times"] == (0.5, 5.0) and d3.attrs["times_dropped"] == ()
