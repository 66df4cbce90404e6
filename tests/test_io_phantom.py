"""Phantom native dumps: byte-built variants, bad input, and real files."""
import os
import pickle

import numpy as np
import pytest

import clustertrace as ct
from clustertrace.core.errors import FormatError, SnapshotError
from clustertrace.io import detect_format
from clustertrace.io.phantom import read_phantom

from conftest import SHARED_DATA, TEST_DATA
from dumpbuilders import MSUN_G, MYR_S, PC_CM, phantom_dump, phantom_truth, record

# blast_00010 has no licence file of its own, so it is read from shared/data
# rather than copied into tests/data.
BLAST = os.path.join(SHARED_DATA, "phantom-native", "blast_00010")
needs_blast = pytest.mark.skipif(not os.path.exists(BLAST),
                                 reason="shared/data/phantom-native/blast_00010 is absent")
CLUSTER = os.path.join(SHARED_DATA, "phantom-cluster")


def write(tmp_path, data, name="dump_00001"):
    p = tmp_path / name
    p.write_bytes(data)
    return str(p)


def check_against_truth(snap, t, *, small=False, rtol=1e-12):
    L = t["udist"] / PC_CM
    V = L / (t["utime"] / MYR_S)
    M = t["umass"] / MSUN_G
    assert snap.format == "phantom"
    assert snap.time == pytest.approx(t["time"] * t["utime"] / MYR_S, rel=1e-12)
    g = snap.gas
    assert len(g) == t["n"]
    np.testing.assert_allclose(g["pos"], np.column_stack([t["x"], t["y"], t["z"]]) * L,
                               rtol=rtol)
    np.testing.assert_allclose(g["h"], np.abs(t["h"]) * L, rtol=1e-6)
    np.testing.assert_array_equal(g["accreted"], t["h"] < 0)
    np.testing.assert_allclose(g["mass"], t["massoftype"][0] * M, rtol=1e-6)
    np.testing.assert_allclose(g["rho"], g["mass"] * (t["hfact"] / g["h"]) ** 3, rtol=max(rtol, 1e-12) * 10)
    if not small:
        np.testing.assert_allclose(g["vel"], np.column_stack([t["vx"], t["vy"], t["vz"]]) * V,
                                   rtol=rtol)
        np.testing.assert_array_equal(g["id"], t["iorig"])
    s = snap.sinks
    assert len(s) == t["nsink"]
    if not t["nsink"]:
        return
    np.testing.assert_allclose(s["mass"], t["sm"] * M, rtol=max(rtol, 1e-7 if small else 0))
    np.testing.assert_allclose(s["r_acc"], t["sh"] * L, rtol=max(rtol, 1e-7 if small else 0))
    assert ("vel" in s) == (not small)


VARIANTS = [
    dict(E="<", int_size=4, real_size=8, marker=4),
    dict(E=">", int_size=4, real_size=8, marker=4),
    dict(E="<", int_size=8, real_size=8, marker=4),
    dict(E=">", int_size=8, real_size=4, marker=4),
    dict(E="<", int_size=4, real_size=4, marker=4),
    dict(E="<", int_size=4, real_size=8, marker=8),
    dict(E=">", int_size=4, real_size=8, marker=8),
]


@pytest.mark.parametrize("kw", VARIANTS, ids=lambda k: "{E}i{int_size}r{real_size}m{marker}".format(**k))
def test_byte_order_precision_markers(tmp_path, kw):
    t = phantom_truth()
    p = write(tmp_path, phantom_dump(t, **kw))
    assert detect_format(p) == "phantom"
    snap = ct.open_snapshot(p)
    check_against_truth(snap, t, rtol=1e-6 if kw["real_size"] == 4 else 1e-12)
    assert snap.meta["byte_order"] == ("little" if kw["E"] == "<" else "big")
    assert snap.meta["real_bytes"] == kw["real_size"]
    assert snap.meta["record_marker_bytes"] == kw["marker"]


