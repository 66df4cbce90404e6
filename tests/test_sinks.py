"""Sink creation and accretion (refsolver.sinks; thesis 2.7, BBP95): known answers
and conservation."""
import numpy as np
import pytest

from clustertrace.core import units as cu
from refsolver import direct_gravity, sph_density
from refsolver.params import ParameterError, SimParams, SinkParams
from refsolver.events import EventRecorder
from refsolver.sink_energies import (acceleration_divergence, clump_energies,
                                     rotational_energy_vector)
from refsolver.sinks import SinkModule, sink_timestep_limit
from refsolver.state import Derivs, State

G = cu.G
PARAMS = dict(enabled=True, rho_crit=100.0, r_in=0.1, r_out=0.25, r_crit=0.25,
              min_mass=0.0)


def sink_params(**kw):
    return SinkParams(**{**PARAMS, **kw})


def uniform_ball(rng, n, radius, centre=(0.0, 0.0, 0.0)):
    r = radius * rng.random(n) ** (1 / 3)
    d = rng.normal(size=(n, 3))
    return np.asarray(centre) + r[:, None] * d / np.linalg.norm(d, axis=1)[:, None]


def clump_state(rng, *, n=200, radius=0.12, m=0.05, u=1e-3, centre=(0.0, 0.0, 0.0),
                vel=None, background=20):
    """A uniform clump (2 radius < r_out, so any clump particle's r_out sphere holds
    the whole clump) and a few distant background particles."""
    pos = uniform_ball(rng, n, radius, centre)
    far = uniform_ball(rng, background, 1.0, centre) * 3.0 + np.array([3.0, 0, 0])
    pos = np.vstack([pos, far])
    v = np.zeros_like(pos) if vel is None else vel(pos)
    ntot = len(pos)
    return State(t=0.0, pos=pos, vel=v, mass=np.full(ntot, m), u=np.full(ntot, u),
                 h=np.full(ntot, 0.05), id=np.arange(101, 101 + ntot))


def derivs_for(state, acc=None):
    """Derivs with SPH rho, h and self-gravity accelerations of the gas."""
    rho, h, omega, _ = sph_density(state.pos, state.mass)
    if acc is None:
        _, acc = direct_gravity(state.pos, state.mass, h, G=G)
    z = np.zeros(state.n_gas)
    state.rho, state.h = rho.copy(), h.copy()
    return Derivs(acc=acc, dudt=z, rho=rho, h=h, omega=omega,
                  pressure=(2 / 3) * rho * state.u, cs=z, vsig=z, divv=z, phi=z)


def totals(state):
    """Mass, linear momentum and angular momentum (orbital + spin) about 0."""
    mass = state.mass.sum() + state.sink_mass.sum()
    p = (state.mass[:, None] * state.vel).sum(0) + (state.sink_mass[:, None]
                                                    * state.sink_vel).sum(0)
    L = ((state.mass[:, None] * np.cross(state.pos, state.vel)).sum(0)
         + (state.sink_mass[:, None] * np.cross(state.sink_pos, state.sink_vel)).sum(0)
         + state.sink_spin.sum(0))
    return mass, p, L


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


# --------------------------------------------------------------------- creation
def moving(pos):
    """Bulk motion, slow rigid rotation about an oblique axis, small noise."""
    rng = np.random.default_rng(7)
    omega = np.array([0.3, -0.2, 1.0])
    return (np.array([1.5, -0.7, 0.4]) + np.cross(omega, pos - pos[:200].mean(0))
            + 0.02 * rng.normal(size=pos.shape))


