"""The units registry of the result tables (clustertrace.core.columns, issue #20).

Every table the library's table functions produce (on synthetic data) has a
registered unit for every column, its ``attrs["units"]`` come from the
registry, and `to_qtable` gives the units back after pandas operations that
drop ``attrs`` (``concat`` of frames with different attrs).
"""
import astropy.units as u
import numpy as np
import pandas as pd
import pytest

from clustertrace import (associations, diagnostics, energies, maps, potentials,
                          property_tables as pt, reservoirs as rv, synthetic, tidal,
                          timescales as ts)
from clustertrace.core import columns as cc
from clustertrace.core.snapshot import Snapshot
from clustertrace.finder import find_clusters
from clustertrace.history import AccretionHistory
from clustertrace.io import open_series
from clustertrace.tracing import trace
from toyseries import write_toy_series


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    """table name -> a DataFrame made by the library on synthetic data."""
    folder = tmp_path_factory.mktemp("columns_toy")
    write_toy_series(str(folder), n_gas=500, n_snapshots=4, accrete_per_step=60)
    series = open_series(str(folder))
    h = AccretionHistory.from_series(series)
    out = {"accretion_history": h.table, "history_sinks": h.sinks}

    s = synthetic.clumpy_population(240, clump_size=40, sink_mass=10.0, a=0.08,
                                    spacing=4.0, seed=5)
    ids = np.arange(1, len(s.mass) + 1, dtype=np.int64)
    snaps = [Snapshot(0.05 * k, sinks={"id": ids, "pos": s.pos + s.vel * 0.05 * k,
                                       "vel": s.vel, "mass": s.mass}) for k in range(4)]
    out["finder_clusters"] = find_clusters(s.pos, s.mass, s.vel, phi_bg=-5e10,
                                           r_pot_out=1.5, epsilon=0.04).table
    tr = trace(snaps, phi_bg=-5e10, r_pot_out=1.5, epsilon=0.04)
    for name in ("events", "tracks", "budget", "bridges", "lifetimes"):
        out[name] = getattr(tr, name)

    labels = [{int(i): 0 for i in series[k].sinks["id"]} for k in range(len(series))]
    out["sink_table"] = pt.sink_table(series, h, labels)
    out["cluster_table"] = pt.cluster_table(series, h, labels)
    out["cluster_reservoir_table"] = pt.cluster_reservoir_table(
        series, h, {0: list(h.sinks.index)})
    out["totals"] = pt.totals_table(out["sink_table"], out["cluster_table"])
    last = series[len(series) - 1]
    out["velocity_distance"] = pt.velocity_distance(last, list(last.sinks["id"]),
                                                    gas_radius=0.8)
    at = out["sink_table"][out["sink_table"]["time"] == last.time]
    out["density_profile"] = pt.density_profile(at, (0.0, 0.0, 0.0))[0]
    track = pd.DataFrame({"time": series.times, "x": 0.0, "y": 0.0, "z": 0.0})
    out["accretion_distance"] = pt.accretion_distance_table(h, list(h.sinks.index), track)

    out["reservoirs"] = rv.reservoir_table(series, h)
    prof = rv.presink_profiles(series, h, method="direct")
    out["presink_profiles"] = prof
    out["profile_bins[m_enc]"] = rv.bin_profiles(prof, mass_bins=(0.5, 1.0))
    out["profile_bins[binding]"] = rv.bin_profiles(prof, "binding", mass_bins=(0.5, 1.0))
    out["hmr_age_bins"] = rv.hmr_age_bins(out["reservoirs"], mass_bins=(0.5, 1.0))

    out["timescales"] = ts.timescale_table(series[0], h)
    out["timescale_bins"] = ts.binned_ratios(out["timescales"])
    out["density_mass"] = ts.density_mass_table(series[0], h, times=(0.1, 0.2))
    out["gas_scatter"] = maps.gas_scatter_table(series[0], h)
    out["potential_change"] = potentials.potential_change_data(snaps, 1.5, 0.04)
    rng = np.random.default_rng(3)
    mp, mm = rng.normal(size=(20, 3)), rng.uniform(1, 2, 20)
    ep, em = rng.normal(size=(15, 3)) + 4.0, rng.uniform(1, 2, 15)
    out["tidal_members"] = tidal.tidal_table(mp, mm, ep, em).members
    out["energetics"] = pd.DataFrame([energies.system_energetics(
        mp, rng.normal(size=(20, 3)), mm, ep, em, r_half=0.8)])

    systems = {"a": np.arange(1, 41), "b": np.arange(41, 81)}
    diag = diagnostics.system_diagnostics(snaps, systems)
    out["system_diagnostics"] = diag.systems
    out["system_members"] = diag.members
    out["final_sinks"] = diag.final_sinks
    out["system_map"] = diagnostics.system_map_table(snaps, systems, [0, 3])
    det = associations.detect_associations(
        diag, parameters=associations.DetectorParameters(min_members=3))
    out["evidence"] = det.evidence
    out["candidates"] = det.candidates
    out["comparisons"] = det.comparisons
    return out


