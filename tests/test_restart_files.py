"""Lean snapshots and the rolling restart files (issue #19, disk).

Ordinary snapshots hold the physical state only (what the analysis reads);
the integrator memory is in ``OUT/restart/{prefix}_restart.h5`` (the last
output) and ``{prefix}_restart_prev.h5`` (the one before), in the first
snapshot of a run and in every ``output.restart_every``-th.  Tested here:

* the lean snapshot holds every analysis column, bit for bit the values of a
  run that writes the full state, and the pipeline's tables of both runs are
  equal;
* its bytes per particle are those of the columns kept, the full state's
  those plus the memory arrays (no other data in either);
* a run killed at any point of an output's writes resumes bitwise (the
  restart files always hold the state of the last complete snapshot);
* a missing, truncated or stale restart file is a clear error naming the
  files and the ways on (never a silent approximate restart), also on the
  command line;
* files of the previous layout (the full state in every snapshot, no
  restart folder) read, restart and resume exactly.

Cheap physics (`simphysics.HarmonicPhysics`, 12 particles) where only the
bookkeeping matters; the real `Physics` with sinks (400 particles) for the
analysis columns.  About 15 s of CPU.
"""
import json
import os
import shutil
import sys

import h5py
import numpy as np
import pandas as pd
import pytest

import clustertrace as ct
from refsolver import simulation as sim
from refsolver.params import ParameterError, SimParams
from refsolver.state import State
from simphysics import HarmonicPhysics
from test_simulation import ring                 # the same scenes as those tests
from test_sink_run import clump
from workflows.cache import load_table
from workflows.cli import main

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "benchmarks"))
from bench_snapshot_bytes import tiled_state  # noqa: E402  (the benchmark's own tiling)

#: Gas and sink columns of an ordinary snapshot, with the bytes per row of
#: each (float64 / int64; pos, vel and spin are 3-vectors).
GAS_COLUMNS = {"id": 8, "pos": 24, "vel": 24, "mass": 8, "h": 8, "u": 8, "rho": 8}
SINK_COLUMNS = {"id": 8, "pos": 24, "vel": 24, "mass": 8, "t_form": 8, "r_acc": 8,
                "r_in": 8, "spin": 24}
MEMORY = sim.MEMORY_COLUMN_PREFIX


def assert_same_state(a, b, memory=True):
    """Bitwise equality of two states (and of their integrator memory)."""
    assert a.t == b.t and a.step == b.step
    for name in sim.PHYSICAL_FIELDS:
        va, vb = getattr(a, name), getattr(b, name)
        assert va.dtype == vb.dtype and np.array_equal(va, vb), name
    if memory:
        keys = sorted(k for k in a.integrator if not k.startswith("_"))
        assert keys == sorted(k for k in b.integrator if not k.startswith("_"))
        for k in keys:
            assert np.array_equal(a.integrator[k], b.integrator[k]), k


# ---------------------------------------------------------------- runs
def ring_params(t_end=0.5, **kw):
    """Six outputs (0.1 apart) of the ring; individual bins."""
    base = {"output.dt_out": 0.1, "output.t_end": t_end, "integrator.dt_max": 0.05}
    base.update(kw)
    return SimParams().updated(base)


def ring_run(out, t_end=0.5, **kw):
    return sim.run(ring(), ring_params(t_end, **kw), out, physics=HarmonicPhysics(),
                   progress=False)


def clump_params(**kw):
    base = {"hydro.enabled": False, "gravity.method": "direct",
            "gravity.sink_softening": 0.02, "integrator.dt_max": 0.05,
            "output.dt_out": 0.1, "output.t_end": 0.5, "sinks.enabled": True,
            "sinks.rho_crit": 2000.0, "sinks.r_out": 0.08, "sinks.r_in": 0.03,
            "sinks.r_crit": 0.08}
    base.update(kw)
    return SimParams().updated(base)


@pytest.fixture(scope="module")
def sink_runs(tmp_path_factory):
    """The clump run twice: ordinary snapshots, and the full state in every one."""
    root = tmp_path_factory.mktemp("sinkruns")
    lean = sim.run(clump(), clump_params(), root / "lean", progress=False)
    full = sim.run(clump(), clump_params(**{"output.restart_every": 1}), root / "full",
                   progress=False)
    assert lean.state.n_sinks >= 1 and len(lean.paths) == 6
    return root, lean, full


