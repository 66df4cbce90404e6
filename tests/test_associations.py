"""Known-answer tests of the association detector (thesis chapter 7).

Scenario (tests/association_scenario.py): a loose 3000 Msun subcluster L
collapses (its traced half-mass radius falls by a factor 3 to about 0.6 pc
near 1.8 Myr) while two 10000 Msun clusters A and B fly past it on opposite
sides (closest near 3 Myr, 4.5 pc); their tides tear L apart.  A distant
bound 2500 Msun cluster C has L's mass.  Everything is direct N-body
(`nbody_leapfrog`), traced by the existing finder and tracer with the thesis
parameters.

The N-body system is chaotic, so the tests assert the detector's verdict and
bounds that hold over realisations, not one realisation's numbers.  The
bounds come from ``python tests/scenario_spread.py`` over 15 realisations
(the scenario as built; initial conditions perturbed by 1e-15, 1e-12 and
1e-9 with three seeds each; einsum instead of BLAS; OpenBLAS Haswell, Zen and
Sandybridge kernels; numpy without its AVX-512 (X86_V4) kernels), measured on
2026-12-21 with
the tracer's default gap bridging (gap = 2):

=======================  ===========  =====================
quantity                 spread       asserted
=======================  ===========  =====================
candidates               1 (L)        exactly 1, L's sinks
fraction of L's sinks    0.984-1      >= 0.95
t_min                    1.7-2.0      1.6-2.1 Myr
collapse factor          2.82-3.11    2.5-3.5
expansion factor         7.2-14.6     5-20
t_tidal (q_tid)          3.15-3.25    3.0-3.4 Myr
t_tidal (force ratio)    1.45-2.85    1.2-3.2 Myr
comparisons              A and B      A and B
their mass ratios        3.70-4.32    3.5-4.5
their distances          5.7-6.7 pc   < 7.5 pc
t_min, L's true members  1.9          1.75-2.05 Myr
=======================  ===========  =====================

Negative cases: the same sphere isolated, and the fly-by at 8 pc.  The
sphere's own system is never flagged (15 of 15); in one realisation (1e-9,
seed 1) a 19-sink piece of the isolated sphere, found as a cluster only at
the last snapshot, is flagged (its "tides" are the rest of the sphere), so
the isolated test asserts what holds in all: no system traced for more than
one snapshot is flagged.  Every verdict test runs on two realisations
(`association_scenario.REALISATIONS`: as built and perturbed by 1e-12).
"""
import numpy as np
import pytest

from clustertrace.core import units as cu
from clustertrace.associations import (DetectorParameters, detect_associations,
                                       longest_time_above, running_median,
                                       snapshot_weights, time_above)
from clustertrace.diagnostics import system_diagnostics, traced_systems
from clustertrace.tracing import trace

import association_scenario as sc

G = cu.G


def _analyse(b=4.5, perturbers=True, perturb=0.0):
    al, snaps = sc.run(b, perturbers=perturbers, perturb=perturb)
    tr = trace(snaps)
    systems = traced_systems(tr)
    diag = system_diagnostics(snaps, systems)
    return dict(sinks=al, snaps=snaps, trace=tr, diag=diag,
                result=detect_associations(diag, tr))


@pytest.fixture(scope="module", params=sc.REALISATIONS, ids=lambda e: f"perturb{e:g}")
def torn(request):
    return _analyse(4.5, perturb=request.param)


@pytest.fixture(params=sc.REALISATIONS, ids=lambda e: f"perturb{e:g}")
def realisation(request):
    """The relative perturbation of the initial conditions (verdict guard)."""
    return request.param


def _tag_of(run, system):
    """Ground-truth component holding most of a system's sinks, and that fraction."""
    tags = run["sinks"].tag[run["diag"].member_sets[system]]
    counts = np.bincount(tags + 1)
    return int(np.argmax(counts)) - 1, counts.max() / len(tags)


