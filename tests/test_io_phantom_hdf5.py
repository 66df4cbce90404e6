"""Phantom HDF5: real files (plonk test data) checked against plain h5py reads,
and synthetic files for the phantom2hdf5 layout and bad input."""
import os

import h5py
import numpy as np
import pytest

import clustertrace as ct
from clustertrace.core.errors import SnapshotError
from clustertrace.io import detect_format
from clustertrace.io.phantom_hdf5 import read_phantom_hdf5

from conftest import TEST_DATA
from dumpbuilders import MSUN_G, MYR_S, PC_CM

DIR = os.path.join(TEST_DATA, "phantom-hdf5")
FILES = ["adiabatic_00000.h5", "dustmixture_00000.h5", "dustseparate_00000.h5",
         "mhd_00000.h5"]
EXPECT = {"adiabatic_00000.h5": (20736, 0), "dustmixture_00000.h5": (1000, 1),
          "dustseparate_00000.h5": (2000, 1), "mhd_00000.h5": (4843, 0)}


@pytest.mark.parametrize("name", FILES)
def test_real_files_against_h5py(name):
    p = os.path.join(DIR, name)
    assert detect_format(p) == "phantom-hdf5"
    snap = ct.open_snapshot(p)
    with h5py.File(p, "r") as f:
        hd = {k: f["header"][k][()] for k in f["header"]}
        L, M, T = hd["udist"] / PC_CM, hd["umass"] / MSUN_G, hd["utime"] / MYR_S
        xyz = f["particles/xyz"][...]
        h = f["particles/h"][...]
        itype = np.abs(f["particles/itype"][...])
        mot = hd["massoftype"][:hd["ntypes"]]
        sinks_m = f["sinks/m"][...] if "m" in f["sinks"] else np.zeros(0)
    n, ns = EXPECT[name]
    assert len(snap.gas) == n and len(snap.sinks) == ns
    np.testing.assert_allclose(snap.gas["pos"], xyz * L, rtol=1e-14)
    np.testing.assert_allclose(snap.gas["h"], np.abs(h) * L, rtol=1e-7)
    mass = mot[itype - 1] * M
    np.testing.assert_allclose(snap.gas["mass"], mass, rtol=1e-14)
    assert snap.gas["mass"].sum() == pytest.approx(mass.sum(), rel=1e-12)
    np.testing.assert_allclose(snap.gas["rho"], mass * (hd["hfact"] / (np.abs(h) * L)) ** 3,
                               rtol=1e-6)
    np.testing.assert_allclose(snap.sinks["mass"] if ns else np.zeros(0), sinks_m * M)
    assert snap.time == pytest.approx(hd["time"] * T)


def test_dustseparate_two_types_and_sink():
    snap = ct.open_snapshot(os.path.join(DIR, "dustseparate_00000.h5"))
    types, counts = np.unique(snap.gas["itype"], return_counts=True)
    assert types.tolist() == [1, 7] and counts.tolist() == [1000, 1000]
    # 1 Msun star at the origin (units au, Msun): the sink mass is 1 Msun
    assert snap.sinks["mass"][0] == pytest.approx(1.0003, rel=1e-3)
    assert snap.sinks["r_acc"][0] == pytest.approx(1.496e13 / PC_CM, rel=1e-3)


def test_mhd_extras():
    snap = ct.open_snapshot(os.path.join(DIR, "mhd_00000.h5"))
    assert "poten" in snap.gas and "raw_Bxyz" in snap.gas
    assert snap.gas["raw_Bxyz"].shape == (4843, 3)