@pytest.mark.parametrize("E", ["<", ">"])
def test_small_dump(tmp_path, E):
    t = phantom_truth()
    snap = read_phantom(write(tmp_path, phantom_dump(t, E=E, small=True)))
    assert not snap.meta["full_dump"]
    assert "vel" not in snap.gas and "id" not in snap.gas
    check_against_truth(snap, t, small=True, rtol=1e-6)


@pytest.mark.parametrize("nblocks", [2, 3])
def test_mpi_blocks_sinks_repeated(tmp_path, nblocks):
    t = phantom_truth(n=41, nsink=3)
    snap = read_phantom(write(tmp_path, phantom_dump(t, nblocks=nblocks)))
    assert snap.meta["nblocks"] == nblocks
    check_against_truth(snap, t)


def test_mpi_blocks_sinks_once(tmp_path):
    # sinks only in the first block's sub-block 2: counted once, not dropped
    t = phantom_truth(n=20, nsink=2)
    snap = read_phantom(write(tmp_path, phantom_dump(t, nblocks=2, repeat_sinks=False)))
    check_against_truth(snap, t)


def test_subrecords_are_joined(tmp_path):
    t = phantom_truth(n=50)
    snap = read_phantom(write(tmp_path, phantom_dump(t, split=96)))
    check_against_truth(snap, t)


def test_no_sinks_no_iorig_no_sink_block(tmp_path):
    t = phantom_truth(nsink=0)
    snap = read_phantom(write(tmp_path, phantom_dump(t, iorig=False)))
    assert len(snap.sinks) == 0 and "id" not in snap.gas
    check_against_truth(snap, dict(t, iorig=None), small=True)


def test_itype_masses(tmp_path):
    t = phantom_truth(n=10, nsink=0)
    t["massoftype"] = [1e-5, 0, 0, 4e-5, 0, 0, 0, 0]
    itype = np.array([1, 1, 4, 4, 1, -1, 1, 4, 1, 1], np.int8)
    snap = read_phantom(write(tmp_path, phantom_dump(t, itype=itype)))
    M = t["umass"] / MSUN_G
    np.testing.assert_allclose(snap.gas["mass"], np.where(np.abs(itype) == 4, 4e-5, 1e-5) * M)
    np.testing.assert_array_equal(snap.gas["itype"], np.abs(itype))


def test_lazy_columns_and_pickle(tmp_path):
    t = phantom_truth()
    snap = read_phantom(write(tmp_path, phantom_dump(t)))
    assert snap.gas.loaded == set()
    snap.gas["pos"]
    assert snap.gas.loaded == {"pos"}
    loader = pickle.loads(pickle.dumps(snap.gas._loader))
    np.testing.assert_array_equal(loader("h"), snap.gas["h"])


def test_units_override(tmp_path):
    import astropy.units as u
    t = phantom_truth()
    p = write(tmp_path, phantom_dump(t, header_units=False))
    with pytest.raises(SnapshotError, match="udist"):
        read_phantom(p)
    snap = read_phantom(p, units={"length": 1 * u.pc, "mass": 1 * u.Msun, "time": 1 * u.Myr})
    np.testing.assert_allclose(snap.gas["pos"][:, 0], t["x"])
    assert snap.time == pytest.approx(t["time"])


