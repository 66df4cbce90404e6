"""refsolver.integrator: RKF 1(2) (thesis eqs. 2.46-2.48), KDK leapfrog,
power-of-two timestep bins, cooling split, hooks and particle-set changes."""
import numpy as np
import pytest

from refsolver.cooling import KoyamaInutsukaCooling
from refsolver.integrator import Integrator
from refsolver.particle_edits import add_sinks, remove_gas
from refsolver.timebins import IntegratorError, synchronised, timesteps
from refsolver.params import ParameterError, SimParams
from refsolver.state import State
from simphysics import HarmonicPhysics, KeplerPhysics, SelfGravityPhysics, StaticHeatedGas

PERIOD = 2 * np.pi  # of the unit oscillator [Myr]
GM = 4 * np.pi ** 2  # Kepler: period 1 Myr at a = 1 pc


def fixed_step(dt, scheme="rkf2", **more):
    """Parameters with every step = dt_max = dt (all limits switched off)."""
    kv = {"integrator.dt_max": dt, "integrator.tolerance": 1e30,
          "integrator.force_factor": 1e30, "integrator.courant": 1e30,
          "integrator.scheme": scheme}
    kv.update(more)
    return SimParams().updated(kv)


def one(pos, vel, h=1.0):
    return State(t=0.0, pos=[pos], vel=[vel], mass=1.0, u=0.0, h=h, id=[0])


def oscillator_error(nsteps, scheme="rkf2"):
    st = one([1, 0, 0], [0, 0, 0])
    Integrator(HarmonicPhysics(), fixed_step(PERIOD / nsteps, scheme)).advance(st, PERIOD)
    err = np.sqrt(((st.pos - [1, 0, 0]) ** 2).sum() + (st.vel ** 2).sum())
    energy = 0.5 * ((st.pos ** 2).sum() + (st.vel ** 2).sum())
    return err, energy / 0.5 - 1, st


def test_one_step_is_eq_246():
    dt = 0.3
    st = one([1.0, 0.5, 0], [0.2, -0.1, 0.3])
    Integrator(HarmonicPhysics(2.0), fixed_step(dt)).advance(st, dt)
    x0, v0 = np.array([1.0, 0.5, 0]), np.array([0.2, -0.1, 0.3])
    a0 = -2.0 * x0
    xh, vh = x0 + dt / 2 * v0, v0 + dt / 2 * a0
    x1 = x0 + dt * (v0 / 256 + 255 / 256 * vh)
    v1 = v0 + dt * (a0 / 256 + 255 / 256 * (-2.0 * xh))
    np.testing.assert_array_equal(st.pos[0], x1)
    np.testing.assert_array_equal(st.vel[0], v1)
    assert st.integrator["n_eval"] == 3  # start, half step, end (FSAL)
    np.testing.assert_array_equal(st.integrator["g_acc0"][0], -2.0 * x1)


def test_rkf2_error_ratio_four_then_first_order_term():
    errs = [oscillator_error(n)[0] for n in (16, 32, 64, 128)]
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    print("RKF2 oscillator error ratios (T/16 -> T/128):", np.round(ratios, 3))
    assert np.all((ratios > 3.85) & (ratios < 4.15))
    # eq. 2.46 is first order with a tiny coefficient: the local error is
    # -dt^2/512 f'f, which for the oscillator grows the energy by dt^2/256 per
    # step, 2 pi dt / 256 per period; it dominates once dt < ~T/500.
    dt = PERIOD / 2048
    _, de, _ = oscillator_error(2048)
    print(f"relative energy error after one period, dt = T/2048: {de:.4e} "
          f"(first-order term 2 pi dt/256 = {2 * np.pi * dt / 256:.4e})")
    assert de == pytest.approx(2 * np.pi * dt / 256, rel=0.01)