def test_torn_apart_system_is_ranked_first(torn):
    res = torn["result"]
    cand = res.candidates
    assert len(cand) == 1
    top = cand.iloc[0]
    tag, frac = _tag_of(torn, top["system"])
    assert tag == 0 and frac >= 0.95                     # (nearly) all its sinks are L's
    assert top["rank"] == 1 and top["score"] > 1
    assert 1.6 <= top["t_min"] <= 2.1
    assert 2.5 <= top["collapse_factor"] <= 3.5
    assert 5.0 <= top["expansion_factor"] <= 20.0
    assert 3.0 <= top["t_tidal_q"] <= 3.4
    assert 1.2 <= top["t_tidal_force"] <= 3.2
    assert top["q_tid_final"] > 1 and not top["ends_bound"] and not top["absorbed"]
    # the bound clusters A, B, C are examined and not flagged; tides never dominate them
    ev = res.evidence.set_index("system")
    for system in ev.index:
        t, f = _tag_of(torn, system)
        if t in (1, 2, 3):
            assert f > 0.75        # measured 0.83-0.87: A and B capture some of L
            assert not ev.loc[system, "candidate"]
            assert ev.loc[system, "t_tidal_q"] == 0 and ev.loc[system, "t_tidal_force"] == 0
            assert "tides dominate only 0 Myr" in ev.loc[system, "reason"]
        else:
            # pieces of L traced as clusters of their own are the same object
            assert t == 0
            assert system == top["system"] or ev.loc[system, "duplicate_of"] == top["system"]
    assert {_tag_of(torn, s)[0] for s in ev.index} == {0, 1, 2, 3}


def test_comparisons_are_the_two_massive_neighbours(torn):
    res = torn["result"]
    top = res.candidates.iloc[0]
    comp = res.comparisons_of(top["system"])
    assert sorted(_tag_of(torn, c)[0] for c in comp) == [1, 2]
    assert tuple(comp) == top["comparisons"]
    rows = res.comparisons[res.comparisons["system"] == top["system"]]
    assert (rows["chosen_by"] == "auto").all()
    assert rows["mass_ratio"].between(3.5, 4.5).all()
    assert rows["distance"].max() < 7.5
    # C has L's mass but is 30 pc away: not chosen; with one comparison, the nearest
    one = detect_associations(torn["diag"], torn["trace"],
                              parameters=DetectorParameters(n_comparisons=1))
    assert one.comparisons_of(top["system"]) == comp[:1]
    # a narrower mass window leaves only C
    narrow = detect_associations(torn["diag"], torn["trace"],
                                 parameters=DetectorParameters(comparison_mass_factor=2))
    assert [_tag_of(torn, c)[0] for c in narrow.comparisons_of(top["system"])] == [3]


def _direct_series(run, members):
    """Median force ratio, q_tid (eq. 7.5 with 7.4) and HMR per snapshot, plain numpy."""
    al = run["sinks"]
    mask = np.isin(np.arange(len(al.mass)), members)
    out = []
    for s in run["snaps"]:
        x, v = s.sinks["pos"][mask], s.sinks["vel"][mask]
        m = al.mass[mask]
        xe, me = s.sinks["pos"][~mask], al.mass[~mask]
        d = xe[None] - x[:, None]
        a_ext = G * (me[None, :, None] * d / ((d ** 2).sum(-1) ** 1.5)[..., None]).sum(1)
        a_tid = a_ext - (m[:, None] * a_ext).sum(0) / m.sum()
        ds = x[None] - x[:, None]
        r2 = (ds ** 2).sum(-1)
        np.fill_diagonal(r2, np.inf)
        a_self = G * (m[None, :, None] * ds / (r2 ** 1.5)[..., None]).sum(1)
        ratio = np.median(np.linalg.norm(a_tid, axis=1) / np.linalg.norm(a_self, axis=1))
        com = (m[:, None] * x).sum(0) / m.sum()
        vcom = (m[:, None] * v).sum(0) / m.sum()
        r = np.linalg.norm(x - com, axis=1)
        o = np.argsort(r)
        rh = r[o][np.searchsorted(np.cumsum(m[o]), 0.5 * m.sum() * (1 - 1e-12))]
        e_kin = 0.5 * (m * ((v - vcom) ** 2).sum(1)).sum()
        e_grav = G * m.sum() * (m / r).sum()
        e_tid = G * m.sum() * rh * (me / ((xe - com) ** 2).sum(1)).sum()
        out.append((ratio, (e_kin + e_tid) / e_grav, rh))
    return np.array(out)


