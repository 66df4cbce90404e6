"""Sinks through the run driver: `refsolver.simulation.run` with
``params.sinks.enabled`` adds the sink module (creation, accretion, event
logs) and its timestep limiter itself, with the real `Physics`."""
import functools

import numpy as np
import pytest

import clustertrace as ct
from refsolver.params import SimParams
from refsolver.physics import Physics
from refsolver.simulation import load_state, run, run_physics
from refsolver.sinks import SinkModule, sink_timestep_limit
from refsolver.state import State

STATE_FIELDS = ("t", "step", "pos", "vel", "mass", "u", "h", "id", "rho", "sink_pos",
                "sink_vel", "sink_mass", "sink_spin", "sink_id", "sink_t_form")
N = 400


def clump(n=N, seed=1):
    """A cold, slowly rotating uniform ball of 20 Msun in 0.3 pc (free-fall
    time 0.6 Myr) with a 0.05 pc/Myr velocity noise that seeds fragments."""
    rng = np.random.default_rng(seed)
    r = 0.3 * rng.random(n) ** (1 / 3)
    d = rng.normal(size=(n, 3))
    pos = r[:, None] * d / np.linalg.norm(d, axis=1)[:, None]
    vel = 0.05 * rng.normal(size=(n, 3)) + np.cross([0.0, 0.0, 0.3], pos)
    return State(t=0.0, pos=pos, vel=vel, mass=20.0 / n, u=1e-4, h=0.05,
                 id=np.arange(1, n + 1))


def clump_params(**kw):
    """Pressure-less gas (the real `Physics`: density, div v, exact gravity) with
    sinks enabled; 6 snapshots to 0.5 Myr."""
    base = {"hydro.enabled": False, "gravity.method": "direct",
            "gravity.sink_softening": 0.02,
            "integrator.dt_max": 0.05, "output.dt_out": 0.1, "output.t_end": 0.5,
            "sinks.enabled": True, "sinks.rho_crit": 2000.0, "sinks.r_out": 0.08,
            "sinks.r_in": 0.03, "sinks.r_crit": 0.08}
    base.update(kw)
    return SimParams().updated(base)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sinkrun")
    p = clump_params(**{"output.restart_every": 1})   # every snapshot a restart point
    return run(clump(), p, out, progress=False), out


def assert_same_state(a, b, transient=True):
    """Bitwise equality of two states and their integrator memory (with the
    transient ``_`` keys, which snapshots do not hold, unless ``transient``
    is False)."""
    for f in STATE_FIELDS:
        va, vb = getattr(a, f), getattr(b, f)
        assert np.array_equal(va, vb), f
        assert np.asarray(va).dtype == np.asarray(vb).dtype, f
    keys = sorted(k for k in a.integrator if transient or not k.startswith("_"))
    assert keys == sorted(k for k in b.integrator if transient or not k.startswith("_"))
    for k in keys:
        assert np.array_equal(a.integrator[k], b.integrator[k]), k


def test_run_adds_the_sink_module_and_limiter_only_when_enabled():
    p = clump_params()
    hooks, lim = run_physics(p)
    assert len(hooks) == 1 and isinstance(hooks[0], SinkModule)
    assert len(lim) == 1 and lim[0].func is sink_timestep_limit
    assert lim[0].keywords["params"] is p
    # the caller's own sink module and limiter are not doubled
    own = SinkModule(p.sinks, p.gravity.G)
    own_lim = functools.partial(sink_timestep_limit, params=p.sinks)
    hooks, lim = run_physics(p, [own], [own_lim])
    assert hooks == [own] and lim == [own_lim]
    # disabled: nothing added
    off = p.updated({"sinks.enabled": False})
    assert run_physics(off, [print]) == ([print], [])


def test_sinks_form_and_the_logs_account_for_every_vanished_particle(full_run):
    res, out = full_run
    series = ct.open_series(str(out))
    assert len(series) == 6
    last = series[-1]
    assert len(last.sinks) >= 3 and len(last.gas) < 300
    # ids in the creation members and accretion logs == ids missing from the gas
    ev = series.events()
    logged = np.concatenate([ev.accretion["gas_id"], ev.creation_members["gas_id"]])
    assert len(np.unique(logged)) == len(logged)          # each id logged once
    missing = np.setdiff1d(np.arange(1, N + 1), last.gas["id"])
    np.testing.assert_array_equal(np.sort(logged), missing)
    assert set(ev.creation["sink_id"]) == set(last.sinks["id"])
    # every interval's log holds exactly what vanished in that interval
    for k in range(1, len(series)):
        log = series[k].events
        gone = np.setdiff1d(series[k - 1].gas["id"], series[k].gas["id"])
        ids = np.concatenate([log.accretion["gas_id"], log.creation_members["gas_id"]])
        np.testing.assert_array_equal(np.sort(ids), gone)
    # each sink's mass = its creation members + what it accreted
    m0 = dict(zip(series[0].gas["id"], series[0].gas["mass"]))
    for sid, m in zip(last.sinks["id"], last.sinks["mass"]):
        members = ev.creation_members.loc[ev.creation_members["sink_id"] == sid, "gas_id"]
        acc = ev.accretion.loc[ev.accretion["sink_id"] == sid, "mass"].sum()
        assert m == pytest.approx(sum(m0[g] for g in members) + acc, rel=1e-13)
    # total mass conserved to round-off at every snapshot
    for k in range(len(series)):
        s = series[k]
        total = s.gas["mass"].sum() + (s.sinks["mass"].sum() if len(s.sinks) else 0.0)
        assert total == pytest.approx(20.0, rel=1e-13)
    assert res.state.mass.sum() + res.state.sink_mass.sum() == pytest.approx(20.0, rel=1e-14)


def test_restart_from_a_middle_snapshot_is_bitwise(full_run, tmp_path):
    res, out = full_run
    series = ct.open_series(str(out))
    k = next(i for i in range(len(series)) if len(series[i].sinks))  # sinks exist there
    assert 0 < k < len(series) - 1
    part = run(None, None, tmp_path, restart=res.paths[k], progress=False)
    assert_same_state(part.state, res.state)
    # the restarted run writes the same later event logs
    for a, b in zip(res.paths[k + 1:], part.paths):
        la, lb = ct.open_snapshot(a).events, ct.open_snapshot(b).events
        for name in ("accretion", "creation", "creation_members"):
            da, db = getattr(la, name), getattr(lb, name)
            assert da.equals(db), name
    st, _ = load_state(part.paths[-1])
    assert_same_state(st, res.state, transient=False)
    assert "g_phys_omega" in st.integrator      # the physics memory is in the file


def test_physics_uses_the_run_external_potential_frame():
    p = SimParams().updated({"extpot.enabled": True, "extpot.phase0": 0.3,
                             "extpot.frame_origin": [100.0, 8000.0, 0.0],
                             "extpot.frame_velocity": [-200.0, 10.0, 0.0]})
    ph = Physics(p)
    ref = p.extpot.potential(G=p.gravity.G)
    x = np.array([[1.0, 2.0, 3.0], [-5.0, 0.5, 0.0]])
    for t in (0.0, 1.5):
        np.testing.assert_array_equal(ph.extpot.potential(x, t), ref.potential(x, t))
    assert ph.extpot.frame_origin.tolist() == [100.0, 8000.0, 0.0]