def kepler_run(eps, orbits=3, e=0.5):
    rp, vp = 1 - e, np.sqrt(GM * (1 + e) / (1 - e))
    st = one([rp, 0, 0], [0, vp, 0], h=0.1)
    p = SimParams().updated({"integrator.dt_max": 0.05, "integrator.tolerance": eps,
                             "integrator.force_factor": 1e30, "integrator.courant": 1e30})
    ph = KeplerPhysics(GM)
    it = Integrator(ph, p)
    it.initialize(st)
    e0 = ph.energies(st)["total"]
    it.advance(st, float(orbits))
    return ph.energies(st)["total"] / e0 - 1, st


def test_kepler_adaptive_energy_error():
    de5, st5 = kepler_run(1e-5)
    de6, st6 = kepler_run(1e-6)
    print(f"Kepler e=0.5, 3 orbits: dE/E = {de5:.3e} (eps=1e-5, {st5.integrator['n_eval']}"
          f" evaluations), {de6:.3e} (eps=1e-6, {st6.integrator['n_eval']})")
    assert abs(de5) < 5e-3
    assert abs(de6) < 1.5e-3
    # error-controlled dt ~ sqrt(eps) (eq. 2.47 with TE ~ dt^2) and a first-order
    # global error: the energy error falls like sqrt(eps)
    assert 2.5 < de5 / de6 < 4.0
    assert 2.5 < st6.integrator["n_eval"] / st5.integrator["n_eval"] < 4.0


def stiff_oscillators(k_of_id):
    """Independent oscillators, one per id, amplitude 1 along x."""
    n = len(k_of_id)
    return (State(t=0.0, pos=np.c_[np.ones(n), np.zeros((n, 2))], vel=np.zeros((n, 3)),
                  mass=1.0, u=0.0, h=0.05, id=np.arange(n)),
            HarmonicPhysics(lambda ids: np.asarray(k_of_id, float)[ids]))


def circular_oscillators(k_of_id, r=1.0):
    """Circular orbits in a = -k x: |a| = k r is constant along each orbit."""
    k = np.asarray(k_of_id, float)
    n = len(k)
    vel = np.zeros((n, 3))
    vel[:, 1] = r * np.sqrt(k)
    return (State(t=0.0, pos=np.c_[np.full(n, r), np.zeros((n, 2))], vel=vel, mass=1.0,
                  u=0.0, h=0.05, id=np.arange(n)),
            HarmonicPhysics(lambda ids: k[ids]))


def record_bins(log):
    def hook(state, derivs, t):
        mem = state.integrator
        log.append((int(mem["tick"]), mem["g_bin"].copy(), mem["g_tstart"].copy(),
                    timesteps(state)))
    return hook


def test_bins_larger_acceleration_smaller_bin_powers_of_two_synchronised():
    st, ph = circular_oscillators([1.0, 16.0, 256.0])
    p = SimParams().updated({"integrator.dt_max": 0.25, "output.dt_out": 0.5})
    it = Integrator(ph, p)
    log = []
    for j in range(1, 4):
        it.advance(st, j * 0.5, hooks=[record_bins(log)])
        assert st.t == j * 0.5  # outputs land exactly on k dt_out
        assert st.integrator["tick"] == 0 and synchronised(st).all()
    bins = np.array([b for _, b, _, _ in log[1:]])
    # force limit 0.3 sqrt(h/|a|) = 0.067, 0.017, 0.0042 Myr: bins 2, 4, 6
    assert np.all(bins == [2, 4, 6]), np.unique(bins, axis=0)
    dts = np.array([d for *_, d in log])
    kk = np.log2(0.25 / dts)
    np.testing.assert_allclose(kk, np.round(kk), atol=1e-9)  # dt = dt_max / 2^k
    # the finest particle sets the substep: one hook call per 0.25/64 Myr
    assert len(log) == 3 * 2 * 64


