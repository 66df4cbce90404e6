"""String attributes of our format (issue 17): written fixed-length, so that
no global heap is involved; older files with variable-length strings still
read, and a damaged global heap in one of them is an error, not a hang."""
import json
import os
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pandas as pd
import pytest
from h5py import h5a, h5t

import clustertrace as ct
from clustertrace.core.snapshot import ACCRETION_COLUMNS, SCHEMAS, EventLog
from clustertrace.io import ctformat

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _snapshot():
    rng = np.random.default_rng(5)
    snap = ct.Snapshot(1.5, gas={"id": np.arange(1, 41), "pos": rng.random((40, 3)),
                                 "vel": rng.random((40, 3)), "mass": np.full(40, 0.1),
                                 "h": np.full(40, 0.2)},
                       sinks={"id": np.array([7, 9]), "pos": rng.random((2, 3)),
                              "mass": np.array([1.0, 2.0])},
                       meta={"code": "test", "note": "µ-less ascii and ü"})
    acc = pd.DataFrame({c: rng.random(3) for c in ACCRETION_COLUMNS})
    acc["gas_id"] = np.array([41, 42, 43])
    acc["sink_id"] = np.array([7, 7, 9])
    return snap, EventLog(accretion=acc, t_start=1.0, t_end=1.5)


def write_vlen_file(path, snap, events, *, libver="earliest", extra_attrs=0):
    """A file as `write_snapshot` wrote it before issue 17: every string
    attribute a variable-length string (h5py's default for ``str``)."""
    with h5py.File(path, "w", libver=(libver, "latest")) as f:
        f.attrs["format"] = "clustertrace"
        f.attrs["format_version"] = 1
        f.attrs["time"] = snap.time
        f.attrs["time_unit"] = "Myr"
        f.attrs["meta_json"] = json.dumps(snap.meta)
        f.attrs["events_since"] = events.t_start
        for k in range(extra_attrs):
            f.attrs[f"extra_{k}"] = f"value {k}"
        for kind in ("gas", "sinks"):
            pset = getattr(snap, kind)
            g = f.create_group(kind)
            g.attrs["count"] = len(pset)
            for name in pset.columns:
                ds = g.create_dataset(name, data=pset[name])
                unit = SCHEMAS[kind][name][2]
                ds.attrs["unit"] = "" if unit is None else unit.to_string()
        acc = f.create_group("events/accretion")
        a = events.accretion
        acc["gas_id"] = a["gas_id"].to_numpy(np.int64)
        acc["sink_id"] = a["sink_id"].to_numpy(np.int64)
        for name, cols, unit in (("time", ["time"], "Myr"), ("pos", ["x", "y", "z"], "pc"),
                                 ("vel", ["vx", "vy", "vz"], "pc / Myr"),
                                 ("mass", ["mass"], "solMass")):
            data = a[cols].to_numpy(np.float64)
            acc[name] = data[:, 0] if len(cols) == 1 else data
            acc[name].attrs["unit"] = unit
        cre = f.create_group("events/sink_creation")
        for name in ("sink_id", "protosink_id", "member_ids"):
            cre[name] = np.zeros(0, np.int64)
        cre["time"] = np.zeros(0)
        cre["time"].attrs["unit"] = "Myr"
        cre["member_offsets"] = np.zeros(1, np.int64)


def _is_vlen(oid, name):
    return h5a.open(oid, name.encode()).get_type().is_variable_str()


def _same(a, b):
    assert a.time == b.time and a.meta == b.meta and a.units == b.units
    for kind in ("gas", "sinks"):
        pa, pb = getattr(a, kind), getattr(b, kind)
        assert pa.columns == pb.columns
        for name in pa.columns:
            np.testing.assert_array_equal(pa[name], pb[name])
    pd.testing.assert_frame_equal(a.events.accretion, b.events.accretion)