@pytest.mark.parametrize("case", ["rest", "moving"])
def test_cold_clump_forms_one_sink_and_conserves(rng, case):
    centre = (0.0, 0.0, 0.0) if case == "rest" else (12.3, -4.5, 2.2)
    st = clump_state(rng, centre=centre, vel=None if case == "rest" else moving)
    d = derivs_for(st)
    clump = np.arange(200)
    m_c = st.mass[clump]
    com = np.average(st.pos[clump], axis=0, weights=m_c)
    vcom = np.average(st.vel[clump], axis=0, weights=m_c)
    spin = (m_c[:, None] * np.cross(st.pos[clump] - com, st.vel[clump] - vcom)).sum(0)
    proto = st.id[np.argmax(d.rho)]
    before = totals(st)
    ids0 = st.id.copy()
    rec = EventRecorder()
    mod = SinkModule(sink_params(), G, record=rec)
    report = mod(st, d, 0.37)

    assert st.n_sinks == 1 and report.n_created == 1 and mod.stats["created"] == 1
    assert st.sink_id[0] == proto and st.sink_t_form[0] == 0.37
    assert rel(st.sink_mass[0], m_c.sum()) < 1e-12
    assert rel(st.sink_pos[0], com) < 1e-12
    if case == "rest":
        assert np.all(st.sink_vel[0] == 0) and np.all(st.sink_spin[0] == 0)
    else:
        assert rel(st.sink_vel[0], vcom) < 1e-12
        assert rel(st.sink_spin[0], spin) < 1e-12
    # the whole clump and nothing else went into the sink
    np.testing.assert_array_equal(np.sort(report.member_ids[0]), ids0[clump])
    np.testing.assert_array_equal(st.id, ids0[200:])
    after = totals(st)
    assert rel(after[0], before[0]) < 1e-14
    if case == "rest":
        assert np.abs(after[1]).max() < 1e-15 and np.abs(after[2]).max() < 1e-15
    else:
        assert rel(after[1], before[1]) < 1e-12
        assert rel(after[2], before[2]) < 1e-12
    log = rec.event_log(0.0, 0.4)
    assert len(log.creation) == 1 and log.creation["protosink_id"][0] == proto
    assert log.creation["n_members"][0] == 200 and len(log.accretion) == 0
    np.testing.assert_array_equal(np.sort(log.creation_members["gas_id"]), ids0[clump])


def rigid(omega):
    return lambda pos: np.cross([0.0, 0.0, omega], pos - pos[:200].mean(0))


def hubble(H):
    return lambda pos: H * (pos - pos[:200].mean(0))


@pytest.mark.parametrize("case, reason", [
    ("hot", "alpha"), ("rotating", "alpha_beta"), ("expanding", "energy"),
    ("diverging", "div_a"), ("near_sink", "near_sink"), ("min_mass", "min_mass"),
    ("inactive", "inactive")])
def test_clump_that_must_not_form_a_sink(rng, case, reason):
    kw, params, active = {}, sink_params(), None
    if case == "hot":          # alpha ~ 0.8
        kw["u"] = 0.8 * 2.134 / (200 * 0.05)
    elif case == "rotating":   # alpha + beta = 1.05 while E < 0: only this test fails
        kw["vel"] = rigid(9.0)
    elif case == "expanding":
        kw["vel"] = hubble(60.0)
    elif case == "min_mass":
        params = sink_params(min_mass=10.01)
    elif case == "near_sink":  # the whole clump lies within r_crit of the sink
        params = sink_params(r_crit=0.5)
    st = clump_state(rng, **kw)
    acc = None
    if case == "diverging":    # tidally stretched: a = +k (x - x0), otherwise bound
        acc = 50.0 * (st.pos - st.pos[:200].mean(0))
    d = derivs_for(st, acc)
    if case == "near_sink":    # a light sink 0.24 pc from the clump centre
        st.sink_pos = np.array([[0.24, 0.0, 0.0]])
        st.sink_vel = np.array([[0.0, 5.0, 0.0]])      # the clump is unbound to it
        st.sink_mass = np.array([1e-6])
        st.sink_spin = np.zeros((1, 3))
        st.sink_id = np.array([1], dtype=np.int64)
        st.sink_t_form = np.zeros(1)
    if case == "inactive":
        active = np.ones(st.n_gas, dtype=bool)
        active[np.argmin(d.rho[:200])] = False
    n0, m0 = st.n_gas, st.n_sinks
    mod = SinkModule(params, G)
    report = mod(st, d, 1.0, active=active)
    assert report.n_created == 0 and st.n_sinks == m0 and st.n_gas == n0
    assert mod.stats["created"] == 0
    reasons = {r["reason"] for r in mod.last_rejections}
    assert reasons == {reason}, mod.last_rejections[:3]
    en = mod.last_rejections[0]["energies"]
    if case == "hot":
        assert 0.5 < en.alpha < 1.0 and en.e_total < 0
        # one test per r_crit neighbourhood and call: the rest are deferred
        assert len(mod.last_rejections) == 1
        assert mod.stats["deferred"] == (d.rho[:200] > 100.0).sum() - 1
    if case == "rotating":
        assert en.alpha <= 0.5 and en.alpha + en.beta > 1 and en.e_total < 0
        # the sphNG vector form: the z part is the exact rigid-rotation energy
        assert en.e_rot_vec[2] == pytest.approx(en.e_kin, rel=1e-12)
    if case == "expanding":
        assert en.alpha + en.beta <= 1 and en.e_total > 0 and en.div_a < 0
    if case == "diverging":
        assert en.div_a > 0 and en.e_total < 0


