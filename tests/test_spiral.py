"""The embedded spiral-arm problem (refsolver.spiral): its initial
conditions and parameters (its runs: tests/test_demo.py)."""
import dataclasses

import numpy as np
import pytest
from scipy.integrate import trapezoid

from refsolver.cooling import KoyamaInutsukaCooling
from refsolver.extpot import GalacticPotential
from refsolver.params import ParameterError
from refsolver.presets import (hfact_for_neighbours, jeans_mass, thesis_params,
                               uniform_sphere_density)
from refsolver.spiral import (KMS, THESIS_OPTIONS, centred_field, gaussian_field,
                              make_spiral, scaled_sink_params, spiral_potential,
                              taper_mean, taper_window)


@pytest.fixture(scope="module")
def default():
    return make_spiral()


def test_default_problem_mass_ids_params(default):
    p = default
    st, info = p.state, p.info
    assert p.name == "spiral" and "spiral" in p.description.lower()
    assert st.n_gas == 56000 and st.t == 0.0 and st.n_sinks == 0
    assert st.mass.sum() == pytest.approx(1.12e5, rel=1e-12)
    assert np.all(st.mass == st.mass[0]) and st.mass[0] == pytest.approx(2.0, rel=1e-15)
    np.testing.assert_array_equal(st.id, np.arange(1, 56001))
    # the box: 8 x the thesis mean density, 250 pc (1.12e5 / 1.71e6 / 8)^(1/3) = 50.4 pc
    assert info["side"] == pytest.approx(50.40, rel=1e-3)
    assert np.all(np.abs(st.pos) <= 0.5 * np.array(info["box"]) + 1e-9)
    prm = p.params
    assert prm.sinks.enabled and prm.cooling.enabled and prm.extpot.enabled
    assert prm.gravity.enabled and prm.hydro.gamma == pytest.approx(5 / 3)
    assert prm.output.seed == 1
    assert prm.output.t_end == 1.7 and prm.output.dt_out == 0.05
    assert prm.sinks.override_factor == 1000.0
    # 32 particles per sink and kernel; the thesis rule: 32 particles within
    # r_out at rho_crit; r_in = 0.4 r_out
    assert prm.hydro.hfact == pytest.approx(hfact_for_neighbours(32), rel=1e-12)
    s = prm.sinks
    assert s.rho_crit == pytest.approx(uniform_sphere_density(32, 2.0, s.r_out), rel=1e-12)
    assert s.min_mass == pytest.approx(64.0) and s.r_in == pytest.approx(0.4 * s.r_out)
    assert s.r_crit == s.r_out
    assert info["sinks"]["n_crit"] == pytest.approx(1325.5, rel=1e-3)
    assert s.r_out == pytest.approx(0.7755, rel=1e-3)
    # Jeans resolution at rho_crit: 1.5 x 32 m (Bate & Burkert 1997)
    assert info["sinks"]["jeans_mass"] == pytest.approx(1.5 * 64.0, rel=1e-9)


def test_seeded_and_deterministic():
    a, b = make_spiral(n=4000, mass=8e3, seed=3), make_spiral(n=4000, mass=8e3, seed=3)
    c = make_spiral(n=4000, mass=8e3, seed=4)
    for name in ("pos", "vel", "u", "h", "rho"):
        np.testing.assert_array_equal(getattr(a.state, name), getattr(b.state, name))
    assert not np.array_equal(a.state.pos, c.state.pos)
    assert a.params == b.params and c.params.output.seed == 4


