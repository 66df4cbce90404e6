"""Damaged names and datatypes (issue #17): a column the reader maps must not
disappear, or turn into other numbers, because one bit of its name or of its
datatype message flipped.  Each reader refuses such a file with an error
naming the file and the dataset or tag (clustertrace.io.names,
hdf5_header.check_types); every intact file still reads.

The damage is built into small files written by the test helpers (and the
STARFORGE file of tests/data), the same kinds the fuzz campaign
(benchmarks/fuzz_campaign.py) found dropping columns before these checks.
"""
import os
import shutil

import h5py
import numpy as np
import pytest

import clustertrace as ct
from clustertrace.core.errors import SnapshotError
from clustertrace.io.names import damaged_name, one_bit_apart

from conftest import TEST_DATA
from dumpbuilders import phantom_dump, phantom_truth
from test_io_gadget import _write as write_gadget
from test_io_swift import write_swift


def test_one_bit_apart_and_the_reasons():
    assert one_bit_apart("Density", "Dansity")          # 'e' 0x65, 'a' 0x61
    assert not one_bit_apart("Density", "Dcnsity")      # 0x65 ^ 0x63: two bits
    assert one_bit_apart("spinx", "sp)nx")              # 'i' 0x69, ')' 0x29
    assert one_bit_apart("x", "y") and not one_bit_apart("y", "z")   # 0x79 ^ 0x7a
    assert not one_bit_apart("h", "hh")
    known = {"Density", "maccreted"}
    assert damaged_name("Density", {"Density"}, known) is None
    assert damaged_name("Extra", {"Extra"}, known) is None           # unknown but clean
    assert "one bit away" in damaged_name("Eensity", {"Eensity"}, known)
    # the known name is present: its one-bit neighbour is another column
    assert damaged_name("Eensity", {"Eensity", "Density"}, known) is None
    assert "padding" in damaged_name("maccreted     (", {"maccreted     ("}, known)
    assert "printable" in damaged_name("\x07\x95nsity", {"\x07\x95nsity"}, known)


def _check_error(p, fmt, where):
    with pytest.raises(SnapshotError) as err:
        snap = ct.open_snapshot(p, format=fmt)
        for pset in (snap.gas, snap.sinks):
            for c in pset.columns:
                pset[c]
    msg = str(err.value)
    assert str(p) in msg and where in msg, msg


def _flip(data, old, new):
    assert data.count(old) >= 1
    return data.replace(old, new, 1)


@pytest.mark.parametrize("old,new,where", [
    (b"maccreted       ", b"maccreted      (", "maccreted"),     # flipped padding
    (b"hsoft           ", b"hsogt           ", "hsogt"),         # one bit in a tag
    (b"hfact           ", b"hfabt           ", "header tags"),   # rho would vanish
])
def test_phantom_native_damaged_tag_is_an_error(tmp_path, old, new, where):
    data = phantom_dump(phantom_truth(n=8, nsink=2))
    good = tmp_path / "dump_00000"
    good.write_bytes(data)
    snap = ct.open_snapshot(good, format="phantom")
    assert "mass_accreted" in snap.sinks.columns and "rho" in snap.gas.columns
    bad = tmp_path / "dump_00001"
    bad.write_bytes(_flip(data, old, new))
    _check_error(bad, "phantom", where)


def _moved(src, dst, name, new):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        f.move(name, new)
    return dst


@pytest.mark.parametrize("name,new", [("particles/divv", "particles/\x07\x95vv"),
                                      ("particles/divv", "particles/divw"),
                                      ("header/hfact", "header/hfacu"),
                                      ("sinks/maccreted", "sinks/maccretee")])
def test_phantom_hdf5_damaged_name_is_an_error(tmp_path, name, new):
    src = os.path.join(TEST_DATA, "phantom-hdf5", "dustseparate_00000.h5")
    with h5py.File(src, "r") as f:
        if name not in f:
            pytest.fail(f"{src} has no {name}: the test file changed")
    p = _moved(src, tmp_path / "d_00001.h5", name, new)
    _check_error(p, "phantom-hdf5", new.split("/")[0])


@pytest.mark.parametrize("name,new", [("PartType5/Potential", "PartType5/Potentiam"),
                                      ("PartType5/ProtoStellarAge",
                                       "PartType5/\x07\x95otoStellarAge")])
def test_gizmo_damaged_name_is_an_error(tmp_path, name, new):
    src = os.path.join(TEST_DATA, "gizmo", "snapshot_200_stars.hdf5")
    p = _moved(src, tmp_path / "snapshot_201_stars.hdf5", name, new)
    _check_error(p, "gadget-hdf5", "PartType5")


@pytest.mark.parametrize("name,new", [("PartType0/Densities", "PartType0/Densitieq"),
                                      ("PartType3/ParticleIDs", "PartType3/\x01articleIDs")])
