"""Fuzz: random and mutated bytes fed to every binary reader.

Whatever the bytes, opening a file and reading every column may only raise
our documented exception types (`SnapshotError` and its subclass
`FormatError`); never struct.error, IndexError, MemoryError, a crash, or a
silent success with garbage where a check could have caught it.
"""
import os
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import clustertrace as ct
from clustertrace.core.errors import SnapshotError
from clustertrace.io import detect_format

from conftest import SHARED_DATA, TEST_DATA
from dumpbuilders import phantom_dump, phantom_truth, sphng_dump, sphng_truth

SEEDS = {
    "phantom": [phantom_dump(phantom_truth(n=8, nsink=2)),
                phantom_dump(phantom_truth(n=6, nsink=1), E=">", nblocks=2),
                phantom_dump(phantom_truth(n=6, nsink=1), small=True, marker=8)],
    "sphng": [sphng_dump(sphng_truth(n=6, nsink=2)),
              sphng_dump(sphng_truth(n=6, nsink=1), tagged=True, nblocks=2, E=">"),
              sphng_dump(sphng_truth(n=5, nsink=1), small=True)],
}
_BLAST = os.path.join(SHARED_DATA, "phantom-native", "blast_00010")
if os.path.exists(_BLAST):  # a real dump as an extra seed where shared data is present
    with open(_BLAST, "rb") as fh:
        SEEDS["phantom"].append(fh.read())
HDF5_SEEDS = [os.path.join(TEST_DATA, "phantom-hdf5", "dustseparate_00000.h5"),
              os.path.join(TEST_DATA, "gizmo", "snapshot_200_stars.hdf5")]

_TMP = tempfile.mkdtemp(prefix="ct_fuzz_")

from clustertrace.io import gadget, phantom, phantom_hdf5, sphng, swift  # noqa: E402

# Sniffers of the readers under test.  (detect_format also runs the
# clustertrace-format sniffer, which is tested with its own module.)
SNIFFERS = [phantom.sniff, sphng.sniff, phantom_hdf5.sniff, gadget.sniff, swift.sniff]


def exercise(data, fmt):
    """Open ``data`` as ``fmt`` and read every column; return None or raise."""
    p = os.path.join(_TMP, f"f_{fmt}")
    with open(p, "wb") as fh:
        fh.write(data)
    try:
        for sniff in SNIFFERS:    # our sniffers must never raise
            assert sniff(p) in (True, False)
        snap = ct.open_snapshot(p, format=fmt)
        for pset in (snap.gas, snap.sinks):
            for name in pset.columns:
                pset[name]
    except SnapshotError:
        pass


def _mutate(seed, ops):
    b = bytearray(seed)
    for kind, pos, val in ops:
        if not b:
            break
        i = pos % len(b)
        if kind == 0:
            b[i] = val
        elif kind == 1:
            del b[i:]
        elif kind == 2:
            b[i:i] = bytes([val]) * (1 + val % 7)
        elif kind == 3:
            del b[i:i + 1 + val % 16]
        else:   # overwrite a 4-byte word with an extreme integer
            word = [0, 1, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, val][val % 6]
            b[i:i + 4] = int(word).to_bytes(4, "little")
    return bytes(b)


ops = st.lists(st.tuples(st.integers(0, 4), st.integers(0, 2**31), st.integers(0, 255)),
               min_size=1, max_size=6)
FAST = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("fmt", ["phantom", "sphng"])
@FAST
@given(which=st.integers(0, 3), mutation=ops)
def test_mutated_native_dumps(fmt, which, mutation):
    seeds = SEEDS[fmt]
    exercise(_mutate(seeds[which % len(seeds)], mutation), fmt)


@pytest.mark.parametrize("fmt", ["phantom", "sphng"])
@settings(max_examples=60, deadline=None, derandomize=True)
@given(data=st.binary(max_size=400))
def test_random_bytes_native(fmt, data):
    exercise(data, fmt)


@pytest.mark.parametrize("fmt", ["phantom", "sphng"])
@settings(max_examples=60, deadline=None, derandomize=True)
@given(cut=st.integers(0, 10**6), which=st.integers(0, 3))
def test_truncated_native(fmt, cut, which):
    seeds = SEEDS[fmt]
    seed = seeds[which % len(seeds)]
    exercise(seed[:cut % len(seed)], fmt)


@pytest.mark.parametrize("fmt", ["phantom-hdf5", "gadget-hdf5", "swift"])
@settings(max_examples=30, deadline=None, derandomize=True)
@given(which=st.integers(0, 1), mutation=ops)
def test_mutated_hdf5(fmt, which, mutation):
    with open(HDF5_SEEDS[which], "rb") as fh:
        seed = fh.read()
    exercise(_mutate(seed, mutation), fmt)


def test_every_seed_reads_cleanly():
    for fmt, seeds in SEEDS.items():
        for s in seeds:
            p = os.path.join(_TMP, "seed")
            with open(p, "wb") as fh:
                fh.write(s)
            assert detect_format(p) == fmt
            snap = ct.open_snapshot(p)
            for pset in (snap.gas, snap.sinks):
                for name in pset.columns:
                    assert len(np.asarray(pset[name])) == len(pset)


