"""Our snapshot format: round trips, lazy reads, atomic writes and bad input."""
import os

import h5py
import numpy as np
import pandas as pd
import pytest
import astropy.units as u

import clustertrace as ct
from clustertrace.io.ctformat import write_snapshot
from clustertrace.core.snapshot import ACCRETION_COLUMNS


def make_snapshot(rng, t=1.25, n=50, ns=4):
    gas = {"id": rng.permutation(np.arange(100, 100 + n)).astype(np.int64),
           "pos": rng.normal(size=(n, 3)), "vel": rng.normal(size=(n, 3)),
           "mass": rng.uniform(0.1, 0.2, n), "h": rng.uniform(0.01, 0.1, n),
           "u": rng.uniform(1, 2, n), "rho": rng.uniform(10, 20, n)}
    sinks = {"id": np.arange(1, ns + 1, dtype=np.int64), "pos": rng.normal(size=(ns, 3)),
             "vel": rng.normal(size=(ns, 3)), "mass": rng.uniform(1, 5, ns),
             "t_form": rng.uniform(0, 1, ns), "r_acc": np.full(ns, 0.25),
             "r_in": np.full(ns, 0.1), "spin": rng.normal(size=(ns, 3))}
    return ct.Snapshot(t, gas=gas, sinks=sinks, meta={"code": "test", "n": n})


def make_events(rng, t0=1.0, t1=1.25):
    k = 7
    acc = pd.DataFrame({"gas_id": np.arange(1, k + 1), "sink_id": rng.integers(1, 4, k),
                        "time": np.sort(rng.uniform(t0, t1, k)),
                        **{c: rng.normal(size=k) for c in ("x", "y", "z", "vx", "vy", "vz")},
                        "mass": np.full(k, 0.15)})[ACCRETION_COLUMNS]
    cre = pd.DataFrame({"sink_id": [3, 4], "protosink_id": [11, 20],
                        "time": [1.1, 1.2], "n_members": [3, 2]})
    mem = pd.DataFrame({"sink_id": [3, 3, 3, 4, 4], "gas_id": [11, 12, 13, 20, 21]})
    return ct.EventLog(acc, cre, mem, t_start=t0, t_end=t1)


def test_round_trip_every_field_and_both_logs(tmp_path, rng):
    snap = make_snapshot(rng)
    ev = make_events(rng)
    path = write_snapshot(tmp_path / "s.h5", snap, events=ev)
    back = ct.open_snapshot(path)
    assert back.time == snap.time and back.format == "clustertrace"
    assert back.meta == snap.meta
    for kind in ("gas", "sinks"):
        a, b = getattr(snap, kind), getattr(back, kind)
        assert set(b.columns) == set(a.columns) and len(b) == len(a)
        for c in a.columns:
            np.testing.assert_array_equal(b[c], a[c])
            assert b[c].dtype == a[c].dtype
    got = back.events
    pd.testing.assert_frame_equal(got.accretion, ev.accretion, check_dtype=False)
    pd.testing.assert_frame_equal(got.creation.reset_index(drop=True),
                                  ev.creation, check_dtype=False)
    pd.testing.assert_frame_equal(got.creation_members, ev.creation_members,
                                  check_dtype=False)
    assert (got.t_start, got.t_end) == (1.0, 1.25)


def test_quantities_at_public_api(tmp_path, rng):
    snap = ct.Snapshot(2.0 * u.Gyr / 1000, gas={"id": np.arange(3),
                                                 "pos": np.ones((3, 3))})
    assert snap.time == pytest.approx(2.0)
    back = ct.open_snapshot(write_snapshot(tmp_path / "q.h5", snap))
    assert back.gas.quantity("pos").to(u.au)[0, 0].value == pytest.approx(206264.806, rel=1e-6)
    assert back.time_quantity.to(u.yr).value == pytest.approx(2e6)


def test_units_in_file_are_converted(tmp_path, rng):
    path = write_snapshot(tmp_path / "s.h5", make_snapshot(rng))
    ref = ct.open_snapshot(path).gas["pos"].copy()
    with h5py.File(path, "r+") as f:  # store positions in km instead of pc
        ds = f["gas/pos"]
        ds[...] = ds[...] * u.pc.to(u.km)
        ds.attrs["unit"] = "km"
    np.testing.assert_allclose(ct.open_snapshot(path).gas["pos"], ref, rtol=1e-12)


def test_lazy_column_reads(tmp_path, rng):
    path = write_snapshot(tmp_path / "s.h5", make_snapshot(rng))
    with h5py.File(path, "r+") as f:  # make the velocities unreadable garbage
        del f["gas/vel"]
        f["gas/vel"] = np.full((50, 3), np.nan)
        f["gas/vel"].attrs["unit"] = "pc / Myr"
    snap = ct.open_snapshot(path)
    assert snap.gas.loaded == set()
    pos = snap.gas["pos"]  # reading positions never touches velocities
    assert pos.shape == (50, 3) and snap.gas.loaded == {"pos"}
    with pytest.raises(ct.SnapshotError, match="/gas/vel.*finite"):
        snap.gas["vel"]


def test_series_from_folder_glob_and_list(tmp_path, rng):
    for k, t in enumerate([0.3, 0.1, 0.2]):  # written out of time order
        write_snapshot(tmp_path / f"s{k}.h5", make_snapshot(rng, t=t))
    (tmp_path / "notes.txt").write_text("not a snapshot")
    for arg in (tmp_path, str(tmp_path / "s*.h5"),
                [tmp_path / "s0.h5", tmp_path / "s1.h5", tmp_path / "s2.h5"]):
        series = ct.open_series(arg)
        np.testing.assert_allclose(series.times, [0.1, 0.2, 0.3])
        assert series[0].path.endswith("s1.h5")
        assert len(series[1:]) == 2


