"""Operational faults of a long analysis (issue 17; docs/pipeline.md,
"Faults"): the disk filling up during a stage, a dask worker killed during a
dask stage, Ctrl-C during ``clustertrace trace``.  Each is a real fault (a
write that fails in the kernel, a worker process that dies, a SIGINT), and
each must leave nothing half-written that a rerun takes as done; the rerun
must give the output of a run without the fault, byte for byte."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from faults import KillOnce, tree
from toyseries import write_toy_series
from workflows import pipeline as pl
from workflows.config import load_config

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTS = os.path.join(REPO, "tests")


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    """A small series with gas, sinks and event logs, and the output of one
    uninterrupted serial run on it (the reference)."""
    root = tmp_path_factory.mktemp("faults")
    series = root / "series"
    write_toy_series(str(series), n_gas=1000, n_snapshots=5)
    ref = root / "ref"
    pl.Pipeline(series, ref, progress=False).run()
    return series, ref


def _same_output(out, ref):
    """Every cached result and exported table of ``out`` equals ``ref``'s,
    byte for byte, and nothing else is there (no temporary file left)."""
    for sub in ("cache", "tables"):
        a, b = tree(os.path.join(out, sub)), tree(os.path.join(ref, sub))
        assert sorted(a) == sorted(b), sub
        assert all(a[k] == b[k] for k in a), [k for k in a if a[k] != b[k]]


def _done(out):
    """The results marked complete: {stage folder relative to cache/}."""
    cache = os.path.join(out, "cache")
    return {os.path.relpath(f, cache) for f, _, files in os.walk(cache)
            if "done.json" in files}


def _tables_load(out):
    """Every table of every complete result reads."""
    from workflows.cache import load_table
    n = 0
    for rel in _done(out):
        folder = os.path.join(out, "cache", rel)
        for f, _, files in os.walk(folder):
            for name in files:
                if name.endswith(".h5"):
                    load_table(os.path.join(f, name))
                    n += 1
    return n


_DISK_CHILD = textwrap.dedent("""
    import resource, signal, sys
    series, out, limit, how = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    # "efbig": a write past the limit fails with EFBIG (Python ignores
    # SIGXFSZ); "killed": SIGXFSZ's default action kills the process mid-write
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN if how == "efbig" else signal.SIG_DFL)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    from workflows.cli import main
    sys.exit(main(["trace", series, "--out", out, "--quiet"]))
""")


@pytest.mark.parametrize("limit,how", [(40_000, "efbig"), (120_000, "killed")])
def test_disk_full_during_a_stage(toy, tmp_path, limit, how):
    """``clustertrace trace`` where no file may grow past ``limit`` bytes
    (RLIMIT_FSIZE): the first larger table's write fails in the kernel
    (EFBIG, as ENOSPC on a full disk), or SIGXFSZ kills the process in the
    middle of it.  The error is one line naming the file (HDF5 itself never
    sees the failed write: it crashed the process after one); nothing is
    marked done that is not complete, and the rerun recomputes the rest and
    gives the reference output."""
    series, ref = toy
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-c", _DISK_CHILD, str(series), str(out),
                          str(limit), how], capture_output=True, text=True, timeout=300,
                         cwd=REPO)
    if how == "efbig":     # one line naming the file, no traceback
        assert run.returncode == 2, run.stderr[-3000:]
        assert run.stderr.startswith("clustertrace: error: cannot write: [Errno 27] File "
                                     f"too large: '{out}") and "Traceback" not in run.stderr
        assert "resumes" in run.stderr and len(run.stderr.splitlines()) == 1
    else:
        assert run.returncode == -signal.SIGXFSZ, (run.returncode, run.stderr[-2000:])
    done = _done(out)
    assert len(done) < len(_done(ref))        # the fault stopped the run
    _tables_load(out)                          # what is marked done is complete
    assert not (out / "run.json").exists()
    r = pl.Pipeline(series, out, progress=False).run()
    kept = {rel.split(os.sep)[0] for rel in done}
    for stage, n in r.computed.items():
        if stage in kept and stage not in ("clusters", "map", "seconds"):
            assert n == 0, stage              # finished stages are not redone
    assert sum(v for k, v in r.computed.items() if k != "seconds") > 0
    _same_output(out, ref)


def test_dask_worker_killed_during_a_stage(toy, tmp_path, monkeypatch):
    """On a 2-worker LocalCluster, the first finder task (``clusters``) and the
    first chunk of the ``reservoirs`` stage each kill the worker running them
    (os._exit).  The nanny restarts the worker, the scheduler runs the task
    again, and the run's output is the serial reference's."""
    import clustertrace.reservoirs as res_mod
    import workflows.stages as stages
    series, ref = toy
    marks = [tmp_path / "killed_clusters", tmp_path / "killed_reservoirs"]
    monkeypatch.setattr(stages, "clusters_task", KillOnce(stages.clusters_task, marks[0]))
    monkeypatch.setattr(res_mod, "reservoir_table",
                        KillOnce(res_mod.reservoir_table, marks[1]))
    cfg = load_config(overrides=["run.scheduler=local", "run.workers=2"])
    out = tmp_path / "out"
    r = pl.Pipeline(series, out, cfg, progress=False).run()
    for m in marks:           # each fault happened, in a worker (not this process)
        assert m.exists() and int(m.read_text()) != os.getpid()
    assert r.computed["clusters"] == 5 and r.computed["reservoirs"] == 1
    _same_output(out, ref)


_SIGINT_CHILD = textwrap.dedent("""
    import signal, sys, time
    # Ctrl-C raises KeyboardInterrupt, as in a terminal: a child of a process
    # that ignores SIGINT (a test runner's worker may) inherits the ignore,
    # and Python then installs no handler of its own
    signal.signal(signal.SIGINT, signal.default_int_handler)
    series, out, marker = sys.argv[1:4]
    import workflows.stages as stages
    real, calls = stages.clusters_task, []

    def slow_third(*args):          # the third snapshot's finder takes long
        calls.append(1)
        if len(calls) == 3:
            open(marker, "w").close()
            time.sleep(120)
        return real(*args)

    stages.clusters_task = slow_third
    from workflows.cli import main
    sys.exit(main(["trace", series, "--out", out, "--quiet"]))
""")


def test_ctrl_c_during_trace_then_resume(toy, tmp_path):
    """SIGINT to ``clustertrace trace`` while it works on the third snapshot:
    the process exits with status 130 and a one-line message (no
    traceback); two snapshots' finder results are kept, the third is not
    marked done; a rerun computes the other three and gives the reference."""
    series, ref = toy
    out, marker = tmp_path / "out", tmp_path / "started"
    child = subprocess.Popen([sys.executable, "-c", _SIGINT_CHILD, str(series), str(out),
                              str(marker)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        t0 = time.monotonic()
        while not marker.exists():
            assert child.poll() is None, child.communicate()
            assert time.monotonic() - t0 < 120, "the run never reached snapshot 3"
            time.sleep(0.05)
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 130, err
    assert "Traceback" not in err
    assert "interrupted" in err and str(out) in err and "resume" in err
    done = _done(out)
    assert sorted(d.split(os.sep)[0] for d in done) == ["clusters", "clusters", "history"]
    assert not (out / "run.json").exists()
    r = pl.Pipeline(series, out, progress=False).run()
    assert r.computed["history"] == 0 and r.computed["clusters"] == 3
    _same_output(out, ref)
