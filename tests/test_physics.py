"""refsolver.physics.Physics: assembly of density, EOS, SPH forces, gravity,
sinks, external potential and periodic ghosts; energies."""
import numpy as np
import pytest

import refsolver
from clustertrace.core.units import G
from refsolver.extpot import GalacticPotential
from refsolver.params import ParameterError, SimParams
from refsolver.physics import STORED, Physics
from refsolver.state import State


def make_state(pos, vel=None, mass=None, u=1.0, h=0.1, **kw):
    n = len(pos)
    if "sink_pos" in kw:
        ns = len(kw["sink_pos"])
        kw.setdefault("sink_vel", np.zeros((ns, 3)))
        kw.update(sink_spin=np.zeros((ns, 3)), sink_t_form=np.zeros(ns),
                  sink_id=np.arange(n, n + ns))
    return State(t=kw.pop("t", 0.0), pos=pos, vel=np.zeros((n, 3)) if vel is None else vel,
                 mass=np.full(n, 1.0 / n) if mass is None else mass, u=u, h=h,
                 id=np.arange(n), **kw)


def uniform_sphere(n, seed, R=1.0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1)[:, None]
    return R * x * rng.random(n)[:, None] ** (1 / 3)


def periodic(**over):
    base = {"hydro.box": [1.0, 1.0, 1.0], "gravity.enabled": False, "hydro.h_tol": 1e-12}
    base.update(over)
    return Physics(SimParams().updated(base))


# -- periodic boxes ---------------------------------------------------------

def test_periodic_lattice_uniform():
    k = 10
    g = (np.arange(k) + 0.5) / k
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    n = len(x)
    phys = periodic()
    st = make_state(x, mass=np.full(n, 1.0 / n), u=1.5, h=0.12)
    d = phys.derivatives(st)
    spread = np.ptp(d.rho) / d.rho.mean()
    print("lattice: rho spread", spread, "rho - 1 =", d.rho.mean() - 1)
    assert spread < 1e-10 and np.ptp(d.h) / d.h.mean() < 1e-10
    assert abs(d.rho.mean() - 1) < 2e-3
    scale = d.pressure.mean() / (d.rho.mean() * d.h.mean())
    rel = np.linalg.norm(d.acc, axis=1).max() / scale
    print("lattice: |a| / (P/(rho h)) =", rel)
    assert rel < 1e-12
    np.testing.assert_allclose(d.pressure, 2 / 3 * d.rho * 1.5, rtol=1e-14)


@pytest.fixture(scope="module")
def random_periodic():
    rng = np.random.default_rng(8)
    n = 700
    x = rng.random((n, 3))
    v = rng.normal(size=(n, 3))
    u = 0.5 + rng.random(n)
    return x, v, u


def test_ghosts_match_explicit_images(random_periodic):
    """Periodic result = open evaluation of the 27 images of the box with the
    central copy as the targets."""
    x, v, u = random_periodic
    n = len(x)
    phys = periodic()
    d = phys.derivatives(make_state(x, v, u=u, h=0.1))
    shifts = np.array([s for s in np.ndindex(3, 3, 3)]) - 1
    shifts = shifts[np.argsort(np.abs(shifts).sum(1), kind="stable")]   # (0,0,0) first
    xt = np.concatenate([x + s for s in shifts])
    mt = np.full(len(xt), 1.0 / n)
    rho, h, om, _ = refsolver.sph_density(xt, mt, 0.1, tol=1e-12, active=np.arange(n))
    P, cs = refsolver.equation_of_state(rho, u)
    rep = lambda a: np.concatenate([a] * 27)  # noqa: E731
    acc, dudt, vsig, divv = refsolver.sph_forces(xt, mt, rep(v), rep(h), rep(rho), rep(om),
                                                 rep(P), rep(cs), active=np.arange(n))
    for name, a, b in (("rho", d.rho, rho), ("h", d.h, h), ("omega", d.omega, om),
                       ("acc", d.acc, acc), ("dudt", d.dudt, dudt), ("vsig", d.vsig, vsig),
                       ("divv", d.divv, divv)):
        err = np.abs(a - b).max() / np.abs(b).max()
        print(f"ghosts vs images {name}: {err:.1e}")
        assert err < 1e-9, name
    # total momentum and energy of the periodic system are conserved too
    assert np.abs(d.acc.sum(0)).max() < 1e-12 * np.linalg.norm(d.acc, axis=1).sum()
    dE = np.sum(np.einsum("ij,ij->i", v, d.acc) + d.dudt)
    assert abs(dE) < 1e-12 * np.sum(np.abs(np.einsum("ij,ij->i", v, d.acc)) + np.abs(d.dudt))