def test_swift_damaged_name_is_an_error(tmp_path, name, new):
    src = tmp_path / "snap_0000.hdf5"
    write_swift(src, n=20, nsink=2)
    ct.open_snapshot(src, format="swift").gas["rho"]
    p = _moved(src, tmp_path / "snap_0001.hdf5", name, new)
    _check_error(p, "swift", name.split("/")[0])


def _retype(p, name, tid):
    """Replace dataset ``name`` by the same values stored with datatype ``tid``."""
    with h5py.File(p, "r+") as f:
        data = f[name][()]
        del f[name]
        space = h5py.h5s.create_simple(data.shape)
        dsid = h5py.h5d.create(f.id, name.encode(), tid, space)
        dsid.write(h5py.h5s.ALL, h5py.h5s.ALL, data.astype(np.float64))


def test_damaged_float_datatype_is_an_error(tmp_path):
    # a flipped bit in a datatype message: HDF5 converts any float layout it
    # describes, so the column would silently read as other numbers
    p = tmp_path / "snapshot_000.hdf5"
    write_gadget(p, n=30, nsink=2)
    ref = ct.open_snapshot(p, format="gadget-hdf5").gas["vel"]
    tid = h5py.h5t.IEEE_F64LE.copy()
    tid.set_ebias(1022)
    _retype(p, "PartType0/Velocities", tid)
    _check_error(p, "gadget-hdf5", "PartType0/Velocities")
    # one column of the other byte order than the rest of its group
    q = tmp_path / "snapshot_001.hdf5"
    write_gadget(q, n=30, nsink=2)
    _retype(q, "PartType0/Velocities", h5py.h5t.IEEE_F64BE.copy())
    _check_error(q, "gadget-hdf5", "PartType0/Velocities")
    # a file of all one (other) byte order is fine
    r = tmp_path / "snapshot_002.hdf5"
    write_gadget(r, n=30, nsink=2)
    with h5py.File(r, "r+") as f:
        for g in ("PartType0", "PartType5"):
            for k in list(f[g]):
                data = f[g][k][()]
                del f[g][k]
                f[g].create_dataset(k, data=data.astype(data.dtype.newbyteorder(">")))
    np.testing.assert_allclose(ct.open_snapshot(r, format="gadget-hdf5").gas["vel"], ref)


def test_member_that_cannot_be_opened_is_an_error(tmp_path):
    # h5py's get() answers None for a linked object that does not open (a
    # damaged object header; here a dangling link takes the same path), and
    # the GIZMO reader would read the type as removed from the file: 0 gas
    p = tmp_path / "snapshot_000.hdf5"
    write_gadget(p, n=30, nsink=2)
    with h5py.File(p, "r+") as f:
        del f["PartType0"]
        f["PartType0"] = h5py.SoftLink("/nowhere")
    _check_error(p, "gadget-hdf5", "/PartType0")


def test_named_datatype_in_place_of_a_column_is_an_error(tmp_path):
    # a flipped object-header type turned SWIFT's Densities into a named
    # datatype in the campaign: rho vanished
    p = tmp_path / "snap_0000.hdf5"
    write_swift(p, n=20, nsink=2)
    with h5py.File(p, "r+") as f:
        del f["PartType0/Densities"]
        f["PartType0/Densities"] = np.dtype("f8")
    _check_error(p, "swift", "/PartType0/Densities")


def _chunk_key_flipped(p):
    """Flip bit 2 of the row offset in the first chunk key of the file's
    (only) chunk B-tree, by HDF5's version-1 B-tree layout (signature TREE,
    type 1, a 24-byte node header with 8-byte addresses; a key is the chunk
    size (4 bytes), the filter mask (4) and the chunk's offsets (8 each)):
    the key then says row 4, and no chunk is found at row 0."""
    data = bytearray(p.read_bytes())
    at = [i for i in range(len(data) - 5) if data[i:i + 4] == b"TREE" and data[i + 4] == 1]
    assert len(at) == 1, at
    data[at[0] + 24 + 8] ^= 0x04
    p.write_bytes(bytes(data))


def test_chunk_hdf5_cannot_find_is_an_error(tmp_path):
    # found by the fuzz campaign in the STARFORGE and Phantom HDF5 files: the
    # index still counts the chunk, the read finds none and returns zeros
    p = tmp_path / "snapshot_000.hdf5"
    write_gadget(p, n=30, nsink=2)
    with h5py.File(p, "r+", libver="earliest") as f:
        m = f["PartType5/Masses"][()]
        del f["PartType5/Masses"]
        f.create_dataset("PartType5/Masses", data=m, chunks=(2,))
    q = tmp_path / "snapshot_001.hdf5"
    shutil.copy(p, q)
    np.testing.assert_array_equal(ct.open_snapshot(p, format="gadget-hdf5").sinks["mass"] > 0,
                                  True)
    _chunk_key_flipped(q)
    with h5py.File(q, "r") as f:          # what HDF5 alone does with it
        assert not f["PartType5/Masses"][()].any()
    _check_error(q, "gadget-hdf5", "/PartType5/Masses")
