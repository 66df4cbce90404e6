"""Test problems (refsolver.problems): each builds, is seeded, has the right
mass, energy and density, and the run defaults it should.

Measured numbers (OMP_NUM_THREADS=1; printed with -s):

* glass (`glass_cube`, 40 steps): SPH density scatter std/mean = 0.39-0.41 %
  (N = 4096-16000, periodic images, hfact 1.2); fcc lattice with 0.1
  spacing jitter: 1.34 %; Poisson: 32 %.  Asserted: glass < 0.6 %,
  jittered fcc < 2 %.
* Evrard at t = 0, N = 1e4: E_pot = -0.6635 G M^2/R (tree, softening h of
  `sph_density`; -0.47 % from -2/3; -1.7 % at N = 1e3, -0.23 % at 3e4),
  asserted within 1.5 %; E_th = 0.05 G M^2/R to round-off.
* Sod, N = 1e4: density ratio 7.998 (glass), 8.001 (fcc) away from the
  interfaces, asserted within 2 %.
"""
import sys
import types

import numpy as np
import pytest

import refsolver
from refsolver import distributions as D
from refsolver.problem_base import Problem, ProblemError
from refsolver.problems import PROBLEMS, make_problem
from refsolver.state import State

import analytic as A

SMALL = {"sod": 2000, "sedov": 2000, "evrard": 1000, "freefall": 1000, "rotating": 500}


@pytest.fixture(scope="module")
def small():
    return {name: make_problem(name, n) for name, n in SMALL.items()}


# ------------------------------------------------------------- generic
@pytest.mark.parametrize("name", sorted(SMALL))
def test_problem_builds_with_state_params_and_info(small, name):
    p = small[name]
    assert isinstance(p, Problem) and isinstance(p.state, State)
    s = p.state
    assert p.name == name and p.description
    assert s.t == 0.0 and p.n == s.n_gas > 0
    np.testing.assert_array_equal(s.id, np.arange(1, p.n + 1))
    assert np.all(s.mass == s.mass[0]) and s.mass[0] > 0       # equal masses
    assert np.all(np.isfinite(s.pos)) and np.all(np.isfinite(s.vel))
    assert np.all(s.u >= 0) and np.all(s.h > 0)
    out = p.params.output
    assert out.t_end > 0 and out.dt_out > 0 and out.seed == 1
    assert out.t_end / out.dt_out == pytest.approx(round(out.t_end / out.dt_out), abs=1e-9)
    assert 0 < p.params.integrator.dt_max <= out.dt_out
    assert p.info["n"] == p.n and "scaling" in p.info and "options" in p.info
    if p.params.hydro.box is not None:
        L = np.asarray(p.params.hydro.box)
        assert np.all(s.pos >= 0) and np.all(s.pos < L)


@pytest.mark.parametrize("name", sorted(SMALL))
def test_problem_is_seeded(name):
    n = SMALL[name]
    a, b, c = make_problem(name, n, seed=3), make_problem(name, n, seed=3), \
        make_problem(name, n, seed=4)
    for f in ("pos", "vel", "mass", "u", "h", "id"):
        np.testing.assert_array_equal(getattr(a.state, f), getattr(b.state, f))
    assert a.params == b.params and a.params.output.seed == 3
    assert a.n != c.n or not np.array_equal(a.state.pos, c.state.pos)


@pytest.mark.parametrize("name", sorted(SMALL))
def test_h_is_hfact_times_spacing_of_the_intended_density(small, name):
    """h guesses are hfact (m / rho)^(1/3): compare with the SPH density's h."""
    p = small[name]
    s = p.state
    if p.params.hydro.box is not None:
        rho, h = D.periodic_density(s.pos, s.mass, p.params.hydro.box, h_guess=s.h)
    else:
        rho, h, _, _ = refsolver.sph_density(s.pos, s.mass, s.h)
    ratio = np.median(s.h / h)
    print(f"{name}: median h_guess / h_sph = {ratio:.4f}")
    assert 0.9 < ratio < 1.1


