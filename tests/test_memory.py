"""Memory of the history and chapter 5-6 table stages (issue 9).

A series of four 2e5-particle snapshots with exact event logs
(`benchmarks/bench_memory.write_memory_series`) goes through the history,
clusters, trace and table stages in one fresh child process, after a warm-up
run on a tiny series (so that lazy imports and first-call caches are in the
baseline) and a reset of the child's peak resident set.  The peak growth over
that baseline must stay below `LIMIT` times one snapshot's needed columns:
the gas columns of the stage that reads most (the pre-sink profiles: id, pos,
vel, mass, u, h = 80 bytes per particle).  A stage that kept every
snapshot's columns, or concatenated the gas of the series, would exceed it
(four snapshots of id, pos, vel, mass alone are 3.2 times that).

Measured (docs/benchmarks.md, "Memory"): 1.5 times at this size, at most 2.3
times per stage (its own needed columns) at 1e7 particles.
"""
import importlib.util
import os
import sys

import pytest

BENCH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                     "benchmarks", "bench_memory.py")

#: Allowed peak growth, in units of one snapshot's needed columns.
LIMIT = 3.0
N_GAS = 200_000


def _bench():
    spec = importlib.util.spec_from_file_location("bench_memory", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.skipif(not sys.platform.startswith("linux"),
                    reason="reads /proc/self/status (VmHWM)")
def test_history_and_table_stages_stay_within_a_few_snapshots(tmp_path):
    bm = _bench()
    info = bm.write_memory_series(tmp_path / "series", N_GAS, n_sinks=60, n_clusters=3)
    bm.write_memory_series(tmp_path / "warm" / "series", 2000, n_snapshots=4, n_sinks=30,
                           n_clusters=3)
    stages = ("history", "clusters", "trace") + tuple(
        s for s in bm.TABLE_STAGES if s != "history")
    # a fixed mmap threshold: every array above 128 kB is returned to the system
    # when freed, so the resident set follows the live arrays (as it does at
    # large N, whose arrays are all above glibc's largest dynamic threshold)
    rec = bm.run_child(tmp_path / "series", tmp_path / "out", stages,
                       warmup=tmp_path / "warm", per_stage=True, timeout=600,
                       env={"MALLOC_MMAP_THRESHOLD_": "131072"})
    if not rec["hwm_reset"]:
        pytest.skip("the peak resident set cannot be reset here (/proc/self/clear_refs)")
    for st in stages:
        assert rec["per_stage"][st]["computed"], f"stage {st} did not run"
    need = max(bm.needed_bytes(s, info) for s in stages)
    assert need == 80 * max(info["n_gas"][k] for k in info["formation_snapshots"])
    growth = (rec["peak_kb"] - rec["baseline_kb"]) * 1024
    detail = ", ".join(f"{s} +{(v['peak_kb'] - v['baseline_kb']) / 1024:.1f} MB"
                       for s, v in rec["per_stage"].items())
    assert growth < LIMIT * need, (
        f"peak growth {growth / 2**20:.1f} MB = {growth / need:.2f} x one snapshot's "
        f"needed columns ({need / 2**20:.1f} MB); per stage: {detail}")
    # the run did something: reservoirs, profiles and tables of every stage
    out = tmp_path / "out" / "cache"
    for st in ("history", "sink_table", "cluster_table", "cluster_reservoirs",
               "reservoirs", "presink", "timescales", "density_mass", "figure_data"):
        assert any((out / st).glob("*/done.json")), st


# ---------------------------------------------------------------------------
# the memory fixes give the same numbers as the computations they replace
# ---------------------------------------------------------------------------
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import clustertrace as ct  # noqa: E402
from clustertrace import maps  # noqa: E402
from clustertrace.core.errors import SnapshotError  # noqa: E402
from clustertrace.history import AccretionHistory  # noqa: E402
from clustertrace.ids import rows_of  # noqa: E402
from clustertrace.core.snapshot import ParticleSet  # noqa: E402
from workflows import tables as tb  # noqa: E402
from workflows.series_view import SeriesView, view_snapshot  # noqa: E402


@pytest.fixture(scope="module")
def small_series(tmp_path_factory):
    folder = tmp_path_factory.mktemp("memseries") / "series"
    _bench().write_memory_series(folder, 6000, n_sinks=40, n_clusters=3, acc_frac=0.05)
    return ct.open_series(str(folder))


def test_rows_of_is_isin():
    rng = np.random.default_rng(4)
    ids = rng.permutation(np.arange(-50, 200_000))
    for wanted in (rng.choice(ids, 3000), ids[:0], np.array([10**15, 7, 7, -50]),
                   np.arange(-10, 10)):
        got = rows_of(ids, wanted, block=4096)
        assert np.array_equal(got, np.flatnonzero(np.isin(ids, wanted)))
    assert len(rows_of(ids[:0], [1, 2])) == 0


def test_id_check_without_sort():
    ParticleSet("gas", 3, data={"id": np.array([3, 1, 2])})           # unsorted, unique
    ParticleSet("gas", 3, data={"id": np.array([1, 2, 5])})
    for bad in ([1, 2, 2], [2, 1, 2]):
        with pytest.raises(SnapshotError, match="1 repeated, e.g. \\[2\\]"):
            ParticleSet("gas", 3, data={"id": np.array(bad)})


def test_view_hands_out_the_files_arrays_unless_masked(small_series):
    snap = small_series[0]
    v = view_snapshot(snap)
    pos = v.gas["pos"]
    assert len(v.gas) == len(snap.gas) and "pos" not in snap.gas.loaded
    assert np.array_equal(pos, small_series[0].gas["pos"])
    flagged = ct.Snapshot(snap.time, gas={"id": np.arange(1, 5), "mass": np.ones(4),
                                          "accreted": np.array([0, 1, 0, 0], bool)})
    fv = view_snapshot(flagged)
    assert len(fv.gas) == 3 and np.array_equal(fv.gas["id"], [1, 3, 4])
    none = ct.Snapshot(snap.time, gas={"id": np.arange(1, 5), "mass": np.ones(4),
                                       "dead": np.zeros(4, bool)})
    assert len(view_snapshot(none).gas) == 4


def test_history_from_series_same_as_with_every_mass(small_series):
    h = AccretionHistory.from_series(small_series)
    g = small_series[0].gas
    full = pd.Series(np.asarray(g["mass"], float), index=np.asarray(g["id"], np.int64))
    old = AccretionHistory.from_events(small_series.events(), gas_mass=full)
    pd.testing.assert_frame_equal(h.table, old.table)
    pd.testing.assert_frame_equal(h.sinks, old.sinks)
    # unknown masses: only the members of sinks formed before the first snapshot
    nan = h.table[h.table["mass"].isna()]
    assert len(nan) and nan["at_creation"].all() and (nan["time"] < 0).all()
    assert np.isfinite(h.table.loc[h.table["time"] >= 0, "mass"]).all()


def test_column_density_blocks_do_not_change_the_map(monkeypatch):
    rng = np.random.default_rng(2)
    n = 5000
    pos = rng.normal(size=(n, 3))
    h = np.exp(rng.normal(-2.0, 0.7, n))
    h[:7] = 0.0                                     # point masses too
    mass, vy = rng.random(n), rng.normal(size=n)
    ref = maps.column_density(pos, mass, h, npix=64, values=vy, max_elements=20_000)
    monkeypatch.setattr(maps, "_BLOCK", 333)
    got = maps.column_density(pos, mass, h, npix=64, values=vy, max_elements=20_000)
    assert np.array_equal(ref.sigma, got.sigma)
    assert np.array_equal(ref.mean_value, got.mean_value, equal_nan=True)
    assert got.mass_in == ref.mass_in


def test_scatter_t0_rows_are_those_of_the_full_table(small_series):
    h = AccretionHistory.from_series(small_series)
    view = SeriesView(small_series)
    members = pd.DataFrame({"cluster_id": [0, 0, 1], "sink_id": [1, 2, 3]})
    final = pd.DataFrame({"cluster_id": [0, 1], "m_conserved": [10.0, 5.0]})
    acc, cities = tb.scatter_t0(view[0], h, final, members, mu=1.0, max_points=500)
    full = maps.gas_scatter_table(view[0], h, sink_to_cluster={1: 0, 2: 0, 3: 1},
                                  cluster_mass={0: 10.0, 1: 5.0}, mu=1.0)
    cols = ["gas_id", "x", "y", "z", "n", "mass", "t_acc", "sink_id", "cluster_id",
            "cluster_mass"]
    want = tb.subsample(full[full["accreted"]][cols].reset_index(drop=True), 500)
    assert acc.attrs["fraction"] == want.attrs["fraction"] < 1
    pd.testing.assert_frame_equal(acc, want, check_like=False, check_flags=False,
                                  check_exact=True)
    logn, y = np.log10(full["n"].to_numpy()), full["y"].to_numpy()
    H, _, _ = np.histogram2d(y, logn, bins=(160, 120), weights=full["mass"].to_numpy())
    assert np.array_equal(np.sort(cities["mass"].to_numpy()), np.sort(H[H > 0]))


# ---------------------------------------------------------------------------
# the reconstructed history (Phantom dumps without logs) at a sparse cadence
# ---------------------------------------------------------------------------
#: Bytes per gas particle of the columns `clustertrace.reconstruct` reads: id,
#: pos, vel, mass, rho (8 + 24 + 24 + 8 + 8) and the accreted flag (1).
RECONSTRUCT_COLUMN_BYTES = 73


def test_reconstruction_of_a_crowded_interval_stays_within_a_few_columns(tmp_path):
    """One interval in which 8,000 of 50,000 gas particles were accreted by 12
    sinks whose radii overlap (what a sparse cadence gives; files in our
    format, gas flagged as in Phantom dumps): the peak of the arrays the
    reconstruction allocates (tracemalloc: numpy's allocations, the files'
    columns included) stays below `LIMIT` times one snapshot's columns it
    reads.  Measured 1.8 x; the dense (particles x slots) assignment matrix
    it replaced alone was 8,000 x 7,600 doubles (486 MB, 130 x)."""
    import tracemalloc

    from clustertrace.io.ctformat import write_snapshot
    from clustertrace.reconstruct import reconstruct
    from test_reconstruct import crowded_interval

    n_gas = 50_000
    for k, snap in enumerate(crowded_interval(n_gas=n_gas, n_sinks=12, n_acc=8_000)):
        write_snapshot(tmp_path / f"crowded_{k:03d}.h5", snap)
    series = ct.open_series(str(tmp_path))
    need = RECONSTRUCT_COLUMN_BYTES * n_gas
    tracemalloc.start()
    try:
        r = reconstruct(series)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    acc = r.accretion
    assert len(acc) == 8_000 and (acc["n_candidates"] >= 2).mean() > 0.3
    assert (acc["sink_id"] >= 0).mean() > 0.9
    assert peak < LIMIT * need, (f"reconstruction peak {peak / 2**20:.1f} MiB = "
                                 f"{peak / need:.2f} x one snapshot's columns")