#: Tables whose attrs the library sets itself but not from the registry yet
#: (history.py is edited in parallel, #20); the registry covers their columns.
NOT_ANNOTATED = {"accretion_history", "history_sinks", "energetics"}


def test_every_column_of_every_table_has_a_registered_unit(tables):
    for name, df in tables.items():
        table = {"cluster_reservoir_table": "cluster_table"}.get(name, name)
        assert len(df.columns), name
        for col in df.columns:
            unit = cc.unit_of(table, col)          # KeyError: not registered
            u.Unit(unit)                            # parses
        if name not in NOT_ANNOTATED:
            assert df.attrs["table"] == table, name
            assert df.attrs["units"] == {c: cc.unit_of(table, c) for c in df.columns}, name


def test_registry_values():
    assert cc.unit_of("sink_table", "mass") == "Msun"
    assert cc.unit_of(None, "hmr_conserved") == "pc"
    assert cc.unit_of("timescales", "n") == "cm-3"
    assert cc.unit_of("profile_bins", "n") == ""
    assert cc.unit_of("profile_bins[m_enc]", "mean") == "Msun"
    assert cc.unit_of("density_mass", "m_acc_0.5") == "Msun"
    assert "n" in cc.AMBIGUOUS and "mean" in cc.AMBIGUOUS
    with pytest.raises(KeyError, match="name the table"):
        cc.unit_of(None, "n")
    with pytest.raises(KeyError, match="not in the units registry"):
        cc.unit_of(None, "no_such_column")
    # every unit string of the registry parses
    for table, cols in cc.SCHEMAS.items():
        for col, unit in cols.items():
            if unit is not None:
                u.Unit(unit)


def test_units_survive_concat_slicing_and_copy(tables):
    res = tables["reservoirs"]
    half = res.iloc[: len(res) // 2].copy()
    rest = res.iloc[len(res) // 2:].copy()
    rest.attrs = {}                                  # e.g. a frame from elsewhere
    both = pd.concat([half, rest], ignore_index=True)
    assert "units" not in both.attrs                 # pandas dropped them
    q = cc.to_qtable(both, strict=True)              # the registry did not
    assert q["m_reservoir"].unit == u.Msun and q["hmr"].unit == u.pc
    assert q["time"].unit == u.Myr and q["x"].unit == u.pc
    np.testing.assert_array_equal(q["m_reservoir"].value, res["m_reservoir"].to_numpy())
    assert q["sink_id"].dtype.kind == "i"            # ids stay plain integers

    # a table with an ambiguous column ("n"): name the table
    t = tables["timescales"]
    cat = pd.concat([t.iloc[:3], t.iloc[3:].assign(extra=1).drop(columns="extra")])
    cat.attrs = {}
    with pytest.raises(KeyError, match="name the table"):
        cc.to_qtable(cat, strict=True)
    q = cc.to_qtable(cat, "timescales", strict=True)
    assert q["n"].unit == u.cm**-3 and q["t_core"].unit == u.Myr
    # attrs kept by pandas (same attrs on both): the table name is used
    q = cc.to_qtable(pd.concat([t, t]))
    assert q.meta["table"] == "timescales" and q["rho"].unit == u.Msun / u.pc**3


@pytest.mark.parametrize("name", ["sink_table", "cluster_table", "tracks", "gas_scatter",
                                  "system_diagnostics", "density_mass"])
def test_to_qtable_of_library_tables(tables, name):
    df = tables[name]
    q = cc.to_qtable(pd.concat([df, df.iloc[:0]]), strict=True)
    for col in df.columns:
        unit = cc.unit_of(name, col)
        if unit and df[col].dtype.kind in "fiu":
            assert q[col].unit == u.Unit(unit), (name, col)