def test_total_masses(small):
    sod = small["sod"]
    L = sod.info["box"]
    want = (1.0 + 0.125) * 1.0 * L[1] * L[2]              # each state fills 1 x Ly x Lz
    assert sod.state.mass.sum() == pytest.approx(want, rel=1e-12)
    assert small["sedov"].state.mass.sum() == pytest.approx(1.0, rel=1e-12)
    for name in ("evrard", "freefall", "rotating"):
        assert small[name].state.mass.sum() == pytest.approx(1.0, rel=1e-12)


# ------------------------------------------------------------ glass
def _structure_factor_max(x, mmax):
    m = np.arange(-mmax, mmax + 1)
    e = [np.exp(2j * np.pi * m[:, None] * x[None, :, a]) for a in range(3)]
    amp = np.einsum("ap,bp,cp->abc", *e, optimize=True)
    s = np.abs(amp) ** 2 / len(x)
    s[mmax, mmax, mmax] = 0.0
    kk = m[:, None, None] ** 2 + m[None, :, None] ** 2 + m[None, None, :] ** 2
    return s.max(), s[(kk > 0) & (kk <= 4)].max()


def test_glass_density_scatter_and_no_lattice():
    x = D.glass_cube(4096, seed=2)
    assert x.shape == (4096, 3) and np.all((x >= 0) & (x < 1))
    rho, h = D.periodic_density(x, 1.0 / 4096, (1, 1, 1))
    scatter = rho.std() / rho.mean()
    print(f"glass 4096: density scatter {100 * scatter:.3f} %, mean {rho.mean():.5f}")
    assert scatter < 0.006
    assert abs(rho.mean() - 1) < 0.003
    # a glass: no Bragg peak (a crystal would give S ~ N at its lattice vectors),
    # and suppressed large-scale power (S(k) << 1 at the smallest k)
    smax, slow = _structure_factor_max(D.glass_cube(1000, seed=2), 14)
    print(f"glass 1000: max S(k) = {smax:.1f} (crystal ~ 1000), max S at |m| <= 2: {slow:.2e}")
    assert smax < 60 and slow < 0.05


def test_glass_is_deterministic_and_relaxed_from_halton():
    a = D.glass_box(500, (1.0, 0.5, 0.5), seed=7)
    np.testing.assert_array_equal(a, D.glass_box(500, (1.0, 0.5, 0.5), seed=7))
    assert not np.array_equal(a, D.glass_box(500, (1.0, 0.5, 0.5), seed=8))
    start = D.glass_box(500, (1.0, 0.5, 0.5), seed=7, n_iter=0)
    rho0, _ = D.periodic_density(start, 1.0, (1.0, 0.5, 0.5))
    rho1, _ = D.periodic_density(a, 1.0, (1.0, 0.5, 0.5))
    assert rho1.std() / rho1.mean() < 0.2 * rho0.std() / rho0.mean()


def test_tiled_glass_is_seamless(monkeypatch):
    monkeypatch.setattr(D, "GLASS_MAX_DIRECT", 3000)
    x = D.uniform_box(6000, 1.0, seed=1)              # two tiles of 3000 along x
    assert len(x) == 6000
    rho, _ = D.periodic_density(x, 1.0 / 6000, (1, 1, 1))
    seam = np.minimum(np.abs(x[:, 0] - 0.5), np.minimum(x[:, 0], 1 - x[:, 0])) < 0.05
    assert rho.std() / rho.mean() < 0.006
    print(f"tiled glass: scatter {100 * rho.std() / rho.mean():.3f} %, seam / rest density "
          f"{rho[seam].mean() / rho[~seam].mean() - 1:+.2e}")
    assert abs(rho[seam].mean() / rho[~seam].mean() - 1) < 0.003


@pytest.mark.parametrize("dist,limit", [("fcc", 0.02), ("cubic", 0.02)])
def test_jittered_lattice_scatter(dist, limit):
    x = D.uniform_box(4000, 1.0, seed=1, distribution=dist, jitter=0.1)
    rho, _ = D.periodic_density(x, 1.0 / len(x), (1, 1, 1))
    print(f"{dist} + 0.1 jitter: N = {len(x)}, scatter {100 * rho.std() / rho.mean():.3f} %")
    assert rho.std() / rho.mean() < limit
    exact = D.lattice_box(4000, 1.0, kind=dist)
    rho_e, _ = D.periodic_density(exact, 1.0 / len(exact), (1, 1, 1))
    assert rho_e.std() / rho_e.mean() < 1e-6


