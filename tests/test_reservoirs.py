"""Reservoirs, pre-formation profiles, binding ratios and the HMR rule (thesis 5.2)."""
import numpy as np
import pandas as pd
import pytest

from clustertrace import open_series
from clustertrace import reservoirs as rv
from clustertrace.core import units as cu
from clustertrace.gravity import potential_energy
from clustertrace.history import AccretionHistory
from clustertrace.core.snapshot import Snapshot
from samples import plummer
from toyseries import write_toy_series


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    folder = tmp_path_factory.mktemp("toyres")
    write_toy_series(str(folder), n_gas=1500, n_snapshots=6, accrete_per_step=120)
    series = open_series(str(folder))
    return series, AccretionHistory.from_series(series)


def test_reservoir_mass_conserved_exactly(toy):
    series, h = toy
    rt = rv.reservoir_table(series, h)
    # every sink at every snapshot: sink mass + gas still to accrete = final mass
    assert np.abs(rt["m_reservoir"] - rt["m_final"]).max() < 1e-12
    assert rt.groupby("sink_id")["m_reservoir"].agg(np.ptp).max() < 1e-12
    assert rt.groupby("sink_id").size().min() == len(series)
    # HMR rule: defined before formation; after only while gas > sink
    pre = rt[~rt["formed"]]
    post = rt[rt["formed"]]
    assert pre["hmr_defined"].all() and np.isfinite(pre["hmr"]).all()
    assert (post["hmr_defined"] == (post["m_gas"] > post["m_sink"])).all()
    assert np.isnan(post.loc[~post["hmr_defined"], "hmr"]).all()
    assert rt.attrs["units"]["m_reservoir"] == "Msun"
    # age is t - t_form
    assert np.allclose(rt["age"], rt["time"] - h.formation_time(rt["sink_id"]))


def test_presink_profiles_epoch_and_totals(toy):
    series, h = toy
    grid = np.geomspace(0.02, 5.0, 12)
    pp = rv.presink_profiles(series, h, grid, method="direct")
    times = series.times
    for s, g in pp.groupby("sink_id"):
        tf = g["t_form"].iloc[0]
        ts = g["t_snap"].iloc[0]
        # the last snapshot before formation
        assert ts < tf and times[np.searchsorted(times, ts) + 1] >= tf
        assert (np.diff(g["m_enc"]) >= 0).all()
        assert g["m_enc"].iloc[-1] == pytest.approx(g["m_final"].iloc[0], rel=1e-12)
    # the protosink sits at r = 0: the innermost radius holds at least its mass
    assert (pp.groupby("sink_id")["m_enc"].first() >= 0.01 - 1e-15).all()
    tree = rv.presink_profiles(series, h, grid, method="tree")
    ok = np.isfinite(pp["binding"])
    assert np.allclose(tree["e_grav"][ok], pp["e_grav"][ok], rtol=2e-5)


def test_binding_ratio_of_virialised_plummer(rng):
    n = 4000
    M, a = 1000.0, 1.0
    p, v = plummer(rng, n, a=a, mass=M)
    keep = np.linalg.norm(p, axis=1) < 30 * a       # drop the few far outliers
    p, v = p[keep], v[keep]
    m = np.full(len(p), M / n)
    ek, eth, eg = rv.binding_energies(p, v, m, method="direct")
    assert eth == 0.0
    # analytic W = -3 pi G M^2 / (32 a) for the whole sphere
    assert eg == pytest.approx(-3 * np.pi * cu.G * M**2 / (32 * a), rel=0.05)
    assert (ek + eth) / abs(eg) == pytest.approx(0.5, abs=0.04)
    # thermal energy adds linearly
    _, eth2, _ = rv.binding_energies(p, v, m, u=2.0, method="direct")
    assert eth2 == pytest.approx(2.0 * m.sum())


@pytest.mark.parametrize("n", [50, 300, 2000])
def test_tree_energy_agrees_with_direct(rng, n):
    p, _ = plummer(rng, n, a=0.5)
    m = rng.uniform(0.5, 1.5, n)
    h = rng.uniform(0.01, 0.05, n)
    ed = potential_energy(p, m, h, method="direct")
    et = potential_energy(p, m, h, method="tree")
    assert et == pytest.approx(ed, rel=2e-5)       # measured 2e-6 - 5e-6 at theta 0.5


def test_presink_binding_profile_of_a_plummer_reservoir(rng):
    """A protosink at the centre of a virialised Plummer cloud that will all be
    accreted: the enclosed binding ratio at large radius is 0.5."""
    n = 3000
    M, a = 500.0, 1.0
    p, v = plummer(rng, n, a=a, mass=M)
    p[0], v[0] = 0.0, 0.0
    gas = {"id": np.arange(1, n + 1), "pos": p, "vel": v, "mass": np.full(n, M / n),
           "h": np.full(n, 1e-4), "u": np.zeros(n), "rho": np.ones(n)}
    snaps = [Snapshot(0.0, gas=gas), Snapshot(1.0)]
    table = pd.DataFrame({"gas_id": np.arange(1, n + 1), "sink_id": 1, "time": 0.5,
                          "mass": M / n})
    h = AccretionHistory(table, pd.DataFrame({"sink_id": [1], "protosink_id": [1],
                                              "time": [0.5]}))
    grid = np.array([0.5, 1.0, 3.0, 1e3])
    pp = rv.presink_profiles(snaps, h, grid, method="tree")
    assert pp["m_enc"].iloc[-1] == pytest.approx(M)
    assert pp["binding"].iloc[-1] == pytest.approx(0.5, abs=0.05)
    # enclosed Plummer mass at r = a: M / 2^1.5
    assert pp["m_enc"].iloc[1] == pytest.approx(M / 2**1.5, rel=0.05)
    assert pp["hmr"].iloc[0] == pytest.approx(1.305 * a, rel=0.06)


def test_bin_profiles_by_hand():
    prof = pd.DataFrame({
        "sink_id": [1, 1, 2, 2, 3, 3], "m_final": [50, 50, 80, 80, 500, 500],
        "r": [0.1, 1.0] * 3, "m_enc": [10, 50, 40, 80, 100, 500],
        "hmr": [0.5, 0.5, 0.7, 0.7, 0.9, 0.9]})
    b = rv.bin_profiles(prof, mass_bins=(100, 300, 1000))
    low = b[b["bin"] == "<100"].set_index("r")
    assert low.loc[0.1, "mean"] == 25 and low.loc[1.0, "mean"] == 65
    assert low.loc[0.1, "log_std"] == pytest.approx(np.std(np.log10([10, 40])))
    assert low["hmr_mean"].iloc[0] == pytest.approx(0.6)
    # half of the mean final mass (65 / 2 = 32.5) is crossed between 0.1 (25) and 1 (65)
    f = (32.5 - 25) / (65 - 25)
    assert low["hmr_bin"].iloc[0] == pytest.approx(10 ** (-1 + f))
    assert set(b["bin"]) == {"<100", "300-1000"}


def test_hmr_age_bins_by_hand():
    rt = pd.DataFrame({"age": [-0.6, -0.4, 0.1, 0.2], "hmr": [2.0, 4.0, 1.0, np.nan],
                       "hmr_defined": [True, True, True, False],
                       "m_final": [50.0, 50.0, 50.0, 50.0]})
    b = rv.hmr_age_bins(rt, age_bins=[-1.0, 0.0, 1.0])
    low = b[b["bin"] == "<100"]
    assert list(low["hmr_mean"]) == [3.0, 1.0]
    assert list(low["n"]) == [2, 1]