# ------------------------------------------------------- what a snapshot holds
def test_lean_snapshots_hold_the_analysis_columns(sink_runs):
    """After the first, each snapshot holds exactly the gas and sink columns
    the analysis reads, with the values of the full-state run bit for bit,
    the event log of its interval and the run metadata; the restart files
    are not members of the folder's series."""
    root, lean, full = sink_runs
    series, fseries = ct.open_series(str(root / "lean")), ct.open_series(str(root / "full"))
    assert len(series) == len(lean.paths) == 6          # restart/ is not in the series
    assert sorted(os.listdir(root / "lean" / sim.RESTART_DIR)) == [
        "snap_restart.h5", "snap_restart_prev.h5"]
    for k in range(1, len(series)):
        snap, ref = series[k], fseries[k]
        assert sorted(snap.gas.columns) == sorted(GAS_COLUMNS)
        assert sorted(snap.sinks.columns) == sorted(SINK_COLUMNS)
        assert "integrator" not in snap.meta and not sim.has_memory(snap.meta)
        assert {"code", "problem", "output_index", "step", "params", "energies"} \
            <= set(snap.meta)
        assert snap.meta["energies"] == ref.meta["energies"]
        for kind, cols in (("gas", GAS_COLUMNS), ("sinks", SINK_COLUMNS)):
            for col in cols:
                a, b = getattr(snap, kind)[col], getattr(ref, kind)[col]
                assert a.dtype == b.dtype and np.array_equal(a, b), (k, kind, col)
    assert any(len(series[k].sinks) for k in range(len(series)))
    ev, fev = series.events(), fseries.events()       # the logs tile time, as before
    for name in ("accretion", "creation", "creation_members"):
        assert getattr(ev, name).equals(getattr(fev, name)), name
    assert len(ev.creation) == lean.state.n_sinks
    # the first snapshot of a run holds the full state: a run can always restart at t0
    assert sim.has_memory(series[0].meta)


def _tables(res):
    """{(stage, table): DataFrame} of every table a pipeline run wrote (the
    clusters stage: one folder per snapshot)."""
    folders = dict(res.folders)
    folders.update({f"clusters[{i}]": f for i, f in enumerate(res.cluster_folders)})
    out = {}
    for stage, folder in folders.items():
        for dirpath, _, names in os.walk(folder):
            for name in sorted(names):
                if not name.endswith(".h5"):
                    continue
                path = os.path.join(dirpath, name)
                try:
                    out[stage, os.path.relpath(path, folder)] = load_table(path)
                except (KeyError, OSError):
                    continue                              # not a table
    return out


def test_pipeline_reads_lean_snapshots_as_before(sink_runs):
    """Every stage of the pipeline gives the same tables on the lean series as
    on the full-state one (the history, the sink and pre-sink tables read
    id, pos, vel, mass, u, h and rho from the snapshots)."""
    from workflows.pipeline import Pipeline
    root, _, _ = sink_runs
    results = {}
    for kind in ("lean", "full"):
        res = Pipeline(str(root / kind), str(root / f"pipe_{kind}"), progress=False).run(
            export=False)
        results[kind] = _tables(res)
    assert results["lean"].keys() == results["full"].keys()
    stages = {stage for stage, _ in results["lean"]}
    assert {"history", "sink_table", "presink", "timescales"} <= stages
    for name, table in results["lean"].items():
        pd.testing.assert_frame_equal(table, results["full"][name], obj=str(name))