# ------------------------------------------------------------ bad input
def test_truncated(tmp_path):
    data = phantom_dump(phantom_truth())
    for cut in (len(data) - 3, len(data) // 2, 60):
        p = write(tmp_path, data[:cut])
        with pytest.raises(SnapshotError, match="truncated") as exc:
            read_phantom(p)
        assert p in str(exc.value) and "record" in str(exc.value)


def test_truncated_at_record_boundary(tmp_path):
    t = phantom_truth()
    data = phantom_dump(t)
    # drop the last record (the data of the last sink array) exactly
    n = t["nsink"] * 8
    p = write(tmp_path, data[:len(data) - (n + 8)])
    with pytest.raises(SnapshotError, match=r"data of the default real array .*truncated"):
        read_phantom(p)


def test_wrong_magic(tmp_path):
    data = bytearray(phantom_dump(phantom_truth()))
    data[4:8] = (12345).to_bytes(4, "little")
    p = write(tmp_path, bytes(data))
    assert detect_format(p) is None
    with pytest.raises(FormatError, match="magic i1"):
        read_phantom(p)


def test_not_a_dump(tmp_path):
    p = write(tmp_path, b"# time x y z\n 1 2 3 4\n" * 10)
    with pytest.raises(FormatError, match="record marker"):
        read_phantom(p)


def test_bad_tag(tmp_path):
    data = phantom_dump(phantom_truth())
    i = data.index(b"vx" + b" " * 14)
    bad = data[:i] + b"\x00\xff" + data[i + 2:]
    with pytest.raises(SnapshotError, match="unknown tag"):
        read_phantom(write(tmp_path, bad))


def test_length_disagrees_with_header(tmp_path):
    t = phantom_truth()
    with pytest.raises(SnapshotError, match="nparttot"):
        read_phantom(write(tmp_path, phantom_dump(t, nparttot=t["n"] + 1)))


def test_array_length_disagrees_with_block_header(tmp_path):
    t = phantom_truth(n=10, nsink=0)
    data = phantom_dump(t)
    # rewrite the x record with one value fewer
    xi = data.index(b"x" + b" " * 15) + 16 + 4
    rec = data[xi:xi + 4 + 80 + 4]
    short = record(rec[4:-4][:72])
    bad = data[:xi] + short + data[xi + len(rec):]
    with pytest.raises(SnapshotError, match=r"array 'x'.*10 values of 8 bytes"):
        read_phantom(write(tmp_path, bad))


def test_repeated_ids(tmp_path):
    t = phantom_truth()
    t["iorig"][5] = t["iorig"][6]
    snap = read_phantom(write(tmp_path, phantom_dump(t)))
    with pytest.raises(SnapshotError, match="repeated"):
        snap.gas["id"]


def test_sphng_file_is_refused(tmp_path):
    from dumpbuilders import sphng_dump, sphng_truth
    p = write(tmp_path, sphng_dump(sphng_truth()))
    with pytest.raises(FormatError, match="sphng"):
        read_phantom(p)


# ------------------------------------------------------------- real files
@needs_blast
def test_blast_against_sarracen():
    sarracen = pytest.importorskip("sarracen")
    snap = ct.open_snapshot(BLAST)
    df = sarracen.read_phantom(BLAST)
    assert snap.format == "phantom" and len(snap.gas) == 576 == len(df)
    assert len(snap.sinks) == 0
    p = df.params
    L = p["udist"] / PC_CM
    np.testing.assert_allclose(snap.gas["pos"][:, 0], df["x"].to_numpy() * L, rtol=1e-14)
    np.testing.assert_allclose(snap.gas["h"], df["h"].to_numpy() * L, rtol=1e-7)
    np.testing.assert_array_equal(snap.gas["id"], df["iorig"].to_numpy())
    np.testing.assert_allclose(snap.gas["mass"], p["mass"] * p["umass"] / MSUN_G)
    assert snap.time == pytest.approx(p["time"] * p["utime"] / MYR_S, rel=1e-14)
    assert snap.meta["header"]["majorv"] == 2023
    assert "units_note" in snap.meta  # udist = umass = utime = 1 (cgs)


@pytest.fixture
def cluster_dump():
    p = os.path.join(CLUSTER, "cluster_00080")
    if not os.path.exists(p):
        pytest.skip(f"shared Phantom run not present at {CLUSTER}")
    return p


def test_cluster_dump_against_sarracen(cluster_dump):
    sarracen = pytest.importorskip("sarracen")
    snap = ct.open_snapshot(cluster_dump)
    gas_df, sink_df = sarracen.read_phantom(cluster_dump)
    pr = gas_df.params
    L = pr["udist"] / PC_CM
    M = pr["umass"] / MSUN_G
    g = snap.gas
    alive = ~g["accreted"]
    assert len(g) == 50000 and int(alive.sum()) == len(gas_df)   # sarracen drops h<0
    np.testing.assert_array_equal(g["id"][alive], gas_df["iorig"].to_numpy())
    np.testing.assert_allclose(g["pos"][alive, 2], gas_df["z"].to_numpy() * L, rtol=1e-14)
    s = snap.sinks
    assert len(s) == 49 == len(sink_df)
    np.testing.assert_allclose(s["mass"], sink_df["m"].to_numpy() * M, rtol=1e-14)
    np.testing.assert_allclose(s["r_acc"], 0.0339, rtol=2e-3)     # 7000 au
    # total mass: alive gas + sinks = the 1000 Msun cloud (umass = 1000.35 Msun)
    total = g["mass"][alive].sum() + s["mass"].sum()
    assert total == pytest.approx(1000.0 * pr["umass"] / (1000 * MSUN_G), rel=1e-6)
    assert s["mass"].sum() / total == pytest.approx(0.50, abs=0.02)
    # time: 2 free-fall times of 0.962 Myr
    assert snap.time == pytest.approx(2 * 0.962, rel=2e-3)


def test_cluster_series(cluster_dump):
    series = ct.open_series(CLUSTER)     # .ev / .sink text files are skipped
    assert len(series) == 25
    assert series.times[0] == 0.0
    assert series.times[-1] == pytest.approx(1.924, rel=1e-3)
    first = series[1]
    assert os.path.basename(first.path) == "cluster_00034" and len(first.sinks) == 0
    assert len(series[2].sinks) >= 1


def test_untagged_old_phantom_dump_is_refused_clearly(tmp_path):
    """Phantom before 2017 wrote untagged dumps (no names; layout known only
    from splash's fallbacks, shared/spec/dump-formats.md 3.6, no file to check
    against): refused with a message, not read by position; the sphNG reader
    (which reads untagged files by position) refuses it too."""
    from dumpbuilders import build_dump
    n, ns = 6, 1
    rng = np.random.default_rng(4)
    hdr = {1: [("npart", n)] + [("npartoftype", n if i == 0 else 0) for i in range(5)]
           + [("nblocks", 1)],
           6: [("time", 1.0), ("dtmax", 0.1), ("gamma", 1.0), ("rhozero", 1.0),
               ("RK2", 0.0), ("hfact", 1.2), ("tolh", 1e-4)]
           + [("r", 0.0)] * 7 + [("massoftype", 1e-3)] * 5,
           8: [("udist", PC_CM), ("umass", MSUN_G), ("utime", 3.15e13)]}
    gas = [(6, c, rng.normal(size=n)) for c in ("x", "y", "z", "vx", "vy", "vz")]
    gas += [(7, "h", np.full(n, 0.1)), (7, "alpha", np.ones(n))]
    sinks = [(6, c, rng.normal(size=ns)) for c in ("x", "y", "z", "m", "hsoft", "maccreted",
                                                    "spinx", "spiny", "spinz", "vx", "vy",
                                                    "vz")]
    data = build_dump("F:Phantom: v1.0 (hydro+sinks): 01/06/2016", hdr,
                      [[(n, gas), (ns, sinks)]], tagged=False)
    p = write(tmp_path, data)
    with pytest.raises(FormatError, match=r"untagged Phantom dumps \(before 2017\) are not "
                                          "supported"):
        ct.open_snapshot(p)
    with pytest.raises(FormatError, match="Phantom dump"):
        ct.open_snapshot(p, format="sphng")
