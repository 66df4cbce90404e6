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
