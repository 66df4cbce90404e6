"""A damaged member never disappears from a series silently (issue #17).

Folders of our own snapshots and copies of the shared Phantom run with one or
more members damaged the ways the issue measured (bad HDF5 signature, 0 bytes,
a bad Fortran record marker, truncated after the header, no read access):
`open_series` raises one error listing every damaged member with its reason;
with ``skip_damaged=True`` the series leaves them out and lists them in
``series.skipped``; files that are not members (logs) are still passed over.
"""
from __future__ import annotations

import os
import shutil
import stat

import numpy as np
import pytest

import clustertrace as ct
from clustertrace.core.errors import SnapshotError
from clustertrace.core.snapshot import Snapshot

from conftest import SHARED_DATA

PHANTOM = os.path.join(SHARED_DATA, "phantom-cluster")


def write_ours(folder, n=6):
    rng = np.random.default_rng(3)
    paths = []
    for k in range(n):
        snap = Snapshot(0.1 * k, gas={"pos": rng.random((50, 3)), "vel": np.zeros((50, 3)),
                                      "mass": np.ones(50), "h": np.full(50, 0.1),
                                      "id": np.arange(50)},
                        sinks={"pos": rng.random((3, 3)), "vel": np.zeros((3, 3)),
                               "mass": np.ones(3), "id": np.arange(1, 4)})
        p = os.path.join(folder, f"run_{k:05d}.h5")
        ct.write_snapshot(p, snap)
        paths.append(p)
    return paths


def flip_signature(path):
    with open(path, "r+b") as fh:
        fh.write(b"\x00\x00\x00\x00")


@pytest.fixture
def ours(tmp_path):
    paths = write_ours(tmp_path)
    (tmp_path / "notes.txt").write_text("a log next to the snapshots\n")
    return tmp_path, paths


def test_intact_folder_opens_whole(ours):
    folder, paths = ours
    s = ct.open_series(folder)
    assert s.paths == paths and s.skipped == []


def test_bad_signature_and_empty_file_are_listed(ours):
    folder, paths = ours
    flip_signature(paths[4])
    open(paths[2], "wb").close()
    with pytest.raises(SnapshotError) as err:
        ct.open_series(folder)
    msg = str(err.value)
    assert "run_00002.h5: empty file (0 bytes)" in msg
    assert "run_00004.h5" in msg and "2 of 6 cannot be read" in msg
    assert "skip_damaged" in msg and "--skip-damaged" in msg
    assert "notes.txt" not in msg                 # not a member: passed over


def test_skip_damaged_reports_what_it_left_out(ours):
    folder, paths = ours
    flip_signature(paths[4])
    s = ct.open_series(folder, skip_damaged=True)
    assert s.paths == [p for k, p in enumerate(paths) if k != 4]
    assert [f for f, _ in s.skipped] == [paths[4]]
    assert s.skipped[0][1]                         # a reason is given
    assert s[1:3].skipped == s.skipped            # slices keep the record


