"""SWIFT HDF5 snapshots, written with h5py following SWIFT's layout."""
import astropy.units as u
import h5py
import numpy as np
import pytest

import clustertrace as ct
from clustertrace.core.errors import SnapshotError
from clustertrace.io import detect_format

from dumpbuilders import MSUN_G, MYR_S, PC_CM

UL, UM, UT = 3.08567758e18, 1.98841e33, 3.15576e13 * 0.5


def _attrs(ds, eM, eL, et):
    ds.attrs["U_M exponent"] = np.array([eM], np.float32)
    ds.attrs["U_L exponent"] = np.array([eL], np.float32)
    ds.attrs["U_t exponent"] = np.array([et], np.float32)
    ds.attrs["U_I exponent"] = np.array([0.0], np.float32)
    ds.attrs["U_T exponent"] = np.array([0.0], np.float32)
    ds.attrs["a-scale exponent"] = np.array([0.0], np.float32)
    ds.attrs["h-scale exponent"] = np.array([0.0], np.float32)
    ds.attrs["Conversion factor to CGS (not including cosmological corrections)"] = \
        np.array([UM**eM * UL**eL * UT**et])


def write_swift(p, *, n=15, nsink=2, units=True, gamma=True, bad_cf=False):
    rng = np.random.default_rng(5)
    with h5py.File(p, "w") as f:
        hd = f.create_group("Header")
        hd.attrs["Code"] = np.bytes_("SWIFT")
        hd.attrs["Time"] = np.array([3.0])
        hd.attrs["NumPart_ThisFile"] = np.array([n, 0, 0, nsink, 0, 0, 0], np.int64)
        hd.attrs["Dimension"] = np.array([3], np.int32)
        c = f.create_group("Cosmology")
        c.attrs["Cosmological run"] = np.array([0], np.int32)
        for grp in (["Units", "InternalCodeUnits"] if units else []):
            g = f.create_group(grp)
            g.attrs["Unit mass in cgs (U_M)"] = np.array([UM])
            g.attrs["Unit length in cgs (U_L)"] = np.array([UL])
            g.attrs["Unit time in cgs (U_t)"] = np.array([UT])
            g.attrs["Unit current in cgs (U_I)"] = np.array([1.0])
            g.attrs["Unit temperature in cgs (U_T)"] = np.array([1.0])
        hs = f.create_group("HydroScheme")
        if gamma:
            hs.attrs["Kernel gamma"] = np.array([1.825742], np.float32)
        g = f.create_group("PartType0")
        for name, data, ex in (("Coordinates", rng.normal(size=(n, 3)), (0, 1, 0)),
                               ("Velocities", rng.normal(size=(n, 3)).astype(np.float32), (0, 1, -1)),
                               ("Masses", np.full(n, 0.01, np.float32), (1, 0, 0)),
                               ("SmoothingLengths", np.full(n, 0.1, np.float32), (0, 1, 0)),
                               ("Densities", np.full(n, 5.0, np.float32), (1, -3, 0)),
                               ("InternalEnergies", np.ones(n, np.float32), (0, 2, -2))):
            _attrs(g.create_dataset(name, data=data), *ex)
        g["ParticleIDs"] = np.arange(n, dtype=np.uint64) + 1
        if bad_cf:
            g["Masses"].attrs["Conversion factor to CGS (not including cosmological "
                              "corrections)"] = np.array([1.0])
        s = f.create_group("PartType3")
        for name, data, ex in (("Coordinates", rng.normal(size=(nsink, 3)), (0, 1, 0)),
                               ("Velocities", np.zeros((nsink, 3), np.float32), (0, 1, -1)),
                               ("Masses", np.ones(nsink, np.float32), (1, 0, 0)),
                               ("SmoothingLengths", np.full(nsink, 0.05, np.float32), (0, 1, 0))):
            _attrs(s.create_dataset(name, data=data), *ex)
        s["ParticleIDs"] = np.arange(nsink, dtype=np.uint64) + 100
    return p


def test_swift_units_and_h(tmp_path):
    p = write_swift(str(tmp_path / "snap_0003.hdf5"))
    assert detect_format(p) == "swift"
    snap = ct.open_snapshot(p)
    L, M, T = UL / PC_CM, UM / MSUN_G, UT / MYR_S
    assert snap.time == pytest.approx(3.0 * T)
    np.testing.assert_allclose(snap.gas["mass"], 0.01 * M, rtol=1e-6)
    np.testing.assert_allclose(snap.gas["h"], 1.825742 * 0.1 / 2 * L, rtol=1e-6)
    np.testing.assert_allclose(snap.gas["rho"], 5.0 * M / L**3, rtol=1e-6)
    np.testing.assert_allclose(snap.gas["u"], (L / T) ** 2, rtol=1e-6)
    assert len(snap.sinks) == 2
    np.testing.assert_array_equal(snap.sinks["id"], [100, 101])
    np.testing.assert_allclose(snap.sinks["mass"], M, rtol=1e-6)


def test_swift_not_read_as_gadget(tmp_path):
    p = write_swift(str(tmp_path / "s.hdf5"))
    from clustertrace.io.gadget import sniff
    assert not sniff(p)


def test_swift_missing_units_and_gamma(tmp_path):
    p = write_swift(str(tmp_path / "a.hdf5"), units=False)
    with pytest.raises(SnapshotError, match="/Units"):
        ct.open_snapshot(p)
    snap = ct.open_snapshot(p, units={"length": 1 * u.pc, "mass": 1 * u.Msun,
                                      "time": 1 * u.Myr})
    np.testing.assert_allclose(snap.gas["mass"], 0.01, rtol=1e-6)
    p = write_swift(str(tmp_path / "b.hdf5"), gamma=False)
    with pytest.raises(SnapshotError, match="Kernel gamma"):
        ct.open_snapshot(p)
    snap = ct.open_snapshot(p, kernel_gamma=2.0)
    np.testing.assert_allclose(snap.gas["h"], 0.1 * UL / PC_CM, rtol=1e-6)


def test_swift_conversion_factor_checked(tmp_path):
    p = write_swift(str(tmp_path / "a.hdf5"), bad_cf=True)
    with pytest.raises(SnapshotError, match="Conversion factor"):
        ct.open_snapshot(p)


@pytest.mark.parametrize("where", ["PartType0/Velocities", "PartType0/Masses",
                                   "PartType0/SmoothingLengths", "PartType3/Velocities",
                                   "PartType3/Masses"])
def test_swift_required_datasets(tmp_path, where):
    """Issue 17: a particle type without velocities or masses (gas: or
    smoothing lengths) is an error naming the dataset, not a missing column."""
    p = write_swift(tmp_path / "s.hdf5")
    with h5py.File(p, "r+") as f:
        f.move(where, where + "_x")
    with pytest.raises(SnapshotError) as err:
        ct.open_snapshot(p, format="swift")
    assert str(p) in str(err.value) and f"/{where}" in str(err.value)
