"""sphNG dumps (2010-2015 layout), built byte by byte: no real file is available."""
import numpy as np
import pytest

import clustertrace as ct
from clustertrace.core.errors import FormatError, SnapshotError
from clustertrace.io import detect_format
from clustertrace.io.sphng import read_sphng

from dumpbuilders import MSUN_G, MYR_S, PC_CM, sphng_dump, sphng_truth


def write(tmp_path, data, name="SNAP001"):
    p = tmp_path / name
    p.write_bytes(data)
    return str(p)


def check(snap, t, *, small=False, rtol=1e-12):
    L = t["udist"] / PC_CM
    M = t["umass"] / MSUN_G
    V = L / (t["utime"] / MYR_S)
    assert snap.format == "sphng"
    assert snap.time == pytest.approx(t["gt"] * t["utime"] / MYR_S, rel=1e-12)
    gas = np.nonzero(t["iphase"] != 1)[0]
    rows = t["sink_rows"]
    g, s = snap.gas, snap.sinks
    assert len(g) == t["n"] and len(s) == t["nsink"]
    np.testing.assert_array_equal(g["id"], t["iunique"][gas])
    np.testing.assert_array_equal(s["id"], t["iunique"][rows])
    np.testing.assert_allclose(g["pos"][:, 1], t["y"][gas] * L, rtol=rtol)
    np.testing.assert_allclose(s["pos"][:, 2], t["z"][rows] * L, rtol=rtol)
    np.testing.assert_allclose(g["h"], t["h"][gas] * L, rtol=max(rtol, 1e-7 if small else 0))
    np.testing.assert_allclose(s["r_acc"], t["h"][rows] * L, rtol=max(rtol, 1e-7 if small else 0))
    np.testing.assert_allclose(s["mass"], t["m"][rows] * M, rtol=rtol)
    np.testing.assert_allclose(g["mass"], t["m"][gas] * M, rtol=rtol)
    np.testing.assert_allclose(g["rho"], t["rho"][gas] * M / L**3, rtol=1e-7)
    np.testing.assert_array_equal(g["accreted"], t["iphase"][gas] < 0)
    assert g["accreted"].sum() == 2
    if not small:
        np.testing.assert_allclose(g["vel"][:, 0], t["vx"][gas] * V, rtol=rtol)
        np.testing.assert_allclose(s["spin"][:, 0], t["spinx"] * M * L**2 / (t["utime"] / MYR_S),
                                   rtol=rtol)


@pytest.mark.parametrize("tagged", [False, True], ids=["untagged2013", "tagged2015"])
@pytest.mark.parametrize("E", ["<", ">"])
@pytest.mark.parametrize("sizes", [(4, 8), (8, 8), (4, 4)], ids=["i4r8", "i8r8", "i4r4"])
def test_full_dump_variants(tmp_path, tagged, E, sizes):
    t = sphng_truth()
    p = write(tmp_path, sphng_dump(t, E=E, int_size=sizes[0], real_size=sizes[1],
                                   tagged=tagged))
    assert detect_format(p) == "sphng"
    snap = ct.open_snapshot(p)
    assert snap.meta["tagged"] == tagged
    check(snap, t, rtol=1e-6 if sizes[1] == 4 else 1e-12)


@pytest.mark.parametrize("tagged", [False, True])
def test_small_dump(tmp_path, tagged):
    t = sphng_truth()
    snap = read_sphng(write(tmp_path, sphng_dump(t, small=True, tagged=tagged)))
    assert not snap.meta["full_dump"] and "vel" not in snap.gas
    check(snap, t, small=True, rtol=1e-6)


@pytest.mark.parametrize("nblocks", [2, 3])
def test_mpi_blocks_listpm_per_block(tmp_path, nblocks):
    t = sphng_truth(n=40, nsink=4)
    snap = read_sphng(write(tmp_path, sphng_dump(t, nblocks=nblocks)))
    assert snap.meta["nblocks"] == nblocks
    check(snap, t)


def test_8byte_markers(tmp_path):
    t = sphng_truth()
    check(read_sphng(write(tmp_path, sphng_dump(t, marker=8))), t)


def test_phantom_magic_tagged(tmp_path):
    t = sphng_truth()
    check(read_sphng(write(tmp_path, sphng_dump(t, tagged=True, old_magic=False))), t)


def test_no_sinks(tmp_path):
    t = sphng_truth(nsink=0)
    snap = read_sphng(write(tmp_path, sphng_dump(t)))
    assert len(snap.sinks) == 0 and len(snap.gas) == t["n"]


def test_listpm_pointing_at_gas(tmp_path):
    t = sphng_truth()
    t["iphase"][t["sink_rows"][0]] = 0          # listpm still lists it
    with pytest.raises(SnapshotError, match="iphase 1-9"):
        read_sphng(write(tmp_path, sphng_dump(t)))


def test_ids_beyond_iuniquemax(tmp_path):
    t = sphng_truth()
    t["iunique"][3] = 10**6
    snap = read_sphng(write(tmp_path, sphng_dump(t)))
    with pytest.raises(SnapshotError, match="iuniquemax"):
        snap.gas["id"]


def test_repeated_ids(tmp_path):
    t = sphng_truth()
    gas = np.nonzero(t["iphase"] != 1)[0]
    t["iunique"][gas[1]] = t["iunique"][gas[0]]
    snap = read_sphng(write(tmp_path, sphng_dump(t)))
    with pytest.raises(SnapshotError, match="repeated"):
        snap.gas["id"]


def test_truncated(tmp_path):
    data = sphng_dump(sphng_truth())
    p = write(tmp_path, data[:-5])
    with pytest.raises(SnapshotError, match="truncated"):
        read_sphng(p)


def test_missing_units(tmp_path):
    import astropy.units as u
    t = sphng_truth()
    data = sphng_dump(t)
    # no float64 header section: rebuild without it
    import dumpbuilders as db
    orig = db.build_dump

    def no_units(ident, header, blocks, **kw):
        header = dict(header)
        header.pop(8)
        return orig(ident, header, blocks, **kw)
    db.build_dump = no_units
    try:
        data = sphng_dump(t)
    finally:
        db.build_dump = orig
    p = write(tmp_path, data)
    with pytest.raises(SnapshotError, match="udist"):
        read_sphng(p)
    snap = read_sphng(p, units={"length": 1e16 * u.cm, "mass": 1 * u.Msun, "time": 1e12 * u.s})
    check(snap, t)


def test_phantom_file_refused(tmp_path):
    from dumpbuilders import phantom_dump, phantom_truth
    with pytest.raises(FormatError, match="phantom"):
        read_sphng(write(tmp_path, phantom_dump(phantom_truth())))
