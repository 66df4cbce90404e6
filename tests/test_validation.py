"""Validation of the reference solver against exact solutions (issue #4).

Each test builds a problem of `refsolver.problems`, runs it with
``refsolver.simulation.run(problem, params, out_dir, progress=False)``,
reads the snapshots back (``clustertrace.open_series`` for the columns,
``refsolver.simulation.load_state`` for full-precision states) and compares
with the exact solutions of tests/analytic.py.  Every test prints its
measured numbers and the run times; docs/solver.md ("Validation") has the
table.

    OMP_NUM_THREADS=2 .venv/bin/python -m pytest tests/test_validation.py -q -s
    make test-slow PYTEST_ARGS="tests/test_validation.py -s"     # the larger runs

The default sizes keep the whole file under ~2.5 min on 2 cores; the
``slow`` variants are 4-10x larger.  Measured values (this machine, 2026-12)
and what is asserted:

Sod (gamma 5/3, 3D periodic tube of 6 right-state spacings across, t = 0.2,
global steps; L1 = mean over all particles of |q - q_exact|)
    L1(rho, v, P) = (0.0352, 0.0581, 0.0398) at N = 2.5e3, (0.0197, 0.0387,
    0.0218) at 5e3, (0.0116, 0.0234, 0.0130) at 1e4: a factor 0.55-0.67 per
    doubling (first order, as SPH with alpha = 1 viscosity is at shocks).
    The kernel smoothing of the exact solution alone gives (0.0067, 0.011,
    0.0050) at 5e3 and (0.0029, 0.0047, 0.0018) at 1e4: SPH is 2.5-7x that
    floor (shock spread over 3-4 h, the pressure blip at the contact,
    post-shock velocity noise).  Asserted: 1.3x the measured values (the run
    is deterministic; the margin is for platform round-off and harmless
    changes such as the tree's summation order, and still catches a real
    loss of accuracy) and a factor < 0.75 per doubling.  Slow test: (0.0075,
    0.0144, 0.0087) at 2e4 and (0.0052, 0.0086, 0.0063) at 4e4 (factors
    0.60-0.73, asserted < 0.8), L1(v) < 1e-2 at 4e4.  Linear momentum:
    2.4e-15 of sum m |v| (asserted 1e-10).
Sedov (gamma 5/3, E = 1, rho0 = 1, unit cube, t = 0.05, N = 2e4, individual
steps with the neighbour limiter k = 2)
    Binned density peak at 0.961 R (R = 0.3475 pc; the kernel-smoothed exact
    profile peaks 2.6-3.5 % inside R); energy within 5.0e-4 of E at all
    outputs (1.6e-3 without the limiter).  Asserted: radius within 5 %,
    energy 1e-3.  Linear momentum with global steps (N = 4e3, t = 0.01):
    round-off (asserted 1e-10); with individual steps it is 1.4e-5.
Restart
    The Sedov run restarted from its snapshot 9 on one OpenMP thread ends
    bitwise equal to the uninterrupted run (state and integrator memory).
Evrard (M = R = G = 1 scaled, N = 1e3, to t = 1.5 t_u; 1e4 slow: 1.1e-3)
    With the adaptive-softening correction terms (Price & Monaghan 2007,
    ``gravity.grad_h_softening``) max |E - E0| / |E0| = 6.5e-4 through
    maximum compression (E_kin peaks at 0.85 t_u); without them 4.1e-2
    (1.6e-2 at N = 5e3): the missing dE_pot/dh dh/dt term, docs/solver.md.
    Asserted: < 1e-2 (and > 1e-2 without the terms, slow).
    At t = 0, E_th = 0.05 exactly and E_pot = -0.6555 (N = 1e3), -0.6639
    (8e3) against -2/3: the softened 1/r cusp, falling with N.
Free fall (N = 2e3, hydro off)
    The 25/50/75 % Lagrangian radii halve at 0.8183 t_ff within 0.4 %
    (asserted 5 %).  Total momentum: tree gravity with individual steps
    3.5e-5 of sum m |v| (asserted 1e-4); direct gravity with global steps
    2e-17 (asserted 1e-13, "round-off" of the issue).
Rotating sphere (N = 1e3; 5e3 slow)
    Direct gravity, leapfrog, global steps (the problem default): |dL|/|L| =
    1.7e-15 (5.3e-15 at 5e3; asserted 1e-6).  The solver defaults (tree, rkf2, individual
    steps) give 2.9e-4 at N = 1e3 (2.2e-4 at 2e3; asserted < 1e-3): the 1e-6
    of the issue holds only for the conservative configuration
    (docs/solver.md).
"""
from __future__ import annotations