def _duration_after(times, values, t0):
    """Time with values > 1 from t0 on, uniform snapshots: half weight at both ends."""
    w = np.where(times >= t0 - 1e-9, sc.DT_OUT, 0.0)
    w[np.argmin(np.abs(times - t0))] = w[-1] = 0.5 * sc.DT_OUT
    return float((w * (values > 1)).sum())


def test_tidal_dominance_against_direct_computation(torn):
    """Tolerance: one snapshot interval (0.1 Myr); measured difference 0."""
    top = torn["result"].candidates.iloc[0]
    times = np.array([s.time for s in torn["snaps"]])
    same = _direct_series(torn, torn["diag"].member_sets[top["system"]])
    t0 = top["t_min"]
    assert _duration_after(times, same[:, 0], t0) == pytest.approx(top["t_tidal_force"],
                                                                   abs=sc.DT_OUT)
    assert _duration_after(times, same[:, 1], t0) == pytest.approx(top["t_tidal_q"],
                                                                   abs=sc.DT_OUT)
    np.testing.assert_allclose(same[:, 2], torn["diag"].of(top["system"])["hmr_sinks"],
                               rtol=1e-12)
    # maximum compactness: smallest radius within the 3-point window of the smoothed minimum
    k = int(np.argmin(running_median(same[:, 2], 3)))
    assert times[k - 1 + int(np.argmin(same[k - 1:k + 2, 2]))] == pytest.approx(t0)
    # ground truth: all 80 sinks of L, whatever the finder picked up
    truth = _direct_series(torn, np.flatnonzero(torn["sinks"].tag == 0))
    assert _duration_after(times, truth[:, 1], t0) == pytest.approx(top["t_tidal_q"], abs=0.2)
    # the comparison clusters: tides never dominate (thesis: 0.1-0.3 Myr for its clusters)
    for c in torn["result"].comparisons_of(top["system"]):
        direct = _direct_series(torn, torn["diag"].member_sets[c])
        assert (direct[:, 0] < 1).all() and (direct[:, 1] < 1).all()


def test_user_named_system_and_comparisons(torn):
    al = torn["sinks"]
    mine = {"L": np.flatnonzero(al.tag == 0), "C by hand": np.flatnonzero(al.tag == 3)}
    diag = system_diagnostics(torn["snaps"], mine)
    res = detect_associations(diag, torn["trace"], systems=["L"])
    ev = res.evidence.iloc[0]
    assert ev["system"] == "L" and ev["candidate"] and len(res.evidence) == 1
    assert 1.75 <= ev["t_min"] <= 2.05
    assert 3.0 <= ev["t_tidal_q"] <= 3.4
    auto = res.comparisons_of("L")
    assert sorted(_tag_of(torn, c)[0] for c in auto) == [1, 2]
    # a user's own comparisons replace the automatic choice
    c_id = next(c for c in torn["diag"].member_sets if _tag_of(torn, c)[0] == 3)
    own = detect_associations(diag, torn["trace"], systems=["L"], comparisons={"L": [c_id]})
    rows = own.comparisons
    assert rows["comparison"].tolist() == [c_id] and rows["chosen_by"].tolist() == ["user"]
    assert rows["distance"].iloc[0] == pytest.approx(30.0, abs=1.0)
    # without a trace the comparisons come from the diagnosed systems
    alone = detect_associations(diag, systems=["L"])
    assert alone.comparisons_of("L") == ["C by hand"]
    with pytest.raises(ValueError, match="not in the diagnostics"):
        detect_associations(diag, systems=["M"])


def test_isolated_collapse_is_not_flagged(realisation):
    run = _analyse(perturbers=False, perturb=realisation)
    res = run["result"]
    ev = res.evidence.set_index("system")
    # the sphere's own system: the one holding most of its sinks
    in_l = np.flatnonzero(run["sinks"].tag == 0)
    mine = {s: int(np.isin(run["diag"].member_sets[s], in_l).sum()) for s in ev.index}
    loose = max(mine, key=mine.get)
    assert _tag_of(run, loose)[0] == 0
    # it does collapse and bounce, but nothing tears it apart
    assert not ev.loc[loose, "candidate"]
    assert ev.loc[loose, "collapsed"] and ev.loc[loose, "expanded"]
    assert ev.loc[loose, "t_tidal"] == 0 and ev.loc[loose, "q_tid_final"] < 0.5
    # nothing traced for more than one snapshot is flagged (module docstring)
    seen = run["trace"].lifetimes.set_index("cluster")["n_snapshots"]
    for system in res.candidates["system"]:
        assert seen.loc[system] <= 1