def test_bin_changes_respect_synchronisation():
    K = SimParams().integrator.max_bins
    st, ph = stiff_oscillators([1.0, 16.0, 256.0])  # radial: |a| varies along the orbit
    log = []
    Integrator(ph, SimParams().updated({"integrator.dt_max": 0.25})).advance(
        st, 3.2, hooks=[record_bins(log)])
    bins = np.array([b for _, b, _, _ in log])
    for i in range(3):  # every particle changed bins both ways
        assert np.any(np.diff(bins[:, i]) > 0) and np.any(np.diff(bins[:, i]) < 0)
    for tick, b, ts, _ in log:
        # every step starts on a multiple of its own length, so a move to a
        # larger step happened only where that step is synchronised
        assert np.all(ts % (1 << (K - b)) == 0)
        assert np.all(ts <= tick % (1 << K) if tick < (1 << K) else ts == 0)


def test_individual_steps_equal_each_particle_alone():
    """Independent oscillators: the binned run must give bitwise the result of
    integrating each particle by itself (bins, predictions and stages kept
    apart correctly)."""
    k = [1.0, 9.0, 400.0]
    p = SimParams().updated({"integrator.dt_max": 0.2})
    st, ph = stiff_oscillators(k)
    Integrator(ph, p).advance(st, 1.0)
    for i in range(3):
        alone = State(t=0.0, pos=[[1.0, 0, 0]], vel=[[0, 0, 0]], mass=1.0, u=0.0, h=0.05,
                      id=[i])
        Integrator(ph, p).advance(alone, 1.0)
        np.testing.assert_array_equal(alone.pos[0], st.pos[i])
        np.testing.assert_array_equal(alone.vel[0], st.vel[i])
    assert len(set(st.integrator["g_bin"].tolist())) == 3


def test_shared_steps_option():
    k = [1.0, 100.0]
    st, ph = stiff_oscillators(k)
    p = SimParams().updated({"integrator.dt_max": 0.2, "integrator.individual": False})
    seen = []
    Integrator(ph, p).advance(st, 0.6, hooks=[lambda s, d, t: seen.append(
        s.integrator["g_bin"].copy())])
    assert all(b[0] == b[1] for b in seen) and max(b[0] for b in seen) > 0


def test_leapfrog_time_reversible_rkf2_not():
    def there_and_back(scheme):
        rp, vp = 0.5, np.sqrt(GM * 1.5 / 0.5)
        st = one([rp, 0, 0], [0, vp, 0], h=0.1)
        it = Integrator(KeplerPhysics(GM), fixed_step(1e-3, scheme))
        it.advance(st, 0.7)
        st.vel = -st.vel
        it.advance(st, 1.4)
        return np.abs(st.pos[0] - [rp, 0, 0]).max() + np.abs(st.vel[0] + [0, vp, 0]).max()
    lf, rk = there_and_back("leapfrog"), there_and_back("rkf2")
    print(f"back to the start after 700 steps and reversal: leapfrog {lf:.2e}, rkf2 {rk:.2e}")
    assert lf < 1e-9
    assert rk > 1e4 * lf


def test_leapfrog_one_evaluation_per_step_and_second_order():
    errs = [oscillator_error(n, "leapfrog")[0] for n in (32, 64, 128)]
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 3.9) & (ratios < 4.1))
    _, _, st = oscillator_error(32, "leapfrog")
    assert st.integrator["n_eval"] == 33


