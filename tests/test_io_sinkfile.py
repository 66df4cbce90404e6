"""Phantom .sink time series: text-built files, restart merging, errors, and
the shared cluster run (units, agreement with the dumps)."""
import os

import astropy.units as u
import numpy as np
import pytest

from clustertrace.core.errors import SnapshotError
from clustertrace.io.phantom_sinkfile import interpolate_tracks, read_phantom_sinkfile

from conftest import SHARED_DATA

CLUSTER = os.path.join(SHARED_DATA, "phantom-cluster")
NAMES = ["time", "x", "y", "z", "mass", "vx", "vy", "vz", "spinx", "spiny", "spinz",
         "macc", "fx", "fy", "fz", "fssx", "fssy", "fssz", "sink ID", "nptmass"]
HEADER = ("To extract one file per sink: make sinks; ./phantomsinks \n# "
          + "   ".join(f"[{k:02d} {n:>11s}]" for k, n in enumerate(NAMES, 1)) + "\n")
UNITS = {"length": 1 * u.pc, "mass": 1000 * u.Msun,
         "time": np.sqrt((1 * u.pc) ** 3 / (__import__("astropy.constants").constants.G
                                            * 1000 * u.Msun)).to(u.s)}


def row(t, sid, npt, x=0.0, m=1e-3, vx=0.0):
    vals = [t, x, 0.0, 0.0, m, vx, 0.0, 0.0] + [0.0] * 3 + [m] + [0.0] * 6
    return "".join(f"{v:18.9E}" for v in vals) + f"{sid:19d}{npt:19d}\n"


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_units_and_columns(tmp_path):
    p = write(tmp_path, "run01.sink", HEADER + row(1.0, 1, 1, x=0.5, m=2e-3, vx=1.0))
    df = read_phantom_sinkfile(p, units=UNITS)
    utime_myr = UNITS["time"].to_value(u.Myr)
    assert list(df.columns) == ["sink_id", "time", "x", "y", "z", "vx", "vy", "vz",
                                "mass", "accreted_mass"]
    assert df["time"].iloc[0] == pytest.approx(utime_myr)           # 0.4714 Myr
    assert df["x"].iloc[0] == pytest.approx(0.5)
    assert df["mass"].iloc[0] == pytest.approx(2.0)
    assert df["vx"].iloc[0] == pytest.approx(1.0 / utime_myr)
    assert df.attrs["units"]["time"] == "Myr"


def test_restart_later_file_wins_and_repeated_rows(tmp_path):
    a = HEADER + row(1.0, 1, 1) + row(2.0, 1, 1, x=1.0) + row(2.0, 1, 2) + row(2.0, 2, 2) \
        + row(3.0, 1, 2, x=9.0) + row(3.0, 2, 2, x=9.0)
    b = HEADER + row(3.5, 1, 2, x=3.0) + row(3.5, 2, 2, x=3.0)
    pa, pb = write(tmp_path, "r02.sink", a), write(tmp_path, "r03.sink", b)
    write(tmp_path, "r03.ev", "# [01 time] [02 ekin]\n  2.5E+00  1.0E+00\n")
    df = read_phantom_sinkfile([pa, pb], units={"length": 1 * u.pc, "mass": 1 * u.Msun,
                                                "time": 1 * u.Myr})
    # t = 3 of the first file lies after the restart at t = 2.5: dropped
    assert sorted(df["time"].unique()) == [1.0, 2.0, 3.5]
    assert (df["x"][df["time"] == 3.5] == 3.0).all()
    # the sink written twice at t = 2 (creation step) is kept once
    assert len(df[(df["time"] == 2.0) & (df["sink_id"] == 1)]) == 1
    assert df.attrs["files"][1]["start"] == 2.5
    # explicit restart times override the .ev file
    df2 = read_phantom_sinkfile([pa, pb], units={"length": 1 * u.pc, "mass": 1 * u.Msun,
                                                 "time": 1 * u.Myr}, restart_times=[0, 3.2])
    assert 3.0 in df2["time"].to_numpy()


@pytest.mark.parametrize("text, where, what", [
    (row(1.0, 1, 1), "line 1", "column header"),
    (HEADER + row(1.0, 1, 1)[:-40] + "\n", "line 3", "20 numbers"),
    (HEADER + row(1.0, 1, 1).replace("E+00", "E+0x", 1), "line 3", "numbers only"),
    (HEADER + row(2.0, 1, 1) + row(1.0, 1, 1), "line 4", "do not decrease"),
    (HEADER.replace("sink ID", "sinkid "), "line 2", "missing ['sink id']"),
    (HEADER + row(1.0, 0, 1), "line 3", "positive integer sink ID"),
])
def test_errors_name_file_and_line(tmp_path, text, where, what):
    p = write(tmp_path, "bad.sink", text)
    with pytest.raises(SnapshotError) as e:
        read_phantom_sinkfile(p, units=UNITS)
    assert "bad.sink" in str(e.value) and where in str(e.value) and what in str(e.value)


def test_no_units_no_dump(tmp_path):
    p = write(tmp_path, "r.sink", HEADER + row(1.0, 1, 1))
    with pytest.raises(SnapshotError, match="Phantom dump"):
        read_phantom_sinkfile(p)


@pytest.fixture
def tracks():
    if not os.path.exists(os.path.join(CLUSTER, "cluster03.sink")):
        pytest.skip("shared Phantom run not present")
    return read_phantom_sinkfile([os.path.join(CLUSTER, "cluster02.sink"),
                                  os.path.join(CLUSTER, "cluster03.sink")])


def test_cluster_run_merged_tracks_match_dumps(tracks):
    import clustertrace as ct
    assert tracks["sink_id"].nunique() == 49
    assert "cluster_00000" in tracks.attrs["units"]["source"]
    assert tracks["time"].min() == pytest.approx(0.847, abs=1e-3)
    # the second file starts at the restart from dump 64 (t = 3.264768 code units)
    assert tracks.attrs["files"][1]["start"] == pytest.approx(3.264768)
    assert tracks.attrs["files"][0]["rows_kept"] == 5125
    assert not tracks.duplicated(["sink_id", "time"]).any()
    for name in ("cluster_00040", "cluster_00064", "cluster_00080"):
        s = ct.open_snapshot(os.path.join(CLUSTER, name))
        p = np.array([interpolate_tracks(tracks, j + 1, [s.time])[0]
                      for j in range(len(s.sinks))])
        np.testing.assert_allclose(p, s.sinks["pos"], atol=1e-8)
