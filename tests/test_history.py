"""Accretion history from exact event logs and from a reconstructed table."""
import numpy as np
import pandas as pd
import pytest

from clustertrace import open_series
from clustertrace.history import AccretionHistory
from toyseries import write_toy_series


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    folder = tmp_path_factory.mktemp("toy")
    write_toy_series(str(folder), n_gas=1500, n_snapshots=6, accrete_per_step=120)
    series = open_series(str(folder))
    return series, AccretionHistory.from_series(series)


def test_from_events_per_gas_and_per_sink(toy):
    series, h = toy
    ev = series.events()
    t = h.table
    # every creation member flagged, each sink has exactly one protosink
    assert t["at_creation"].sum() == len(ev.creation_members)
    assert (t.groupby("sink_id")["is_protosink"].sum() == 1).all()
    assert set(t.loc[t["is_protosink"], "gas_id"]) == set(ev.creation["protosink_id"])
    assert (~t["at_creation"]).sum() == len(ev.accretion)
    # formation times and members
    sk = h.sinks
    assert np.allclose(sk.loc[ev.creation["sink_id"], "t_form"], ev.creation["time"])
    assert (sk.loc[ev.creation["sink_id"], "n_members"].to_numpy()
            == ev.creation["n_members"].to_numpy()).all()
    s1 = int(ev.creation["sink_id"].iloc[0])
    assert set(h.members(s1)) == set(
        ev.creation_members.loc[ev.creation_members["sink_id"] == s1, "gas_id"])
    assert len(h.accreted(s1)) == (ev.accretion["sink_id"] == s1).sum()
    # final masses = sink masses in the last snapshot (exactly: equal masses)
    last = series[-1]
    ids = last.sinks["id"]
    assert np.allclose(h.final_mass(ids), last.sinks["mass"], rtol=1e-12, atol=0)
    assert sk.attrs["units"]["m_final"] == "Msun"


def test_lookup_and_moments(toy):
    series, h = toy
    first = series[0]
    gid = first.gas["id"]
    sid, tac = h.lookup(gid)
    accreted = set(h.table["gas_id"])
    assert ((sid >= 0) == np.isin(gid, list(accreted))).all()
    assert np.isnan(tac[sid < 0]).all()
    assert (h.lookup([10**9])[0] == -1).all()
    # star formation time of a sink at t: mean accretion time of its gas with t_acc <= t
    t = h.table
    s, tq = 1, 0.3
    rows = t[(t["sink_id"] == s) & (t["time"] <= tq)]
    m, mean, var = h.sink_moments([s, 999], tq)
    assert m[0] == pytest.approx(rows["mass"].sum())
    assert mean[0] == pytest.approx(np.average(rows["time"], weights=rows["mass"]))
    assert var[0] == pytest.approx(np.cov(rows["time"], aweights=rows["mass"], ddof=0))
    assert m[1] == 0 and np.isnan(mean[1])
    # exactly at an accretion time the particle counts
    tt = float(rows["time"].max())
    assert h.sink_moments([s], tt)[0][0] == pytest.approx(rows["mass"].sum())
    assert h.sink_moments([s], np.nextafter(tt, -np.inf))[0][0] == pytest.approx(
        rows["mass"].sum() - rows.loc[rows["time"] == tt, "mass"].sum())


def test_reconstructed_table_feeds_the_same_class(toy):
    """A reconstructed history (gas_id, sink_id, time, confidence) plus creation
    gives the same per-gas flags and per-sink summary as the exact logs."""
    series, h = toy
    ev = series.events()
    rec = h.table[["gas_id", "sink_id", "time"]].copy()
    rec["confidence"] = 0.9
    h2 = AccretionHistory(rec, ev.creation, gas_mass=0.01)
    assert (h2.table["at_creation"].to_numpy() == h.table["at_creation"].to_numpy()).all()
    assert (h2.table["is_protosink"].to_numpy() == h.table["is_protosink"].to_numpy()).all()
    assert np.allclose(h2.sinks["m_final"], h.sinks["m_final"])
    assert (h2.sinks["confidence_min"] == 0.9).all()
    # without a creation table: formation = first accretion time, protosink unknown
    h3 = AccretionHistory(rec, gas_mass=0.01)
    assert (h3.sinks["protosink_id"] == -1).all()
    assert np.allclose(h3.sinks["t_form"], h.table.groupby("sink_id")["time"].min())
    # a gas id given twice keeps its earliest row
    dup = pd.concat([rec, rec.iloc[:1].assign(time=99.0, sink_id=77)])
    h4 = AccretionHistory(dup, ev.creation, gas_mass=0.01)
    assert len(h4) == len(rec) and 77 not in h4.sinks.index


def test_from_reconstruction_duck_typed():
    class Recon:
        accretion = pd.DataFrame({"gas_id": [5, 6, 7, 8], "sink_id": [1, 1, -1, 2],
                                  "t_start": [0.0, 0.1, 0.1, 0.2],
                                  "t_end": [0.1, 0.2, 0.2, 0.3],
                                  "mass": [1.0, 1.0, 1.0, 2.0],
                                  "confidence": [1.0, 0.8, 0.1, 0.6]})
        formation = pd.DataFrame({"sink_id": [1, 2], "t_form": [0.1, 0.3],
                                  "protosink_id": [5, 8]})
    h = AccretionHistory.from_reconstruction(Recon())
    assert len(h) == 3                                    # the unassigned row dropped
    sid, tac = h.lookup([5, 6, 7, 8])
    assert list(sid) == [1, 1, -1, 2] and tac[1] == 0.2
    assert list(h.flags([5, 6, 8])[1]) == [True, False, True]
    assert list(h.table.set_index("gas_id").loc[[5, 6, 8], "at_creation"]) == [True, False, True]
    assert h.sinks.loc[2, "m_final"] == 2.0 and h.sinks.loc[1, "confidence_min"] == 0.8
    hm = AccretionHistory.from_reconstruction(Recon(), time="mid")
    assert hm.lookup([6])[1][0] == pytest.approx(0.15)