def test_cooling_is_an_implicit_split_over_each_step():
    cool = KoyamaInutsukaCooling()
    rho = 1.0  # Msun/pc^3, about 27 H per cm^3
    u0 = cool.internal_energy(5000.0)[0]
    heat = 0.2 * u0  # hydro du/dt [pc^2/Myr^3]
    dt = 0.05
    st = State(t=0.0, pos=np.zeros((2, 3)), vel=np.zeros((2, 3)), mass=1.0, u=[u0, 2 * u0],
               h=0.1, id=[0, 1])
    p = SimParams().updated({"integrator.dt_max": dt, "cooling.enabled": True})
    Integrator(StaticHeatedGas(rho, heat), p).advance(st, 3 * dt)
    u = np.array([u0, 2 * u0])
    for _ in range(3):  # hydro step (eq. 2.46), then relaxation over dt at rho_half
        u = cool.cool(u + dt * (heat / 256 + 255 / 256 * heat), rho, dt)
    np.testing.assert_allclose(st.u, u, rtol=1e-14)  # block ends: 0.15 - 0.1 != 0.05
    assert np.all(st.u < [u0, 2 * u0])  # cold gas at this density: it cooled
    with pytest.raises(ParameterError, match="adiabatic"):
        Integrator(StaticHeatedGas(rho), p.updated({"hydro.eos": "isothermal"}))


class _HeatingSwitch:
    """Hydro heating H while u > u_switch, none below (gas at rest, fixed rho)."""

    def __init__(self, rho, heat, u_switch):
        self.rho, self.heat, self.u_switch = rho, heat, u_switch

    def derivatives(self, state, active=None, sink_active=None):
        from simphysics import _derivs
        n = state.n_gas
        dudt = np.where(state.u > self.u_switch, self.heat, 0.0)
        return _derivs(state, np.zeros((n, 3)), active, dudt=dudt,
                       rho=np.full(n, self.rho))


def test_leapfrog_cooling_keeps_cold_gas_positive():
    """KDK with cooling: u1 = cool(u0 + dt (du0 + du1) / 2) over the step.  Here
    the heating stops once the gas has cooled (du0 = H, du1 = 0), so correcting
    the cooled prediction by dt (du1 - du0) / 2 would give u < 0."""
    cool = KoyamaInutsukaCooling()
    rho, dt = 1.0, 0.05
    u0 = cool.internal_energy(5000.0)[0]
    heat = 20.0 * u0 / dt
    predicted = cool.cool(np.array([u0 + dt * heat]), rho, dt)[0]
    assert predicted - 0.5 * dt * heat < 0                 # the old correction
    st = State(t=0.0, pos=np.zeros((1, 3)), vel=np.zeros((1, 3)), mass=1.0, u=[u0],
               h=0.1, id=[0])
    p = SimParams().updated({"integrator.dt_max": dt, "cooling.enabled": True,
                             "integrator.scheme": "leapfrog"})
    Integrator(_HeatingSwitch(rho, heat, 0.5 * u0), p).advance(st, dt)
    want = cool.cool(np.array([u0 + 0.5 * dt * heat]), rho, dt)[0]
    assert st.u[0] == pytest.approx(want, rel=1e-14) and st.u[0] > 0


def cloud(n=120, seed=2, mass=20.0):
    rng = np.random.default_rng(seed)
    r = rng.uniform(0, 1, n) ** 1.5
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    return State(t=0.0, pos=r[:, None] * d, vel=np.zeros((n, 3)), mass=mass / n, u=0.0,
                 h=0.1, id=np.arange(n) + 1000)


@pytest.mark.parametrize("scheme", ["rkf2", "leapfrog"])
def test_coupled_gravity_energy_converges_with_individual_steps(scheme):
    """Inactive particles are predicted for the active ones' forces: on a
    self-gravitating cloud (fixed softening, so energy is conserved by the
    equations) the energy error must fall with the force factor."""
    errs = []
    for ff in (0.3, 0.1):
        st = cloud(100)
        st.h = np.full(100, 0.05)
        p = SimParams().updated({"integrator.dt_max": 0.4, "gravity.method": "direct",
                                 "integrator.force_factor": ff, "integrator.scheme": scheme})
        ph = SelfGravityPhysics(p, fixed_softening=True)
        it = Integrator(ph, p)
        it.initialize(st)
        e0 = ph.energies(st)["total"]
        seen = []
        it.advance(st, 0.6, hooks=[lambda s, d, t: seen.append(np.ptp(s.integrator["g_bin"]))])
        errs.append(abs(ph.energies(st)["total"] / e0 - 1))
        assert max(seen) >= 3  # bins spread over at least 4 levels
    print(f"{scheme}: cloud energy error {errs[0]:.2e} (force factor 0.3), "
          f"{errs[1]:.2e} (0.1)")
    assert errs[0] < 3e-2 and errs[1] < 4e-3 and errs[0] / errs[1] > 4, errs


