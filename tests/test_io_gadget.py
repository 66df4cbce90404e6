"""GADGET/GIZMO/AREPO HDF5: the real STARFORGE snapshot and synthetic files."""
import os

import astropy.units as u
import h5py
import numpy as np
import pytest

import clustertrace as ct
from clustertrace.core.errors import SnapshotError
from clustertrace.io import detect_format
from clustertrace.io.gadget import read_gadget

from conftest import TEST_DATA
from dumpbuilders import MSUN_G, MYR_S, PC_CM

STARFORGE = os.path.join(TEST_DATA, "gizmo", "snapshot_200_stars.hdf5")


def test_starforge_snapshot():
    assert detect_format(STARFORGE) == "gadget-hdf5"
    snap = ct.open_snapshot(STARFORGE)
    with h5py.File(STARFORGE, "r") as f:
        hd = dict(f["Header"].attrs)
        pos = f["PartType5/Coordinates"][...]
        m = f["PartType5/Masses"][...]
        vel = f["PartType5/Velocities"][...]
        age = f["PartType5/ProtoStellarAge"][...]
    L = hd["UnitLength_In_CGS"] / PC_CM
    V = hd["UnitVelocity_In_CGS"] / (PC_CM / MYR_S)
    T = L / V
    assert snap.meta["code"] == "GIZMO"
    assert len(snap.gas) == 0            # header counts 2,379,165 removed gas cells
    assert any("2379165" in n for n in snap.meta["notes"])
    s = snap.sinks
    assert len(s) == 18
    np.testing.assert_allclose(s["pos"], pos * L, rtol=1e-12)
    # STARFORGE units are pc, Msun, m/s: positions ~5 pc in a 10 pc box, not 5 kpc
    assert 4.0 < s["pos"].mean() < 6.0
    np.testing.assert_allclose(s["mass"], m * hd["UnitMass_In_CGS"] / MSUN_G, rtol=1e-6)
    assert s["mass"].sum() == pytest.approx(9.4358, rel=1e-4)
    np.testing.assert_allclose(s["vel"], vel * V, rtol=1e-6)
    assert np.median(np.linalg.norm(s["vel"], axis=1)) < 5     # ~km/s, in pc/Myr
    assert snap.time == pytest.approx(hd["Time"] * T, rel=1e-12)
    assert snap.time == pytest.approx(1.5613, rel=1e-4)          # Myr
    np.testing.assert_allclose(s["t_form"], age * T, rtol=1e-6)
    assert np.all(s["t_form"] < snap.time)
    assert len(np.unique(s["id"])) == 18


def _write(p, *, units=True, n=20, nsink=3, smoothing=True, mass_table=False, hub=1.0,
           comoving=None, gizmo_children=False, nfiles=1, ifile=0, total=None):
    rng = np.random.default_rng(ifile)
    with h5py.File(p, "w") as f:
        hd = f.create_group("Header")
        hd.attrs["NumPart_ThisFile"] = np.array([n, 0, 0, 0, 0, nsink], np.int32)
        tot = total if total is not None else [n, 0, 0, 0, 0, nsink]
        hd.attrs["NumPart_Total"] = np.array(tot, np.uint32)
        hd.attrs["NumPart_Total_HighWord"] = np.zeros(6, np.uint32)
        hd.attrs["MassTable"] = np.array([0.5 if mass_table else 0, 0, 0, 0, 0, 0])
        hd.attrs["Time"] = 2.0
        hd.attrs["Redshift"] = 0.0
        hd.attrs["HubbleParam"] = hub
        hd.attrs["NumFilesPerSnapshot"] = np.int32(nfiles)
        if comoving is not None:
            hd.attrs["ComovingIntegrationOn"] = np.int32(comoving)
        if units:
            hd.attrs["UnitLength_In_CGS"] = 3.085678e21      # kpc
            hd.attrs["UnitMass_In_CGS"] = 1.989e43           # 1e10 Msun
            hd.attrs["UnitVelocity_In_CGS"] = 1e5            # km/s
        g = f.create_group("PartType0")
        g["Coordinates"] = rng.normal(size=(n, 3))
        g["Velocities"] = rng.normal(size=(n, 3)).astype(np.float32)
        if not mass_table:
            g["Masses"] = np.full(n, 0.5, np.float32)
        g["ParticleIDs"] = np.arange(n, dtype=np.uint64) + 1 + 1000 * ifile
        if gizmo_children:
            g["ParticleIDs"][:2] = 999
            g["ParticleChildIDsNumber"] = np.array([0, 1] + [0] * (n - 2), np.uint32)
        g["Density"] = np.full(n, 2.0, np.float32)
        if smoothing:
            g["SmoothingLength"] = np.full(n, 0.4, np.float32)
        g["InternalEnergy"] = np.ones(n, np.float32)
        s = f.create_group("PartType5")
        s["Coordinates"] = rng.normal(size=(nsink, 3))
        s["Velocities"] = np.zeros((nsink, 3), np.float32)
        s["Masses"] = np.ones(nsink, np.float32)
        s["ParticleIDs"] = np.arange(nsink, dtype=np.uint64) + 10**6 + 1000 * ifile
        s["SinkRadius"] = np.full(nsink, 0.001, np.float32)
    return p