def test_velocity_field_from_the_potential_circular_speed():
    p = make_spiral(n=4000, mass=8e3, v_turb=0.0)
    st, geo = p.state, p.info["geometry"]
    X = st.pos + np.array(geo["X0"])
    R = np.hypot(X[:, 0], X[:, 1])
    vc = GalacticPotential(spiral=False).circular_speed(R)
    v_orbit = np.column_stack([vc * X[:, 1] / R, -vc * X[:, 0] / R, np.zeros(len(R))])
    frame = np.array(p.info["galactic_potential"]["frame_velocity"])
    pre = st.pos[:, 1] < p.info["y_shock"]
    v_shock = geo["v_shock_kms"] * KMS
    expect = v_orbit - frame
    expect[~pre, 1] -= v_shock
    np.testing.assert_allclose(st.vel, expect, rtol=0, atol=1e-10 * np.abs(frame).max())
    # the jump: the normal speed w sin(pitch) of gas relative to the pattern
    pot = GalacticPotential(spiral=False)
    w = pot.circular_speed(8000.0)[0] - 0.02 * 8000.0
    assert v_shock == pytest.approx(w * np.sin(np.radians(15.0)), rel=1e-12)
    assert geo["v_shock_kms"] == pytest.approx(20.47, abs=0.01)
    assert geo["v_circ_kms"] == pytest.approx(235.55, abs=0.01)
    # thesis 5.1.1: pre-shock v_y 10-20 km/s, post-shock 0 to -10 km/s (vs the c.o.m.)
    v = p.info["velocity_vs_com_kms"]
    assert 10 < v["pre_vy"] < 20 and -10 < v["post_vy"] < 0


def test_arm_ridge_through_the_patch_centre():
    p = make_spiral(n=4000, mass=8e3)
    pot = spiral_potential(p)
    assert pot.frame == "translating"
    assert np.degrees(pot.phase0) == pytest.approx(15.0, abs=1e-9)
    arm = dataclasses.replace(pot, disc=False, halo=False)
    y = np.linspace(-400.0, 400.0, 8001)
    for x in (-20.0, 0.0, 20.0):
        phi = arm.potential(np.column_stack([np.full_like(y, x), y, 0 * y]), 0.0)
        assert abs(y[np.argmin(phi)]) < 3.0          # the ridge runs along x at y ~ 0
    # the frame is a Galilean boost: the total potential equals the galactic one
    X0 = np.array(p.info["geometry"]["X0"])
    x = p.state.pos[:5]
    galactic = GalacticPotential(phase0=pot.phase0)
    np.testing.assert_allclose(pot.potential(x, 0.0), galactic.potential(x + X0, 0.0),
                               rtol=1e-13)


def test_density_range_phases_and_jeans_mass(default):
    st, info, s = default.state, default.info, default.params.sinks
    cool = KoyamaInutsukaCooling()
    # a dense cloud complex: the field is capped at rho_crit on its grid, and
    # the SPH densities of the sampled particles scatter above it (the thesis
    # run's first accreted gas also starts above its threshold, Fig. 5.3)
    w = st.mass / st.mass.sum()
    assert 1.0 < st.rho.max() / s.rho_crit < 5.0
    assert info["density"]["rho_max_over_crit"] == pytest.approx(4.136, abs=0.005)
    assert 0.1 < w[st.rho > s.rho_crit].sum() < 0.3
    assert w[st.rho > 0.25 * s.rho_crit].sum() > 0.5
    # u on the Koyama-Inutsuka equilibrium at each particle's SPH density
    np.testing.assert_allclose(st.u, cool.equilibrium_energy(st.rho), rtol=1e-14)
    T = cool.temperature(st.u)
    assert w[T < 100].sum() > 0.9 and T.max() > 3000          # cold, a warm tail
    # Jeans mass: 1.5 x 32 m at rho_crit, so at least that wherever sinks
    # cannot form (M_J falls with density on the equilibrium curve); Bate &
    # Burkert (1997) want M_J > 1.5 N_neigh m
    mj = jeans_mass(st.rho, st.u)
    mj_crit = jeans_mass(s.rho_crit, cool.equilibrium_energy(s.rho_crit))[0]
    ratio = info["sinks"]["jeans_ratio"]
    assert ratio == 1.5 and mj_crit / (32 * 2.0) == pytest.approx(ratio, rel=1e-9)
    below = st.rho < s.rho_crit
    assert mj[below].min() >= ratio * 32 * 2.0 * (1 - 1e-9)


