"""The neighbour timestep limiter (Saitoh & Makino 2009) of the integrator.

`integrator.limiter = k`: a particle starting a step may not take a step
longer than 2^k times that of a neighbour (r < 2 h), and a particle in the
middle of a longer step is woken when a neighbour starts a step 2^k times
shorter (its step then ends at the end of the next substep).  The test
physics is a lattice of particles whose signal speed jumps when a "front"
passes them (a shock in miniature): without the limiter the particles ahead
of the front sit on long steps and notice it up to dt_max late; with it they
notice within a few of the front's steps.  Numbers are printed.
"""
import numpy as np
import pytest

from refsolver.integrator import Integrator
from refsolver.timebins import synchronised
from refsolver.params import ParameterError, SimParams
from refsolver.simulation import restart_state, run
from refsolver.state import Derivs, State

SPACING, HFACT = 1.0, 1.2
V_LO = 0.36                      # courant 0.3: dt = 0.3 h / v = 1.0 ahead of the front
V_HI = V_LO * 64                 # dt = 1/64 behind it
FRONT_SPEED = 16.0               # one spacing per 4 fine steps


class FrontPhysics:
    """Particles tied to their lattice sites by weak springs (a = -k (x - x_site)),
    with signal speed V_HI behind the front x < x0 + FRONT_SPEED t and V_LO
    ahead of it.  Units: any (code units pc, Myr here)."""

    def __init__(self, sites, stiffness=0.05, x0=10.5):
        self.sites = np.asarray(sites, float)
        self.k = float(stiffness)
        self.x0 = x0

    def wrap(self, pos):
        return pos

    def front(self, t):
        return self.x0 + FRONT_SPEED * t

    def derivatives(self, state, active=None, sink_active=None):
        n = state.n_gas
        site = self.sites[state.id]
        behind = state.pos[:, 0] < self.front(state.t)
        z = np.zeros(n)
        return Derivs(acc=-self.k * (state.pos - site), dudt=z.copy(), rho=np.ones(n),
                      h=state.h.copy(), omega=np.ones(n), pressure=z.copy(), cs=z.copy(),
                      vsig=np.where(behind, V_HI, V_LO), divv=z.copy(), phi=z.copy(),
                      sink_acc=np.zeros((0, 3)), sink_phi=np.zeros(0))

    def energies(self, state):
        site = self.sites[state.id]
        kin = 0.5 * float((state.mass * (state.vel ** 2).sum(1)).sum())
        pot = 0.5 * self.k * float((state.mass * ((state.pos - site) ** 2).sum(1)).sum())
        return {"kinetic": kin, "thermal": 0.0, "potential": pot, "total": kin + pot}


def lattice(nx=40, ny=2, nz=2, seed=3):
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"),
                 -1).reshape(-1, 3) * SPACING
    rng = np.random.default_rng(seed)
    vel = 0.05 * rng.normal(size=g.shape)        # small oscillations about the sites
    n = len(g)
    state = State(t=0.0, pos=g.copy(), vel=vel, mass=1.0, u=0.0, h=HFACT * SPACING,
                  id=np.arange(n))
    return state, g


def params(limiter, scheme="rkf2", individual=True):
    return SimParams().updated({"integrator.dt_max": 1.0, "integrator.max_bins": 12,
                                "integrator.limiter": limiter, "integrator.scheme": scheme,
                                "integrator.individual": individual,
                                "integrator.force_factor": 10.0,   # Courant-limited
                                "output.dt_out": 1.0, "output.t_end": 2.0})


