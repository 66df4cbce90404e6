"""refsolver.simulation (run driver, snapshots, restart, events) and the
``clustertrace simulate`` command."""
import io
import os
import sys
import types

import numpy as np
import pytest

import clustertrace as ct
from refsolver.particle_edits import add_sinks, remove_gas
from refsolver.timebins import synchronised
from refsolver.params import ParameterError, SimParams
from refsolver.events import EventRecorder
from refsolver.simulation import (MEMORY_COLUMN_PREFIX, RunError, find_snapshots,
                                  load_state, restart_paths, run)
from refsolver.state import State
from simphysics import HarmonicPhysics, SelfGravityPhysics
from workflows.cli import main

STATE_FIELDS = ("t", "step", "pos", "vel", "mass", "u", "h", "id", "rho", "sink_pos",
                "sink_vel", "sink_mass", "sink_spin", "sink_id", "sink_t_form")


def assert_same_state(a, b):
    """Bitwise equality of two states, integrator memory included."""
    for f in STATE_FIELDS:
        va, vb = getattr(a, f), getattr(b, f)
        assert np.array_equal(va, vb), f
        assert np.asarray(va).dtype == np.asarray(vb).dtype, f
    assert sorted(a.integrator) == sorted(b.integrator)
    for k in a.integrator:
        assert np.array_equal(a.integrator[k], b.integrator[k]), k


def ring(n=12):
    """Circular orbits of different radii in a = -x (mixed bins)."""
    r = np.linspace(0.2, 2.0, n)
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pos = np.c_[r * np.cos(phi), r * np.sin(phi), np.zeros(n)]
    vel = np.c_[-r * np.sin(phi), r * np.cos(phi), np.zeros(n)]
    return State(t=0.0, pos=pos, vel=vel, mass=1.0, u=1.0, h=0.02, id=np.arange(n) + 1)