def test_translation_invariance(random_periodic):
    x, v, u = random_periodic
    phys = periodic()
    d1 = phys.derivatives(make_state(x, v, u=u, h=0.1))
    shift = np.array([0.37, -0.61, 0.125])
    xs = phys.wrap(x + shift)
    assert xs.min() >= 0 and xs.max() < 1
    d2 = phys.derivatives(make_state(xs, v, u=u, h=0.1))
    for name in ("rho", "h", "acc", "dudt", "vsig", "divv"):
        a, b = getattr(d1, name), getattr(d2, name)
        err = np.abs(a - b).max() / np.abs(a).max()
        print(f"shift by {shift}: {name} {err:.1e}")
        assert err < 1e-9, name


def test_wrap_and_box_errors():
    phys = periodic(**{"hydro.box": [1.0, 2.0, 3.0]})
    w = phys.wrap([[-1e-20, 2.5, -3.5], [1.0, -0.25, 6.0]])
    np.testing.assert_allclose(w, [[0.0, 0.5, 2.5], [0.0, 1.75, 0.0]], atol=1e-15)
    assert np.all(w >= 0) and np.all(w < [1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="gravity"):
        Physics(SimParams().updated({"hydro.box": [1.0, 1.0, 1.0]}))
    small = periodic()
    with pytest.raises(ValueError, match="ghost margin"):       # 2 h_max > L
        small.derivatives(make_state(np.random.default_rng(1).random((30, 3)), h=0.3))
    with pytest.raises(ParameterError, match="eos"):
        Physics(SimParams().updated({"hydro.eos": "polytropic"}))


# -- gravity, sinks, external potential ----------------------------------------

@pytest.fixture(scope="module")
def cold_sphere():
    x = uniform_sphere(6000, 3)
    return x, np.full(len(x), 100.0 / len(x))     # 100 Msun in 1 pc


def test_cold_sphere_is_tree_gravity(cold_sphere):
    x, m = cold_sphere
    for hydro in (True, False):
        # fixed-h forces only: the adaptive-softening correction is tested in
        # tests/test_softening.py
        phys = Physics(SimParams().updated({"hydro.enabled": hydro,
                                            "gravity.grad_h_softening": False}))
        d = phys.derivatives(make_state(x, mass=m, u=0.0, h=0.1))
        phi, acc = refsolver.tree_gravity(x, m, d.h, theta=0.7, G=G)
        np.testing.assert_allclose(d.acc, acc, rtol=1e-13, atol=1e-13 * np.abs(acc).max())
        np.testing.assert_allclose(d.phi, phi, rtol=1e-13)
        assert np.all(d.dudt == 0) and np.all(d.pressure == 0)
        if not hydro:
            assert np.all(d.vsig == 0)
    _, acc_dir = refsolver.direct_gravity(x, m, d.h, G=G)
    err = np.linalg.norm(d.acc - acc_dir, axis=1) / np.linalg.norm(acc_dir, axis=1)
    assert np.percentile(err, 99) < 1e-2
    assert phys.timings["gravity"] > 0 and phys.timings["total"] >= phys.timings["gravity"]


def brute_sink_terms(xg, mg, hg, xs, ms, eps):
    """numpy: acceleration and potential at gas from sinks, at sinks from gas
    and sinks (sink-gas law of max(h, eps), sink-sink law of eps)."""
    def law(d, hh, m):
        r = np.linalg.norm(d, axis=-1)
        f = refsolver.soft_force(r, hh) if np.all(hh > 0) else 1 / r**2
        p = refsolver.soft_phi(r, hh)
        with np.errstate(invalid="ignore", divide="ignore"):
            a = -G * np.where(r[..., None] > 0, m[..., None] * f[..., None] * d / r[..., None], 0)
        return a, G * m * p
    d = xg[:, None] - xs[None]
    hh = np.maximum(hg[:, None], eps) * np.ones((1, len(xs)))
    a, p = law(d, hh, ms[None, :] * np.ones((len(xg), 1)))
    g_acc, g_phi = a.sum(1), p.sum(1)
    a, p = law(-d.transpose(1, 0, 2), hh.T, mg[None, :] * np.ones((len(xs), 1)))
    s_acc, s_phi = a.sum(1), p.sum(1)
    d = xs[:, None] - xs[None]
    off = ~np.eye(len(xs), dtype=bool)
    a, p = law(d, np.full(d.shape[:2], eps), ms[None, :] * off)
    return g_acc, g_phi, s_acc + a.sum(1), s_phi + (p * off).sum(1)


def test_sinks(cold_sphere):
    x, m = cold_sphere
    x, m = x[:1500], m[:1500] * 4
    rng = np.random.default_rng(5)
    xs = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1], [0.31, -0.2, 0.1]])
    ms = np.array([5.0, 2.0, 1.0])
    vel = rng.normal(size=(len(x), 3))
    u = 0.5 + rng.random(len(x))
    eps = 0.05
    base = {"gravity.method": "direct", "gravity.sink_softening": eps}
    st = make_state(x, vel, mass=m, u=u, h=0.1, sink_pos=xs, sink_vel=rng.normal(size=(3, 3)),
                    sink_mass=ms)
    phys = Physics(SimParams().updated(base))
    d = phys.derivatives(st)
    nosink = Physics(SimParams().updated(base)).derivatives(make_state(x, vel, mass=m, u=u,
                                                                       h=d.h))
    g_acc, g_phi, s_acc, s_phi = brute_sink_terms(x, m, d.h, xs, ms, eps)
    np.testing.assert_allclose(d.acc - nosink.acc, g_acc, rtol=1e-9,
                               atol=1e-12 * np.abs(g_acc).max())
    np.testing.assert_allclose(d.phi - nosink.phi, g_phi, rtol=1e-11)
    np.testing.assert_allclose(d.sink_acc, s_acc, rtol=1e-11)
    np.testing.assert_allclose(d.sink_phi, s_phi, rtol=1e-11)
    # gas + sinks: total momentum (hydro, direct self-gravity, sink pairs)
    ptot = (m[:, None] * d.acc).sum(0) + (ms[:, None] * d.sink_acc).sum(0)
    scale = (np.sum(m * np.linalg.norm(d.acc, axis=1))
             + np.sum(ms * np.linalg.norm(d.sink_acc, axis=1)))
    print("gas + sinks |sum m a| / sum m |a| =", np.abs(ptot).max() / scale)
    assert np.abs(ptot).max() < 1e-13 * scale
    # energies: potential against the same numpy pair sums
    e = phys.energies(st)
    phi_gg, _ = refsolver.direct_gravity(x, m, st.h, G=G)
    _, gphi, _, sphi = brute_sink_terms(x, m, st.h, xs, ms, eps)
    epot = 0.5 * (np.sum(m * (phi_gg + gphi)) + np.sum(ms * sphi))
    np.testing.assert_allclose(e["potential"], epot, rtol=1e-12)
    ekin = 0.5 * np.sum(m * (vel**2).sum(1)) + 0.5 * np.sum(ms * (st.sink_vel**2).sum(1))
    np.testing.assert_allclose(e["kinetic"], ekin, rtol=1e-14)
    np.testing.assert_allclose(e["thermal"], np.sum(m * u), rtol=1e-14)
    np.testing.assert_allclose(e["total"], ekin + np.sum(m * u) + epot, rtol=1e-12)