def _run(limiter, scheme="rkf2", individual=True, t_end=2.0):
    """Integrate the front problem; return (notice delays [time], energy error,
    number of limiter violations seen, number of wake-ups seen, updates)."""
    state, sites = lattice()
    phys = FrontPhysics(sites)
    p = params(limiter, scheme, individual)
    it = Integrator(phys, p)
    it.initialize(state)
    e0 = phys.energies(state)["total"]
    n = state.n_gas
    arrival = (sites[:, 0] - phys.x0) / FRONT_SPEED       # time the front reaches a site
    noticed = np.full(n, np.inf)
    stats = {"violations": 0, "wakes": 0}
    k = max(limiter, 0)

    def check(st, info):
        mem = st.integrator
        start = synchronised(st)
        t = st.t
        first = start & (t >= arrival) & ~np.isfinite(noticed)
        noticed[first] = t
        stats["wakes"] += int((mem["g_wake"] != 0).sum())
        if limiter and info["tick"] < it.nticks:
            bins = mem["g_bin"]
            d = np.linalg.norm(st.pos[:, None] - st.pos[None], axis=-1)
            near = (d < 2 * st.h[:, None]) & ~np.eye(n, dtype=bool)
            i, j = np.nonzero(near & start[:, None])
            bad = (bins[j] < bins[i] - k) & (mem["g_wake"][j] == 0)
            stats["violations"] += int(bad.sum())

    it.advance(state, t_end, callback=check)
    err = abs(phys.energies(state)["total"] / e0 - 1)
    passed = (arrival > 0) & (arrival < t_end - 1.0)
    return (noticed[passed] - arrival[passed], err, stats, int(state.integrator["n_updates"]))


@pytest.mark.parametrize("scheme", ["rkf2", "leapfrog"])
def test_limiter_wakes_particles_ahead_of_a_front(scheme):
    late_off, err_off, _, upd_off = _run(0, scheme)
    late_on, err_on, st_on, upd_on = _run(2, scheme)
    _, err_glob, _, upd_glob = _run(0, scheme, individual=False)
    dt_hi = 0.3 * HFACT * SPACING / V_HI
    print(f"{scheme}: the front is noticed at most {late_off.max():.4f} late without the "
          f"limiter, {late_on.max():.4f} with k = 2 (fine step {dt_hi:.4f}); "
          f"{st_on['wakes']} wake-ups; energy error {err_off:.1e} / {err_on:.1e} / "
          f"{err_glob:.1e} (off / on / global); updates {upd_off} / {upd_on} / {upd_glob}")
    assert late_off.max() > 0.3                 # long steps: noticed late
    assert late_on.max() < 8 * dt_hi            # woken: within a few fine steps
    assert st_on["violations"] == 0 and st_on["wakes"] > 0
    assert upd_on < 0.8 * upd_glob              # still cheaper than global steps
    assert err_on < 1e-3


def test_woken_steps_are_accurate():
    """Oscillator energy over the run (rkf2): an interrupted (woken) step has
    no half-step rate; it is predicted with f0 and Heun-corrected with the
    end rate, so it stays second order.  (An uncorrected Euler velocity
    update gave 1.5e-3 here, above the error without the limiter.)"""
    _, err_off, _, _ = _run(0)
    _, err_on, st, _ = _run(2)
    _, err_glob, _, _ = _run(0, individual=False)
    print(f"oscillator energy error: {err_off:.2e} without, {err_on:.2e} with the limiter "
          f"({st['wakes']} wake-ups), {err_glob:.2e} with global steps")
    assert st["wakes"] > 100
    assert err_on < 1e-4 and err_on < err_off / 10


def test_limiter_parameter_is_checked():
    state, sites = lattice()
    with pytest.raises(ParameterError, match="limiter"):
        Integrator(FrontPhysics(sites), params(-1))
    with pytest.raises(ParameterError, match="limiter"):
        Integrator(FrontPhysics(sites), params(12))


def test_restart_with_limiter_is_bitwise(tmp_path):
    state, sites = lattice()
    p = params(2)
    full = run(state, p, tmp_path / "a", progress=False, physics=FrontPhysics(sites))
    (tmp_path / "b").mkdir()
    snap = tmp_path / "a" / "snap_00001.h5"
    part = run(None, None, tmp_path / "b", restart=snap, progress=False,
               physics=FrontPhysics(sites))
    a, b = full.state, part.state
    for name in ("pos", "vel", "u", "h"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for key, val in a.integrator.items():
        if not key.startswith("_"):
            np.testing.assert_array_equal(np.asarray(val), np.asarray(b.integrator[key]),
                                          err_msg=key)
    exact = restart_state(snap)                  # from the run's previous restart file
    assert exact.source != str(snap)
    assert exact.state.integrator["g_wake"].sum() == 0   # outputs are synchronised