def test_override_forms_a_sink_from_a_knot_that_fails_the_tests(rng):
    """A hot, light knot (alpha > 0.5, below min_mass, one neighbour inactive)
    far above override_factor x rho_crit becomes a sink of its active gas; with
    the override off (0, the default) or below the factor it does not."""
    st = clump_state(rng, u=0.8 * 2.134 / (200 * 0.05))        # alpha ~ 0.8
    d = derivs_for(st)
    active = np.ones(st.n_gas, dtype=bool)
    lazy = np.argmin(d.rho[:200])
    active[lazy] = False
    rho_max = d.rho.max()
    for factor, formed in ((0.0, False), (2.0 * rho_max / 100.0, False),
                           (0.5 * rho_max / 100.0, True)):
        s = st.copy()
        m0, p0, L0 = totals(s)
        mod = SinkModule(sink_params(min_mass=100.0, override_factor=factor), G)
        report = mod(s, d, 1.0, active=active)
        assert (report.n_created == 1) == formed
        if not formed:
            assert mod.stats["override"] == 0 and s.n_sinks == 0
            continue
        assert mod.stats["override"] == 1
        # every active clump particle went in, the inactive one stayed
        assert s.n_gas == st.n_gas - 199 and st.id[lazy] in s.id
        np.testing.assert_allclose(s.sink_mass, [199 * 0.05], rtol=1e-14)
        m1, p1, L1 = totals(s)
        assert m1 == pytest.approx(m0, rel=1e-14)
        assert rel(p1, p0) < 1e-13 and rel(L1, L0) < 1e-12


def test_no_candidate_below_rho_crit(rng):
    st = clump_state(rng)
    d = derivs_for(st)
    mod = SinkModule(sink_params(rho_crit=1.01 * d.rho.max()), G)
    assert mod(st, d, 0.0).n_created == 0 and not mod.stats
    # 2h >= r_out also disqualifies a candidate
    mod = SinkModule(sink_params(r_out=1.99 * d.h.min(), r_crit=0.1, r_in=0.01), G)
    assert mod(st, d, 0.0).n_created == 0 and not mod.stats


def test_two_clumps_form_two_sinks_densest_first(rng):
    a = clump_state(rng, n=200, background=0)
    b = clump_state(rng, n=300, centre=(2.0, 0.0, 0.0), background=0)
    st = State(t=0.0, pos=np.vstack([a.pos, b.pos]), vel=0.0 * np.vstack([a.pos, b.pos]),
               mass=0.05, u=1e-3, h=0.05, id=np.arange(1, 501))
    d = derivs_for(st)
    mod = SinkModule(sink_params(), G)
    report = mod(st, d, 0.0)
    assert report.n_created == 2 and st.n_gas == 0
    assert st.sink_id[0] == 1 + np.argmax(d.rho)          # densest candidate first
    np.testing.assert_allclose(np.sort(st.sink_mass), [10.0, 15.0], rtol=1e-13)


