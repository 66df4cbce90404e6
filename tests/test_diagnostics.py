"""Tests of the per-system chapter-7 diagnostics tables (clustertrace.diagnostics).

Known answers: a small hand-made series of sinks forming from gas (conserved
mass 20 Msun at every snapshot, the half-mass rule, protosinks), and one
snapshot of a Plummer sphere between two point masses checked against the
single-snapshot functions of `clustertrace.tidal` and `clustertrace.energies`.
"""
import numpy as np
import pandas as pd
import pytest

from clustertrace import synthetic as sy
from clustertrace.diagnostics import (MEMBER_UNITS, SYSTEM_UNITS, density_inside_half_mass,
                                      hmr_is_defined, rule_half_mass_radius,
                                      system_diagnostics, system_map_table, traced_systems)
from clustertrace.energies import system_energetics
from clustertrace.properties import half_mass_radius, local_density
from clustertrace.core.snapshot import Snapshot
from clustertrace.tidal import tidal_table
from clustertrace.tracing import trace_labels

from association_scenario import GAS_PER_SINK, SINK_IDS, forming_series


def test_half_mass_rule():
    assert not hmr_is_defined([1.0, 1.0])                   # two sinks: undefined
    assert hmr_is_defined([1.0, 1.0, 1.0])
    assert hmr_is_defined([3.0, 1.0, 1.0, 1.0])             # 3 <= 1 + 1 + 1
    assert not hmr_is_defined([3.1, 1.0, 1.0, 1.0])         # heavier than the rest
    pos = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]])
    assert np.isnan(rule_half_mass_radius(pos, [10.0, 1.0, 1.0, 1.0]))
    m = np.array([1.0, 1.0, 1.0, 1.0])
    assert rule_half_mass_radius(pos, m) == half_mass_radius(pos, m)


def test_density_inside_half_mass_radius():
    assert density_inside_half_mass(1000.0, 2.0) == pytest.approx(
        500.0 / (4.0 / 3.0 * np.pi * 8.0), rel=1e-14)
    assert np.isnan(density_inside_half_mass(1000.0, np.nan))
    np.testing.assert_allclose(density_inside_half_mass([8.0, 8.0], [1.0, 2.0]),
                               [4.0 / (4 / 3 * np.pi), 4.0 / (4 / 3 * np.pi * 8)])


@pytest.fixture(scope="module")
def forming():
    snaps, history, gas_pos = forming_series()
    d = system_diagnostics(snaps, {"all": SINK_IDS, "first two": SINK_IDS[:2]},
                           history=history)
    return snaps, history, gas_pos, d


def test_conserved_mass_is_conserved(forming):
    snaps, history, gas_pos, d = forming
    r = d.of("all")
    total = GAS_PER_SINK * len(SINK_IDS)                      # 20 Msun
    np.testing.assert_allclose(r["m_conserved"], total, rtol=0, atol=1e-12)
    # sink masses from the accretion times (module docstring of the scenario)
    np.testing.assert_allclose(r["m_sinks"], [0.0, 4.0, 12.0, 18.0])
    np.testing.assert_allclose(r["m_gas"], total - r["m_sinks"])
    assert r["n_members"].tolist() == [0, 2, 4, 5]
    # sinks-only radius: no sinks, then two sinks (undefined), then defined
    h = r["hmr_sinks"].to_numpy()
    assert np.isnan(h[:2]).all() and np.isfinite(h[2:]).all()
    assert np.isfinite(r["hmr_conserved"]).all()
    # at t = 0 the conserved mass is the 20 gas particles
    p0 = np.array([gas_pos[g] for g in range(1000, 1000 + total)])
    assert r["hmr_conserved"].iloc[0] == pytest.approx(half_mass_radius(p0, np.ones(total)),
                                                       rel=1e-12)
    assert r["rho_hmr_conserved"].iloc[0] == pytest.approx(
        density_inside_half_mass(total, r["hmr_conserved"].iloc[0]), rel=1e-12)
    # energies need two members
    assert np.isnan(r["q_kin_sph"].iloc[0]) and np.isfinite(r["q_kin_sph"].iloc[1])
    # eq. 7.4 needs the sinks-only radius: undefined at t = 1 Myr
    assert np.isnan(r["q_tid_sph"].iloc[1]) and np.isfinite(r["q_tid_sph"].iloc[2])
    assert d.systems.attrs["conserved_mass"] == "sinks + gas still to be accreted"