def cloud(n=100, seed=2, mass=20.0):
    """A cold, centrally concentrated cloud (rho ~ r^-1), 1 pc, 20 Msun."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0, 1, n) ** 1.5
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    return State(t=0.0, pos=r[:, None] * d, vel=np.zeros((n, 3)), mass=mass / n, u=0.0,
                 h=0.1, id=np.arange(n) + 1000)


class ToySinks:
    """A deterministic stand-in for the sink module: at t >= t_form the 6
    synchronised particles nearest the origin become a sink; afterwards
    synchronised gas within r_acc of it is accreted.  Stateless (decides from
    the State alone), so restarts stay exact."""

    def __init__(self, t_form=0.1, r_acc=0.12):
        self.t_form, self.r_acc, self.rec = t_form, r_acc, None

    def attach(self, recorder):
        self.rec = recorder

    def __call__(self, state, derivs, t):
        sync = synchronised(state)
        if state.n_sinks == 0:
            if t < self.t_form:
                return
            r = np.linalg.norm(state.pos, axis=1)
            take = np.zeros(state.n_gas, bool)
            take[np.argsort(np.where(sync, r, np.inf), kind="stable")[:6]] = True
            m = state.mass[take]
            com = (m[:, None] * state.pos[take]).sum(0) / m.sum()
            cov = (m[:, None] * state.vel[take]).sum(0) / m.sum()
            ids = state.id[take]
            remove_gas(state, take)
            add_sinks(state, [com], [cov], [m.sum()], [ids[0]], t)
            self.rec.creation(t, ids[0], ids[0], ids)
            return
        d = np.linalg.norm(state.pos - state.sink_pos[0], axis=1)
        take = sync & (d < self.r_acc)
        if take.any():
            m, ms = state.mass[take], state.sink_mass[0]
            mom = ms * state.sink_vel[0] + (m[:, None] * state.vel[take]).sum(0)
            cen = ms * state.sink_pos[0] + (m[:, None] * state.pos[take]).sum(0)
            self.rec.accretion(t, state.id[take], state.sink_id[0], state.pos[take],
                               state.vel[take], m)
            state.sink_mass = state.sink_mass + np.r_[m.sum(), np.zeros(state.n_sinks - 1)]
            state.sink_vel[0] = mom / state.sink_mass[0]
            state.sink_pos[0] = cen / state.sink_mass[0]
            remove_gas(state, take)


def sg_params(**kv):
    base = {"integrator.dt_max": 0.1, "gravity.method": "direct", "output.dt_out": 0.1,
            "output.t_end": 0.3}
    base.update(kv)
    return SimParams().updated(base)


def test_series_times_names_columns(tmp_path):
    p = SimParams().updated({"output.dt_out": 0.1, "output.t_end": 0.5,
                             "output.prefix": "osc", "integrator.dt_max": 0.05})
    res = run(ring(), p, tmp_path, physics=HarmonicPhysics(), progress=False)
    names = [os.path.basename(x) for x in res.paths]
    assert names == [f"osc_{k:05d}.h5" for k in range(6)]
    series = ct.open_series(str(tmp_path))
    np.testing.assert_array_equal(series.times, [k * 0.1 for k in range(6)])
    snap = series[3]
    # an ordinary snapshot: the physical state, no integrator memory
    assert sorted(snap.gas.columns) == sorted(("id", "pos", "vel", "mass", "h", "u", "rho"))
    assert "integrator" not in snap.meta
    np.testing.assert_array_equal(snap.gas["id"], np.arange(12) + 1)
    assert SimParams.from_dict(snap.meta["params"]) == p
    assert snap.meta["output_index"] == 3 and snap.meta["code"] == "refsolver"
    en = [series[k].meta["energies"]["total"] for k in range(6)]
    assert np.ptp(en) / abs(en[0]) < 1e-3
    ev = series.events()  # every file has a log; the logs tile time
    assert len(ev.accretion) == 0 and ev.t_end == pytest.approx(0.5)
    # the state written is the state in memory: the physical state in the
    # snapshot, all of it (integrator memory included) in the restart file
    st, pp = load_state(res.paths[-1])
    assert st.integrator == {} and pp == p
    st.integrator = res.state.integrator
    assert_same_state(st, res.state)
    st, pp = load_state(restart_paths(tmp_path, "osc")[0])
    assert_same_state(st, res.state)
    assert pp == p
    # the first snapshot of a run holds the full state too
    first = ct.open_snapshot(res.paths[0])
    assert "integrator" in first.meta and any(
        c.startswith(MEMORY_COLUMN_PREFIX) for c in first.gas.columns)


def test_restart_bitwise_with_bins_and_sinks(tmp_path):
    p = sg_params(**{"output.restart_every": 1})   # every snapshot a restart point
    bins = []

    def watch(state, derivs, t):
        bins.append(int(state.integrator["g_bin"].max()))

    full = run(cloud(), p, tmp_path / "full", physics=SelfGravityPhysics(p), progress=False,
               hooks=[ToySinks(), watch])
    assert max(bins) >= 4  # individual bins really in use
    assert full.state.n_sinks == 1 and full.state.n_gas < 94  # formed and accreted
    for k in (1, 2):  # 1: before the sink formed (t = 0.1 on the boundary), 2: after
        part = run(None, None, tmp_path / f"from{k}", restart=full.paths[k],
                   physics=SelfGravityPhysics(p), progress=False, hooks=[ToySinks()])
        assert part.restarted_from == full.paths[k]
        assert_same_state(part.state, full.state)
    series = ct.open_series(str(tmp_path / "full"))
    ev = series.events()
    assert ev.creation["n_members"].tolist() == [6]
    sink_mass = ct.open_snapshot(full.paths[-1]).sinks["mass"][0]
    members = ev.creation_members["gas_id"].to_numpy()
    acc_mass = ev.accretion["mass"].sum()
    assert sink_mass == pytest.approx(6 * 0.2 + acc_mass, rel=1e-12)
    assert len(set(members) | set(ev.accretion["gas_id"])) == 100 - full.state.n_gas


def test_restart_bitwise_leapfrog(tmp_path):
    p = SimParams().updated({"integrator.scheme": "leapfrog", "output.dt_out": 0.25,
                             "output.t_end": 1.0, "integrator.dt_max": 0.25,
                             "output.restart_every": 2})
    full = run(ring(), p, tmp_path / "a", physics=HarmonicPhysics(), progress=False)
    part = run(None, None, tmp_path / "b", restart=full.paths[2],
               physics=HarmonicPhysics(), progress=False)
    assert part.state_from == full.paths[2]      # output 2: a full-state snapshot
    assert_same_state(part.state, full.state)
    assert len(np.unique(full.state.integrator["g_bin"])) > 2


def test_resume_after_an_interrupted_run(tmp_path):
    p = sg_params()
    full = run(cloud(), p, tmp_path / "full", physics=SelfGravityPhysics(p), progress=False,
               hooks=[ToySinks()])

    def crash(state, derivs, t):
        if t > 0.25:
            raise KeyboardInterrupt

    out = tmp_path / "killed"
    with pytest.raises(KeyboardInterrupt):
        run(cloud(), p, out, physics=SelfGravityPhysics(p), progress=False,
            hooks=[ToySinks(), crash])
    assert [k for k, _ in find_snapshots(out)] == [0, 1, 2]
    (out / ".snap_00003.h5.x1y2.tmp").write_bytes(b"partial")  # a killed write
    res = run(None, p, out, resume=True, physics=SelfGravityPhysics(p), progress=False,
              hooks=[ToySinks()])
    assert res.restarted_from.endswith("snap_00002.h5")
    assert_same_state(res.state, full.state)
    again = run(None, p, out, resume=True, physics=SelfGravityPhysics(p), progress=False)
    assert again.paths == [] and again.state.t == pytest.approx(0.3)


def test_fresh_run_protects_existing_output(tmp_path):
    p = SimParams().updated({"output.t_end": 0.2})
    run(ring(), p, tmp_path, physics=HarmonicPhysics(), progress=False)
    with pytest.raises(RunError, match="resume=True.*overwrite=True"):
        run(ring(), p, tmp_path, physics=HarmonicPhysics(), progress=False)
    res = run(ring(), p.updated({"output.t_end": 0.1}), tmp_path, physics=HarmonicPhysics(),
              progress=False, overwrite=True)
    assert [k for k, _ in find_snapshots(tmp_path)] == [0, 1] and len(res.paths) == 2


def test_output_grid_and_start_errors(tmp_path):
    with pytest.raises(ParameterError, match="multiple of output.dt_out"):
        run(ring(), SimParams().updated({"output.t_end": 0.25}), tmp_path,
            physics=HarmonicPhysics(), progress=False)
    with pytest.raises(RunError, match="nothing to run"):
        run(None, None, tmp_path, physics=HarmonicPhysics(), progress=False)
    with pytest.raises(RunError, match="restart=PATH or resume=True"):
        run(None, None, tmp_path, restart="x.h5", resume=True)


def test_event_recorder_intervals():
    rec = EventRecorder()
    first = rec.flush(0.0)
    assert first.t_start == -np.inf and first.t_end == 0.0
    rec.creation(0.05, 7, 7, [7, 8, 9])
    rec.accretion(0.07, [10, 11], 7, np.ones((2, 3)), np.zeros((2, 3)), [0.5, 0.5])
    assert rec.n_pending == 3
    log = rec.flush(0.1)
    assert (log.t_start, log.t_end) == (0.0, 0.1)
    assert log.creation["n_members"].tolist() == [3]
    assert log.accretion["gas_id"].tolist() == [10, 11]
    assert rec.flush(0.2).accretion.empty and rec.t_start == 0.2
    with pytest.raises(ValueError, match="protosink"):
        rec.creation(0.3, 1, 99, [1, 2])


def test_progress_bar(tmp_path):
    buf = io.StringIO()
    run(ring(), SimParams().updated({"output.t_end": 0.2}), tmp_path,
        physics=HarmonicPhysics(), stream=buf)
    text = buf.getvalue()
    assert "t=0.2/0.2 Myr" in text and "part/s" in text and "steps" in text


# ----------------------------------------------------- lazy imports and the CLI
@pytest.fixture
def fake_modules(monkeypatch):
    """Stand-ins for refsolver.problems and refsolver.physics (not merged yet)."""
    problems = types.ModuleType("refsolver.problems")

    def make_problem(name, n=None, seed=1):
        if name != "ring":
            raise ParameterError(f"unknown problem {name!r}; known: ['ring']")
        params = SimParams().updated({"output.t_end": 0.2, "output.seed": seed})
        return types.SimpleNamespace(state=ring(n or 12), params=params, name=name)

    problems.make_problem = make_problem
    physics = types.ModuleType("refsolver.physics")
    physics.Physics = lambda params: HarmonicPhysics()
    monkeypatch.setitem(sys.modules, "refsolver.problems", problems)
    monkeypatch.setitem(sys.modules, "refsolver.physics", physics)


def test_problem_name_and_default_physics(tmp_path, fake_modules):
    res = run("ring", None, tmp_path, progress=False)
    assert res.state.t == pytest.approx(0.2) and len(res.paths) == 3
    assert ct.open_snapshot(res.paths[0]).meta["problem"] == "ring"


def test_cli_simulate_run_restart_resume(tmp_path, fake_modules, capsys):
    out = tmp_path / "run"
    cfg = tmp_path / "p.toml"
    cfg.write_text("[integrator]\ntolerance = 1e-4\n[output]\ndt_out = 0.05\n")
    assert main(["simulate", "ring", "--out", str(out), "--n", "8", "--t-end", "0.2",
                 "--params", str(cfg), "--set", "integrator.scheme=leapfrog",
                 "--set", "output.prefix='ring'", "--set", "output.restart_every=2",
                 "--quiet"]) == 0
    assert "5 snapshot(s)" in capsys.readouterr().out
    series = ct.open_series(str(out))
    assert len(series) == 5 and len(series[0].gas) == 8
    p = SimParams.from_dict(series[0].meta["params"])
    assert (p.integrator.scheme, p.integrator.tolerance, p.output.prefix) == \
        ("leapfrog", 1e-4, "ring")
    # continue the run to a later time, from a snapshot or the last one
    assert main(["simulate", "ring", "--out", str(out), "--restart",
                 str(out / "ring_00002.h5"), "--t-end", "0.3", "--quiet"]) == 0
    assert len(ct.open_series(str(out))) == 7
    assert main(["simulate", "ring", "--out", str(out), "--resume", "--t-end", "0.35",
                 "--set", "output.prefix=ring", "--quiet"]) == 0
    assert len(ct.open_series(str(out))) == 8
    capsys.readouterr()
    assert main(["simulate", "ring", "--out", str(out), "--set", "output.prefix=ring",
                 "--quiet"]) == 2  # a fresh run would clobber the series
    assert "--resume to continue" in capsys.readouterr().err


@pytest.mark.parametrize("opt, msg", [
    ("integrator.tolerence=1e-4", "unknown parameter 'integrator.tolerence'; integrator has"),
    ("integ.tolerance=1e-4", "unknown parameter 'integ.tolerance'; expected section.key"),
    ("integrator.tolerance", "expected section.key=value"),
    ("integrator.tolerance=fast", "integrator.tolerance = 'fast': expected a float like 0.001"),
    ("integrator.individual=1", "integrator.individual = 1: expected a boolean (true or false)"),
])
def test_cli_bad_set_is_a_clear_error(tmp_path, capsys, opt, msg):
    # no problem module needed: the options are checked before anything runs
    assert main(["simulate", "ring", "--out", str(tmp_path), "--set", opt]) == 2
    err = capsys.readouterr().err
    assert err.startswith("clustertrace: error: --set") and msg in err
    assert not os.listdir(tmp_path)


def test_cli_missing_problem_module_is_explained(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "refsolver.problems", None)  # import fails
    assert main(["simulate", "ring", "--out", str(tmp_path), "--quiet"]) == 2
    assert "refsolver.problems is not available" in capsys.readouterr().err