def test_new_files_store_fixed_length_strings(tmp_path):
    snap, ev = _snapshot()
    p = tmp_path / "new.h5"
    ct.write_snapshot(p, snap, events=ev)
    with h5py.File(p, "r") as f:
        for name in ("format", "time_unit", "meta_json"):
            t = h5a.open(f.id, name.encode()).get_type()
            assert t.get_class() == h5t.STRING and not t.is_variable_str(), name
        for oid in (f["gas/pos"].id, f["gas/id"].id, f["events/accretion/vel"].id):
            assert not _is_vlen(oid, "unit")
        assert f["gas/id"].attrs["unit"] == b"" and f["gas/vel"].attrs["unit"] == b"pc / Myr"
    assert b"GCOL" not in p.read_bytes()     # no global heap at all
    back = ct.open_snapshot(p)
    assert back.meta == snap.meta and back.units["gas/vel"] == "pc / Myr"


@pytest.mark.parametrize("libver,extra", [("earliest", 0), ("latest", 0), ("latest", 12)])
def test_older_files_with_vlen_strings_still_read(tmp_path, libver, extra):
    """Files written before the change (h5py's variable-length strings; also
    with new-style object headers, and with more attributes than fit in the
    header, i.e. dense attribute storage) read as a new file does."""
    snap, ev = _snapshot()
    (tmp_path / "run").mkdir()
    old, new = tmp_path / "run" / "old_00001.h5", tmp_path / "new.h5"
    write_vlen_file(old, snap, ev, libver=libver, extra_attrs=extra)
    ct.write_snapshot(new, snap, events=ev)
    with h5py.File(old, "r") as f:
        assert _is_vlen(f.id, "format") and _is_vlen(f["gas/pos"].id, "unit")
        assert len(f.attrs) == 6 + extra
    assert ctformat.sniff(str(old))
    entry = ctformat.index(str(old))       # the cheap path of open_series
    assert (entry.time, entry.n_gas, entry.n_sinks, entry.has_events) == (1.5, 40, 2, True)
    _same(ct.open_snapshot(old), ct.open_snapshot(new))
    series = ct.open_series(str(tmp_path / "run"))
    assert series.paths == [str(old)] and series.times[0] == 1.5


def _zero_heap_object(data, text):
    """``data`` with the header of the global heap object holding ``text``
    zeroed (index 0, size 0): what made HDF5 loop forever."""
    b = bytearray(data)
    c = b.index(b"GCOL")
    p = c + 16
    while True:
        idx = int.from_bytes(b[p:p + 2], "little")
        size = int.from_bytes(b[p + 8:p + 16], "little")
        assert idx != 0, "object not found"
        if bytes(b[p + 16:p + 16 + size]) == text:
            b[p:p + 16] = bytes(16)
            return bytes(b)
        p += 16 + (size + 7) // 8 * 8


_CHILD = textwrap.dedent("""
    import sys
    import clustertrace as ct
    from clustertrace.io import ctformat
    from clustertrace.core.errors import SnapshotError
    path, folder = sys.argv[1], sys.argv[2]
    print("sniff", ctformat.sniff(path), flush=True)
    for what, call in (("open", lambda: ct.open_snapshot(path)),
                       ("forced", lambda: ct.open_snapshot(path, format="clustertrace")),
                       ("series", lambda: ct.open_series(folder))):
        try:
            call()
            print(what, "opened", flush=True)
        except SnapshotError as exc:
            print(what, type(exc).__name__, exc, flush=True)
""")


