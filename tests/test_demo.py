"""The main job, end to end at the quick size: ``clustertrace demo --quick``
runs the solver on the spiral-arm problem, traces the clusters, draws the
figures, and a rerun reuses every snapshot and stage."""
import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import clustertrace as ct
from clustertrace.potentials import potential_change_data
from workflows.demo import DEMO_RUNS, choose_phi_bg


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    cmd = [sys.executable, "-m", "workflows.cli", "demo", "--quick", "--out", str(out)]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stderr[-3000:]
    summary = json.loads((out / "demo.json").read_text())
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr[-3000:]
    rerun = json.loads((out / "demo.json").read_text())
    return out, first.stdout, summary, again.stdout, rerun


def test_the_solver_ran_and_formed_sinks(demo):
    out, stdout, s, _, _ = demo
    sim = s["simulation"]
    opts = DEMO_RUNS["quick"]["options"]
    series = ct.open_series(str(out / DEMO_RUNS["quick"]["folder"]))
    assert sim["written"] == len(series) == sim["snapshots"]
    assert series.times[-1] == pytest.approx(opts["t_end"])
    assert sim["steps"] > 100 and sim["n_sinks"] >= 4
    last = series[-1]
    assert len(last.sinks) == sim["n_sinks"] and last.meta["code"] == "refsolver"
    # the exact accretion history: the logs account for every gas particle gone
    ev = series.events()
    gone = np.setdiff1d(series[0].gas["id"], last.gas["id"])
    logged = np.concatenate([ev.accretion["gas_id"], ev.creation_members["gas_id"]])
    np.testing.assert_array_equal(np.sort(logged), gone)
    total = last.gas["mass"].sum() + last.sinks["mass"].sum()
    assert total == pytest.approx(series[0].gas["mass"].sum(), rel=1e-12)
    assert "sinks formed" in stdout


def test_clusters_traced_with_the_scaled_threshold(demo):
    out, stdout, s, _, _ = demo
    sc = s["finder_scaling"]
    assert sc["thesis_phi_bg"] == -1e11 and sc["method"] in ("change-point", "deepest")
    assert -1e11 < sc["phi_bg"] < 0          # shallower: lighter clusters than the thesis's
    # the same choice from the series again
    series = ct.open_series(str(out / DEMO_RUNS["quick"]["folder"]))
    last = series[-1].sinks
    again = choose_phi_bg(potential_change_data(series), last["pos"], last["mass"])
    assert again["phi_bg"] == sc["phi_bg"]
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["finder"]["phi_bg"] == sc["phi_bg"]
    key = s["key_numbers"]
    assert key["accretion history"].startswith("exact")
    assert key["traced clusters"] >= 1 and key["clusters at the end"] >= 1
    assert f"{sc['phi_bg']:.3g}" in stdout
    # the final clusters' mass range and the first maximum compactness (issue 18)
    rng_text = key["final cluster mass range (min - max) [Msun]"]
    lo, hi = (float(x) for x in rng_text.split(" (")[0].split(" - "))
    dex = float(rng_text.split("(")[1].split(" dex")[0])
    assert 0 < lo <= hi and dex == pytest.approx(np.log10(hi / lo), abs=0.01)
    assert "[demo] final cluster mass range (min - max) [Msun]: " + rng_text in stdout
    first = key["first maximum compactness of a system [Myr]"]
    assert 0 <= float(first.split(" ")[0]) <= s["simulation"]["t_end"] + 1e-9