def test_uniform_sphere_potential_energy():
    n, M, R = 20000, 1000.0, 2.0
    x = uniform_sphere(n, 9, R)
    phys = Physics(SimParams())
    st = make_state(x, mass=np.full(n, M / n), u=0.0, h=0.1)
    phys.derivatives(st)                     # sets st.h to the SPH smoothing lengths
    e = phys.energies(st)
    ref = -0.6 * G * M**2 / R
    print("E_pot / (-3/5 G M^2/R) =", e["potential"] / ref)
    assert abs(e["potential"] / ref - 1) < 0.03
    assert e["kinetic"] == 0 and e["thermal"] == 0 and e["total"] == e["potential"]


def test_external_potential():
    rng = np.random.default_rng(2)
    x = np.array([8000.0, 0.0, 0.0]) + 5 * rng.random((300, 3))
    xs = np.array([[8001.0, 2.0, 1.0]])
    over = {"extpot.enabled": True, "gravity.enabled": False, "hydro.enabled": False}
    phys = Physics(SimParams().updated(over))
    st = make_state(x, mass=np.full(300, 0.1), u=1.0, h=0.5, t=3.0, sink_pos=xs,
                    sink_mass=np.array([1.0]))
    d = phys.derivatives(st)
    pot = GalacticPotential()
    np.testing.assert_allclose(d.acc, pot.acceleration(x, 3.0), rtol=1e-14)
    np.testing.assert_allclose(d.phi, pot.potential(x, 3.0), rtol=1e-14)
    np.testing.assert_allclose(d.sink_acc, pot.acceleration(xs, 3.0), rtol=1e-14)
    assert not np.allclose(pot.acceleration(x, 0.0), pot.acceleration(x, 30.0))  # time-dependent
    e = phys.energies(st)
    np.testing.assert_allclose(e["potential"], 0.1 * pot.potential(x, 3.0).sum()
                               + pot.potential(xs, 3.0).sum(), rtol=1e-13)