def test_thesis_density_patch_is_two_phase():
    """At the thesis region's mean density, with its turbulence, 70 particles
    per sink and its Jeans resolution (`THESIS_OPTIONS`), the gas is two-phase."""
    p = make_spiral(n=10000, mass=2.0e4, **THESIS_OPTIONS)
    st, info, s = p.state, p.info, p.params.sinks
    assert info["side"] == pytest.approx(56.75, rel=1e-3)
    w = st.mass / st.mass.sum()
    T = KoyamaInutsukaCooling().temperature(st.u)
    assert w[T > 3000].sum() > 0.01 and w[T < 100].sum() > 0.5    # two phases
    d = info["density"]
    assert d["mass_fraction_n_gt_100"] > 0.4 and d["n_min"] < 1.0
    assert w[st.rho > s.rho_crit].sum() < 0.05 < 0.1 < w[st.rho > 0.25 * s.rho_crit].sum()
    mj = jeans_mass(st.rho, st.u)
    assert mj.min() > 1.5 * 70 * st.mass[0]
    assert s.min_mass == pytest.approx(70 * 2.0) and info["sinks"]["jeans_ratio"] > 2.4


def test_sink_scaling_returns_the_thesis_values():
    sk = scaled_sink_params(0.156)
    th = thesis_params().sinks
    assert sk["rho_crit"] == pytest.approx(th.rho_crit, rel=1e-9)
    assert sk["r_out"] == pytest.approx(0.25, rel=1e-9)
    assert sk["r_in"] == pytest.approx(0.1, rel=1e-9)
    assert sk["min_mass"] == pytest.approx(10.92, rel=1e-12)
    # heavier particles: lower threshold, larger radii
    big = scaled_sink_params(2.0)
    assert big["rho_crit"] < sk["rho_crit"] and big["r_out"] > 1.0


def test_registry_builds_it():
    problems = pytest.importorskip("refsolver.problems")
    p = problems.make_problem("spiral-arm", 2000, seed=2, mass=4e3)
    assert isinstance(p, problems.Problem) and p.name == "spiral" and p.n == 2000
    np.testing.assert_array_equal(p.state.pos, make_spiral(2000, seed=2, mass=4e3).state.pos)
    # too few particles for the default region mass: a clear error
    with pytest.raises(ParameterError, match="particle mass 56 Msun"):
        problems.make_problem("spiral", 2000)


def test_options_and_errors():
    p = make_spiral(particle_mass=4.0, mass=3.2e4)
    assert p.state.n_gas == 8000 and p.state.mass[0] == 4.0
    p = make_spiral(n=3000, particle_mass=1.0)
    assert p.state.mass.sum() == pytest.approx(3000.0)
    with pytest.raises(ParameterError, match="unknown option"):
        make_spiral(n=1000, temperature=10)
    with pytest.raises(ParameterError, match="n >= 100"):
        make_spiral(n=10)
    with pytest.raises(ParameterError, match="density must be > 0"):
        make_spiral(n=1000, density=0.0)
    with pytest.raises(ParameterError, match="n_members must be >= 8"):
        make_spiral(n=1000, n_members=4)


# ------------------------------------------------------------- faces (issue 18)
def test_taper_window_shape_and_mean():
    lo, hi, width, floor = -50.0, 50.0, 0.2, 0.01
    x = np.linspace(lo, hi, 200001)
    w = taper_window(x, lo, hi, width, floor)
    assert w[0] == pytest.approx(floor) and w[-1] == pytest.approx(floor)
    interior = np.abs(x) <= 0.5 * (hi - lo) - width * (hi - lo)
    assert np.all(w[interior] == 1.0)
    # rising from the face to the interior, continuous (smoothstep)
    half = x <= 0
    assert np.all(np.diff(w[half]) >= 0)
    assert np.max(np.abs(np.diff(w))) < 1e-4
    # the mean over the side, by quadrature against the closed form
    assert trapezoid(w, x) / (hi - lo) == pytest.approx(taper_mean(width, floor), abs=1e-8)
    assert taper_mean(0.0, floor) == 1.0
    np.testing.assert_array_equal(taper_window(x, lo, hi, 0.0, floor), 1.0)