def test_series_events_join_and_gap(tmp_path, rng):
    write_snapshot(tmp_path / "a.h5", make_snapshot(rng, t=1.0),
                   events=ct.EventLog(t_start=-np.inf, t_end=1.0))
    write_snapshot(tmp_path / "b.h5", make_snapshot(rng, t=1.25), events=make_events(rng))
    ev = ct.open_series(tmp_path).events()
    assert len(ev.accretion) == 7 and ev.t_start == -np.inf and ev.t_end == 1.25
    os.unlink(tmp_path / "a.h5")
    write_snapshot(tmp_path / "a.h5", make_snapshot(rng, t=0.9),
                   events=ct.EventLog(t_start=-np.inf, t_end=0.9))
    with pytest.raises(ct.SnapshotError, match="snapshot is missing"):
        ct.open_series(tmp_path).events()


def test_atomic_write_keeps_old_file(tmp_path, rng):
    path = tmp_path / "s.h5"
    write_snapshot(path, make_snapshot(rng, t=1.0))
    before = path.read_bytes()

    def broken_loader(name):
        raise RuntimeError("disk gone")
    bad = ct.Snapshot(2.0, gas=ct.ParticleSet("gas", 3, ["pos"], loader=broken_loader))
    with pytest.raises(RuntimeError, match="disk gone"):
        write_snapshot(path, bad)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["s.h5"]  # no temporary file left behind


# ------------------------------------------------------------------ bad input
def test_missing_file(tmp_path):
    with pytest.raises(ct.SnapshotError, match="does not exist"):
        ct.open_snapshot(tmp_path / "nope.h5")


def test_not_hdf5(tmp_path):
    p = tmp_path / "x.h5"
    p.write_bytes(b"hello world" * 10)
    with pytest.raises(ct.FormatError, match="known format"):
        ct.open_snapshot(p)
    with pytest.raises(ct.FormatError, match="HDF5"):
        ct.open_snapshot(p, format="clustertrace")


def test_missing_dataset(tmp_path, rng):
    path = write_snapshot(tmp_path / "s.h5", make_snapshot(rng))
    with h5py.File(path, "r+") as f:
        del f["gas/u"]
    snap = ct.open_snapshot(path)
    with pytest.raises(ct.SnapshotError, match=r"s\.h5: /gas/u: expected a column named 'u'"):
        snap.gas["u"]


def test_wrong_shape(tmp_path, rng):
    path = write_snapshot(tmp_path / "s.h5", make_snapshot(rng))
    with h5py.File(path, "r+") as f:
        del f["sinks/pos"]
        f["sinks/pos"] = np.zeros((4, 2))
        f["sinks/pos"].attrs["unit"] = "pc"
    with pytest.raises(ct.SnapshotError, match=r"/sinks/pos: expected shape \(4, 3\)"):
        ct.open_snapshot(path).sinks["pos"]
    with h5py.File(path, "r+") as f:
        del f["sinks/mass"]
        f["sinks/mass"] = np.ones(5)
        f["sinks/mass"].attrs["unit"] = "solMass"
    with pytest.raises(ct.SnapshotError, match=r"/sinks/mass: expected 4 rows"):
        ct.open_snapshot(path)


def test_non_finite_values(tmp_path, rng):
    snap = make_snapshot(rng)
    pos = snap.gas["pos"].copy()
    pos[7, 1] = np.inf
    with pytest.raises(ct.SnapshotError, match="/gas/pos: expected finite values; 1 non-finite, first at row 7"):
        ct.Snapshot(0.0, gas={"id": np.arange(50), "pos": pos})


def test_duplicate_ids(tmp_path, rng):
    path = write_snapshot(tmp_path / "s.h5", make_snapshot(rng))
    with h5py.File(path, "r+") as f:
        ids = f["gas/id"][...]
        ids[3] = ids[4]
        f["gas/id"][...] = ids
    with pytest.raises(ct.SnapshotError, match="/gas/id: expected unique particle ids; 1 repeated"):
        ct.open_snapshot(path).gas["id"]


def test_times_not_increasing(tmp_path, rng):
    write_snapshot(tmp_path / "a.h5", make_snapshot(rng, t=1.0))
    write_snapshot(tmp_path / "b.h5", make_snapshot(rng, t=1.0))
    with pytest.raises(ct.SnapshotError, match="times that increase.*a.h5 and .*b.h5"):
        ct.open_series(tmp_path)


def test_units_missing(tmp_path, rng):
    path = write_snapshot(tmp_path / "s.h5", make_snapshot(rng))
    with h5py.File(path, "r+") as f:
        del f["gas/rho"].attrs["unit"]
    with pytest.raises(ct.SnapshotError, match=r"/gas/rho.attrs\['unit'\]: expected a unit attribute"):
        ct.open_snapshot(path)
    with h5py.File(path, "r+") as f:
        f["gas/rho"].attrs["unit"] = "km / s"
    with pytest.raises(ct.SnapshotError, match="convertible to"):
        ct.open_snapshot(path)
    with h5py.File(path, "r+") as f:
        f["gas/rho"].attrs["unit"] = "g / cm3"
        del f.attrs["time_unit"]
    with pytest.raises(ct.SnapshotError, match="time_unit"):
        ct.open_snapshot(path)


def test_bad_event_log(tmp_path, rng):
    path = write_snapshot(tmp_path / "s.h5", make_snapshot(rng), events=make_events(rng))
    with h5py.File(path, "r+") as f:
        del f["events/accretion/sink_id"]
    with pytest.raises(ct.SnapshotError, match="/events/accretion/sink_id"):
        ct.open_snapshot(path).events
