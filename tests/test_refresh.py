"""The integrator's local refresh after sink events (issue 19): evaluating
only the gas whose SPH sums held the removed gas, and correcting the gravity
of the other starting gas by direct sums, gives the start-of-step
derivatives a full re-evaluation gives (to round-off with direct gravity,
to the tree's force error with the tree)."""
import numpy as np
import pytest

from refsolver.integrator import Integrator
from refsolver.params import ParameterError, SimParams
from refsolver.particle_edits import mark_modified, remove_gas
from refsolver.physics import Physics
from refsolver.state import State

KEYS = ("g_acc0", "g_dudt0", "g_h0", "g_rho0", "g_divv0", "s_acc0")


def cloud(n=1500, seed=3):
    """A cold uniform sphere of 1 pc and 100 Msun, with one sink at its centre
    and one outside it, which accretes nothing (so the gravity correction
    skips it)."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1)[:, None]
    pos = x * rng.random(n)[:, None] ** (1 / 3)
    vel = 0.3 * rng.normal(size=(n, 3))
    return State(t=0.0, pos=pos, vel=vel, mass=np.full(n, 100.0 / n), u=0.5, h=0.15,
                 id=np.arange(n), sink_pos=np.array([[0.0, 0, 0], [2.5, 0, 0]]),
                 sink_vel=np.zeros((2, 3)), sink_mass=np.array([5.0, 20.0]),
                 sink_spin=np.zeros((2, 3)), sink_t_form=np.zeros(2),
                 sink_id=np.array([n, n + 1]))


def accrete(state, derivs, t, r_acc=0.12):
    """Hook: every gas particle within r_acc of the sink joins it (mass and momentum)."""
    take = np.linalg.norm(state.pos - state.sink_pos[0], axis=1) < r_acc
    if not take.any():
        return
    m, ms = state.mass[take], state.sink_mass[0]
    mt = ms + m.sum()
    state.sink_pos[0] = (ms * state.sink_pos[0] + (m[:, None] * state.pos[take]).sum(0)) / mt
    state.sink_vel[0] = (ms * state.sink_vel[0] + (m[:, None] * state.vel[take]).sum(0)) / mt
    state.sink_mass[0] = mt
    remove_gas(state, take)
    mark_modified(state)


class Stop(Exception):
    pass


def first_substeps(method, refresh, substeps=3, individual=True):
    """The integrator memory after each of the first substeps (shared steps:
    every particle starts a step at each, so every refresh has all the gas
    as candidates)."""
    p = SimParams().updated({"gravity.method": method, "gravity.sink_softening": 0.02,
                             "integrator.refresh": refresh, "integrator.dt_max": 0.05,
                             "integrator.individual": individual, "hydro.h_tol": 1e-10})
    st = cloud()
    it = Integrator(Physics(p), p)
    seen = []

    def grab(state, info):
        mem = state.integrator
        seen.append({k: np.array(mem[k]) for k in KEYS} | {"id": state.id.copy()})
        if len(seen) == substeps:
            raise Stop

    with pytest.raises(Stop):
        it.advance(st, 1.0, hooks=[accrete], callback=grab)
    return seen


def assert_close(a, b, rtol):
    """Every particle's value within rtol of its own magnitude (a floor of
    1e-6 of the largest for values that pass through zero)."""
    for snap_a, snap_b in zip(a, b):
        assert np.array_equal(snap_a["id"], snap_b["id"])
        for k in KEYS:
            x, y = (s[k].reshape(len(s[k]), -1) for s in (snap_a, snap_b))
            mag = np.maximum(np.abs(y).max(axis=1), 1e-6 * np.abs(y).max())
            rel = (np.abs(x - y).max(axis=1) / mag).max()
            assert rel <= rtol, (k, rel)


@pytest.mark.parametrize("individual", [True, False])
def test_local_refresh_equals_full_with_direct_gravity(individual):
    full = first_substeps("direct", "full", individual=individual)
    local = first_substeps("direct", "local", individual=individual)
    # gas was accreted in the first substep, so the refresh ran
    assert len(full[0]["id"]) < 1500
    assert_close(local, full, 1e-7)   # h iterated to 1e-10: its noise, amplified in du/dt


def test_local_refresh_within_the_tree_error():
    full = first_substeps("tree", "full", individual=False)
    local = first_substeps("tree", "local", individual=False)
    assert_close(local, full, 3e-3)


def test_both_rings_are_needed(monkeypatch):
    """With one ring (the gas whose sums held the removed gas) the forces of
    their neighbours keep the old pressures: the check above would fail."""
    full = first_substeps("direct", "full", individual=False)
    one = Physics.removal_neighbours
    monkeypatch.setattr(Physics, "removal_neighbours",
                        lambda self, *a, **k: one(self, *a, rings=1))
    local = first_substeps("direct", "local", individual=False)
    with pytest.raises(AssertionError, match="g_acc0|g_dudt0|g_divv0"):
        assert_close(local, full, 1e-7)   # h iterated to 1e-10: its noise, amplified in du/dt


def test_refresh_option_is_checked():
    p = SimParams().updated({"integrator.refresh": "partial"})
    with pytest.raises(ParameterError, match="integrator.refresh"):
        Integrator(Physics(p), p)