def test_bytes_per_particle_are_those_of_the_columns_kept(sink_runs, tmp_path):
    """On disk, a lean snapshot costs 88 bytes per gas particle (the seven
    columns kept), a restart file 88 plus the integrator memory's arrays,
    and nothing else grows with N: the state of the run's last output (real
    columns, memory and event log) tiled to 1e4 and 2e4 particles gives
    files whose size grows by that per particle (to half a byte: HDF5's
    allocation), the fixed part (headers, metadata, sinks, events) being
    the same at both sizes.  The reduction
    per particle is (88 + memory) / 88, here with the real physics' memory
    (rkf2, sinks)."""
    root, lean, _ = sink_runs
    exact = sim.restart_state(lean.paths[-1])
    state, params, meta = exact.state, exact.params, exact.meta
    events = ct.open_snapshot(lean.paths[-1]).events
    mem = sum(np.asarray(v).nbytes for key, v in state.integrator.items()
              if key.startswith("g_")) / state.n_gas
    kept = sum(GAS_COLUMNS.values())
    assert kept == 88 and mem >= 200       # rkf2 + physics: 24 arrays, 272 B here
    sizes = {}
    for n in (10_000, 20_000):
        big = tiled_state(state, n)
        for memory in (False, True):
            snap = sim.state_snapshot(big, params, index=meta["output_index"],
                                      problem=meta["problem"], energies=meta["energies"],
                                      memory=memory)
            path = ct.write_snapshot(tmp_path / f"{n}_{memory}.h5", snap, events=events)
            sizes[n, memory] = os.path.getsize(path)
    for memory, slope in ((False, kept), (True, kept + mem)):
        grows = (sizes[20_000, memory] - sizes[10_000, memory]) / 10_000
        assert grows == pytest.approx(slope, abs=0.5), memory    # per particle
        fixed = sizes[10_000, memory] - slope * 10_000
        assert 0 < fixed < slope * 10_000 / 10                  # a small fixed part
    ratio = sizes[20_000, True] / sizes[20_000, False]
    assert ratio == pytest.approx((kept + mem) / kept, rel=0.05)
    print(f"{kept} B/particle lean, {kept + mem:.0f} restart file; at 2e4 particles "
          f"{sizes[20_000, False]} and {sizes[20_000, True]} bytes ({ratio:.2f}x)")


# -------------------------------------------------------- killed runs resume
class Killed(BaseException):
    """Stands for SIGKILL between two file writes."""


@pytest.mark.parametrize("kill_at", range(1, 8))
def test_a_run_killed_between_any_two_writes_resumes_bitwise(tmp_path, monkeypatch,
                                                             kill_at):
    """Output 0 writes the (full) snapshot, then the restart file; each later
    output the restart file (the old one kept as _prev), then the snapshot.
    Killed before write number ``kill_at``, the run resumes from its last
    complete snapshot with its exact state and ends bitwise in the
    uninterrupted run's state, integrator memory included."""
    ref = ring_run(tmp_path / "ref")
    out = tmp_path / "killed"
    real, calls = sim.write_snapshot, []

    def write(path, *args, **kwargs):
        calls.append(os.path.basename(path))
        if len(calls) == kill_at:
            raise Killed(path)
        return real(path, *args, **kwargs)

    monkeypatch.setattr(sim, "write_snapshot", write)
    with pytest.raises(Killed):
        ring_run(out)
    monkeypatch.setattr(sim, "write_snapshot", real)
    done = [k for k, _ in sim.find_snapshots(out)]
    assert done == list(range(len(done)))
    if not done:                                    # killed before the first snapshot
        assert kill_at == 1
        assert not os.path.exists(sim.restart_paths(out)[0])
        return
    point = sim.find_resume_point(out)
    assert point.index == done[-1]
    assert point.state_from in (point.path, *sim.restart_paths(out))
    res = sim.run(None, None, out, resume=True, physics=HarmonicPhysics(), progress=False)
    assert res.state_from == point.state_from
    assert_same_state(res.state, ref.state)
    # and the series is the uninterrupted one's
    for a, b in zip(sim.find_snapshots(out), sim.find_snapshots(tmp_path / "ref")):
        assert_same_state(sim.load_state(a[1])[0], sim.load_state(b[1])[0], memory=False)


def test_resume_uses_the_restart_file_of_the_last_snapshot(tmp_path):
    """The run to 0.2 continued to 0.5 (``resume``): the memory comes from
    restart/snap_restart.h5, the end state is the uninterrupted run's bit for
    bit, and the earlier files are left as they were."""
    ref = ring_run(tmp_path / "ref")
    out = tmp_path / "run"
    ring_run(out, t_end=0.2)
    before = {p: open(p, "rb").read() for _, p in sim.find_snapshots(out)}
    res = sim.run(None, ring_params(0.5), out, resume=True, physics=HarmonicPhysics(),
                  progress=False)
    assert res.restarted_from == str(out / "snap_00002.h5")
    assert res.state_from == sim.restart_paths(out)[0]
    assert_same_state(res.state, ref.state)
    assert all(open(p, "rb").read() == data for p, data in before.items())
    # the restart files now hold outputs 5 and 4
    idx = [sim.load_run(p)[2]["output_index"] for p in sim.restart_paths(out)]
    assert idx == [5, 4]