def test_hooks_remove_gas_add_sinks_keep_memory_consistent():
    st = cloud()
    p = SimParams().updated({"integrator.dt_max": 0.1, "gravity.method": "direct"})
    seen = {}

    def form(state, derivs, t):
        if state.n_sinks == 0 and t >= 0.1:
            sync = synchronised(state)
            r = np.linalg.norm(state.pos, axis=1)
            take = np.zeros(state.n_gas, bool)
            take[np.argsort(np.where(sync, r, np.inf))[:5]] = True
            m = state.mass[take]
            com = (m[:, None] * state.pos[take]).sum(0) / m.sum()
            cov = (m[:, None] * state.vel[take]).sum(0) / m.sum()
            sid = int(state.id[take][0])
            remove_gas(state, take)
            add_sinks(state, [com], [cov], [m.sum()], [sid], t)
            seen["formed"] = (t, sid)

    def check(state, derivs, t):
        assert len(derivs.acc) == state.n_gas and len(derivs.sink_acc) == state.n_sinks
        for key, val in state.integrator.items():
            if key.startswith("g_"):
                assert len(val) == state.n_gas, key
            elif key.startswith("s_"):
                assert len(val) == state.n_sinks, key

    it = Integrator(SelfGravityPhysics(p), p)
    it.advance(st, 0.3, hooks=[form, check])
    assert st.n_gas == 115 and st.n_sinks == 1
    assert st.sink_id[0] == seen["formed"][1]
    assert np.linalg.norm(st.sink_vel[0]) > 0  # integrated under the gas's pull
    assert np.isfinite(st.pos).all() and np.isfinite(st.integrator["s_acc0"]).all()
    # mass conserved through the conversion
    assert st.mass.sum() + st.sink_mass.sum() == pytest.approx(20.0, rel=1e-12)


def test_dt_limiters_cap_the_chosen_steps():
    st, ph = circular_oscillators([1.0, 1.0, 1.0])
    calls = []

    def cap_id1(state, gas):
        calls.append(gas.copy())
        dt = np.full(state.n_gas, np.inf)
        dt[state.id == 1] = 0.25 / 32
        return dt, np.zeros(0)

    log = []
    p = SimParams().updated({"integrator.dt_max": 0.25})
    Integrator(ph, p, dt_limiters=[cap_id1]).advance(st, 0.5, hooks=[record_bins(log)])
    bins = np.array([b for _, b, _, _ in log])
    assert np.all(bins[:, 1] == 5) and np.all(bins[:, [0, 2]] == 2)
    assert calls[0].all() and not calls[1].all()  # start: everyone; then who starts a step


def test_errors_are_clear():
    with pytest.raises(ParameterError, match="integrator.scheme"):
        Integrator(HarmonicPhysics(), SimParams().updated({"integrator.scheme": "euler"}))
    st, ph = stiff_oscillators([1.0, 1e8])
    p = SimParams().updated({"integrator.max_bins": 4})
    with pytest.raises(IntegratorError, match="smallest bin.*max_bins"):
        Integrator(ph, p).advance(st, 0.2)
    st, ph = stiff_oscillators([1.0])
    Integrator(ph, SimParams()).initialize(st)
    with pytest.raises(IntegratorError, match="leapfrog"):
        Integrator(ph, SimParams().updated({"integrator.scheme": "leapfrog"})).advance(st, 1)