# -- equation of state, active subsets --------------------------------------------

def test_isothermal(cold_sphere):
    x, m = cold_sphere
    x, m = x[:2000], m[:2000]
    rng = np.random.default_rng(6)
    phys = Physics(SimParams().updated({"hydro.eos": "isothermal", "hydro.cs_iso": 0.3,
                                        "gravity.enabled": False}))
    d = phys.derivatives(make_state(x, rng.normal(size=(2000, 3)), mass=m, u=7.0, h=0.1))
    np.testing.assert_allclose(d.pressure, 0.09 * d.rho, rtol=1e-15)
    assert np.all(d.cs == 0.3) and np.all(d.dudt == 0)
    assert np.all(np.linalg.norm(d.acc, axis=1) > 0)


def test_active_subset_and_stale_values(cold_sphere):
    x, m = cold_sphere
    x, m = x[:3000], m[:3000]
    rng = np.random.default_rng(7)
    n = len(x)
    phys = Physics(SimParams().updated({"gravity.method": "direct"}))
    st = make_state(x, rng.normal(size=(n, 3)), mass=m, u=0.5 + rng.random(n), h=0.1)
    with pytest.raises(ValueError, match="evaluate every particle first"):
        phys.derivatives(st.copy(), active=rng.random(n) < 0.5)
    d0 = phys.derivatives(st)
    for key in STORED.values():
        assert key in st.integrator
    np.testing.assert_array_equal(st.h, d0.h)
    np.testing.assert_array_equal(st.rho, d0.rho)
    mask = rng.random(n) < 0.2
    d1 = phys.derivatives(st, active=mask)     # nothing moved: same values
    for name in ("acc", "dudt", "rho", "h", "omega", "vsig", "divv", "phi"):
        a, b = getattr(d0, name), getattr(d1, name)
        np.testing.assert_array_equal(b[~mask], a[~mask])
        np.testing.assert_allclose(b[mask], a[mask], rtol=1e-12, atol=1e-13 * np.abs(a).max())
    # move everyone: the inactive keep their stored values, the active change
    st.pos = st.pos + 0.01 * st.vel
    d2 = phys.derivatives(st, active=mask)
    np.testing.assert_array_equal(d2.acc[~mask], d0.acc[~mask])
    np.testing.assert_array_equal(d2.rho[~mask], d0.rho[~mask])
    assert np.all(d2.rho[mask] != d0.rho[mask])
    # and a restart from a copy of the state continues identically
    d3 = phys.derivatives(st.copy(), active=mask)
    np.testing.assert_array_equal(d3.acc, d2.acc)