import glob
import os
import shutil
import time
from collections.abc import Mapping

import numpy as np
import pytest

import clustertrace as ct
import refsolver
from refsolver.integrator import Integrator
from refsolver.physics import Physics
from refsolver.problems import make_problem
from refsolver.simulation import load_state, run

import analytic as A


class Run:
    """One finished run: the problem, the parameters used, its output and
    the wall-clock and CPU time [s] of building + running it."""

    def __init__(self, problem, params, out, wall, cpu):
        self.problem, self.params, self.out = problem, params, str(out)
        self.wall, self.cpu = wall, cpu

    @property
    def info(self):
        return self.problem.info

    def timing(self):
        return f"run {self.wall:.1f} s wall, {self.cpu:.1f} s CPU"

    def series(self):
        return ct.open_series(self.out)

    def paths(self):
        pattern = os.path.join(self.out, f"{self.params.output.prefix}_*.h5")
        paths = sorted(glob.glob(pattern))
        assert paths, f"no snapshots {pattern}"
        return paths

    def states(self):
        return [load_state(p)[0] for p in self.paths()]

    def energies(self):
        """(times, totals) from refsolver.physics.Physics(params).energies."""
        phys = Physics(self.params)
        out = []
        for path in self.paths():
            state, params = load_state(path)
            out.append((state.t, _total(phys.energies(state))))
        return np.array(out).T


def _total(e):
    """Total energy from the ``energies`` result (a mapping with 'total', or
    an object with a ``total`` attribute)."""
    if isinstance(e, Mapping) and "total" in e:
        return float(e["total"])
    if hasattr(e, "total"):
        return float(e.total)
    raise AssertionError(f"Physics.energies returned {type(e).__name__} without a 'total'")


@pytest.fixture(scope="module")
def simulate(tmp_path_factory):
    """simulate(name, n, overrides={}, **options) -> Run, cached per module."""
    cache = {}

    def _simulate(name, n, overrides=None, **options):
        overrides = dict(overrides or {})
        key = (name, n, tuple(sorted(overrides.items())), tuple(sorted(options.items())))
        if key not in cache:
            w0, c0 = time.perf_counter(), time.process_time()
            prob = make_problem(name, n, **options)
            params = prob.params.updated(overrides)
            out = tmp_path_factory.mktemp(f"{name}_{n}")
            run(prob, params, out, progress=False)
            cache[key] = Run(prob, params, out, time.perf_counter() - w0,
                             time.process_time() - c0)
        return cache[key]
    return _simulate


def _check_output_times(r):
    times = r.series().times
    dt, t_end = r.params.output.dt_out, r.params.output.t_end
    np.testing.assert_allclose(times, dt * np.arange(len(times)), rtol=0, atol=1e-9 * t_end)
    assert times[-1] == pytest.approx(t_end, rel=1e-9)


def _momentum_drift(r):
    """max over outputs of |sum m v - P0| / sum m |v| (componentwise max)."""
    states = r.states()
    p0 = A.linear_momentum(states[0].mass, states[0].vel)
    worst = 0.0
    for s in states:
        scale = float((s.mass * np.linalg.norm(s.vel, axis=1)).sum())
        if scale > 0:
            worst = max(worst, np.abs(A.linear_momentum(s.mass, s.vel) - p0).max() / scale)
    return worst


