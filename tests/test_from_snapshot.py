"""Starting the solver from another code's snapshot (issue #21, `refsolver.from_snapshot`).

From a small snapshot of each readable format we have samples of (Phantom
native, the Phantom cluster run, Phantom HDF5, GIZMO, ours), a few steps,
with the conserved quantities checked against tolerances: mass (to
round-off), linear momentum (of sum m |v| or, for gas at rest, of sum m
c_s), energy where the physics is adiabatic without sinks.  The parameters
read from a Phantom header are reported as read, accreted gas is left out,
and bad input raises errors naming the file and the field.  The slow test
runs the cluster start, subsampled, until the first sink forms.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

import clustertrace as ct
import astropy.units as u
from astropy import constants as const

from conftest import SHARED_DATA
from clustertrace.core import units as cu
from clustertrace.core.errors import SnapshotError
from clustertrace.core.snapshot import Snapshot
from clustertrace.io.ctformat import write_snapshot
from refsolver import simulation as sim
from refsolver.from_snapshot import PROBLEM_NAME, from_snapshot, parameter_report
from refsolver.physics import Physics
from refsolver.problem_base import ProblemError
from refsolver.problems import make_problem
from workflows.cli import main

HERE = os.path.dirname(__file__)
BLAST = os.path.join(SHARED_DATA, "phantom-native", "blast_00010")
CLUSTER = os.path.join(SHARED_DATA, "phantom-cluster", "cluster_00000")
CLUSTER_END = os.path.join(SHARED_DATA, "phantom-cluster", "cluster_00080")
HDF5 = os.path.join(HERE, "data", "phantom-hdf5")
GIZMO = os.path.join(HERE, "data", "gizmo", "snapshot_200_stars.hdf5")
#: Phantom runs without units (cgs-valued 1, 1, 1) read as dimensionless code units.
DIMENSIONLESS = {"length": 1 * u.pc, "mass": 1 * u.Msun, "time": 1 * u.Myr}

needs = {path: pytest.mark.skipif(not os.path.exists(path), reason=f"{path} is absent")
         for path in (BLAST, CLUSTER, CLUSTER_END)}


# ------------------------------------------------------------------ helpers
def totals(state):
    """Mass [Msun], momentum [Msun pc/Myr] and sum m |v| of gas + sinks."""
    m = state.mass.sum() + state.sink_mass.sum()
    p = (state.mass[:, None] * state.vel).sum(0) + (state.sink_mass[:, None]
                                                   * state.sink_vel).sum(0)
    mv = (state.mass * np.linalg.norm(state.vel, axis=1)).sum() + (
        state.sink_mass * np.linalg.norm(state.sink_vel, axis=1)).sum()
    return m, p, mv


def run_few(problem, tmp_path, outputs=2, **overrides):
    """Run ``problem`` for ``outputs`` output intervals; returns (final state, E0, E1)."""
    params = problem.params.updated(overrides)
    params = params.updated({"output.t_end": outputs * params.output.dt_out})
    physics = Physics(params)
    e0 = physics.energies(problem.state.copy())["total"]
    res = sim.run(problem, params, tmp_path / "run", progress=False)
    assert len(res.paths) == outputs + 1
    return res.state, e0, physics.energies(res.state.copy())["total"]


def assert_conserved(problem, final, *, p_tol, p_scale=None, m_tol=1e-12):
    m0, p0, mv0 = totals(problem.state)
    m1, p1, _ = totals(final)
    assert m1 == pytest.approx(m0, rel=m_tol)
    scale = mv0 if p_scale is None else p_scale
    assert np.linalg.norm(p1 - p0) <= p_tol * scale


def source(problem, key):
    return problem.info["parameters"][key]["source"]


# ------------------------------------------------------------ Phantom native
@needs[BLAST]
def test_phantom_native_blast_adiabatic(tmp_path):
    """blast_00010 (576 particles, adiabatic, periodic, no gravity): the header's
    physics is read, and a few steps conserve mass, momentum and energy."""
    prob = from_snapshot(BLAST, units=DIMENSIONLESS)
    p = prob.params
    assert prob.name == PROBLEM_NAME and prob.n == 576 and prob.state.n_sinks == 0
    for key in ("hydro.eos", "hydro.gamma", "hydro.hfact", "hydro.box", "gravity.enabled",
                "output.dt_out"):
        assert source(prob, key) == "file", key
    assert key in prob.info["read"]
    assert p.hydro.eos == "adiabatic" and p.hydro.gamma == pytest.approx(5 / 3)
    assert not p.gravity.enabled and p.output.dt_out == pytest.approx(0.005)
    assert p.hydro.box == pytest.approx((1.0, 0.97428, 1.02062), rel=1e-4)
    assert np.all((prob.state.pos >= 0) & (prob.state.pos < np.array(p.hydro.box)))
    assert source(prob, "sinks.rho_crit") == "default" and "sinks.rho_crit" in prob.info[
        "defaulted"]
    assert prob.info["t_file"] == pytest.approx(0.05)
    np.testing.assert_array_equal(np.sort(prob.state.id), np.arange(1, 577))
    final, e0, e1 = run_few(prob, tmp_path, outputs=4)
    assert final.step >= 4
    assert_conserved(prob, final, p_tol=1e-6)
    assert abs(e1 - e0) <= 1e-3 * abs(e0)


# ------------------------------------------------------- the Phantom cluster
@needs[CLUSTER]
def test_phantom_cluster_start_isothermal(tmp_path):
    """cluster_00000, 2000 of 50,000 particles: isothermal c_s from RK2 (10 K),
    gravity from the file identifier, the dump interval as dt_out; mass and
    momentum are conserved over two outputs."""
    prob = from_snapshot(CLUSTER, n=2000, seed=3)
    p = prob.params
    assert p.hydro.eos == "isothermal" and source(prob, "hydro.eos") == "file"
    assert source(prob, "hydro.cs_iso") == "file" and source(prob, "gravity.enabled") == "file"
    cs_10K = math.sqrt(const.k_B.cgs.value * 10.0 / (2.381 * cu.M_H_CGS))
    cs_10K /= float(cu.VELOCITY.to(u.cm / u.s))
    assert p.hydro.cs_iso == pytest.approx(cs_10K, rel=0.02)   # 9.7 K with mu = 2.381
    assert p.gravity.enabled and p.output.dt_out == pytest.approx(0.025 * 0.962, rel=1e-3)
    # the subsample keeps the gas mass: 1000 Msun in 2000 particles of 0.5 Msun
    assert prob.n == 2000 and prob.info["left_out"]["subsampled"] == 48000
    assert prob.state.mass.sum() == pytest.approx(1000.35, rel=1e-4)
    assert np.allclose(prob.state.u, 1.5 * p.hydro.cs_iso ** 2)
    final, _, _ = run_few(prob, tmp_path)
    assert_conserved(prob, final, p_tol=1e-4)


@needs[CLUSTER_END]
def test_accreted_gas_and_sinks_of_phantom_dump():
    """cluster_00080: the 25,195 accreted particles are left out, the 49 sinks
    come in with the file's accretion radius; ids are kept (sinks numbered after
    the gas, Phantom sinks having none)."""
    prob = from_snapshot(CLUSTER_END)
    st, info = prob.state, prob.info
    assert info["left_out"]["accreted"] == 25195 and prob.n == 50000 - 25195
    assert st.n_sinks == 49
    assert st.mass.sum() + st.sink_mass.sum() == pytest.approx(1000.35, rel=1e-4)
    assert st.sink_mass.sum() / 1000.35 == pytest.approx(0.504, abs=0.005)
    assert prob.params.sinks.enabled and source(prob, "sinks.enabled") == "file"
    assert prob.params.sinks.r_out == pytest.approx(0.0339, rel=1e-2)
    assert source(prob, "sinks.r_out") == "file"
    assert prob.params.sinks.r_in == pytest.approx(0.8 * prob.params.sinks.r_out)
    assert source(prob, "sinks.r_in") == "derived"
    assert set(st.sink_id) == set(range(50001, 50050)) and not set(st.id) & set(st.sink_id)
    assert info["t_file"] == pytest.approx(1.924, rel=1e-3)
    assert np.all(st.sink_t_form <= 0)   # formation times relative to the file's time


@needs[CLUSTER]
def test_overrides_win_over_the_file_and_are_reported():
    prob = from_snapshot(CLUSTER, n=500, **{"hydro.cs_iso": 0.3, "sinks.enabled": True})
    assert prob.params.hydro.cs_iso == 0.3 and source(prob, "hydro.cs_iso") == "given"
    assert "sinks.enabled" in prob.info["given"]
    report = parameter_report(prob)
    assert "hydro.cs_iso = 0.3: given" in report
    assert "hydro.eos = 'isothermal': read from the file (header ieos = 1)" in report
    with pytest.raises(ProblemError, match="not a multiple of output.dt_out"):
        from_snapshot(CLUSTER, n=500, **{"output.t_end": 1.0})
    warm = from_snapshot(CLUSTER, n=500, temperature=40.0)
    cs_10K = math.sqrt(const.k_B.cgs.value * 10.0 / (2.381 * cu.M_H_CGS))
    cs_10K /= float(cu.VELOCITY.to(u.cm / u.s))
    assert warm.params.hydro.cs_iso == pytest.approx(2 * cs_10K, rel=1e-9)   # c_s ~ T^(1/2)
    assert source(warm, "hydro.cs_iso") == "derived"


# --------------------------------------------------------------- Phantom HDF5
def test_phantom_hdf5_isothermal_selfgravity(tmp_path):
    """mhd_00000.h5 (4843 particles, isothermal, self-gravity, periodic box, no
    ids): open boundaries (our gravity is not periodic), ids assigned, mass and
    momentum conserved."""
    prob = from_snapshot(os.path.join(HDF5, "mhd_00000.h5"))
    assert prob.params.hydro.eos == "isothermal" and prob.params.gravity.enabled
    assert prob.params.hydro.box is None and any("periodic" in n for n in prob.info["notes"])
    assert prob.info["ids_assigned"]
    final, _, _ = run_few(prob, tmp_path, outputs=1)
    assert_conserved(prob, final, p_tol=1e-4)


def test_phantom_hdf5_shock_tube_adiabatic(tmp_path):
    """adiabatic_00000.h5: the 4320 boundary particles (itype 3) are left out;
    the gas at rest conserves momentum (of sum m c_s) and energy."""
    prob = from_snapshot(os.path.join(HDF5, "adiabatic_00000.h5"), units=DIMENSIONLESS)
    assert prob.info["left_out"]["not_gas_itype"] == 4320 and prob.n == 16416
    assert prob.params.hydro.hfact == 1.0 and source(prob, "hydro.hfact") == "file"
    g = prob.params.hydro.gamma
    cs = np.sqrt(g * (g - 1) * prob.state.u)
    final, e0, e1 = run_few(prob, tmp_path, outputs=1,
                            **{"output.dt_out": 0.0005, "integrator.dt_max": 0.0005})
    assert_conserved(prob, final, p_tol=1e-6, p_scale=float((prob.state.mass * cs).sum()))
    assert abs(e1 - e0) <= 1e-4 * abs(e0)


def test_unsupported_phantom_eos_is_a_clear_error():
    path = os.path.join(HDF5, "dustmixture_00000.h5")
    with pytest.raises(SnapshotError, match=r"dustmixture_00000.h5: header ieos: .*found 3"):
        from_snapshot(path)
    prob = from_snapshot(path, **{"hydro.eos": "isothermal"})
    assert source(prob, "hydro.eos") == "given" and prob.state.n_sinks == 1


# --------------------------------------------------------------------- GIZMO
def test_gizmo_sinks_only(tmp_path):
    """The STARFORGE snapshot has no gas: a run of its 18 sinks under gravity,
    with the file's ids, radii and spins; mass, momentum and energy conserved."""
    prob = from_snapshot(GIZMO)
    st = prob.state
    assert st.n_gas == 0 and st.n_sinks == 18 and any("no gas" in n for n in prob.info["notes"])
    assert st.sink_mass.sum() == pytest.approx(9.4358, rel=1e-4)
    assert len(set(st.sink_id)) == 18 and source(prob, "sinks.r_out") == "file"
    assert np.any(st.sink_spin != 0)
    final, e0, e1 = run_few(prob, tmp_path, outputs=1)
    assert_conserved(prob, final, p_tol=1e-10)
    assert abs(e1 - e0) <= 1e-3 * abs(e0)


