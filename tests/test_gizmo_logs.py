"""GIZMO/STARFORGE bhswallow accretion logs, from text built in the test."""
import astropy.units as u
import numpy as np
import pytest

from clustertrace.core.errors import SnapshotError
from clustertrace.io.gizmo_logs import read_bhswallow
from clustertrace.core.snapshot import ACCRETION_COLUMNS

# STARFORGE code units: pc, Msun, m/s (time unit pc / (m/s) = 0.9778 Myr)
SF = {"length": 1 * u.pc, "mass": 1 * u.Msun, "velocity": 1 * u.m / u.s}
TU = (1 * u.pc / (1 * u.m / u.s)).to_value(u.Myr)


def old_row(t, sid, gid, X=(1.0, 2.0, 3.0), dx=(0.01, -0.02, 0.0), m=0.001):
    # Time ID SinkMass X Y Z AccretaID mass dx dy dz dvx dvy dvz u Bx By Bz rho
    return (f"{t:g} {sid} 0.5 {X[0]:.7f} {X[1]:.7f} {X[2]:.7f} {gid} {m:g} "
            f"{dx[0]:.7f} {dx[1]:.7f} {dx[2]:.7f} 10.0 0.0 -5.0 1e4 0 0 0 3.5e-19\n")


def new_row(t, sid, schild, gid, gchild, m=0.001):
    return (f"{t:g} {sid} {schild} 0 0.5 1.0000000 2.0000000 3.0000000 {gid} {gchild} 1 "
            f"{m:g} 0.0100000 0.0000000 0.0000000 1.0 2.0 3.0 1e4 0 0 0 3.5e-19\n")


def test_old_layout_columns_and_units():
    text = "# bhswallow log\n" + old_row(1.5, 7, 1001) + "\n" + old_row(1.6, 7, 1002)
    df = read_bhswallow([("bhswallow_0.txt", text)], units=SF)
    assert list(df.columns) == ACCRETION_COLUMNS
    assert df["gas_id"].tolist() == [1001, 1002] and (df["sink_id"] == 7).all()
    assert df["time"].iloc[0] == pytest.approx(1.5 * TU)
    # gas position = sink position + dx
    np.testing.assert_allclose(df[["x", "y", "z"]].iloc[0], [1.01, 1.98, 3.0])
    assert df[["vx", "vy", "vz"]].isna().all().all()
    assert df["mass"].iloc[0] == pytest.approx(0.001)
    assert df.attrs["units"]["time"] == "Myr"


def test_new_layout_child_ids_and_extra():
    df = read_bhswallow([("bhswallow_3.txt", new_row(2.0, 5, 1, 40, 2))], units=SF,
                        extra=True)
    assert df["gas_id"].iloc[0] == 40 + 2 * 2**32
    assert df["sink_id"].iloc[0] == 5 + 2**32
    assert df["dvx"].iloc[0] == pytest.approx((1 * u.m / u.s).to_value(u.pc / u.Myr))
    assert df["sink_x"].iloc[0] == pytest.approx(1.0)
    assert df["density"].iloc[0] > 0


def test_several_files_and_concatenated_logs(tmp_path):
    # two MPI tasks' files; the second holds two logs pasted together (a
    # restart repeats one row, which is dropped)
    (tmp_path / "bhswallow_0.txt").write_text(old_row(1.0, 1, 10) + old_row(3.0, 2, 11))
    (tmp_path / "bhswallow_1.txt").write_text(
        "# run 1\n" + old_row(2.0, 1, 12) + "# run 2 (restart)\n" + old_row(2.0, 1, 12)
        + old_row(4.0, 2, 13))
    (tmp_path / "other.txt").write_text("not a log\n")
    df = read_bhswallow(str(tmp_path), units=SF)
    assert df["gas_id"].tolist() == [10, 12, 11, 13]                 # sorted by time
    assert [f["rows"] for f in df.attrs["files"]] == [2, 3]
    assert len(read_bhswallow(str(tmp_path), units=SF, drop_duplicates=False)) == 5


@pytest.mark.parametrize("text, line, what", [
    (old_row(1.0, 1, 10) + old_row(1.1, 1, 11)[:40] + "\n", "line 2", "truncated"),
    ("# c\n" + old_row(1.0, 1, 10).replace("0.5", "half"), "line 2", "numbers only"),
    ("1 2 3\n", "line 1", "18, 19 or 23 numbers"),
    (old_row(1.0, 1, 10).replace(" 10 ", " 10.5 "), "line 1", "integer gas id"),
    (old_row(1.0, 1, 10, m=-1.0), "line 1", "positive accreta mass"),
])
def test_malformed_lines_name_file_and_line(text, line, what):
    with pytest.raises(SnapshotError) as e:
        read_bhswallow([("bhswallow_9.txt", text)], units=SF)
    msg = str(e.value)
    assert "bhswallow_9.txt" in msg and line in msg and what in msg


def test_units_required():
    with pytest.raises(SnapshotError, match="carry no units"):
        read_bhswallow([("bhswallow_0.txt", old_row(1.0, 1, 10))])


def test_empty_log():
    df = read_bhswallow([("bhswallow_0.txt", "# nothing yet\n\n")], units=SF)
    assert len(df) == 0 and list(df.columns) == ACCRETION_COLUMNS