# -------------------------------------------------------------------- Sod
SOD_GLOBAL = {"integrator.individual": False}       # momentum exact needs one step for all
#: measured L1 (rho, v, P) x 1.3, by requested N (see the module docstring)
SOD_LIMITS = {2500: {"rho": 0.046, "v": 0.076, "p": 0.052},
              5000: {"rho": 0.026, "v": 0.050, "p": 0.028},
              10000: {"rho": 0.015, "v": 0.030, "p": 0.017},
              20000: {"rho": 0.0098, "v": 0.0187, "p": 0.0113},
              40000: {"rho": 0.0068, "v": 0.0112, "p": 0.0082}}


def _sod_l1(r):
    snap = r.series()[-1]
    g = snap.gas
    err = A.sod_l1_errors(g["pos"], g["vel"], g["rho"], g["u"], snap.time, r.info)
    print(f"sod N = {r.problem.n}, t = {snap.time:.3f}: L1 rho {err['rho']:.4f}, "
          f"v {err['v']:.4f}, P {err['p']:.4f} ({r.timing()})")
    return err


def _assert_converges(coarse, fine, factor=0.75):
    for q in ("rho", "v", "p"):
        print(f"  L1 {q}: {coarse[q]:.4f} -> {fine[q]:.4f}, factor {fine[q] / coarse[q]:.2f}")
        assert fine[q] < factor * coarse[q], (q, coarse[q], fine[q])


def test_sod_l1_errors_and_convergence(simulate):
    coarse_run = simulate("sod", 2500, SOD_GLOBAL)
    coarse = _sod_l1(coarse_run)
    fine_run = simulate("sod", 5000, SOD_GLOBAL)
    _check_output_times(fine_run)
    fine = _sod_l1(fine_run)
    assert fine["n"] == fine_run.problem.n
    for n, err in ((2500, coarse), (5000, fine)):
        for q, lim in SOD_LIMITS[n].items():
            assert err[q] < lim, (n, q, err[q], lim)
    _assert_converges(coarse, fine)


@pytest.mark.slow
def test_sod_l1_convergence_large(simulate):
    """N = 1e4, 2e4 and 4e4, global steps: L1 keeps falling (measured factors
    0.62-0.67 from 1e4 to 2e4, 0.60-0.73 from 2e4 to 4e4: rho and P slow down
    as the contact's pressure blip, a start-up error that does not converge
    away, takes a larger share) and L1(v) < 1e-2 ("good resolution" of the
    issue) at 4e4."""
    sizes = (10000, 20000, 40000)
    errs = [_sod_l1(simulate("sod", n, SOD_GLOBAL)) for n in sizes]
    for n, err in zip(sizes, errs):
        for q, lim in SOD_LIMITS[n].items():
            assert err[q] < lim, (n, q, err[q], lim)
    _assert_converges(errs[0], errs[1], factor=0.8)
    _assert_converges(errs[1], errs[2], factor=0.8)
    assert errs[2]["v"] < 1e-2


def test_sod_linear_momentum_round_off(simulate):
    drift = _momentum_drift(simulate("sod", 5000, SOD_GLOBAL))
    print(f"sod N = 5e3, global steps: max |sum m v - P0| / sum m |v| = {drift:.2e}")
    assert drift < 1e-10


# ------------------------------------------------------------------ Sedov
SEDOV_N = 20000


def _sedov_measure(r):
    """(density-peak radius / R - 1, max |E(t)/E - 1|) of a Sedov run."""
    info = r.info
    snap = r.series()[-1]
    g = snap.gas
    R = A.sedov_shock_radius(snap.time, info["E"], info["rho0"], info["gamma"])
    spacing = (info["mass"] / info["rho0"]) ** (1 / 3)
    edges = np.arange(0.0, 0.5 * info["box"][0], 0.5 * spacing)
    c, rho, cnt = A.radial_profile(g["pos"], g["rho"], info["centre"], edges, box=info["box"])
    r_peak = A.shock_radius(c[cnt > 0], rho[cnt > 0], method="peak")
    D = 0.4 * R / snap.time
    u_post = 2 * D * D / (info["gamma"] + 1) ** 2
    r_mass = A.shocked_mass_radius(g["mass"], g["u"], 0.5 * u_post, info["rho0"])
    ip = r.params.integrator
    print(f"sedov N = {r.problem.n} (individual {ip.individual}, limiter {ip.limiter}), "
          f"t = {snap.time:.4f}: R exact {R:.4f}, density peak {r_peak:.4f} "
          f"({r_peak / R - 1:+.3f}), shocked-mass radius {r_mass:.4f} ({r_mass / R - 1:+.3f}), "
          f"peak density {np.nanmax(rho):.2f} (exact 4) ({r.timing()})")
    energies = [float((s.mass * (0.5 * (s.vel ** 2).sum(1) + s.u)).sum()) for s in r.states()]
    drift = np.max(np.abs(np.array(energies) / info["E"] - 1))
    print(f"sedov: max |E(t)/E - 1| = {drift:.2e}")
    return r_peak / R - 1, drift


