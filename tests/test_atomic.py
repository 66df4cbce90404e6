"""Files we write: atomic (target untouched on failure, no temporary left)
and created with the user's umask, not 0600 (issue #17)."""
from __future__ import annotations

import os
import stat

import numpy as np
import pytest

import clustertrace as ct
from clustertrace.core.atomic import atomic_path, umask_mode
from clustertrace.core.snapshot import Snapshot


@pytest.fixture
def umask022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def small():
    return Snapshot(1.0, gas={"pos": np.zeros((4, 3)), "vel": np.zeros((4, 3)),
                              "mass": np.ones(4), "h": np.ones(4), "id": np.arange(4)})


def test_snapshot_gets_the_umask_mode(tmp_path, umask022):
    p = ct.write_snapshot(tmp_path / "a_00000.h5", small())
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o644 == umask_mode()


def test_other_umask_is_followed(tmp_path):
    old = os.umask(0o077)
    try:
        p = ct.write_snapshot(tmp_path / "a_00000.h5", small())
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o600


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_failed_write_leaves_the_old_file(tmp_path, exc):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(exc):
        with atomic_path(target) as tmp:
            with open(tmp, "w") as fh:
                fh.write("half")
            raise exc("stopped mid-write")
    assert target.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["out.txt"]


def test_trace_result_file_mode(tmp_path, umask022):
    from clustertrace.tracing import _atomic_write   # the tracer's writer
    _atomic_write(tmp_path / "t.json", lambda f: f.write("{}"), binary=False)
    assert stat.S_IMODE(os.stat(tmp_path / "t.json").st_mode) == 0o644


_FULL_DISK = """
import os, resource, signal, sys
import numpy as np
import clustertrace as ct
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
old = sys.argv[1]
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
big = ct.Snapshot(2.0, gas={"pos": np.zeros((20_000, 3)), "mass": np.ones(20_000),
                            "id": np.arange(20_000)})
try:
    ct.write_snapshot(old, big)
except OSError as exc:
    print("OSError", exc.errno, exc.filename == old)
print("alive", sorted(os.listdir(os.path.dirname(old))))
"""


def test_a_write_that_finds_the_disk_full(tmp_path):
    """The kernel refuses a write (EFBIG past RLIMIT_FSIZE, as ENOSPC on a
    full disk): `write_snapshot` raises an OSError naming the target, the
    older file of that name is untouched, no temporary file is left, and the
    process lives on (HDF5 itself, on a failed write, crashed it)."""
    import subprocess
    import sys
    old = ct.write_snapshot(tmp_path / "s_00001.h5", small())
    before = open(old, "rb").read()
    run = subprocess.run([sys.executable, "-c", _FULL_DISK, str(old)], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.splitlines() == ["OSError 27 True", "alive ['s_00001.h5']"]
    assert open(old, "rb").read() == before and ct.open_snapshot(old).time == 1.0