def test_synthetic_gadget_units(tmp_path):
    p = _write(str(tmp_path / "snapshot_000.hdf5"))
    snap = ct.open_snapshot(p)
    kpc = 3.085678e21 / PC_CM
    T = 3.085678e21 / 1e5 / MYR_S
    assert snap.format == "gadget-hdf5" and snap.meta["code"] == "GADGET"
    np.testing.assert_allclose(snap.gas["h"], 0.2 * kpc, rtol=1e-7)   # SmoothingLength/2
    np.testing.assert_allclose(snap.gas["mass"], 0.5 * 1.989e43 / MSUN_G, rtol=1e-7)
    assert snap.time == pytest.approx(2.0 * T)
    np.testing.assert_allclose(snap.sinks["r_acc"], 0.001 * kpc, rtol=1e-6)


def test_no_units_fails_loudly(tmp_path):
    p = _write(str(tmp_path / "s.hdf5"), units=False)
    with pytest.raises(SnapshotError, match="never assumes kpc"):
        ct.open_snapshot(p)
    snap = ct.open_snapshot(p, units={"length": 1 * u.pc, "mass": 1 * u.Msun,
                                      "velocity": 1 * u.m / u.s})
    assert snap.time == pytest.approx(2.0 * PC_CM / 100 / MYR_S)


def test_mass_table_and_arepo_h(tmp_path):
    p = _write(str(tmp_path / "s.hdf5"), mass_table=True, smoothing=False)
    snap = ct.open_snapshot(p)
    m = snap.gas["mass"]
    np.testing.assert_allclose(m, 0.5 * 1.989e43 / MSUN_G)
    rho = snap.gas["rho"]
    np.testing.assert_allclose(snap.gas["h"], 1.2 * (m / rho) ** (1 / 3))


def test_gizmo_child_ids(tmp_path):
    p = _write(str(tmp_path / "s.hdf5"), gizmo_children=True)
    ids = ct.open_snapshot(p).gas["id"]
    assert len(np.unique(ids)) == len(ids)
    assert ids[1] == 999 + 2**32


def test_cosmological_and_hubble(tmp_path):
    with pytest.raises(SnapshotError, match="comoving"):
        ct.open_snapshot(_write(str(tmp_path / "a.hdf5"), comoving=1))
    p = _write(str(tmp_path / "b.hdf5"), hub=0.7)
    with pytest.raises(SnapshotError, match="HubbleParam"):
        ct.open_snapshot(p)
    a = ct.open_snapshot(p, hubble_scaling=False)
    b = ct.open_snapshot(p, hubble_scaling=True)
    np.testing.assert_allclose(b.gas["mass"], a.gas["mass"] / 0.7)


def test_multi_file(tmp_path):
    tot = [40, 0, 0, 0, 0, 6]
    p0 = _write(str(tmp_path / "snap_005.0.hdf5"), nfiles=2, ifile=0, total=tot)
    _write(str(tmp_path / "snap_005.1.hdf5"), nfiles=2, ifile=1, total=tot)
    assert detect_format(p0) == "gadget-hdf5"
    assert detect_format(str(tmp_path / "snap_005.1.hdf5")) is None
    snap = ct.open_snapshot(p0)
    assert len(snap.gas) == 40 and len(snap.sinks) == 6
    assert len(np.unique(snap.gas["id"])) == 40
    os.remove(str(tmp_path / "snap_005.1.hdf5"))
    with pytest.raises(SnapshotError, match="missing"):
        ct.open_snapshot(p0)


def test_length_mismatch(tmp_path):
    p = _write(str(tmp_path / "s.hdf5"))
    with h5py.File(p, "a") as f:
        del f["PartType0/Density"]
        f["PartType0/Density"] = np.ones(19)
    with pytest.raises(SnapshotError, match="PartType0/Density"):
        ct.open_snapshot(p)
    with h5py.File(p, "a") as f:
        f["Header"].attrs["NumPart_ThisFile"] = np.array([21, 0, 0, 0, 0, 3], np.int32)
    with pytest.raises(SnapshotError, match="NumPart_ThisFile"):
        ct.open_snapshot(p)