def _sedov_check(r):
    dr, drift = _sedov_measure(r)
    assert abs(dr) < 0.05
    assert drift < 1e-3


def test_sedov_shock_radius_and_energy(simulate):
    """Problem defaults: individual timesteps with the neighbour limiter."""
    r = simulate("sedov", SEDOV_N)
    assert r.params.integrator.individual and r.params.integrator.limiter == 2
    _check_output_times(r)
    _sedov_check(r)


@pytest.mark.slow
def test_sedov_large(simulate):
    _sedov_check(simulate("sedov", 100000))


@pytest.mark.slow
def test_sedov_needs_the_limiter(simulate):
    """Individual steps without the limiter: the cold background on long
    steps meets the blast late and the energy error exceeds 1e-3."""
    r = simulate("sedov", SEDOV_N, {"integrator.limiter": 0})
    _, drift = _sedov_measure(r)
    assert drift > 1e-3


def test_sedov_linear_momentum_round_off(simulate):
    """Global steps (pair forces applied at the same time), N = 4e3, to
    t = 0.01 Myr (R = 0.18 pc)."""
    r = simulate("sedov", 4000, SOD_GLOBAL, t_end=0.01)
    drift = _momentum_drift(r)
    print(f"sedov N = 4e3, global steps: max |sum m v - P0| / sum m |v| = {drift:.2e} "
          f"({r.timing()})")
    assert drift < 1e-10


def test_sedov_energies_from_physics_agree(simulate):
    """Physics.energies (no gravity) equals kinetic + thermal of the state."""
    r = simulate("sedov", SEDOV_N)
    t, total = r.energies()
    np.testing.assert_allclose(total, r.info["E"], rtol=1e-3)


# ---------------------------------------------------------------- restart
def test_restart_real_hydro_is_bitwise(simulate, tmp_path):
    """The Sedov run (individual bins, limiter wake-ups, periodic ghosts)
    restarted from snapshot 9 ends bitwise equal to the uninterrupted run,
    here with the restart on another OpenMP thread count (1 after a run on
    2, 2 after a run on 1): every parallel loop is over
    independent targets with a fixed summation order per target, so the
    thread count does not change a bit.  Snapshot 9 is an ordinary one; its
    exact state is the run's previous restart file, copied along with it."""
    r = simulate("sedov", SEDOV_N)
    paths = r.paths()
    k = len(paths) - 2
    src = tmp_path / os.path.basename(paths[k])
    shutil.copy(paths[k], src)
    shutil.copytree(os.path.join(r.out, "restart"), tmp_path / "restart")
    threads = refsolver.max_threads()
    other = 1 if threads > 1 else 2            # another thread count than the run's
    w0 = time.perf_counter()
    try:
        refsolver.set_threads(other)
        res = run(None, None, tmp_path, restart=src, progress=False)
    finally:
        refsolver.set_threads(threads)
    full, _ = load_state(paths[-1])
    again, _ = load_state(res.paths[-1])
    print(f"restart from {os.path.basename(paths[k])} (threads {threads} -> {other}): "
          f"{time.perf_counter() - w0:.1f} s; comparing {len(full.integrator)} memory entries")
    assert again.t == full.t and again.step == full.step
    for name in ("pos", "vel", "u", "h", "rho", "mass", "id"):
        np.testing.assert_array_equal(getattr(again, name), getattr(full, name), err_msg=name)
    assert set(again.integrator) == set(full.integrator)
    for key, val in full.integrator.items():
        np.testing.assert_array_equal(np.asarray(again.integrator[key]), np.asarray(val),
                                      err_msg=key)