def test_truncated_member_is_listed(ours):
    folder, paths = ours
    with open(paths[3], "r+b") as fh:
        fh.truncate(os.path.getsize(paths[3]) // 3)
    with pytest.raises(SnapshotError, match="run_00003.h5"):
        ct.open_series(folder)
    assert len(ct.open_series(folder, skip_damaged=True)) == 5


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files without read permission")
def test_unreadable_member_says_permission(ours):
    folder, paths = ours
    os.chmod(paths[1], 0)
    try:
        with pytest.raises(SnapshotError, match="run_00001.h5: permission denied"):
            ct.open_series(folder)
    finally:
        os.chmod(paths[1], stat.S_IRUSR | stat.S_IWUSR)


def test_list_of_files_collects_every_failure(ours, tmp_path):
    folder, paths = ours
    flip_signature(paths[0])
    flip_signature(paths[5])
    with pytest.raises(SnapshotError) as err:
        ct.open_series(paths)
    assert "run_00000.h5" in str(err.value) and "run_00005.h5" in str(err.value)
    assert len(ct.open_series(paths, skip_damaged=True)) == 4


@pytest.mark.skipif(not os.path.isdir(PHANTOM), reason="../shared/data/phantom-cluster absent")
def test_phantom_folder_with_a_bad_marker(tmp_path):
    """The issue's case: a Phantom dump whose Fortran record marker is broken
    was left out of the series without a word."""
    names = ["cluster_00076", "cluster_00078", "cluster_00080", "cluster02.ev"]
    for n in names:
        shutil.copy(os.path.join(PHANTOM, n), tmp_path / n)
    with open(tmp_path / "cluster_00080", "r+b") as fh:
        fh.write(b"\xff\xff\xff\x7f")             # first record marker: absurd length
    with pytest.raises(SnapshotError) as err:
        ct.open_series(tmp_path)
    assert "cluster_00080" in str(err.value) and "cluster02.ev" not in str(err.value)
    s = ct.open_series(tmp_path, skip_damaged=True)
    assert [os.path.basename(p) for p in s.paths] == ["cluster_00076", "cluster_00078"]
    assert [os.path.basename(f) for f, _ in s.skipped] == ["cluster_00080"]


# -------------------------------------------------------------------------
# required columns: a damaged field name is an error, not a missing column
# -------------------------------------------------------------------------
GIZMO = os.path.join(SHARED_DATA, "gizmo", "snapshot_200_stars.hdf5")


@pytest.mark.skipif(not os.path.exists(GIZMO), reason="../shared/data/gizmo absent")
@pytest.mark.parametrize("damage", ["group", "dangling", "deleted"])
def test_gizmo_velocities_that_do_not_read_as_a_dataset(tmp_path, damage):
    import h5py
    p = tmp_path / "snapshot_200_stars.hdf5"
    shutil.copy(GIZMO, p)
    with h5py.File(p, "r+") as f:
        del f["PartType5/Velocities"]
        if damage == "group":
            f.create_group("PartType5/Velocities")
        elif damage == "dangling":
            f["PartType5/Velocities"] = h5py.SoftLink("/nowhere")
    with pytest.raises(SnapshotError, match=r"PartType5/Velocities"):
        ct.open_snapshot(p).sinks["vel"]


@pytest.mark.skipif(not os.path.isdir(PHANTOM), reason="../shared/data/phantom-cluster absent")
def test_phantom_damaged_position_tag(tmp_path):
    """The issue's case: a corrupted tag 'x' removed all of pos silently."""
    src = os.path.join(PHANTOM, "cluster_00080")
    data = bytearray(open(src, "rb").read())
    tag = b"x".ljust(16)
    k = data.find(tag)
    assert k > 0
    data[k:k + 16] = b"q".ljust(16)            # still ASCII: reads as an unknown array
    p = tmp_path / "cluster_00080"
    p.write_bytes(bytes(data))
    with pytest.raises(SnapshotError, match=r"array tags.*missing x"):
        ct.open_snapshot(p, format="phantom")


# -------------------------------------------------------------------------
# the command line and the pipeline
# -------------------------------------------------------------------------
def test_info_lists_damaged_files(ours, capsys):
    from workflows.cli import main
    folder, paths = ours
    flip_signature(paths[3])
    assert main(["info", str(folder)]) != 0
    err = capsys.readouterr().err
    assert "run_00003.h5" in err and "--skip-damaged" in err
    assert main(["info", str(folder), "--skip-damaged"]) == 0
    out = capsys.readouterr().out
    assert "skipped (damaged, left out of the series): 1" in out and "run_00003.h5" in out
    assert "5 snapshots" in out


def test_pipeline_records_what_it_skipped(ours, tmp_path):
    from workflows.config import load_config
    from workflows.pipeline import Pipeline
    folder, paths = ours
    flip_signature(paths[3])
    cfg = load_config(None, ["run.skip_damaged=true"])
    pipe = Pipeline(str(folder), tmp_path / "out", cfg, progress=False)
    assert len(pipe.series()) == 5
    assert pipe.series_source() == [p for k, p in enumerate(paths) if k != 3]
    res = pipe.run(stages=["series"], export=False)
    from workflows.result import PipelineResult
    rec = PipelineResult.from_dir(tmp_path / "out")
    assert [e["file"] for e in rec.skipped] == [paths[3]] == [e["file"] for e in res.skipped]
    with pytest.raises(SnapshotError, match="run_00003.h5"):
        Pipeline(str(folder), tmp_path / "out2", load_config(None, []),
                 progress=False).series()


@pytest.mark.skipif(not os.path.exists(GIZMO), reason="../shared/data/gizmo absent")
def test_detection_says_why_each_reader_refused(tmp_path):
    """A damaged HDF5 file that no sniffer accepts: the error gives each HDF5
    reader's own reason instead of only "none recognised it"."""
    import h5py
    p = tmp_path / "snapshot_200_stars.hdf5"
    shutil.copy(GIZMO, p)
    with h5py.File(p, "r+") as f:
        del f["Header"]
    with pytest.raises(SnapshotError) as err:
        ct.open_snapshot(p)
    msg = str(err.value)
    assert "none recognised it" in msg and "an HDF5 file" in msg
    assert "gadget-hdf5: " in msg and "Header" in msg
    assert "phantom:" not in msg                  # binary readers are not asked