def test_uniform_sphere_exact_count_and_profile():
    x = D.uniform_sphere(3000, 2.0, seed=1)
    r = np.linalg.norm(x, axis=1)
    assert len(x) == 3000 and r.max() < 2.0
    lag = A.lagrangian_radius(x, np.ones(3000), [0.25, 0.5, 0.75], centre=(0, 0, 0))
    np.testing.assert_allclose(lag, 2.0 * np.array([0.25, 0.5, 0.75]) ** (1 / 3), rtol=0.01)


def test_glass_box_too_thin():
    with pytest.raises(ProblemError, match="too small for a periodic glass"):
        D.glass_box(1000, (1.0, 0.05, 0.05))


# --------------------------------------------------------------- sod
@pytest.mark.parametrize("dist", ["glass", "fcc"])
def test_sod_density_ratio_away_from_interfaces(dist):
    p = make_problem("sod", 10000, distribution=dist)
    s, info = p.state, p.info
    rho, h = D.periodic_density(s.pos, s.mass, info["box"], h_guess=s.h)
    x = s.pos[:, 0]
    far = (np.abs(x - 0.5) > 4 * h) & (np.abs(x - 1.5) > 4 * h)
    left = far & (x > 0.5) & (x < 1.5)
    right = far & ((x < 0.5) | (x > 1.5))
    ratio = rho[left].mean() / rho[right].mean()
    print(f"sod {dist}: N = {p.n}, rho_L = {rho[left].mean():.5f} (scatter "
          f"{100 * rho[left].std() / rho[left].mean():.2f} %), rho_R = "
          f"{rho[right].mean():.5f}, ratio {ratio:.4f}")
    assert ratio == pytest.approx(8.0, rel=0.02)
    assert rho[left].mean() == pytest.approx(1.0, rel=0.02)
    assert info["n_left"] == 8 * info["n_right"]
    # pressure equals the Sod states
    P_part = (info["gamma"] - 1) * s.u * np.where((x > 0.5) & (x < 1.5), 1.0, 0.125)
    np.testing.assert_allclose(P_part, np.where((x > 0.5) & (x < 1.5), 1.0, 0.1), rtol=1e-12)


def test_sod_geometry_and_params():
    p = make_problem("sod", 4000, gamma=1.4)
    info, prm = p.info, p.params
    assert prm.hydro.gamma == 1.4 and prm.hydro.enabled and not prm.gravity.enabled
    assert prm.hydro.box == info["box"] and info["box"][0] == 2.0
    assert info["box"][1] / info["spacing_right"] == pytest.approx(6.0, rel=1e-9)
    assert prm.output.t_end == pytest.approx(0.2)
    # left state in the middle half, at rest
    x = p.state.pos[:, 0]
    assert np.all(p.state.vel == 0)
    np.testing.assert_allclose(p.state.u[(x > 0.5) & (x < 1.5)], 1.0 / 0.4)
    np.testing.assert_allclose(p.state.u[(x < 0.5) | (x > 1.5)], 0.1 / (0.4 * 0.125))
    assert np.all(np.diff(x) >= 0)                         # ids in x order
    with pytest.raises(ProblemError, match="n_cross"):
        make_problem("sod", 4000, n_cross=4)