# ----------------------------------------------------------------- Evrard
EVRARD_T_END = 1.5              # [t_u]: past maximum compression
EVRARD_N = 1000


def _evrard_params(t_u, extra=None):
    return {"output.t_end": EVRARD_T_END * t_u, "output.dt_out": 0.05 * t_u, **(extra or {})}


def _evrard_drift(r):
    info = r.info
    t, total = r.energies()
    unit = info["scaling"]["energy"]
    states = r.states()
    ekin = np.array([0.5 * float((s.mass * (s.vel ** 2).sum(1)).sum()) for s in states])
    drift = np.max(np.abs(total - total[0])) / abs(total[0])
    k = int(np.argmax(ekin))
    print(f"evrard N = {r.problem.n} (grad-h softening "
          f"{r.params.gravity.grad_h_softening}): E0 = {total[0] / unit:.4f} G M^2/R, "
          f"max |E - E0| / |E0| = {drift:.2e}; E_kin peaks at t = {t[k] / info['t_unit']:.2f}"
          f" t_u ({ekin[k] / unit:.3f} G M^2/R) ({r.timing()})")
    # the run went through maximum compression: kinetic energy peaked inside it
    assert 0 < k < len(t) - 1
    return drift, total[0] / unit


def _evrard_check(r):
    drift, e0 = _evrard_drift(r)
    assert drift < 1e-2
    # t = 0 energies as built (the softened cusp: -1.7 % at N = 1e3)
    assert e0 == pytest.approx(r.info["E_total"] / r.info["scaling"]["energy"], rel=0.025)


def test_evrard_energy_conservation(simulate):
    t_u = make_problem("evrard", 200).info["t_unit"]
    _evrard_check(simulate("evrard", EVRARD_N, _evrard_params(t_u)))


def test_evrard_initial_energies():
    """E_th = 0.05 G M^2/R exactly; E_pot -> -2/3 G M^2/R as N grows (the
    deficit is the softening of the 1/r cusp)."""
    out = []
    for n in (EVRARD_N, 8000):
        prob = make_problem("evrard", n)
        st = prob.state.copy()
        phys = Physics(prob.params)
        phys.derivatives(st)                 # SPH h (the softening) from the density
        e = phys.energies(st)
        unit = prob.info["scaling"]["energy"]
        out.append(e["potential"] / unit)
        assert e["thermal"] / unit == pytest.approx(0.05, rel=1e-12)
        assert e["kinetic"] == 0
    print(f"evrard t = 0: E_pot = {out[0]:.4f} (N = {EVRARD_N}), {out[1]:.4f} (N = 8000) "
          f"G M^2/R; continuous sphere -2/3")
    assert abs(out[1] + 2 / 3) < abs(out[0] + 2 / 3)
    assert out[0] == pytest.approx(-2 / 3, rel=0.025)
    assert out[1] == pytest.approx(-2 / 3, rel=0.01)


@pytest.mark.slow
def test_evrard_energy_conservation_large(simulate):
    t_u = make_problem("evrard", 200).info["t_unit"]
    _evrard_check(simulate("evrard", 10000, _evrard_params(t_u)))


@pytest.mark.slow
def test_evrard_drift_without_softening_correction(simulate):
    """The cause of the 1.6 % drift: fixed-h softened forces with h(rho)."""
    t_u = make_problem("evrard", 200).info["t_unit"]
    r = simulate("evrard", EVRARD_N,
                 _evrard_params(t_u, {"gravity.grad_h_softening": False}))
    drift, _ = _evrard_drift(r)
    assert drift > 1e-2


# -------------------------------------------------------------- free fall
FREEFALL_N = 2000