# ---------------------------------------------------------------- our format
def test_our_format_refsolver_run(tmp_path):
    """A snapshot of our own run: the stored parameters are read, the state is
    the stored one, and the run from it conserves mass, momentum and energy
    (adiabatic, self-gravity, no sinks)."""
    prob0 = make_problem("evrard", n=300)
    params = prob0.params.updated({"output.t_end": 0.5, "output.dt_out": 0.5})
    res = sim.run(prob0, params, tmp_path / "evrard", progress=False)
    prob = from_snapshot(res.paths[-1])
    assert all(source(prob, k) == "file" for k in ("hydro.eos", "hydro.gamma",
                                                      "gravity.enabled", "output.dt_out"))
    np.testing.assert_allclose(prob.state.pos, res.state.pos, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(prob.state.id, res.state.id)
    assert prob.info["t_file"] == pytest.approx(0.5)
    final, e0, e1 = run_few(prob, tmp_path, outputs=2, **{"output.dt_out": 0.25})
    assert_conserved(prob, final, p_tol=1e-3)
    assert abs(e1 - e0) <= 5e-3 * abs(e0)


def _written(tmp_path, gas, sinks=None, name="ours.h5"):
    path = tmp_path / name
    write_snapshot(path, Snapshot(0.2, gas, sinks or {}))
    return str(path)


def test_our_format_plain_snapshot_keeps_ids_and_leaves_accreted_out(tmp_path):
    rng = np.random.default_rng(5)
    n = 400
    gas = {"id": np.arange(10, 10 + n), "pos": rng.normal(0, 0.3, (n, 3)),
           "vel": rng.normal(0, 0.05, (n, 3)), "mass": np.full(n, 0.01),
           "u": np.full(n, 0.02), "h": np.full(n, 0.08),
           "accreted": np.arange(n) % 10 == 0}
    sinks = {"id": np.array([1, 2]), "pos": np.array([[0.0, 0, 0], [0.5, 0, 0]]),
             "vel": np.zeros((2, 3)), "mass": np.array([0.5, 0.2]),
             "r_acc": np.full(2, 0.05), "t_form": np.array([0.1, 0.15])}
    prob = from_snapshot(_written(tmp_path, gas, sinks),
                         **{"gravity.enabled": False})
    st = prob.state
    assert prob.info["left_out"]["accreted"] == 40 and st.n_gas == 360
    np.testing.assert_array_equal(st.id, gas["id"][~gas["accreted"]])
    np.testing.assert_array_equal(st.sink_id, [1, 2])
    np.testing.assert_allclose(st.sink_t_form, [-0.1, -0.05])
    assert prob.params.sinks.r_out == 0.05 and prob.params.sinks.r_in <= 0.05
    assert source(prob, "hydro.eos") == "default"


@pytest.mark.parametrize("drop,field", [("vel", "/gas/vel"), ("mass", "/gas/mass"),
                                        ("u", "/gas/u")])
def test_missing_gas_field_names_file_and_field(tmp_path, drop, field):
    n = 50
    gas = {"pos": np.random.default_rng(1).random((n, 3)), "vel": np.zeros((n, 3)),
           "mass": np.ones(n), "u": np.ones(n), "h": np.full(n, 0.1)}
    del gas[drop]
    path = _written(tmp_path, gas)
    with pytest.raises(SnapshotError, match=f"ours.h5: {field}: expected"):
        from_snapshot(path)


def test_no_gas_no_sinks_is_an_error(tmp_path):
    path = _written(tmp_path, {"pos": np.zeros((0, 3))})
    with pytest.raises(SnapshotError, match="ours.h5: /gas: expected live gas particles"):
        from_snapshot(path)
    with pytest.raises(ProblemError, match="snapshot=PATH"):
        make_problem("from_snapshot")


# -------------------------------------------------------------- command line
@needs[CLUSTER]
def test_simulate_from_prints_the_origins_and_resumes(tmp_path, capsys):
    out = tmp_path / "run"
    dt = from_snapshot(CLUSTER, n=300).params.output.dt_out
    args = ["simulate", "--from", CLUSTER, "--n", "300", "--out", str(out), "--quiet"]
    assert main(args + ["--t-end", repr(dt)]) == 0
    text = capsys.readouterr().out
    assert "hydro.cs_iso = " in text and "read from the file (header RK2" in text
    assert "sinks.rho_crit = 1000.0: default" in text and "2 snapshot(s) written" in text
    assert main(args + ["--resume", "--t-end", repr(2 * dt)]) == 0
    assert "1 snapshot(s) written" in capsys.readouterr().out
    state = sim.load_state(sim.find_snapshots(out)[-1][1])[0]
    assert state.n_gas == 300 and state.t == pytest.approx(2 * dt)
    # every snapshot names its origin; a resume from other initial
    # conditions (another file, or other options) is refused
    origin = ct.open_snapshot(sim.find_snapshots(out)[-1][1]).meta["origin"]
    assert origin == {"source": os.path.abspath(CLUSTER), "n": 300, "seed": 1, "perturb": 0.0}
    assert main(args + ["--resume", "--t-end", repr(3 * dt), "--perturb", "1e-3"]) == 2
    err = capsys.readouterr().err
    assert "continues a run started from" in err and "--overwrite" in err
    assert len(sim.find_snapshots(out)) == 3          # nothing written
    assert main(["simulate", "evrard", "--from", CLUSTER, "--out", str(out)]) == 2
    assert "either a problem name or --from" in capsys.readouterr().err


@needs[CLUSTER]
def test_perturb_displaces_by_the_stated_fraction_of_h(capsys, tmp_path):
    """perturb = eps moves each coordinate by eps h N(0, 1): the rms of
    displacement / h is eps (to the sampling error of 3 x 2000 deviates),
    the same seed gives the same realisation, another seed another one, and
    velocities, masses and h are untouched."""
    base = from_snapshot(CLUSTER, n=2000, seed=3)
    eps = 1e-6
    a = from_snapshot(CLUSTER, n=2000, seed=3, perturb=eps)
    b = from_snapshot(CLUSTER, n=2000, seed=3, perturb=eps)
    c = from_snapshot(CLUSTER, n=2000, seed=4, perturb=eps)
    d = (a.state.pos - base.state.pos) / base.state.h[:, None]
    assert np.sqrt(np.mean(d ** 2)) == pytest.approx(eps, rel=0.05)
    assert np.array_equal(a.state.pos, b.state.pos)
    assert not np.array_equal(c.state.pos, from_snapshot(CLUSTER, n=2000, seed=4).state.pos)
    assert np.array_equal(a.state.vel, base.state.vel) and np.array_equal(a.state.h, base.state.h)
    assert a.info["options"]["perturb"] == eps and any("displaced" in x for x in a.info["notes"])
    with pytest.raises(ProblemError, match="perturb"):
        from_snapshot(CLUSTER, n=200, perturb=-1.0)
    out = tmp_path / "run"
    assert main(["simulate", "evrard", "--perturb", "1e-6", "--out", str(out)]) == 2
    assert "--perturb applies to --from" in capsys.readouterr().err


@needs[BLAST]
def test_simulate_from_with_units_on_the_command_line(tmp_path, capsys):
    # blast_00010 has no units (udist = umass = utime = 1): --units makes it
    # the dimensionless run that units=DIMENSIONLESS gives in Python
    from workflows.simulate_cmd import parse_units
    assert parse_units("length=1 pc, mass=1 solMass,time=1 Myr") == DIMENSIONLESS
    assert parse_units("length=2 pc,mass=1 Msun,velocity=1 km/s")["velocity"] == 1 * u.km / u.s
    out = tmp_path / "blast"
    ref = from_snapshot(BLAST, units=DIMENSIONLESS)
    dt = ref.params.output.dt_out
    assert main(["simulate", "--from", BLAST, "--units", "length=1 pc,mass=1 Msun,time=1 Myr",
                 "--out", str(out), "--t-end", repr(dt), "--quiet"]) == 0
    first = sim.load_state(sim.find_snapshots(out)[0][1])[0]
    assert np.allclose(first.pos, ref.state.pos) and np.allclose(first.u, ref.state.u)
    capsys.readouterr()
    for bad, msg in (("length=1 parsec-ish", "length: expected a quantity"),
                     ("size=1 pc", "KEY one of length")):
        assert main(["simulate", "--from", BLAST, "--units", bad, "--out",
                     str(tmp_path / "x")]) == 2
        assert msg in capsys.readouterr().err
    assert main(["simulate", "evrard", "--units", "length=1 pc", "--out",
                 str(tmp_path / "y")]) == 2
    assert "--units applies to --from" in capsys.readouterr().err


# ------------------------------------------------------------------- slow
@pytest.mark.slow
@needs[CLUSTER]
def test_cluster_start_until_first_sink(tmp_path):
    """The phantom-cluster start at 5,000 particles (masses x 10) with the run's
    sink parameters (rho_crit 1e-18 g/cm^3, r_acc 7000 au scaled by the mass
    resolution 10^(1/3), inner 0.8 of it) until the first sink forms.
    Phantom's first sink forms between dumps 34 and 36 (0.85-0.9 t_ff)."""
    n, n_full, t_ff = 5000, 50000, 0.962
    r_acc = (7000 * u.au).to(u.pc).value * (n_full / n) ** (1 / 3)
    rho_crit = 1e-18 / cu.DENSITY_CGS
    prob = from_snapshot(CLUSTER, n=n, **{"sinks.enabled": True, "sinks.rho_crit": rho_crit,
                                           "sinks.r_out": r_acc, "sinks.r_in": 0.8 * r_acc,
                                           "sinks.r_crit": r_acc})
    dt = prob.params.output.dt_out
    out = tmp_path / "cluster"
    wall0, t_first, k = time.perf_counter(), None, 0
    while t_first is None and k < 80:
        k += 4
        params = prob.params.updated({"output.t_end": k * dt})
        res = sim.run(prob, params, out, progress=False, resume=k > 4)
        if res.state.n_sinks:
            t_first = float(res.state.sink_t_form.min())
    wall = time.perf_counter() - wall0
    print(f"first sink at t = {t_first} Myr = {t_first / t_ff:.3f} t_ff "
          f"(n = {n}, {res.state.step} steps, {wall:.0f} s wall)")
    assert t_first is not None
    assert 0.3 * t_ff < t_first < 1.5 * t_ff
