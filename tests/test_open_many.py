"""open_series on many small files (issue 16, "Scale"): what it reads of each
file (`SeriesEntry`) equals opening the file alone; mixed and odd folders keep
the rules they had.  No timing here: benchmarks/bench_open_series.py."""
import importlib.util
import os
import shutil

import h5py
import numpy as np
import pytest

import clustertrace as ct
import clustertrace.core.snapshot  # noqa: F401  (ct.core.snapshot below)
from clustertrace.io import detect_format, formats
from clustertrace.io.registry import claims_first
from clustertrace.summary import describe_series
from workflows.cli import main

from conftest import REPO, SHARED_DATA, TEST_DATA
from dumpbuilders import phantom_dump, phantom_truth, sphng_dump, sphng_truth

STARFORGE = os.path.join(TEST_DATA, "gizmo", "snapshot_200_stars.hdf5")


def _bench():
    spec = importlib.util.spec_from_file_location(
        "bench_open_series", os.path.join(REPO, "benchmarks", "bench_open_series.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


BENCH = _bench()


def _write_ours(folder, n):
    """``n`` files of our format: three written by `write_snapshot` (5, 6, 7
    sinks), copied in turn with the root ``time`` changed per copy (h5py)."""
    os.makedirs(folder)
    templates, _ = BENCH.write_ours(os.path.join(folder, "..", "templates"), 3,
                                    n_gas=30, n_sinks=5)
    paths, times = [], []
    for k in range(n):
        p = os.path.join(folder, f"snap_{k:05d}.h5")
        shutil.copyfile(templates[k % 3], p)
        t = round(0.001 * (k + 1), 6)
        with h5py.File(p, "r+") as f:
            f.attrs["time"] = t
        paths.append(p)
        times.append(t)
    return paths, times


@pytest.fixture(scope="module")
def many(tmp_path_factory):
    """300 files of our format and 300 STARFORGE copies, each in its own folder."""
    root = tmp_path_factory.mktemp("many")
    ours = _write_ours(str(root / "ours"), 300)
    gizmo = BENCH.write_gizmo(str(root / "gizmo"), 300, source=STARFORGE)
    return {"ours": (str(root / "ours"), *ours), "gizmo": (str(root / "gizmo"), *gizmo)}


def _alone(path, format=None):
    return ct.open_snapshot(path, format=format)


def _check_against_alone(series, paths):
    assert sorted(series.paths) == sorted(paths)
    assert np.all(np.diff(series.times) > 0)
    for i, p in enumerate(series.paths):
        e = series.entries[i]
        if i % 10 == 0:      # the format each file alone is detected as
            assert detect_format(p) == e.format
        snap = _alone(p, e.format)
        assert e.path == p and e.format == snap.format
        assert series.times[i] == e.time == snap.time          # exactly
        assert e.n_gas == len(snap.gas) and e.n_sinks == len(snap.sinks)
        assert e.has_events == snap.has_events


@pytest.fixture(scope="module")
def series_of(many):
    return {kind: ct.open_series(many[kind][0]) for kind in many}


@pytest.mark.parametrize("kind", ["ours", "gizmo"])
def test_many_files_open_as_one_series(many, series_of, kind):
    folder, paths, _ = many[kind]
    series = series_of[kind]
    assert len(series) == 300
    _check_against_alone(series, paths)
    # series[i] opens file i in full, as before
    s = series[123]
    assert s.path == series.paths[123] and s.time == series.times[123]
    assert len(s.sinks) == series.entries[123].n_sinks
    assert s.sinks["pos"].shape == (len(s.sinks), 3)
    # a slice keeps the entries of its files
    part = series[10:20]
    assert part.entries == series.entries[10:20]


def test_times_and_counts_are_the_written_ones(many, series_of):
    folder, paths, times = many["ours"]
    series = series_of["ours"]
    np.testing.assert_array_equal(series.times, times)
    assert [e.n_sinks for e in series.entries] == [5 + k % 3 for k in range(300)]
    assert {e.n_gas for e in series.entries} == {30}
    folder, paths, raw = many["gizmo"]
    series = series_of["gizmo"]
    myr = _alone(paths[0]).time / raw[0]
    np.testing.assert_allclose(series.times, np.asarray(raw) * myr, rtol=1e-14)
    assert {e.n_sinks for e in series.entries} == {18}
    assert {e.n_gas for e in series.entries} == {0}   # gas removed, header counts 2.4e6


@pytest.mark.parametrize("kind", ["ours", "gizmo"])
def test_glob_list_and_format_argument_agree(many, series_of, kind):
    folder, paths, _ = many[kind]
    ref = series_of[kind]
    fmt = "clustertrace" if kind == "ours" else "gadget-hdf5"
    other = ct.open_series(folder, format=fmt)
    assert other.entries == ref.entries
    np.testing.assert_array_equal(other.times, ref.times)
    first = ref[:100]                    # files 0 to 99 (times increase with the name)
    pattern = os.path.join(folder, "snap_000*" if kind == "ours" else "snapshot_00*")
    for other in (ct.open_series(pattern), ct.open_series(list(reversed(paths[:100])))):
        assert other.paths == first.paths and other.entries == first.entries
        np.testing.assert_array_equal(other.times, first.times)


def _copy(src, dst):
    shutil.copyfile(src, dst)
    return str(dst)


def test_mixed_folder_opens_each_file_with_its_own_reader(many, tmp_path):
    """The rule before: a folder of several formats gives a series of all of
    them, each file opened by the reader that recognises it; files no reader
    recognises (logs, notes, a damaged file) are passed over."""
    ours, gizmo = many["ours"][1], many["gizmo"][1]
    names = [_copy(p, tmp_path / f"a{k:03d}.h5") for k, p in enumerate(ours[:20])]
    names.append(_copy(gizmo[0], tmp_path / "a005x.hdf5"))      # one of another kind
    names += [_copy(p, tmp_path / f"b{k:03d}.hdf5") for k, p in enumerate(gizmo[1:11])]
    (tmp_path / "a010_notes.txt").write_text("not a snapshot")
    with open(ours[25], "rb") as fh:                            # truncated copy
        (tmp_path / "a011_cut.h5").write_bytes(fh.read()[:3000])
    dump = tmp_path / "a012_dump"
    dump.write_bytes(phantom_dump(phantom_truth(n=8, nsink=2)))
    series = ct.open_series(tmp_path)
    recognised = sorted(str(tmp_path / f) for f in os.listdir(tmp_path)
                        if detect_format(str(tmp_path / f)) is not None)
    assert str(dump) in recognised and str(tmp_path / "a011_cut.h5") not in recognised
    _check_against_alone(series, recognised)
    assert {e.format for e in series.entries} == {"clustertrace", "gadget-hdf5", "phantom"}
    # opening any of them goes to its own reader
    assert {series[i].format for i in range(len(series))} == \
        {"clustertrace", "gadget-hdf5", "phantom"}
    # a list or pattern naming the truncated file (or the notes) raises, naming
    # it with its reason (one error listing every unreadable member: #17)
    for bad in ("a011_cut.h5", "a010_notes.txt"):
        with pytest.raises(ct.SnapshotError, match=bad + ".*known format"):
            ct.open_series(names[:3] + [str(tmp_path / bad)])
    with pytest.raises(ct.SnapshotError, match="a011_cut.h5"):
        ct.open_series(str(tmp_path / "a011*"))
    # with format= given every file must be of it, as before
    with pytest.raises(ct.SnapshotError, match="a005x.hdf5"):
        ct.open_series(tmp_path, format="clustertrace")


def test_damaged_files_of_the_format(many, tmp_path):
    """A file that is ours but whose time cannot be read raises at open_series,
    naming it; one whose columns are damaged is in the series, and raises,
    naming it, when it is opened (the header of every file is read then)."""
    src = many["ours"][1]
    paths = [_copy(p, tmp_path / os.path.basename(p)) for p in src[:30]]
    with h5py.File(paths[7], "r+") as f:
        del f["sinks/mass"].attrs["unit"]
    series = ct.open_series(tmp_path)
    assert len(series) == 30 and series.paths[7] == paths[7]
    with pytest.raises(ct.SnapshotError, match=os.path.basename(paths[7])
                       + r".*/sinks/mass.attrs\['unit'\]: expected a unit attribute"):
        series[7]
    with h5py.File(paths[12], "r+") as f:
        f.attrs["time_unit"] = "parsec"      # not a time
    with pytest.raises(ct.SnapshotError, match=os.path.basename(paths[12])
                       + r".*time_unit.*convertible"):
        ct.open_series(tmp_path)
    with h5py.File(paths[12], "r+") as f:
        f.attrs["time_unit"] = "Myr"
        f.attrs["format_version"] = 2
    with pytest.raises(ct.SnapshotError, match=os.path.basename(paths[12])
                       + r".*format_version"):
        ct.open_series(tmp_path)
    with h5py.File(paths[12], "r+") as f:
        f.attrs["format_version"] = 1
        f.attrs["time"] = f.attrs["time"] * 1.0    # still a float: fine
        del f["gas"].attrs["count"]                # no count: read from the datasets
    series = ct.open_series(tmp_path)
    assert series.entries[12].n_gas == len(ct.open_snapshot(paths[12]).gas) == 30


def _gadget(p, *, t=2.0, units="header", hub=1.0, nsink=3, n=20, nfiles=1):
    with h5py.File(p, "w") as f:
        hd = f.create_group("Header")
        hd.attrs["NumPart_ThisFile"] = np.array([n, 0, 0, 0, nsink, nsink], np.int32)
        hd.attrs["NumPart_Total"] = np.array([n, 0, 0, 0, nsink, nsink], np.uint32)
        hd.attrs["MassTable"] = np.zeros(6)
        hd.attrs["Time"] = np.float32(t)
        hd.attrs["Redshift"] = 0.0
        hd.attrs["HubbleParam"] = hub
        hd.attrs["NumFilesPerSnapshot"] = np.int32(nfiles)
        vals = (3.085678e21, 1.989e43, 1e5)
        if units == "header":
            for k, v in zip(("UnitLength_In_CGS", "UnitMass_In_CGS", "UnitVelocity_In_CGS"),
                            vals):
                hd.attrs[k] = v
        elif units in ("Units", "Parameters"):
            g = f.create_group(units)
            for k, v in zip(("UnitLength_in_cm", "UnitMass_in_g",
                             "UnitVelocity_in_cm_per_s"), vals):
                g.attrs[k] = np.array([v])
            if units == "Parameters":
                g.attrs["ComovingIntegrationOn"] = np.int32(0)
        for t_, m in ((0, n), (4, nsink), (5, nsink)):
            g = f.create_group(f"PartType{t_}")
            g["Coordinates"] = np.zeros((m, 3))
            g["Velocities"] = np.zeros((m, 3))
            g["Masses"] = np.ones(m, np.float32)
            g["ParticleIDs"] = np.arange(m, dtype=np.uint64) + 1 + 100 * t_
    return str(p)


@pytest.mark.parametrize("units,hub,kw", [
    ("header", 1.0, {}), ("Units", 1.0, {}), ("Parameters", 1.0, {}),
    ("header", 0.7, {"hubble_scaling": True}), ("header", 0.7, {"hubble_scaling": False}),
    (None, 1.0, {"units": {"length": 3.0857e18, "mass": 1.989e33, "velocity": 100.0}}),
    ("header", 1.0, {"sink_type": 4})])
def test_gadget_header_variants(tmp_path, units, hub, kw):
    paths = [_gadget(tmp_path / f"snap_{k:03d}.hdf5", t=1.0 + 0.1 * k, units=units,
                     hub=hub, nsink=2 + k) for k in range(6)]
    series = ct.open_series(tmp_path, **kw)
    for i, p in enumerate(paths):
        snap = ct.open_snapshot(p, **kw)
        assert series.times[i] == snap.time and series.entries[i].n_sinks == len(snap.sinks)
        assert series.entries[i].n_gas == len(snap.gas) == 20


def test_gadget_errors_are_the_readers(tmp_path):
    _gadget(tmp_path / "snap_000.hdf5")
    _gadget(tmp_path / "snap_001.hdf5", t=3.0, hub=0.7)
    with pytest.raises(ct.SnapshotError, match="snap_001.hdf5.*HubbleParam"):
        ct.open_series(tmp_path)
    _gadget(tmp_path / "snap_001.hdf5", t=3.0, units=None)
    with pytest.raises(ct.SnapshotError, match="snap_001.hdf5.*never assumes kpc"):
        ct.open_series(tmp_path)


def _samples(tmp_path, many):
    from test_io_swift import write_swift
    out = {"clustertrace": [many["ours"][1][0]], "gadget-hdf5": [STARFORGE]}
    d = os.path.join(TEST_DATA, "phantom-hdf5")
    out["phantom-hdf5"] = [os.path.join(d, f) for f in sorted(os.listdir(d))
                           if f.endswith(".h5")]
    p = tmp_path / "dump_phantom"
    p.write_bytes(phantom_dump(phantom_truth(n=8, nsink=2)))
    out["phantom"] = [str(p)]
    blast = os.path.join(SHARED_DATA, "phantom-native", "blast_00010")
    if os.path.exists(blast):
        out["phantom"].append(blast)
    out["sphng"] = []
    for k, kw in enumerate(({}, {"tagged": True})):
        p = tmp_path / f"dump_sphng{k}"
        p.write_bytes(sphng_dump(sphng_truth(n=6, nsink=2), **kw))
        out["sphng"].append(str(p))
    p = str(tmp_path / "swift.hdf5")
    write_swift(p)
    out["swift"] = [p]
    return out


def test_builtin_sniffers_are_exclusive(tmp_path, many):
    """What lets open_series confirm a folder's format with its own sniffer:
    each sample file is accepted by exactly one built-in sniffer."""
    fmts = formats()
    assert all(f.exclusive for f in fmts.values())
    assert all(claims_first(name) for name in fmts)
    for name, paths in _samples(tmp_path, many).items():
        for p in paths:
            assert [n for n, f in fmts.items() if f.sniff(p)] == [name], p
            if fmts[name].index is not None:
                e = fmts[name].index(p)
                snap = ct.open_snapshot(p)
                assert (e.time, e.n_gas, e.n_sinks) == (snap.time, len(snap.gas),
                                                        len(snap.sinks))
            for other in fmts.values():        # an index says None to other formats
                if other.name != name and other.index is not None:
                    assert other.index(p) is None


def test_info_prints_what_it_printed(many, tmp_path, capsys):
    """`clustertrace info` describes rows from what open_series read: the same
    table as describe_series on the series (which opens every file)."""
    import pandas as pd
    src = many["ours"][1]
    for k, p in enumerate(src[:24]):
        dst = tmp_path / os.path.basename(p)
        if k % 3:
            _copy(p, dst)
        else:     # every third file with an event log
            snap = ct.open_snapshot(p)
            t0 = many["ours"][2][k - 1] if k else -np.inf
            ev = ct.EventLog(t_start=t0, t_end=snap.time,
                             accretion=pd.DataFrame({c: [] for c in ct.core.snapshot.ACCRETION_COLUMNS}))
            ct.write_snapshot(dst, snap, events=ev)
    gizmo = tmp_path / "gizmo"
    gizmo.mkdir()
    for p in many["gizmo"][1][:30]:
        _copy(p, gizmo / os.path.basename(p))
    for folder, logs in ((str(tmp_path), "in 8 of 24"), (str(gizmo), "none")):
        assert main(["info", folder]) == 0
        out = capsys.readouterr().out
        assert out == describe_series(ct.open_series(folder)) + "\n"
        assert f"event logs: {logs}" in out