def test_damaged_global_heap_is_an_error_not_a_hang(tmp_path):
    """The issue-17 hang: 16 zeroed bytes at the heap object of the root
    attribute ``format`` of an older file.  Sniffing, opening (detected and
    forced) and opening the folder as a series give a FormatError naming the
    file and the attribute; run in a subprocess, so that a regression fails
    at the timeout instead of hanging the suite."""
    snap, ev = _snapshot()
    good = tmp_path / "good.h5"
    write_vlen_file(good, snap, ev)
    folder = tmp_path / "run"
    folder.mkdir()
    bad = folder / "snap_00001.h5"
    bad.write_bytes(_zero_heap_object(good.read_bytes(), b"clustertrace"))
    ct.write_snapshot(folder / "snap_00000.h5", ct.Snapshot(1.0, gas=snap.gas))
    try:
        out = subprocess.run([sys.executable, "-c", _CHILD, str(bad), str(folder)],
                             capture_output=True, text=True, timeout=60, cwd=REPO)
    except subprocess.TimeoutExpired:
        pytest.fail("reading the damaged global heap hung (issue 17)")
    assert out.returncode == 0, out.stderr
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    assert lines["sniff"] == "False"
    for what in ("open", "forced"):
        assert lines[what].startswith("FormatError"), lines[what]
        assert str(bad) in lines[what] and "/.attrs['format']" in lines[what]
        assert "global heap" in lines[what]
    # a member of the folder (it follows the numbering of snap_00000.h5):
    # listed as damaged with the reader's reason, not left out
    assert lines["series"].startswith("SnapshotError"), lines["series"]
    assert "snap_00001.h5: as clustertrace: /.attrs['format']" in lines["series"]


def test_damaged_heap_of_a_unit_attribute(tmp_path):
    """The same damage at a column's unit string: an error naming the
    dataset's unit attribute when the snapshot is opened."""
    snap, ev = _snapshot()
    good = tmp_path / "good.h5"
    write_vlen_file(good, snap, ev)
    bad = tmp_path / "bad.h5"
    bad.write_bytes(_zero_heap_object(good.read_bytes(), b"pc / Myr"))
    code = ("import sys, clustertrace as ct\n"
            "try:\n    ct.open_snapshot(sys.argv[1], format='clustertrace')\n"
            "except ct.SnapshotError as e:\n    print(e)\n")
    try:
        out = subprocess.run([sys.executable, "-c", code, str(bad)], capture_output=True,
                             text=True, timeout=60, cwd=REPO)
    except subprocess.TimeoutExpired:
        pytest.fail("reading the damaged global heap hung (issue 17)")
    assert str(bad) in out.stdout and "global heap" in out.stdout, out.stdout + out.stderr
    assert ".attrs['" in out.stdout


def test_heap_check_refuses_what_hdf5_would_loop_on(tmp_path):
    """`hdf5_vlen.check_collection` directly: a good collection lists its
    objects; a zeroed object header, an overrunning size and a bad
    signature are `Damaged`."""
    from clustertrace.io import hdf5_vlen
    snap, ev = _snapshot()
    p = tmp_path / "v.h5"
    write_vlen_file(p, snap, ev)
    data = p.read_bytes()
    c = data.index(b"GCOL")
    fh = hdf5_vlen._File(str(p))
    try:
        objs = hdf5_vlen.check_collection(fh, c, 8)
    finally:
        fh.close()
    texts = {data[o:o + n] for o, n in objs.values()}
    assert {b"clustertrace", b"Myr", b"pc / Myr", b"solMass"} <= texts

    def damaged(mutate):
        b = bytearray(data)
        mutate(b)
        q = tmp_path / "d.h5"
        q.write_bytes(bytes(b))
        fh = hdf5_vlen._File(str(q))
        try:
            with pytest.raises(hdf5_vlen.Damaged) as err:
                hdf5_vlen.check_collection(fh, c, 8)
        finally:
            fh.close()
        return str(err.value)

    first = c + 16
    assert "index 0 and size 0" in damaged(lambda b: b.__setitem__(
        slice(first, first + 16), bytes(16)))
    assert "runs past" in damaged(lambda b: b.__setitem__(
        slice(first + 8, first + 16), (10**6).to_bytes(8, "little")))
    assert "signature" in damaged(lambda b: b.__setitem__(slice(c, c + 4), b"GCOX"))