# --------------------------------------------------------------------- energies
def test_rotational_energy_vector_ring_and_oblique_terms():
    rng = np.random.default_rng(1)
    th = rng.uniform(0, 2 * np.pi, 50)
    R = rng.uniform(0.1, 1.0, 50)
    m = rng.uniform(1, 2, 50)
    x = np.column_stack([R * np.cos(th), R * np.sin(th), np.zeros(50)])
    v = np.cross([0, 0, 3.0], x)
    erv = rotational_energy_vector(x, v, m)
    np.testing.assert_allclose(erv, [0, 0, 0.5 * 9.0 * np.sum(m * R**2)], rtol=1e-14,
                               atol=1e-14)
    # one particle off the plane: E_rot,x = 1/2 m (y v_z - z v_y)^2 / (y^2 + z^2)
    x1, v1 = np.array([[0.3, 0.4, 0.5]]), np.array([[0.0, 1.0, 0.0]])
    erv = rotational_energy_vector(x1, v1, np.array([2.0]))
    np.testing.assert_allclose(erv, [0.25 / 0.41, 0.0, 0.09 / 0.25], rtol=1e-14)


def test_acceleration_divergence_exact_for_linear_field():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(80, 3))
    A = rng.normal(size=(3, 3))
    acc = x @ A.T + np.array([1.0, -2.0, 0.5])
    assert abs(acceleration_divergence(x, acc, rng.uniform(1, 3, 80)) - np.trace(A)) < 1e-12


def test_clump_energies_point_pair_and_frames():
    x = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    v = np.array([[0.0, 1.0, 0], [0.0, -1.0, 0]])
    m = np.array([1.0, 3.0])
    en = clump_energies(x, v, m, np.array([0.1, 0.2]), np.array([0.1, 0.1]), G=2.0)
    assert en.e_grav == pytest.approx(-2.0 * 3.0 / 3.0, rel=1e-14)   # 2h < r: Newtonian
    vcm = (m @ v) / 4.0
    assert en.e_kin == pytest.approx(0.5 * m @ ((v - vcm) ** 2).sum(1), rel=1e-14)
    assert en.e_th == pytest.approx(0.7, rel=1e-14)
    cand = clump_energies(x, v, m, np.zeros(2), np.full(2, 0.1), G=2.0, frame="candidate")
    assert cand.e_kin == pytest.approx(0.5 * 3.0 * 4.0, rel=1e-14)
    with pytest.raises(ParameterError):
        clump_energies(x, v, m, np.zeros(2), np.full(2, 0.1), frame="lab")


# -------------------------------------------------------------------- accretion
def one_sink_state(gas_pos, gas_vel, gas_mass, M=10.0):
    gas_pos = np.atleast_2d(gas_pos)
    return State(t=0.0, pos=gas_pos, vel=np.atleast_2d(gas_vel), mass=gas_mass,
                 u=1e-3, h=0.05, id=np.arange(1, len(gas_pos) + 1) + 1000,
                 sink_pos=np.zeros((1, 3)), sink_vel=np.zeros((1, 3)),
                 sink_mass=np.array([M]), sink_spin=np.zeros((1, 3)),
                 sink_id=np.array([7]), sink_t_form=np.zeros(1))


def test_accretion_known_answers():
    M, r = 10.0, 0.18
    vk2 = G * M / r                       # circular speed^2 at r
    pos = [[0.05, 0, 0],                  # A inside r_in, unbound: accreted
           [r, 0, 0],                     # B bound, small j: accreted
           [0, r, 0],                     # C unbound (radial v): not
           [0, 0, r],                     # D bound but j^2 > G M r_out: not
           [0.3, 0, 0]]                   # E outside r_out, at rest: not
    vel = [[0, 30.0 * np.sqrt(vk2), 0],
           [-0.2 * np.sqrt(vk2), 0.1 * np.sqrt(vk2), 0],
           [0, 1.5 * np.sqrt(vk2), 0],
           [np.sqrt(1.7 * vk2), 0, 0],
           [0, 0, 0]]
    st = one_sink_state(pos, vel, 0.1, M)
    # the conditions of D as intended
    assert 0.5 * 1.7 * vk2 - G * M / r < 0 and r**2 * 1.7 * vk2 > G * M * 0.25
    mod = SinkModule(sink_params(), G)
    gi, si = mod.find_accretion(st)
    np.testing.assert_array_equal(gi, [0, 1])
    np.testing.assert_array_equal(si, [0, 0])
    # inactive particles are not tested
    gi, _ = mod.find_accretion(st, active=np.array([False, True, True, True, True]))
    np.testing.assert_array_equal(gi, [1])