# ------------------------------------------------------------- sedov
def test_sedov_total_energy_is_E_and_deposit_is_central():
    p = make_problem("sedov", 4000, E=2.5)
    s, info = p.state, p.info
    assert (s.mass * s.u).sum() == pytest.approx(2.5, rel=1e-12)
    assert info["E"] == 2.5 and info["E_total"] == pytest.approx(2.5, rel=1e-12)
    assert np.all(s.vel == 0)
    hot = s.u > 10 * info["u_background"]
    r = np.linalg.norm(s.pos - np.asarray(info["centre"]), axis=1)
    assert hot.sum() == info["n_deposit"] and 30 <= hot.sum() <= 90
    assert r[hot].max() < 2 * info["h_deposit"]
    # kernel weighting: u falls with distance from the centre
    o = np.argsort(r[hot])
    assert np.corrcoef(r[hot][o], s.u[hot][o])[0, 1] < -0.8
    # cold background: its total is 1e-6 E
    assert (s.mass[~hot] * s.u[~hot]).sum() < 2e-6 * 2.5
    prm = p.params
    assert not prm.gravity.enabled and prm.hydro.box == (1.0, 1.0, 1.0)
    assert prm.hydro.gamma == pytest.approx(5 / 3)
    # individual steps with the neighbour limiter (cold background, strong blast)
    assert prm.integrator.individual and prm.integrator.limiter == 2
    # the t_end default scales as sqrt(rho0 L^5 / E)
    assert prm.output.t_end == pytest.approx(0.05 / np.sqrt(2.5))


def test_sedov_large_n_is_tiled_exactly():
    p = make_problem("sedov", 25000)                     # > GLASS_MAX_DIRECT: two tiles
    assert p.n == 25000
    assert (p.state.mass * p.state.u).sum() == pytest.approx(1.0, rel=1e-12)


# ------------------------------------------------------------ evrard
def test_evrard_energies_at_t0():
    p = make_problem("evrard", 10000)
    s, info = p.state, p.info
    unit = info["scaling"]["energy"]
    rho, h, _, _ = refsolver.sph_density(s.pos, s.mass, s.h)
    phi, _ = refsolver.tree_gravity(s.pos, s.mass, h, G=info["G"])
    e_pot = 0.5 * float((s.mass * phi).sum())
    e_th = float((s.mass * s.u).sum())
    print(f"evrard N = 1e4: E_pot = {e_pot / unit:.5f} G M^2/R "
          f"({e_pot / info['E_pot'] - 1:+.4f} from -2/3), E_th = {e_th / unit:.6f}")
    assert e_pot == pytest.approx(info["E_pot"], rel=0.015)
    assert e_th == pytest.approx(0.05 * unit, rel=1e-12) == info["E_th"]
    assert info["E_pot"] == pytest.approx(-2 / 3 * info["G"], rel=1e-12)     # M = R = 1
    assert np.all(s.vel == 0) and not p.params.hydro.box
    assert p.params.gravity.enabled and p.params.hydro.enabled


def test_evrard_density_profile_is_one_over_r():
    p = make_problem("evrard", 5000)
    s = p.state
    # M(<r) = M (r/R)^2  <=>  r_f = R sqrt(f)
    f = np.array([0.1, 0.25, 0.5, 0.75, 0.95])
    lag = A.lagrangian_radius(s.pos, s.mass, f, centre=(0, 0, 0))
    np.testing.assert_allclose(lag, np.sqrt(f), rtol=0.02)
    r = np.linalg.norm(s.pos, axis=1)
    assert r.max() < 1.01                   # recentred on the centre of mass (~2e-3 R)
    # SPH density follows M / (2 pi R^2 r) in the interior
    rho, h, _, _ = refsolver.sph_density(s.pos, s.mass, s.h)
    mid = (r > 0.2) & (r < 0.7)
    ratio = rho[mid] * 2 * np.pi * r[mid]
    assert np.median(ratio) == pytest.approx(1.0, rel=0.03)
    # the time unit: sqrt(R^3 / (G M))
    assert p.info["t_unit"] == pytest.approx(1 / np.sqrt(p.info["G"]))
    assert p.params.output.t_end == pytest.approx(3 * p.info["t_unit"])


# ---------------------------------------------------- freefall, rotating
def test_freefall_problem():
    p = make_problem("freefall", 2000)
    info, prm = p.info, p.params
    rho = 1.0 / (4 / 3 * np.pi)
    assert info["t_ff"] == pytest.approx(np.sqrt(3 * np.pi / (32 * info["G"] * rho)),
                                         rel=1e-14)
    assert info["t_ff"] == pytest.approx(A.freefall_time(rho, info["G"]), rel=1e-14)
    assert not prm.hydro.enabled and prm.gravity.enabled
    assert np.all(p.state.u == 0) and np.all(p.state.vel == 0)
    assert prm.output.t_end == pytest.approx(0.95 * info["t_ff"])
    com = np.average(p.state.pos, axis=0, weights=p.state.mass)
    assert np.abs(com).max() < 1e-14