def test_phi_bg_read_off_the_potential_change_scatter():
    """Distributed sinks (shallow, steady potentials) and clustered ones (deep,
    scattered): Phi_bg is the change-point between them."""
    rng = np.random.default_rng(3)
    shallow = -10 ** rng.uniform(9.0, 9.7, 200)
    deep = -10 ** rng.uniform(10.1, 11.0, 200)
    phi0 = np.concatenate([shallow, deep])
    ratio = np.exp(np.concatenate([rng.normal(0, 0.02, 200), rng.normal(0, 0.3, 200)]))
    change = pd.DataFrame({"phi_mean_cgs": phi0 * (1 + ratio) / 2, "ratio": ratio})
    got = choose_phi_bg(change, np.zeros((0, 3)), np.zeros(0))
    assert got["method"] == "change-point" and got["warning"] is None
    # the break lies between the two populations (10^9.7 and 10^10.1), its
    # bootstrap range too
    assert -10 ** 10.1 <= got["phi_bg_low"] <= got["phi_bg"] <= got["phi_bg_high"] <= -10 ** 9.7
    assert got["thesis_phi_bg"] == -1e11
    # no data: the deepest-potential fallback, then the thesis value
    empty = change.iloc[:0]
    pos = np.array([[0.0, 0, 0], [0.5, 0, 0], [5.0, 0, 0], [5.3, 0, 0]])
    fb = choose_phi_bg(empty, pos, np.full(4, 100.0))
    assert fb["method"] == "deepest" and fb["phi_bg"] == pytest.approx(0.1 * fb["phi_deep"])
    assert "only 0 pairs" in fb["warning"]
    assert choose_phi_bg(empty, pos[:1], [1.0])["phi_bg"] == -1e11


def test_figures_drawn_and_the_gallery(demo):
    out, _, s, _, _ = demo
    drawn = s["figures"]
    assert len(drawn) >= 20, s["skipped"]
    html = (out / "figures" / "index.html").read_text()
    for number in drawn:
        assert f'id="fig-{number}"' in html
        png = out / "figures" / f"fig_{number.replace('.', '_')}.png"
        assert png.stat().st_size > 5000
    for e in s["skipped"]:
        assert e["reason"] in html
    for number in ("4.1", "5.1", "6.1", "6.9"):
        assert number in drawn


def test_cached_rerun_recomputes_nothing(demo):
    _, _, s, stdout, rerun = demo
    assert rerun["simulation"]["written"] == 0
    assert rerun["simulation"]["snapshots"] == s["simulation"]["snapshots"]
    assert rerun["finder_scaling"]["phi_bg"] == s["finder_scaling"]["phi_bg"]
    assert set(rerun["stages_computed"].values()) == {0}, rerun["stages_computed"]
    assert rerun["figures"] == s["figures"]
    assert "reused" in stdout and "(0 recomputed)" in stdout


def test_a_later_t_end_resumes_the_run(demo, tmp_path):
    """``demo --quick --t-end 1.55`` on a copy of the run: one more snapshot is
    simulated from the last one (the earlier ones are kept), and a user-given
    finder.phi_bg is kept instead of the run's own choice."""
    import shutil
    out, _, s, _, _ = demo
    copy = tmp_path / "out"
    shutil.copytree(out / DEMO_RUNS["quick"]["folder"], copy / DEMO_RUNS["quick"]["folder"])
    folder = copy / DEMO_RUNS["quick"]["folder"]
    before = {p.name: p.stat().st_mtime_ns for p in folder.glob("*.h5")}
    cmd = [sys.executable, "-m", "workflows.cli", "demo", "--quick", "--quiet",
           "--out", str(copy), "--t-end", "1.55", "--set", "finder.phi_bg=-2e10"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    ext = json.loads((copy / "demo.json").read_text())
    assert ext["simulation"]["written"] == 1
    assert ext["simulation"]["snapshots"] == s["simulation"]["snapshots"] + 1
    after = {p.name: p.stat().st_mtime_ns for p in folder.glob("*.h5")}
    assert all(after[name] == t for name, t in before.items())
    series = ct.open_series(str(folder))
    assert series.times[-1] == pytest.approx(1.55)
    assert ext["finder_scaling"] == {"phi_bg": -2e10, "method": "user",
                                     "thesis_phi_bg": -1e11,
                                     "rule": "finder.phi_bg as given"}


def test_cli_run_choices_are_the_demo_runs():
    """``clustertrace demo --run`` offers exactly the runs of `DEMO_RUNS`."""
    from workflows.cli import build_parser
    demo = build_parser()._subparsers._group_actions[0].choices["demo"]
    run = next(a for a in demo._actions if a.dest == "run")
    assert set(run.choices) == set(DEMO_RUNS)