def test_protosinks_of_members_not_formed(forming):
    snaps, history, gas_pos, d = forming
    m = d.members[d.members["system"] == "all"]
    pre = m[~m["formed"]]
    assert pre.groupby("snapshot").size().reindex(range(4), fill_value=0).tolist() == \
        [5, 3, 1, 0]
    for _, row in pre.iterrows():
        i = int(np.flatnonzero(SINK_IDS == row["sink_id"])[0])
        np.testing.assert_allclose(row[["x", "y", "z"]].to_numpy(float),
                                   gas_pos[1000 + GAS_PER_SINK * i])
    post = m[m["formed"]]
    assert post.groupby("snapshot").size().tolist() == [2, 4, 5]
    assert d.members.attrs["units"]["rho_local"] == "Msun/pc3"


def test_without_history_the_conserved_mass_is_the_sinks(forming):
    snaps = forming[0]
    d = system_diagnostics(snaps, {"all": SINK_IDS})
    r = d.of("all")
    np.testing.assert_allclose(r["m_conserved"], r["m_sinks"])
    assert d.systems.attrs["conserved_mass"].startswith("sinks only")
    assert (~d.members["formed"]).sum() == 0


def test_map_table(forming):
    snaps, history, _, d = forming
    mp = system_map_table(snaps, {"all": SINK_IDS}, [0, 3], history=history)
    at0 = mp[mp["snapshot"] == 0]
    assert (at0["kind"] == "sink").sum() == 0
    assert (at0["kind"] == "gas").sum() == 20 and (at0["kind"] == "environment").sum() == 20
    at3 = mp[mp["snapshot"] == 3]
    assert (at3["kind"] == "sink").sum() == 5 and (at3["kind"] == "gas").sum() == 2
    assert mp.attrs["units"]["x"] == "pc"
    with pytest.raises(ValueError, match="outside"):
        system_map_table(snaps, {"all": SINK_IDS}, [7])


def test_one_snapshot_against_tidal_and_energies():
    """Diagnostics row = the single-snapshot functions of tidal.py and energies.py."""
    pl = sy.plummer_sphere(200, 1000.0, 0.5, mass_spread=0.3, seed=5)
    ext_pos = np.array([[6.0, 0.0, 0.0], [0.0, -8.0, 1.0]])
    ext_m = np.array([3000.0, 5000.0])
    pos = np.vstack([pl.pos, ext_pos])
    vel = np.vstack([pl.vel, np.zeros((2, 3))])
    mass = np.concatenate([pl.mass, ext_m])
    ids = np.arange(len(mass), dtype=np.int64)
    snap = Snapshot(1.0, sinks={"id": ids, "pos": pos, "vel": vel, "mass": mass})
    d = system_diagnostics([snap], {7: ids[:200]})
    row = d.systems.iloc[0]
    rh = half_mass_radius(pl.pos, pl.mass)
    assert row["hmr_sinks"] == pytest.approx(rh, rel=1e-12)
    ref = system_energetics(pl.pos, pl.vel, pl.mass, ext_pos, ext_m, r_half=rh)
    for c in ("e_kin", "e_grav_pair", "e_grav_sph", "e_tid_vec", "e_tid_pair", "e_tid_sph",
              "q_kin_sph", "q_tid_sph", "q_kin_pair", "q_tid_pair", "median_tidal_ratio"):
        assert row[c] == pytest.approx(ref[c], rel=1e-12), c
    tt = tidal_table(pl.pos, pl.mass, ext_pos, ext_m)
    assert row["fraction_tidal_above_1"] == pytest.approx(
        tt.summary["fraction_ratio_above_1"], abs=1e-12)
    mem = d.members
    np.testing.assert_allclose(mem["tidal_ratio"], tt.members["ratio"], rtol=1e-12)
    rho = local_density(pos, mass)[:200]
    np.testing.assert_allclose(mem["rho_local"], rho, rtol=1e-12)
    inside = np.linalg.norm(pl.pos - row[["x", "y", "z"]].to_numpy(float), axis=1) <= rh
    assert row["n_inside_hmr"] == inside.sum() >= 50      # half the mass, unequal masses
    assert row["rho_local_median"] == pytest.approx(np.median(rho[inside]), rel=1e-12)
    assert row["rho_hmr_sinks"] == pytest.approx(
        0.5 * pl.mass.sum() / (4 / 3 * np.pi * rh ** 3), rel=1e-12)
    # only sources within 7 pc: the second point mass is left out
    near = system_diagnostics([snap], {7: ids[:200]}, external_radius=7.0).systems.iloc[0]
    assert near["n_external"] == 1 and row["n_external"] == 2
    units = d.systems.attrs["units"]
    assert units == {c: SYSTEM_UNITS[c] for c in d.systems.columns}
    assert units["hmr_sinks"] == "pc" and units["e_kin"] == "Msun pc2 Myr-2"
    assert set(d.members.columns) == set(MEMBER_UNITS)
    np.testing.assert_array_equal(d.final_sinks["sink_id"], ids)