def test_exact_accretion_two_particles_inside_r_in():
    """Issue #5: one sink and two gas particles inside r_in, by hand."""
    st = one_sink_state([[0.05, 0, 0], [0, -0.03, 0]], [[0, 1.0, 0], [0.5, 0, 0]],
                        np.array([1.0, 2.0]), M=10.0)
    st.sink_pos[0] = [0.01, 0.0, 0.0]
    st.sink_vel[0] = [0.0, 0.0, 0.2]
    st.sink_spin[0] = [0.0, 0.0, 0.1]
    SinkModule(sink_params(), G)(st, None, 0.5)
    assert st.n_gas == 0
    # by hand: M = 13; X = (10*0.01 + 1*0.05 + 0, 2*(-0.03), 0)/13
    X = np.array([0.15, -0.06, 0.0]) / 13
    V = np.array([1.0, 1.0, 2.0]) / 13
    # L about 0 before: gas 1: 0.05*1 z; gas 2: 2*(0*0 - (-0.03)*0.5) z = 0.03 z;
    # sink: 10 * (0.01,0,0) x (0,0,0.2) = (0, -0.02, 0); spin 0.1 z
    L = np.array([0.0, -0.02, 0.05 + 0.03 + 0.1])
    S = L - 13 * np.cross(X, V)
    assert st.sink_mass[0] == pytest.approx(13.0, rel=1e-15)
    np.testing.assert_allclose(st.sink_pos[0], X, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(st.sink_vel[0], V, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(st.sink_spin[0], S, rtol=1e-13, atol=1e-16)


def two_sink_state(gas_pos, gas_vel):
    return State(t=0.0, pos=np.atleast_2d(gas_pos), vel=np.atleast_2d(gas_vel),
                 mass=0.1, u=1e-3, h=0.05, id=[5],
                 sink_pos=np.array([[-0.15, 0, 0], [0.15, 0, 0]]),
                 sink_vel=np.array([[0.0, 0, 0], [0.0, 0.2, 0]]),
                 sink_mass=np.array([5.0, 40.0]), sink_spin=np.zeros((2, 3)),
                 sink_id=np.array([1, 2]), sink_t_form=np.zeros(2))


def test_particle_between_two_sinks_goes_to_the_more_bound():
    mod = SinkModule(sink_params(), G)
    # nearer sink 1 (0.13 pc vs 0.17 pc) but more bound to the heavy sink 2
    st = two_sink_state([-0.02, 0, 0], [0, 0.2, 0])
    e = [0.5 * 0.04 - G * 5.0 / 0.13, 0.0 - G * 40.0 / 0.17]
    assert e[1] < e[0] < 0
    gi, si = mod.find_accretion(st)
    np.testing.assert_array_equal(si, [1])
    # at rest with sink 1 and fast relative to sink 2: goes to sink 1
    st = two_sink_state([-0.02, 0, 0], [0, 0, 0])
    st.sink_vel[1] = [0.0, 1.5, 0]
    assert -G * 5.0 / 0.13 < 0.5 * 1.5**2 - G * 40.0 / 0.17
    gi, si = mod.find_accretion(st)
    np.testing.assert_array_equal(si, [0])
    # most bound to a sink whose r_out it is outside of: not accreted at all
    st = two_sink_state([-0.02, 0, 0], [0, 0, 0])
    st.sink_pos[1] = [0.26, 0, 0]
    st.sink_vel[1] = [0.0, 0, 0]
    st.sink_mass[1] = 200.0
    assert -G * 200.0 / 0.28 < -G * 5.0 / 0.13
    assert len(mod.find_accretion(st)[0]) == 0


def test_accretion_conserves_mass_momentum_angular_momentum():
    rng = np.random.default_rng(11)
    ns, ng = 4, 600
    spos = rng.uniform(-1, 1, (ns, 3)) * 2.0 + np.array([50.0, -20.0, 3.0])
    svel = rng.normal(size=(ns, 3))
    smass = rng.uniform(5, 50, ns)
    m_before = smass.copy()
    host = rng.integers(0, ns, ng)
    gpos = spos[host] + uniform_ball(rng, ng, 0.3)
    gvel = svel[host] + rng.normal(scale=0.8, size=(ng, 3))
    st = State(t=0.0, pos=gpos, vel=gvel, mass=rng.uniform(0.05, 0.2, ng), u=1e-3,
               h=0.05, id=np.arange(1, ng + 1), sink_pos=spos, sink_vel=svel,
               sink_mass=smass, sink_spin=rng.normal(size=(ns, 3)),
               sink_id=np.arange(1001, 1001 + ns), sink_t_form=np.zeros(ns))
    before = totals(st)
    rec = EventRecorder()
    report = SinkModule(sink_params(), G, record=rec)(st, None, 2.0)
    assert 50 < report.n_accreted < ng
    after = totals(st)
    assert rel(after[0], before[0]) < 1e-14
    assert rel(after[1], before[1]) < 1e-13
    assert rel(after[2], before[2]) < 1e-13
    log = rec.event_log(1.9, 2.0)
    grown = log.accretion.groupby("sink_id")["mass"].sum()
    np.testing.assert_allclose(grown.reindex(st.sink_id, fill_value=0).to_numpy(),
                               st.sink_mass - m_before, rtol=1e-12)


# ------------------------------------------------------------------ the records
def test_records_complete_every_removed_id_once(rng):
    st = clump_state(rng, n=250, background=0)
    d = derivs_for(st)
    # an existing sink 1.5 pc away with gas around it
    ring = uniform_ball(rng, 40, 0.2, (1.5, 0, 0))
    st = State(t=0.0, pos=np.vstack([st.pos, ring]), vel=np.zeros((290, 3)), mass=0.05,
               u=1e-3, h=0.05, id=np.arange(1, 291),
               sink_pos=[[1.5, 0, 0]], sink_vel=[[0.0, 0, 0]], sink_mass=[20.0],
               sink_spin=[[0.0, 0, 0]], sink_id=[900], sink_t_form=[0.0])
    d = derivs_for(st)
    ids0 = st.id.copy()
    rec = EventRecorder()
    report = SinkModule(sink_params(), G, record=rec)(st, d, 3.0)
    assert report.n_created == 1 and report.n_accreted == 40
    log = rec.event_log(2.9, 3.0)
    removed = np.concatenate([log.accretion["gas_id"], log.creation_members["gas_id"]])
    assert len(np.unique(removed)) == len(removed)                   # once each
    np.testing.assert_array_equal(np.sort(np.concatenate([removed, st.id])), ids0)
    assert set(log.accretion["sink_id"]) == {900}
    assert (log.accretion["time"] == 3.0).all() and log.creation["time"][0] == 3.0
    assert log.creation["n_members"][0] == 250
    np.testing.assert_allclose(log.accretion["mass"].sum(), st.sink_mass[0] - 20.0,
                               rtol=1e-14)


def test_removal_goes_through_the_integrator_helpers_or_a_replacement(rng):
    st = one_sink_state([[0.05, 0, 0], [3.0, 0, 0]], [[0, 0, 0], [0, 0, 0]], 0.1)
    st.integrator["g_mark"] = np.array([10, 20])      # integrator memory over gas
    SinkModule(sink_params(), G)(st, None, 0.0)
    np.testing.assert_array_equal(st.integrator["g_mark"], [20])
    st = one_sink_state([[0.05, 0, 0]], [[0, 0, 0]], 0.1)
    calls = []
    mod = SinkModule(sink_params(), G, remove_gas=lambda s, m: calls.append(m.copy()))
    mod(st, None, 0.0)
    assert len(calls) == 1 and calls[0].tolist() == [True] and st.n_gas == 1


class FakeRecorder:
    def __init__(self):
        self.calls = []

    def accretion(self, time, gas_id, sink_id, pos, vel, mass):
        self.calls.append(("accretion", time, list(gas_id), list(sink_id),
                           np.array(pos), np.array(vel), list(mass)))

    def creation(self, time, sink_id, protosink_id, member_ids):
        self.calls.append(("creation", time, sink_id, protosink_id, sorted(member_ids)))


def test_attach_to_the_run_recorder(rng):
    st = clump_state(rng, n=200, background=0)
    ring = uniform_ball(rng, 10, 0.05, (1.5, 0, 0))
    ntot = 210
    st = State(t=0.0, pos=np.vstack([st.pos, ring]), vel=np.zeros((ntot, 3)), mass=0.05,
               u=1e-3, h=0.05, id=np.arange(1, ntot + 1), sink_pos=[[1.5, 0, 0]],
               sink_vel=[[0.0, 0, 0]], sink_mass=[20.0], sink_spin=[[0.0, 0, 0]],
               sink_id=[900], sink_t_form=[0.0])
    d = derivs_for(st)
    pos_ring = st.pos[200:].copy()
    fake = FakeRecorder()
    mod = SinkModule(sink_params(), G)
    mod.attach(fake)
    mod(st, d, 2.5)
    kinds = [c[0] for c in fake.calls]
    assert kinds == ["accretion", "creation"]
    _, t, gid, sid, pos, vel, mass = fake.calls[0]
    assert t == 2.5 and gid == list(range(201, 211)) and set(sid) == {900}
    np.testing.assert_array_equal(pos, pos_ring)
    _, t, sink_id, proto, members = fake.calls[1]
    assert t == 2.5 and sink_id == proto and members == list(range(1, 201))


def test_attach_to_simulation_event_recorder(rng):
    simulation = pytest.importorskip("refsolver.simulation")
    st = clump_state(rng, n=200, background=0)
    d = derivs_for(st)
    rec = EventRecorder()
    mod = SinkModule(sink_params(), G)
    mod.attach(rec)
    mod(st, d, 1.0)
    log = rec.flush(1.0)
    assert len(log.creation) == 1 and log.creation["n_members"][0] == 200
    assert sorted(log.creation_members["gas_id"]) == list(range(101, 301))


def test_only_synchronised_gas_is_active_inside_the_integrator():
    st = one_sink_state([[0.05, 0, 0], [0.06, 0, 0]], [[0, 0, 0], [0, 0, 0]], 0.1)
    # integrator memory: particle 2 is in the middle of its step at this tick
    st.integrator.update({"initialized": True, "tick": 4, "max_bins": 4,
                          "g_tstart": np.array([4, 0])})
    report = SinkModule(sink_params(), G)(st, None, 0.0)
    assert report.accreted_ids.tolist() == [1001]
    assert st.id.tolist() == [1002]
    st = one_sink_state([[0.05, 0, 0], [0.06, 0, 0]], [[0, 0, 0], [0, 0, 0]], 0.1)
    st.integrator.update({"initialized": True, "tick": 4, "max_bins": 4,
                          "g_tstart": np.array([4, 0])})
    report = SinkModule(sink_params(), G, active="all")(st, None, 0.0)
    assert report.n_accreted == 2


def test_parameter_errors():
    with pytest.raises(ParameterError, match="r_in"):
        SinkModule(sink_params(r_in=0.3), G)
    with pytest.raises(ParameterError, match="creation_frame"):
        SinkModule(sink_params(creation_frame="lab"), G)


# ------------------------------------------------------------------- timesteps
def test_sink_timestep_limit_known_answers():
    p = sink_params(dt_eta=0.1, dt_radius=4.0)
    st = State(t=0.0, pos=[[0.5, 0, 0], [0.05, 0, 0], [0, 0.2, 0], [3.5, 0, 0]],
               vel=[[0, 0, 0], [0, 0, 0], [0, 40.0, 0], [0, 0, 0]], mass=0.1, u=1e-3,
               h=0.05, id=[1, 2, 3, 4],
               sink_pos=[[0.0, 0, 0], [3.0, 0, 0]], sink_vel=[[0.0, 0, 0], [0, 1.0, 0]],
               sink_mass=[10.0, 30.0], sink_spin=np.zeros((2, 3)), sink_id=[8, 9],
               sink_t_form=[0.0, 0.0])
    dt_gas, dt_sink = sink_timestep_limit(st, p, G)
    orb = lambda r, M: 0.1 * np.sqrt(r**3 / (G * M))
    assert dt_gas[0] == pytest.approx(orb(0.5, 10.1), rel=1e-14)
    assert dt_gas[1] == pytest.approx(orb(0.1, 10.1), rel=1e-14)      # floor r_in
    assert dt_gas[2] == pytest.approx(min(orb(0.2, 10.1), 0.1 * 0.2 / 40), rel=1e-14)
    assert dt_gas[3] == pytest.approx(min(orb(0.5, 30.1), 0.1 * 0.5 / 1.0), rel=1e-14)
    ss = min(orb(3.0, 40.0), 0.1 * 3.0 / 1.0)
    assert dt_sink[0] == pytest.approx(min(dt_gas[:3].min(), ss), rel=1e-14)
    assert dt_sink[1] == pytest.approx(min(dt_gas[3], ss), rel=1e-14)
    # SimParams: sink-sink softening from gravity.sink_softening
    sim = SimParams(sinks=p)
    sim.gravity.sink_softening = 4.0
    _, dt2 = sink_timestep_limit(st, sim, G)
    assert dt2[1] == pytest.approx(min(dt_gas[3], orb(4.0, 40.0), 0.1 * 4.0), rel=1e-14)
    # no sinks: no limit
    st0 = State(t=0.0, pos=st.pos, vel=st.vel, mass=0.1, u=1e-3, h=0.05, id=[1, 2, 3, 4])
    dg, ds = sink_timestep_limit(st0, p, G)
    assert np.isinf(dg).all() and ds.shape == (0,)


# --------------------------------------------------- through the integrator
class DirectGravity:
    """Pressure-less gas + sinks, exact softened gravity (test physics)."""

    def __init__(self, p):
        self.p = p

    def wrap(self, pos):
        return pos

    def derivatives(self, state, active=None, sink_active=None):
        n = state.n_gas
        rho, h, om, _ = sph_density(state.pos, state.mass, state.h, hfact=self.p.hydro.hfact)
        pos = np.concatenate([state.pos, state.sink_pos])
        m = np.concatenate([state.mass, state.sink_mass])
        soft = np.concatenate([h, np.full(state.n_sinks, self.p.gravity.sink_softening)])
        phi, acc = direct_gravity(pos, m, soft, G=self.p.gravity.G)
        z = np.zeros(n)
        return Derivs(acc=acc[:n], dudt=z, rho=rho, h=h, omega=om, pressure=z, cs=z, vsig=z,
                      divv=z, phi=phi[:n], sink_acc=acc[n:], sink_phi=phi[n:])


def test_collapsing_sphere_through_the_integrator():
    """A cold, slowly rotating sphere collapses: sinks form and accrete inside
    `Integrator.advance`; every event conserves M, p and L to round-off and
    the records account for every removed particle."""
    import functools

    from refsolver.integrator import Integrator

    rng = np.random.default_rng(1)
    n = 400
    pos = uniform_ball(rng, n, 0.3)
    vel = 0.05 * rng.normal(size=(n, 3)) + np.cross([0, 0, 0.3], pos)
    st = State(t=0.0, pos=pos, vel=vel, mass=0.05, u=1e-4, h=0.05, id=np.arange(1, n + 1))
    p = SimParams()
    p.hydro.enabled = False
    p.gravity.method, p.gravity.sink_softening = "direct", 0.02
    p.integrator.dt_max = 0.05
    p.sinks = sink_params(rho_crit=2000.0, r_out=0.08, r_in=0.03, r_crit=0.08)
    rec = EventRecorder()
    mod = SinkModule(p.sinks, G, record=rec)
    worst = np.zeros(3)

    def hook(state, d, t):
        before = totals(state)
        report = mod(state, d, t)
        after = totals(state)
        if report.n_accreted or report.n_created:
            worst[:] = np.maximum(worst, [rel(after[0], before[0]),
                                          rel(after[1], before[1]) if np.any(before[1]) else 0,
                                          rel(after[2], before[2])])

    integ = Integrator(DirectGravity(p), p,
                       dt_limiters=[functools.partial(sink_timestep_limit, params=p)])
    m0 = st.mass.sum()
    integ.advance(st, 0.5, hooks=[hook])
    assert st.n_sinks >= 3 and st.n_gas < 300
    assert (st.mass.sum() + st.sink_mass.sum()) == pytest.approx(m0, rel=1e-14)
    assert worst.max() < 1e-12, worst
    log = rec.event_log()
    removed = np.concatenate([log.accretion["gas_id"], log.creation_members["gas_id"]])
    np.testing.assert_array_equal(np.sort(np.concatenate([removed, st.id])), np.arange(1, n + 1))
    assert len(log.creation) == st.n_sinks
    assert set(log.creation["sink_id"]) == set(st.sink_id)
