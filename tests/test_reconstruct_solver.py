"""The accretion-history reconstruction validated on our own solver's run (issue #6).

One reference-solver run per module (`tests/sinkseries.py`, `write_sink_series`:
a cold turbulent sphere of 2500 particles, 50 Msun in 0.3 pc; 8 sinks form
from 0.69 t_ff and accrete, several in groups whose accretion radii overlap;
64 snapshots to 1.3 t_ff, i.e. every 0.02 t_ff = 0.0078 Myr).  Each snapshot
holds the exact event log of its interval.  `validate_reconstruction` hides
the logs and the sink ids, reconstructs from every ``every``-th snapshot and
scores the answer against the logs.  Measured (docs/formats.md,
"Validation on our solver's runs"; benchmarks/bench_reconstruction.py
repeats it at N = 1e4):

=====  ==========  =========================  ====================
every  dt [t_ff]   mass to the right sink     creations right
                                              (time / protosink)
=====  ==========  =========================  ====================
1      0.020       99.73 % (726 of 728)       8/8 / 7/8
2      0.041       98.63 %                    8/8 / 7/8
4      0.081       98.63 %                    8/8 / 6/8
8      0.163       96.57 %                    8/8 / 4/8
=====  ==========  =========================  ====================

The previous method (straight paths for vanished gas, no accretion-rule
term, r_acc slack 0.05 for new sinks) scores 99.04 / 98.35 / 93.82 /
80.36 %.  The thresholds below leave room for the solver to change (other
work on it is in progress) without letting a broken reconstruction pass.
Run time: the solver run ~25 s, the six validations ~15 s (CPU, one core).
"""
import numpy as np
import pytest

import clustertrace as ct
from clustertrace.reconstruct_validation import validate_reconstruction

CADENCES = (1, 2, 4, 8)


@pytest.fixture(scope="module")
def solver_run(tmp_path_factory):
    from sinkseries import write_sink_series
    folder = tmp_path_factory.mktemp("sinkrun")
    res, info = write_sink_series(str(folder))       # n = 2500, seed 1, 1.3 t_ff, 64 outputs
    return ct.open_series(str(folder)), info, res


@pytest.fixture(scope="module")
def scores(solver_run):
    series = solver_run[0]
    return {e: validate_reconstruction(series, every=e) for e in CADENCES}


def test_the_run_forms_and_accretes_in_groups(solver_run, scores):
    """The run is a real test: several sinks, hundreds of accreted particles,
    many of them within reach of two or more sinks; the logs account for
    every particle that left the gas."""
    series, info, res = solver_run
    assert len(series) == 65
    assert res.state.n_sinks >= 5
    ev = series.events()
    assert len(ev.creation) == res.state.n_sinks
    gone = np.setdiff1d(series[0].gas["id"], series[-1].gas["id"])
    logged = np.concatenate([ev.accretion["gas_id"], ev.creation_members["gas_id"]])
    np.testing.assert_array_equal(np.sort(logged), gone)
    v = scores[1]
    assert v["n_true"] == len(gone) >= 400
    acc = v["reconstruction"].accretion
    assert acc["vanished"].all()                       # our format removes accreted gas
    assert (acc["n_candidates"] >= 2).mean() > 0.10    # overlapping radii (measured 17 %)


def test_goal_met_at_the_full_cadence(solver_run, scores):
    v = scores[1]
    assert v["mass_fraction_correct"] >= 0.99          # the goal (measured 99.7 %)
    assert v["n_missed"] == 0 and v["n_spurious"] == 0
    assert v["n_unassigned"] <= 2
    n_sinks = solver_run[2].state.n_sinks
    # every sink found once, with the right identity in every snapshot
    assert sorted(v["sink_map"].values()) == sorted(solver_run[2].state.sink_id.tolist())
    assert len(v["sink_map"]) == n_sinks
    c = v["creations"]
    assert c["n_true"] == c["n_found"] == c["n_time_right"] == n_sinks
    assert c["n_protosink_right"] >= n_sinks - 2       # densest member (measured 7 of 8)
    # the budget of each sink is closed by the gas given to it
    b = v["reconstruction"].budget
    b = b[b["dm"] > 0]
    assert (b["n_assigned"] == b["n_expected"]).mean() > 0.99


def test_accuracy_falls_as_snapshots_get_sparser(scores):
    f = {e: scores[e]["mass_fraction_correct"] for e in CADENCES}
    assert f[1] >= max(f[2], f[4], f[8])
    assert f[8] <= min(f[1], f[2], f[4])
    assert f[1] - f[8] > 0.01                          # measured 99.7 -> 96.6 %
    assert f[2] > 0.97 and f[4] > 0.96 and f[8] > 0.90
    proto = {e: scores[e]["creations"]["n_protosink_right"] for e in CADENCES}
    assert proto[8] <= proto[1]
    for e in CADENCES:                                 # sinks are never lost or invented
        c = scores[e]["creations"]
        assert c["n_found"] == c["n_true"] == c["n_time_right"]
        assert scores[e]["n_missed"] == 0 and scores[e]["n_spurious"] == 0
    # the kept interval doubles with every step of the cadence
    dts = [scores[e]["dt"] for e in CADENCES]
    np.testing.assert_allclose(np.array(dts) / dts[0], CADENCES, rtol=1e-9)


def test_formation_times_without_t_form(solver_run, scores):
    """Without the sinks' formation times (as in dumps that do not store
    them) a sink forms in the middle of the interval where it appears: still
    within one snapshot interval of the true time; the accretion is the same."""
    series = solver_run[0]
    v = validate_reconstruction(series, every=4, drop_sink_columns=("id", "t_form"))
    c = v["creations"]
    assert c["n_time_right"] == c["n_true"] == solver_run[2].state.n_sinks
    assert not v["reconstruction"].formation["t_form_known"].any()
    t = c["table"]
    assert (np.abs(t["t_form"] - t["t_true"]) <= 0.5 * t["interval"] + 1e-12).all()
    assert v["mass_fraction_correct"] > 0.96


def test_gravity_paths_and_rule_beat_the_straight_paths(solver_run, scores):
    """The previous method (straight paths, no accretion-rule term, r_acc
    slack 0.05 for new sinks) loses much more at sparse cadence."""
    series = solver_run[0]
    old = validate_reconstruction(series, every=8, vanished_path="ballistic", w_rule=0,
                                  tol_new=0.05)
    assert scores[8]["mass_fraction_correct"] > old["mass_fraction_correct"] + 0.05
    assert scores[8]["n_unassigned"] < old["n_unassigned"]