def _label_steps():
    """Cluster 0 = sinks {1,2,3}, then {1,2,3,4} (its peak), then {2,3,4}."""
    members = [{1, 2, 3}, {1, 2, 3, 4}, {2, 3, 4}]
    mass = {1: 5.0, 2: 1.0, 3: 1.0, 4: 1.0, 5: 1.0, 6: 1.0}
    steps = []
    for k, mem in enumerate(members):
        ids = np.arange(1, 7)
        df = pd.DataFrame({"sink_id": ids, "label": [0 if s in mem else -1 for s in ids],
                           "mass": [mass[s] for s in ids], "x": ids * 0.1, "y": 0.0,
                           "z": 0.0})
        df.attrs["time"] = float(k)
        steps.append(df)
    return steps


def test_traced_systems_memberships():
    tr = trace_labels(_label_steps(), smooth_window=0)
    assert traced_systems(tr)[0].tolist() == [1, 2, 3, 4]
    assert traced_systems(tr, membership="last")[0].tolist() == [2, 3, 4]
    assert traced_systems(tr, membership="peak")[0].tolist() == [1, 2, 3, 4]
    assert traced_systems(tr, membership="last", min_members=4) == {}
    with pytest.raises(ValueError, match="not traced clusters"):
        traced_systems(tr, clusters=[5])
    with pytest.raises(ValueError, match="membership"):
        traced_systems(tr, membership="first")


def test_errors_name_what_was_expected(forming):
    snaps, history = forming[0], forming[1]
    with pytest.raises(ValueError, match="non-empty mapping"):
        system_diagnostics(snaps, {})
    with pytest.raises(ValueError, match=r"systems\['a'\]"):
        system_diagnostics(snaps, {"a": []})
    with pytest.raises(ValueError, match="reference"):
        system_diagnostics(snaps, {"a": SINK_IDS}, reference="median")
    with pytest.raises(ValueError, match="history"):
        system_diagnostics(snaps, {"a": SINK_IDS}, external_gas=True)
    bare = [Snapshot(0.0, sinks={"id": np.arange(3), "pos": np.zeros((3, 3)),
                                 "mass": np.ones(3)})]
    with pytest.raises(ValueError, match="'vel'"):
        system_diagnostics(bare, {"a": [0, 1, 2]})
    with pytest.raises(ValueError, match="increasing time"):
        system_diagnostics(snaps[::-1], {"a": SINK_IDS})


def test_file_backed_series_gives_the_same_tables(forming, tmp_path):
    from clustertrace import open_series, write_snapshot

    snaps, history, _, d = forming
    for k, s in enumerate(snaps):
        write_snapshot(str(tmp_path / f"s_{k:03d}.h5"), s)
    series = open_series(str(tmp_path))
    f = system_diagnostics(series, {"all": SINK_IDS, "first two": SINK_IDS[:2]},
                           history=history)
    pd.testing.assert_frame_equal(f.systems, d.systems)
    pd.testing.assert_frame_equal(f.members, d.members)


def test_external_gas_sources(forming):
    snaps, history, _, d = forming
    g = system_diagnostics(snaps, {"first two": SINK_IDS[:2]}, history=history,
                           external_gas=True).of("first two")
    r = d.of("first two")
    # t = 3 Myr: 3 other sinks; gas left: two particles of sink 104 and the 20 never accreted
    assert r["n_external"].iloc[-1] == 3 and g["n_external"].iloc[-1] == 3 + 2 + 20
    # t = 1 Myr: no other sink yet, gas of sinks 102-104 (12) and the 20 others
    assert g["n_external"].iloc[1] == 12 + 20
    assert g["median_tidal_ratio"].iloc[1] > 0 and r["median_tidal_ratio"].iloc[1] == 0