# ------------------------------------------------------------ clear errors
def test_missing_or_damaged_restart_file_is_a_clear_error(tmp_path, capsys):
    """Without an exact state for the last snapshot, ``resume`` and
    ``--resume`` stop with a message naming the snapshot, each restart file
    and why it does not serve, the snapshots that hold the full state, and
    ``--from`` for a new (approximate) run; nothing is written."""
    out = tmp_path / "run"
    ring_run(out)
    latest, previous = sim.restart_paths(out)
    data = open(latest, "rb").read()
    with open(latest, "wb") as fh:                 # truncated (a full disk, a bad copy)
        fh.write(data[:len(data) // 2])
    listing = sorted(os.listdir(out))
    with pytest.raises(sim.NoRestartState) as exc:
        sim.run(None, None, out, resume=True, physics=HarmonicPhysics(), progress=False)
    msg = str(exc.value)
    assert "snap_00005.h5 holds no integrator memory" in msg
    assert f"{latest}: unreadable" in msg
    assert f"{previous}: it holds output 4" in msg
    assert "full state are snap_00000.h5" in msg and "restart=PATH" in msg
    assert "from_snapshot" in msg
    assert sorted(os.listdir(out)) == listing

    # on the command line the same, in its own words
    os.unlink(latest)
    os.unlink(previous)
    assert main(["simulate", "ring", "--out", str(out), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{latest}: missing" in err and f"{previous}: missing" in err
    assert "--restart SNAP" in err and "clustertrace simulate --from SNAP" in err
    assert "=True" not in err and "restart=PATH" not in err


def test_restart_from_an_ordinary_middle_snapshot(tmp_path, capsys):
    """``--restart`` of a snapshot without an exact state is an error that
    says how to get one (``output.restart_every``); with it set, the run
    restarts bitwise from any k-th snapshot, and from the restart file
    itself."""
    out = tmp_path / "run"
    ref = ring_run(out)
    with pytest.raises(sim.NoRestartState, match="params.output.restart_every"):
        sim.run(None, None, tmp_path / "b", restart=out / "snap_00002.h5",
                physics=HarmonicPhysics(), progress=False)
    assert not (tmp_path / "b").exists()
    assert main(["simulate", "ring", "--out", str(tmp_path / "c"), "--restart",
                 str(out / "snap_00002.h5"), "--quiet"]) == 2
    assert "--set output.restart_every=K" in capsys.readouterr().err

    # restart_every = 2: snapshots 0, 2, 4 hold the full state
    every = tmp_path / "every"
    ring_run(every, **{"output.restart_every": 2})
    full = [k for k, p in sim.find_snapshots(every) if sim.has_memory(sim.load_run(p)[2])]
    assert full == [0, 2, 4]
    part = sim.run(None, None, tmp_path / "from2", restart=every / "snap_00002.h5",
                   physics=HarmonicPhysics(), progress=False)
    assert part.state_from == str(every / "snap_00002.h5")
    assert_same_state(part.state, ref.state)
    # the previous restart file (output 4) is an exact starting point itself
    prev = sim.restart_paths(out)[1]
    part = sim.run(None, None, tmp_path / "fromprev", restart=prev,
                   physics=HarmonicPhysics(), progress=False)
    assert part.paths[0].endswith("snap_00005.h5")
    assert_same_state(part.state, ref.state)


def test_restart_every_is_checked(tmp_path):
    with pytest.raises(ParameterError, match="output.restart_every"):
        ring_run(tmp_path, **{"output.restart_every": -1})


def test_a_stale_restart_file_does_not_match(tmp_path):
    """A restart file is taken only for the snapshot whose state it holds: a
    copy of another run's restart file with the same output index is
    refused (its particles differ)."""
    a, b = tmp_path / "a", tmp_path / "b"
    ring_run(a, t_end=0.2)
    p = ring_params(0.2)
    state = ring()
    state.vel *= 1.001                                # another run, same grid
    sim.run(state, p, b, physics=HarmonicPhysics(), progress=False)
    for src, dst in zip(sim.restart_paths(a), sim.restart_paths(b)):
        shutil.copy(src, dst)
    with pytest.raises(sim.NoRestartState, match="snap_restart.h5: its pos differs from the snapshot's"):
        sim.restart_state(b / "snap_00002.h5")


def test_fresh_run_protects_and_replaces_restart_files(tmp_path):
    """Restart files are output too: a fresh run refuses a folder that holds
    them (even without snapshots) unless ``overwrite``, which removes them."""
    ring_run(tmp_path, t_end=0.2)
    for _, path in sim.find_snapshots(tmp_path):
        os.unlink(path)
    with pytest.raises(sim.RunError, match="restart file.*overwrite=True"):
        ring_run(tmp_path, t_end=0.1)
    res = sim.run(ring(), ring_params(0.1), tmp_path, physics=HarmonicPhysics(),
                  progress=False, overwrite=True)
    assert len(res.paths) == 2
    assert [sim.load_run(p)[2]["output_index"] for p in sim.restart_paths(tmp_path)] \
        == [1, 0]


# ------------------------------------------------------- the previous layout
def _as_previous_layout(folder):
    """Make ``folder`` what the code before restart files wrote: the full state
    in every snapshot (``restart_every = 1``), parameters without
    ``output.restart_every``, no restart folder."""
    for _, path in sim.find_snapshots(folder):
        with h5py.File(path, "r+") as f:
            meta = json.loads(f.attrs["meta_json"])
            del meta["params"]["output"]["restart_every"]
            f.attrs["meta_json"] = json.dumps(meta)
    shutil.rmtree(os.path.join(folder, sim.RESTART_DIR))


def test_previous_layout_reads_restarts_and_resumes(tmp_path):
    """Snapshots that all carry the integrator memory (the previous code's)
    read as a series, restart exactly from any of them and resume; the
    resumed run goes on with ordinary snapshots and restart files."""
    old = tmp_path / "old"
    ring_run(old, t_end=0.3, **{"output.restart_every": 1})
    _as_previous_layout(old)
    ref = ring_run(tmp_path / "ref")
    series = ct.open_series(str(old))
    assert len(series) == 4 and all(sim.has_memory(s.meta) for s in series)
    assert any(c.startswith(MEMORY) for c in series[2].gas.columns)
    part = sim.run(None, ring_params(0.5), tmp_path / "from2",
                   restart=old / "snap_00002.h5", physics=HarmonicPhysics(), progress=False)
    assert part.state_from == str(old / "snap_00002.h5")
    assert_same_state(part.state, ref.state)
    res = sim.run(None, ring_params(0.5), old, resume=True, physics=HarmonicPhysics(),
                  progress=False)
    assert res.state_from == str(old / "snap_00003.h5")
    assert_same_state(res.state, ref.state)
    assert not sim.has_memory(sim.load_run(old / "snap_00005.h5")[2])
    assert os.path.exists(sim.restart_paths(old)[0])
    assert len(ct.open_series(str(old))) == 6



def test_demo_runs_afresh_when_its_restart_files_are_gone(tmp_path, capsys):
    """The demo owns its folder: a last snapshot without an exact state (the
    restart folder removed) makes it run afresh and say why, instead of
    stopping at `NoRestartState`."""
    from refsolver.problems import make_problem
    from workflows.demo import simulate
    problem = make_problem("evrard", n=100)
    problem.params.output.dt_out = 0.05
    problem.params.output.t_end = 0.05
    simulate(str(tmp_path), problem, progress=False)
    shutil.rmtree(tmp_path / sim.RESTART_DIR)
    with pytest.raises(sim.NoRestartState):
        sim.find_resume_point(tmp_path)
    capsys.readouterr()
    problem = make_problem("evrard", n=100)
    problem.params.output.dt_out = 0.05
    problem.params.output.t_end = 0.05
    summary = simulate(str(tmp_path), problem, progress=False)
    assert summary.replaced and summary.written == 2
    assert "no exact state of its last snapshot: running afresh" in capsys.readouterr().out
    assert sim.find_resume_point(tmp_path).state_from == sim.restart_paths(tmp_path)[0]