def test_distant_flyby_is_not_flagged(realisation):
    run = _analyse(8.0, perturb=realisation)
    res = run["result"]
    assert len(res.candidates) == 0
    assert (res.evidence["t_tidal_q"] == 0).all()
    assert (res.evidence["t_tidal_force"] == 0).all()


def test_time_helpers():
    t = np.arange(0.0, 1.01, 0.1)
    w = snapshot_weights(t, 0.3)
    assert w.sum() == pytest.approx(0.7)
    assert w[:3].sum() == 0 and w[3] == pytest.approx(0.05) and w[-1] == pytest.approx(0.05)
    v = np.array([0, 0, 0, 2, 2, 0, 2, 2, 2, np.nan, 2.0])
    assert time_above(t, v, 1.0, 0.3) == pytest.approx(0.05 + 0.1 + 0.3 + 0.05)
    assert longest_time_above(t, v, 1.0, 0.3) == pytest.approx(0.3)
    np.testing.assert_allclose(running_median([1.0, 9.0, 1.0, 1.0, np.nan, 5.0], 3),
                               [5.0, 1.0, 1.0, 1.0, np.nan, 5.0])


def test_parameters_are_checked():
    with pytest.raises(ValueError, match="criterion"):
        DetectorParameters(criterion="median")
    with pytest.raises(ValueError, match="smooth"):
        DetectorParameters(smooth=2)
    with pytest.raises(ValueError, match="expansion_factor"):
        DetectorParameters(expansion_factor=0.9)
    with pytest.raises(ValueError, match="min_tidal_time"):
        DetectorParameters(min_tidal_time=-1)


def test_criterion_choices(torn):
    """Each criterion's tidal time against the two measured times of the same
    realisation: "force_ratio" is the force-ratio time, "both" (both above
    one) at most the shorter, "either" at least the longer and at most their
    sum; exact relations, whatever the realisation."""
    cand = torn["result"].candidates.iloc[0]
    top = cand["system"]
    t_q, t_f = cand["t_tidal_q"], cand["t_tidal_force"]
    t = {}
    for crit in ("force_ratio", "both", "either"):
        res = detect_associations(torn["diag"], torn["trace"],
                                  parameters=DetectorParameters(criterion=crit))
        assert res.candidates["system"].tolist() == [top]
        t[crit] = res.candidates.iloc[0]["t_tidal"]
    assert t["force_ratio"] == pytest.approx(t_f, abs=1e-9)
    assert 0.5 <= t["both"] <= min(t_q, t_f) + 1e-9
    assert max(t_q, t_f) - 1e-9 <= t["either"] <= t_q + t_f + 1e-9
    # a threshold above the measured time rejects it, with the reason
    strict = detect_associations(torn["diag"], torn["trace"],
                                 parameters=DetectorParameters(criterion="force_ratio",
                                                               min_tidal_time=t_f + 0.1))
    assert len(strict.candidates) == 0
    row = strict.evidence.set_index("system").loc[top]
    assert f"tides dominate only {t_f:.3g} Myr" in row["reason"]