def test_rotating_problem():
    p = make_problem("rotating", 2000, beta_rot=0.1, alpha_th=0.3)
    s, info, prm = p.state, p.info, p.params
    G = info["G"]
    # solid-body rotation about z through the centre of mass, no net momentum
    np.testing.assert_allclose(s.vel[:, :2], info["omega"] * np.column_stack(
        [-s.pos[:, 1], s.pos[:, 0]]), rtol=1e-12, atol=1e-15)
    assert np.all(s.vel[:, 2] == 0)
    assert np.abs(A.linear_momentum(s.mass, s.vel)).max() < 1e-15
    L = A.angular_momentum(s.pos, s.vel, s.mass)
    np.testing.assert_allclose(L, info["L"], rtol=1e-12)
    assert L[2] == pytest.approx(info["L_continuous"], rel=0.02)
    assert abs(L[0]) + abs(L[1]) < 1e-2 * L[2]
    e_pot = 0.6 * G
    assert info["E_rot"] / e_pot == pytest.approx(0.1, rel=0.03)
    assert info["E_th"] / e_pot == pytest.approx(0.3, rel=1e-12)
    # the conservative run configuration
    assert prm.gravity.method == "direct" and prm.integrator.scheme == "leapfrog"
    assert not prm.integrator.individual


# ---------------------------------------------------------------- API
def test_registry_lists_the_problems():
    assert set(PROBLEMS) == {"sod", "sedov", "evrard", "freefall", "rotating", "spiral",
                             "spiral-arm", "from_snapshot"}
    assert PROBLEMS["from_snapshot"].options is None
    assert PROBLEMS["spiral-arm"].build is PROBLEMS["spiral"].build
    assert "gamma" in PROBLEMS["sod"].options and PROBLEMS["sod"].options["gamma"] == 5 / 3
    assert PROBLEMS["spiral"].options is None


@pytest.mark.parametrize("kwargs,match", [
    (dict(name="shocktube"), "unknown problem 'shocktube'"),
    (dict(name="sod", n=10), "n: expected an integer >= 500"),
    (dict(name="sod", n=2.5e3 + 0.5), "n: expected an integer"),
    (dict(name="sod", seed=-1), "seed: expected an integer >= 0"),
    (dict(name="sod", gama=1.4), r"unknown option\(s\) \['gama'\]"),
    (dict(name="sod", gamma=1.0), "gamma: expected"),
    (dict(name="sedov", distribution="hcp"), "distribution: expected one of"),
    (dict(name="sedov", E=-1.0), "E: expected a positive number"),
    (dict(name="evrard", jitter=2.0), "jitter"),
])
def test_errors_name_the_argument(kwargs, match):
    kwargs = {"n": 1000, **kwargs}
    with pytest.raises(ProblemError, match=match):
        make_problem(**kwargs)


def test_spiral_is_lazy(monkeypatch):
    # not importable -> a clear error naming the module
    monkeypatch.setitem(sys.modules, "refsolver.spiral", None)
    with pytest.raises(ProblemError, match="refsolver.spiral"):
        make_problem("spiral")
    # importable: make_spiral is called with n, seed and the options
    seen = {}
    fake = types.ModuleType("refsolver.spiral")

    def make_spiral(n=None, seed=1, **options):
        seen.update(n=n, seed=seed, **options)
        return make_problem("freefall", 200, seed=seed)

    fake.make_spiral = make_spiral
    monkeypatch.setitem(sys.modules, "refsolver.spiral", fake)
    assert isinstance(make_problem("spiral", 300, seed=5, arm_pitch=15.0), Problem)
    assert seen == {"n": 300, "seed": 5, "arm_pitch": 15.0}
    fake.make_spiral = lambda **kw: "not a problem"
    with pytest.raises(ProblemError, match="expected refsolver.problem_base.Problem"):
        make_problem("spiral")