def test_centred_field_moves_the_mass_to_the_middle():
    rng = np.random.default_rng(5)
    g = gaussian_field((32, 24, 16), 1.0, 11 / 3, rng)
    # a dominant blob at cell (3, 20, 1), near a corner (periodic)
    idx = np.indices(g.shape)
    d2 = sum(np.minimum(abs(i - c), n - abs(i - c)) ** 2
             for i, c, n in zip(idx, (3, 20, 1), g.shape))
    g = g + 6.0 * np.exp(-d2 / 4.0)
    c = centred_field(g, 2.5)
    # a translation: the same values, the blob's peak now in the middle
    np.testing.assert_array_equal(np.sort(c, axis=None), np.sort(g, axis=None))
    peak = np.unravel_index(np.argmax(c), c.shape)
    for p, n in zip(peak, c.shape):
        assert abs(p + 0.5 - n / 2) <= 1.5


def test_tapered_faces_of_a_uniform_field():
    """sigma = 0: the field is uniform per phase, so the particles follow the
    taper window itself along x and z; the box is stretched by 1/taper_mean."""
    width, floor = 0.25, 0.01
    opts = dict(particle_mass=2.0, mass=4e4, density=1.0, sigma_pre=0.0, sigma_post=0.0,
                v_turb=0.0)
    flat = make_spiral(**opts)
    p = make_spiral(taper=width, taper_floor=floor, **opts)
    box, box0 = np.array(p.info["box"]), np.array(flat.info["box"])
    np.testing.assert_allclose(box / box0, 1 / taper_mean(width, floor), rtol=0.03)
    assert p.state.mass[0] == 2.0
    # the same mean density in the interior: the weighted volume is the block's
    assert p.state.mass.sum() == pytest.approx(4e4, rel=0.03)
    lo = -0.5 * box
    for d in (0, 2):
        s = (p.state.pos[:, d] - lo[d]) / box[d]
        expected = (trapezoid(taper_window(np.linspace(0, 0.1, 2001), 0, 1, width, floor),
                                 dx=0.1 / 2000) / taper_mean(width, floor))
        got = np.mean(s < 0.1)
        n = p.state.n_gas
        assert got == pytest.approx(expected, abs=4 * np.sqrt(expected / n) + 0.004)
        assert got < 0.1 * 0.3            # a block without taper: 0.1
    with pytest.raises(ParameterError, match="taper"):
        make_spiral(n=1000, taper=0.6)
    with pytest.raises(ParameterError, match="taper_floor"):
        make_spiral(n=1000, taper=0.2, taper_floor=0.0)


def test_faded_demo_run_thins_its_faces():
    """The faded demo run's options (workflows.demo.DEMO_RUNS["faded"]) at
    1/10 of its mass: the gas's mass within 10 % of a side is at most 12 %
    per axis (the block cut from the same seed's field without a taper:
    7-38 %), and centring the field brings it below 5 %."""
    from workflows.demo import DEMO_RUNS
    o = {k: v for k, v in DEMO_RUNS["faded"]["options"].items() if k not in ("t_end", "dt_out")}
    o["mass"] /= 10
    for centre, most in ((False, 0.12), (True, 0.05)):
        p = make_spiral(**o, centre_field=centre)
        box = np.array(p.info["box"])
        s = np.minimum(p.state.pos + 0.5 * box, 0.5 * box - p.state.pos) / box
        assert np.all(np.mean(s < 0.1, axis=0) < most)