def _write_converter_layout(p, n=12, nsink=2, accreted=3, with_units=True):
    rng = np.random.default_rng(3)
    with h5py.File(p, "w") as f:
        hd = f.create_group("header")
        hd["ntypes"] = np.int32(8)
        hd["nparttot_i8"] = np.int64(n)
        hd["nptmass"] = np.int32(nsink)
        hd["massoftype"] = np.array([0.01] + [0.0] * 7)
        hd["hfact"] = 1.2
        hd["time"] = 2.0
        if with_units:
            hd["udist"] = PC_CM
            hd["umass"] = MSUN_G
            hd["utime"] = MYR_S
        pg = f.create_group("particles")
        pg["xyz"] = rng.normal(size=(n, 3))
        h = rng.uniform(0.1, 0.2, n).astype(np.float32)
        h[:accreted] *= -1
        pg["h"] = h
        pg["iorig_i8"] = np.arange(n, dtype=np.int64) + 100
        pg["vxyz"] = rng.normal(size=(n, 3))
        sg = f.create_group("sinks")
        if nsink:
            sg["xyz"] = rng.normal(size=(nsink, 3))
            sg["m"] = np.array([1.0, 2.0])[:nsink]
            sg["h"] = np.full(nsink, 0.05)
            sg["vxyz"] = np.zeros((nsink, 3))
    return p


def test_phantom2hdf5_layout(tmp_path):
    p = _write_converter_layout(str(tmp_path / "c_00001.h5"))
    snap = ct.open_snapshot(p)
    assert snap.format == "phantom-hdf5"
    np.testing.assert_array_equal(snap.gas["id"], np.arange(12) + 100)
    assert snap.gas["accreted"].sum() == 3
    assert np.all(snap.gas["h"] > 0)
    np.testing.assert_allclose(snap.gas["mass"], 0.01)
    np.testing.assert_allclose(snap.sinks["mass"], [1.0, 2.0])
    assert snap.time == pytest.approx(2.0)


def test_missing_units(tmp_path):
    import astropy.units as u
    p = _write_converter_layout(str(tmp_path / "c.h5"), with_units=False)
    with pytest.raises(SnapshotError, match="udist"):
        ct.open_snapshot(p)
    snap = ct.open_snapshot(p, units={"length": 1 * u.au, "mass": 1 * u.Msun,
                                      "time": 1 * u.yr})
    assert snap.time == pytest.approx(2e-6)


def test_length_mismatch(tmp_path):
    p = _write_converter_layout(str(tmp_path / "c.h5"))
    with h5py.File(p, "a") as f:
        del f["particles/h"]
        f["particles/h"] = np.ones(11, np.float32)
    with pytest.raises(SnapshotError, match="/particles/h"):
        read_phantom_hdf5(p)
    with h5py.File(p, "a") as f:
        del f["particles/h"]
        f["particles/h"] = np.ones(12, np.float32)
        f["header/nptmass"][...] = 3
    with pytest.raises(SnapshotError, match="nptmass"):
        read_phantom_hdf5(p)


def test_required_datasets(tmp_path):
    """Issue 17: h (and, in a full dump, vxyz) of the gas and m (and vxyz) of
    the sinks are required: a file without one is an error naming the file
    and dataset, never a snapshot without the column.  A small dump (file
    identifier ``ST:``) has no velocities."""
    import shutil
    src = os.path.join(TEST_DATA, "phantom-hdf5", "dustmixture_00000.h5")
    for where in ("particles/h", "particles/vxyz", "sinks/m", "sinks/vxyz"):
        p = tmp_path / f"{where.replace('/', '_')}.h5"
        shutil.copy(src, p)
        with h5py.File(p, "r+") as f:
            f.move(where, where + "_")           # a damaged name
        with pytest.raises(SnapshotError) as err:
            read_phantom_hdf5(p)
        assert str(p) in str(err.value) and f"/{where}" in str(err.value)
    p = tmp_path / "small.h5"
    shutil.copy(src, p)
    with h5py.File(p, "r+") as f:
        del f["particles/vxyz"], f["sinks/vxyz"], f["header/fileident"]
        f["header/fileident"] = np.bytes_("ST:Phantom:1.4.0 (hydro+1dust)")
    snap = read_phantom_hdf5(p)
    assert "vel" not in snap.gas and "vel" not in snap.sinks and len(snap.gas["h"]) == 1000