def _freefall_check(r):
    info = r.info
    series = r.series()
    times = np.asarray(series.times)
    fracs = (0.25, 0.5, 0.75)
    radii = np.array([A.lagrangian_radius(s.gas["pos"], s.gas["mass"], fracs) for s in series])
    tau = A.freefall_fraction_time(0.5)
    for j, f in enumerate(fracs):
        tc = A.collapse_time(times, radii[:, j], 0.5)
        assert np.isfinite(tc), f"the {f:.0%} Lagrangian radius never halved by t_end"
        est = tc / tau
        print(f"freefall N = {r.problem.n}: {f:.0%} radius halves at {tc:.3f} Myr -> "
              f"t_ff = {est:.3f} Myr (exact {info['t_ff']:.3f}, {est / info['t_ff'] - 1:+.4f})")
        assert est == pytest.approx(info["t_ff"], rel=0.05)
    print(f"freefall N = {r.problem.n}: {r.timing()}")


def test_freefall_collapse_time(simulate):
    r = simulate("freefall", FREEFALL_N)
    _check_output_times(r)
    _freefall_check(r)
    drift = _momentum_drift(r)
    print(f"freefall (tree, individual steps): max |sum m v - P0| / sum m |v| = {drift:.1e} "
          f"({r.timing()})")
    assert drift < 1e-4


def test_pure_gravity_momentum_round_off():
    """Direct gravity with one global step: pair forces are antisymmetric and
    applied at the same time, so sum m v stays 0 to round-off (N = 500, to
    0.5 t_ff; the tree conserves it only to its force error, above)."""
    prob = make_problem("freefall", 500)
    t_ff = prob.info["t_ff"]
    params = prob.params.updated({"gravity.method": "direct", "integrator.individual": False})
    phys = Physics(params)
    it = Integrator(phys, params)
    st = prob.state.copy()
    it.initialize(st)
    worst = 0.0
    for k in range(1, 21):
        it.advance(st, k * t_ff / 40)
        scale = float((st.mass * np.linalg.norm(st.vel, axis=1)).sum())
        worst = max(worst, np.abs(A.linear_momentum(st.mass, st.vel)).max() / scale)
    print(f"pure gravity, direct, global steps, N = 500: max |sum m v| / sum m |v| = "
          f"{worst:.1e}")
    assert worst < 1e-13


@pytest.mark.slow
def test_freefall_collapse_time_large(simulate):
    _freefall_check(simulate("freefall", 20000))


# ------------------------------------------------------- rotating sphere
def _angmom_drift(r):
    states = r.states()
    L = np.array([A.angular_momentum(s.pos, s.vel, s.mass) for s in states])
    L0 = np.asarray(r.info["L"])
    np.testing.assert_allclose(L[0], L0, rtol=1e-12)
    drift = np.max(np.linalg.norm(L - L0, axis=1)) / np.linalg.norm(L0)
    p = r.params
    print(f"rotating N = {r.problem.n} ({p.gravity.method} gravity, {p.integrator.scheme}, "
          f"individual {p.integrator.individual}): max |L - L0| / |L0| = {drift:.2e} over "
          f"{states[-1].t / r.info['t_ff']:.2f} t_ff ({r.timing()})")
    assert states[-1].t == pytest.approx(r.params.output.t_end, rel=1e-9)
    return drift


def test_rotating_angular_momentum(simulate):
    """Problem defaults: direct gravity, leapfrog, one global step."""
    assert _angmom_drift(simulate("rotating", 1000)) < 1e-6


def test_rotating_angular_momentum_solver_defaults(simulate):
    """Tree gravity, rkf2 and individual steps (the solver's defaults) do not
    conserve L exactly: multipole forces are not central pair forces, a
    Runge-Kutta step does not keep quadratic invariants, and individual
    steps apply the two halves of a pair force at different times.
    Measured 2e-4 (N = 2e3) -- the issue's 1e-6 needs the problem's
    configuration above."""
    r = simulate("rotating", 1000, {"gravity.method": "tree", "integrator.scheme": "rkf2",
                                    "integrator.individual": True})
    drift = _angmom_drift(r)
    assert 1e-6 < drift < 1e-3


@pytest.mark.slow
def test_rotating_angular_momentum_large(simulate):
    assert _angmom_drift(simulate("rotating", 5000)) < 1e-6