# -------------------------------------------------------------------------
# our own format (issue #17): byte-level damage and structural edits
# -------------------------------------------------------------------------
def _ours_seed():
    import pandas as pd
    from clustertrace.core.snapshot import ACCRETION_COLUMNS, EventLog, Snapshot
    rng = np.random.default_rng(11)
    snap = Snapshot(1.0, gas={"pos": rng.random((30, 3)), "vel": rng.random((30, 3)),
                              "mass": np.ones(30), "h": np.full(30, 0.1),
                              "id": np.arange(30), "u": np.ones(30)},
                    sinks={"pos": rng.random((2, 3)), "vel": rng.random((2, 3)),
                           "mass": np.ones(2), "id": np.arange(1, 3),
                           "r_acc": np.full(2, 0.01)})
    acc = pd.DataFrame({c: np.zeros(2) for c in ACCRETION_COLUMNS}).astype(
        {"gas_id": "int64", "sink_id": "int64"})
    p = os.path.join(_TMP, "ours_seed.h5")
    ct.write_snapshot(p, snap, events=EventLog(accretion=acc, t_start=0.5, t_end=1.0))
    with open(p, "rb") as fh:
        return fh.read()


OURS_SEED = _ours_seed()
OURS_COLUMNS = {"gas": {"pos", "vel", "mass", "h", "id", "u"},
                "sinks": {"pos", "vel", "mass", "id", "r_acc"}}


def exercise_ours(data):
    """Our format: a SnapshotError, or a snapshot with every column of the seed
    (no column dropped silently) whose columns and event log all read."""
    p = os.path.join(_TMP, "f_ours.h5")
    with open(p, "wb") as fh:
        fh.write(data)
    try:
        snap = ct.open_snapshot(p, format="clustertrace")
        for kind in ("gas", "sinks"):
            pset = getattr(snap, kind)
            assert OURS_COLUMNS[kind] <= set(pset.columns), (kind, pset.columns)
            for name in pset.columns:
                pset[name]
        if snap.has_events:
            snap.events
    except SnapshotError:
        pass


def _metadata_positions(seed):
    """Byte offsets worth flipping: the superblock, the object headers and the
    attribute and link messages (HDF5 writes metadata at the start and in
    small blocks between the data; data blocks are float runs)."""
    return list(range(0, 2048)) + list(range(len(seed) - 4096, len(seed)))


@FAST
@given(mutation=ops)
def test_mutated_ours(mutation):
    exercise_ours(_mutate(OURS_SEED, mutation))


@settings(max_examples=120, deadline=None, derandomize=True)
@given(k=st.integers(0, 6143), bit=st.integers(0, 7))
def test_bit_flips_in_our_metadata(k, bit):
    pos = _metadata_positions(OURS_SEED)
    b = bytearray(OURS_SEED)
    b[pos[k % len(pos)]] ^= 1 << bit
    exercise_ours(bytes(b))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(cut=st.integers(0, 10**6))
def test_truncated_ours(cut):
    exercise_ours(OURS_SEED[:cut % len(OURS_SEED)])


@pytest.mark.parametrize("edit", ["rename_pos", "drop_unit", "unit_int", "unit_array",
                                  "group_for_column", "count_string", "time_string",
                                  "no_format_version", "meta_not_json", "events_gone",
                                  "dangling_column"])
def test_structural_edits_of_ours(edit, tmp_path):
    """Edits through h5py of what the reader looks at: each gives a clear
    SnapshotError naming the field (or, for a renamed column, the column is
    reported as missing where it is needed)."""
    import h5py
    p = tmp_path / "s.h5"
    p.write_bytes(OURS_SEED)
    with h5py.File(p, "r+") as f:
        if edit == "rename_pos":
            f.move("gas/pos", "gas/p0s")
        elif edit == "drop_unit":
            del f["gas/vel"].attrs["unit"]
        elif edit == "unit_int":
            f["gas/vel"].attrs["unit"] = 3
        elif edit == "unit_array":
            f["gas/vel"].attrs["unit"] = np.array([b"pc", b"Myr"])
        elif edit == "group_for_column":
            del f["sinks/r_acc"]
            f.create_group("sinks/r_acc")
        elif edit == "count_string":
            f["gas"].attrs["count"] = "thirty"
        elif edit == "time_string":
            f.attrs["time"] = "one"
        elif edit == "no_format_version":
            del f.attrs["format_version"]
        elif edit == "meta_not_json":
            f.attrs["meta_json"] = "{not json"
        elif edit == "events_gone":
            del f["events/accretion"]
        elif edit == "dangling_column":
            del f["gas/u"]
            f["gas/u"] = h5py.SoftLink("/nowhere")
    with pytest.raises(SnapshotError) as err:
        snap = ct.open_snapshot(p, format="clustertrace")
        if edit == "rename_pos":
            snap.gas["pos"]
        if edit == "events_gone":
            snap.events
    assert str(p) in str(err.value)