def _thesis_tables():
    """Diagnostics shaped like the thesis's Figs. 7.5, 7.10 and 7.12 (0.05 Myr snapshots).

    "OB": conserved half-mass radius 10 pc -> 2.5 pc at 4 Myr (log-linear),
    up to 3.5 pc at 5 Myr, down to 3.2 pc at 5.7 Myr; q_tid 1.5 from 4 to
    5.5 Myr, 0.5 before and 0.9 after; force ratio 1.2 from 4 to 5.1 Myr.
    "8300" and "25000": 10 pc -> 1 pc collapse to the end, force ratio above
    one for 0.15 Myr (three snapshots, at 4.9 and 4.3 Myr), q_tid 1.5 before 2.5 Myr and 0.3
    after.  A small far cluster "far" (60 pc).
    """
    import pandas as pd
    from clustertrace.diagnostics import SystemDiagnostics

    t = np.round(np.arange(0.0, 5.7001, 0.05), 10)

    def ob_hmr(x):
        return np.where(x <= 4.0, 10.0 * (2.5 / 10.0) ** (x / 4.0),
                        np.where(x <= 5.0, 2.5 + (x - 4.0), 3.5 - 0.3 * (x - 5.0) / 0.7))

    def cluster(t_spike):
        force = np.where(np.abs(t - t_spike) < 0.1 - 1e-9, 1.3, 0.3)
        return 10.0 * 0.1 ** (t / 5.7), np.where(t < 2.5, 1.5, 0.3), force

    series = {"OB": (ob_hmr(t), np.where((t >= 4.0) & (t <= 5.5), 1.5,
                                        np.where(t < 4.0, 0.5, 0.9)),
                     np.where((t >= 4.0) & (t <= 5.1), 1.2, 0.5), 7000.0, (-3.0, 0, -14.0)),
              "8300": (*cluster(4.9), 6000.0, (11.0, 0, -13.0)),
              "25000": (*cluster(4.3), 15000.0, (-25.0, 0, -12.0)),
              "far": (*cluster(1.0), 5000.0, (0.0, 60.0, 0.0))}
    rows = []
    for name, (hmr, q_tid, force, mass, centre) in series.items():
        for k, tk in enumerate(t):
            rows.append({"time": tk, "snapshot": k, "system": name, "n_members": 50,
                         "m_sinks": mass, "m_conserved": mass, "x": centre[0],
                         "y": centre[1], "z": centre[2], "x_cons": centre[0],
                         "y_cons": centre[1], "z_cons": centre[2], "hmr_conserved": hmr[k],
                         "hmr_sinks": hmr[k], "q_tid_sph": q_tid[k], "q_kin_sph": 0.5,
                         "median_tidal_ratio": force[k]})
    sets = {name: np.arange(100 * i, 100 * i + 50) for i, name in enumerate(series)}
    return SystemDiagnostics(pd.DataFrame(rows), pd.DataFrame(), sets, pd.DataFrame()), t


def test_thesis_object_is_flagged_with_the_default_parameters():
    """The defaults against the thesis's numbers (docs/associations.md)."""
    diag, t = _thesis_tables()
    res = detect_associations(diag)
    assert res.candidates["system"].tolist() == ["OB"]
    ob = res.candidates.iloc[0]
    assert ob["t_min"] == pytest.approx(4.0)
    # a 3-point running median at a V-shaped minimum gives the lower neighbour, 2.54 pc
    assert ob["hmr_min"] == pytest.approx(10.0 * 0.25 ** (3.95 / 4.0), rel=1e-12)
    assert ob["collapse_factor"] == pytest.approx(ob["hmr_before_max"] / ob["hmr_min"],
                                                  rel=1e-12)
    assert ob["collapse_factor"] == pytest.approx(3.9, abs=0.05)     # thesis 10 / 2.5
    assert ob["expansion_factor"] == pytest.approx(ob["hmr_after_max"] / ob["hmr_min"],
                                                   rel=1e-12)
    assert ob["expansion_factor"] == pytest.approx(1.37, abs=0.01)   # thesis 3.5 / 2.5
    # radius above 1.25 x hmr_min (3.18 pc) from 4.68 Myr to the end (3.2 pc)
    t_cross = 4.0 + (1.25 * ob["hmr_min"] - 2.5)
    assert ob["t_expanded"] == pytest.approx(5.7 - t_cross, abs=0.03)
    assert ob["t_tidal_q"] == pytest.approx(1.5, abs=0.03)
    assert ob["t_tidal_force"] == pytest.approx(1.1, abs=0.03)
    assert res.comparisons_of("OB") == ["8300", "25000"]
    ev = res.evidence.set_index("system")
    for c in ("8300", "25000"):
        assert "no sustained expansion" in ev.loc[c, "reason"]
        # over the whole run their force ratio exceeds one for 0.15 Myr (thesis 0.1-0.3),
        # below min_tidal_time = 0.5 Myr; the association's 1.1 Myr is above it
        rows = diag.of(c)
        assert time_above(rows["time"], rows["median_tidal_ratio"], 1.0, 0.0) == \
            pytest.approx(0.15, abs=1e-9)
    assert DetectorParameters().min_tidal_time == 0.5
