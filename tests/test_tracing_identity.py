"""Cluster identity through time (issue #16): bridged gaps, transfers between
clusters, the mass budget, and the same answer at any cadence.

The scenes are built by hand from Plummer spheres held still (so the finder's
answer at every snapshot is known) and from the direct N-body collision of
tests/test_tracing.py; a cluster is made to vanish for some snapshots by
scattering its sinks 30 times wider about its centre, which puts every one of
them above Phi_bg.
"""
import os

import networkx as nx
import numpy as np
import pytest

from clustertrace import open_series
from clustertrace import synthetic as sy
from clustertrace.core.snapshot import Snapshot
from clustertrace.tracing import BUDGET_COLUMNS, trace
from conftest import SHARED_DATA

DT = 0.05


def _scene(n_snap, hidden=(), moved=None):
    """Sphere A (100 sinks, 1500 Msun) at the origin, sphere B (60 sinks,
    800 Msun) 10 pc away, both still.  B is scattered (unclustered) at the
    snapshots in ``hidden``; ``moved`` = (k, n): from snapshot k on, n of B's
    sinks sit in A's core."""
    a = sy.plummer_sphere(100, 1500.0, 0.08, tag=0, seed=1)
    b = sy.plummer_sphere(60, 800.0, 0.06, centre=(10.0, 0, 0), tag=1, seed=2)
    al = sy.concat(a, b)
    inb = np.flatnonzero(al.tag == 1)
    snaps = []
    for k in range(n_snap):
        pos = al.pos.copy()
        if k in hidden:
            pos[inb] = (pos[inb] - [10.0, 0, 0]) * 30.0 + [10.0, 0, 0]
        if moved is not None and k >= moved[0]:
            pos[inb[:moved[1]]] = 0.3 * (pos[inb[:moved[1]]] - [10.0, 0, 0])
        snaps.append(Snapshot(k * DT, sinks={"id": np.arange(len(al)) + 100, "pos": pos,
                                             "vel": al.vel, "mass": al.mass}))
    return snaps, al


def _id_of(res, k, al, tag):
    lab = res.labels[k].to_numpy()[al.tag == tag]
    lab = lab[lab >= 0]
    return int(np.bincount(lab).argmax()) if len(lab) else -1


@pytest.mark.parametrize("direction", ["backward", "forward"])
@pytest.mark.parametrize("missing", [1, 2])
def test_missing_cluster_keeps_its_identity(direction, missing):
    hidden = tuple(range(3, 3 + missing))
    snaps, al = _scene(8, hidden)
    res = trace(snaps, direction=direction)
    b0 = _id_of(res, 0, al, 1)
    assert all(_id_of(res, k, al, 1) == -1 for k in hidden)      # really missing
    assert _id_of(res, 7, al, 1) == b0                           # the same identity
    assert res.tracks["cluster"].nunique() == 2
    kinds = set(res.events["kind"])
    assert not kinds & {"formation", "dissolution"}, res.events
    br = res.bridges
    assert len(br) == 1 and br.iloc[0]["cluster"] == b0
    assert br.iloc[0]["last_snapshot"] == 2 and br.iloc[0]["n_missing"] == missing
    assert br.iloc[0]["mass_back"] == pytest.approx(800.0)
    # the tree: bridged nodes without mass, one connected branch
    g = res.tree
    for k in hidden:
        node = g.nodes[(b0, k)]
        assert node["bridged"] and np.isnan(node["mass"]) and node["n_members"] == 0
    branch = [n for n in g if n[0] == b0]
    assert nx.is_weakly_connected(g.subgraph(branch)) and len(branch) == 8
    assert all(not g.nodes[n]["bridged"] for n in g if n[1] not in hidden)
    lt = res.lifetimes.set_index("cluster").loc[b0]
    assert lt["n_bridged"] == missing and lt["n_snapshots"] == 8 - missing
    assert lt["lifetime"] == pytest.approx(7 * DT) and lt["end"] == "survives"


def test_gap_longer_than_allowed_is_a_new_cluster():
    snaps, al = _scene(8, hidden=(2, 3, 4))
    res = trace(snaps, gap=2)
    assert _id_of(res, 7, al, 1) != _id_of(res, 0, al, 1)
    assert len(res.events_of("dissolution")) == 1 and len(res.events_of("formation")) == 1
    assert len(res.bridges) == 0
    # gap=0 restores the snapshot-to-snapshot tracing of the thesis
    res0 = trace(_scene(8, hidden=(3,))[0], gap=0)
    assert len(res0.events_of("dissolution")) == 1 and len(res0.events_of("formation")) == 1
    with pytest.raises(ValueError, match="gap"):
        trace(snaps, gap=-1)


def test_sinks_passing_between_clusters_are_transfers():
    snaps, al = _scene(6, moved=(3, 12))
    res = trace(snaps)
    a0, b0 = _id_of(res, 0, al, 0), _id_of(res, 0, al, 1)
    tr = res.events_of("transfer")
    assert len(tr) == 12 and (tr["snapshot"] == 3).all()
    assert (tr["cluster"] == a0).all() and (tr["other"] == b0).all()
    moved_ids = 100 + np.flatnonzero(al.tag == 1)[:12]
    assert sorted(tr["sink"]) == sorted(moved_ids.tolist())
    assert tr["mass"].sum() == pytest.approx(12 * 800.0 / 60)
    # both clusters go on: a partial merger, an edge with the mass passed
    g = res.tree
    e = g.edges[(b0, 2), (a0, 3)]
    assert e["kind"] == "transfer" and e["mass"] == pytest.approx(160.0)
    assert not len(res.events_of("merger"))
    # the drop of B's mass is explained by the budget
    bud = res.budget.set_index(["cluster", "snapshot"])
    assert bud.loc[(b0, 3), "transferred_out"] == pytest.approx(160.0)
    row = bud.loc[(b0, 3)]
    # (B without 12 of its core sinks also loses a couple to the field: ejections)
    assert row["mass_before"] - row["mass_after"] == pytest.approx(
        row["transferred_out"] + row["ejected"] - row["growth"])
    assert row["ejected"] == pytest.approx(
        res.events_of("ejection").query("cluster == @b0 and snapshot == 3")["mass"].sum())
    assert bud.loc[(a0, 3), "transferred_in"] == pytest.approx(160.0)


def _growing(snaps, rate=0.02):
    """The same snapshots with every sink's mass growing by ``rate`` per snapshot."""
    out = []
    for k, s in enumerate(snaps):
        sk = {c: np.asarray(s.sinks[c]) for c in ("id", "pos", "vel", "mass")}
        sk["mass"] = np.asarray(sk["mass"]) * (1 + rate * k)
        out.append(Snapshot(s.time, sinks=sk))
    return out


@pytest.fixture(scope="module")
def collision_series():
    """The 35 % merger of tests/test_tracing.py (1500 + 800 Msun falling together)."""
    a = sy.plummer_sphere(150, 1500.0, 0.1, centre=(-2.0, 0.2, 0), tag=0, seed=0)
    b = sy.plummer_sphere(100, 800.0, 0.08, centre=(2.0, -0.2, 0), tag=1, seed=1)
    al = sy.concat(a, b)
    vrel = np.array([-1.0, 0.0, 0.0])
    al.vel[al.tag == 0] -= vrel * 800.0 / 2300.0
    al.vel[al.tag == 1] += vrel * 1500.0 / 2300.0
    ts, P, V = sy.nbody_leapfrog(al.pos, al.vel, al.mass, t_end=2.0, dt=1e-3, softening=0.01,
                                 out_times=np.arange(0, 2.0001, DT / 2))
    return [Snapshot(t, sinks={"id": np.arange(len(al)), "pos": P[k], "vel": V[k],
                               "mass": al.mass}) for k, t in enumerate(ts)], al


def test_budget_explains_every_change_of_mass(collision_series):
    snaps, al = collision_series
    grown = _growing(snaps[::2])
    res = trace(grown)
    bud = res.budget
    assert list(bud.columns) == BUDGET_COLUMNS and len(bud) > 0
    scale = bud["mass_after"].abs().max()
    assert np.abs(bud["residual"]).max() < 1e-9 * scale
    assert bud["growth"].gt(0).all()
    # every cluster that goes on has a budget row at every step; the masses
    # equal the tracks'
    tr = res.tracks.set_index(["cluster", "snapshot"])["mass"]
    for r in bud.itertuples():
        assert r.mass_after == pytest.approx(tr.loc[(r.cluster, r.snapshot)], rel=1e-12)
    # the merger's contribution is the merger event's mass
    mer = res.events_of("merger").iloc[0]
    row = bud[(bud.cluster == mer.cluster) & (bud.snapshot == mer.snapshot)].iloc[0]
    assert row["merged_in"] == pytest.approx(mer.mass)


def _summary(res):
    """What cadence must not change: clusters, and mergers with their kind."""
    mer = res.events_of("merger")
    return dict(n_clusters=res.tracks["cluster"].nunique(),
                n_final=int((res.labels[-1] >= 0).groupby(res.labels[-1]).size()
                            .drop(-1, errors="ignore").size),
                mergers=sorted(zip(mer["major"].astype(bool), mer["time"].round(6))))


def test_cadence_invariance_on_a_merger_with_a_flicker(collision_series):
    """Traced at 0.025, 0.05 and 0.1 Myr, with the child cluster missing
    from one snapshot of the fine series: two clusters, one major merger,
    within one coarse interval of each other."""
    snaps, al = collision_series
    child = np.flatnonzero(al.tag == 1)
    flick = list(snaps)
    k = 10                                        # child scattered at t = 0.25 Myr
    sk = {c: np.asarray(flick[k].sinks[c]) for c in ("id", "pos", "vel", "mass")}
    pos = sk["pos"].copy()
    c = pos[child].mean(0)
    pos[child] = (pos[child] - c) * 30 + c
    sk["pos"] = pos
    flick[k] = Snapshot(flick[k].time, sinks=sk)
    results = {step: trace(flick[::step]) for step in (1, 2, 4)}
    sums = {step: _summary(r) for step, r in results.items()}
    for step, s in sums.items():
        assert s["n_clusters"] == 2, (step, s)
        assert s["n_final"] == 1
        assert [m[0] for m in s["mergers"]] == [True], (step, s)
    times = [s["mergers"][0][1] for s in sums.values()]
    assert max(times) - min(times) <= 4 * DT / 2 + 1e-9
    assert len(results[1].bridges) == 1 and results[1].bridges.iloc[0]["snapshot"] == k + 1


PHANTOM = os.path.join(SHARED_DATA, "phantom-cluster")


@pytest.mark.skipif(not os.path.isdir(PHANTOM),
                    reason="the shared Phantom run (../shared/data/phantom-cluster) is absent")
def test_phantom_run_traced_from_the_api_at_two_cadences():
    """`trace(open_series(folder))` on Phantom dumps (no sink ids in the files):
    identities are reconstructed, the second subcluster's one-dump absence
    (dump 70) is bridged, and every dump or every second dump gives the same
    answer: two subclusters, one major merger at 1.83 Myr, one cluster of 37
    sinks at the end.  Before bridging, every dump gave three clusters."""
    series = open_series(PHANTOM)
    every = [series[k] for k in range(len(series))]
    results = {step: trace(every[::step], phi_bg=-3e10) for step in (1, 2)}
    for step, res in results.items():
        assert res.parameters["sink_ids"] == "reconstructed"
        assert res.tracks["cluster"].nunique() == 2, (step, res.lifetimes)
        mer = res.events_of("merger")
        assert len(mer) == 1 and bool(mer.iloc[0]["major"])
        assert mer.iloc[0]["time"] == pytest.approx(1.828, abs=0.001)
        final = res.labels[-1]
        assert (final >= 0).sum() == 37 and final[final >= 0].nunique() == 1
        assert np.abs(res.budget["residual"]).max() < 1e-9 * res.budget["mass_after"].max()
    fine = results[1]
    assert len(fine.bridges) == 1 and fine.bridges.iloc[0]["n_missing"] == 1
    assert fine.tracks["cluster"].nunique() == trace(every, phi_bg=-3e10, gap=0) \
        .tracks["cluster"].nunique() - 1


def test_sinks_only_series_warns_and_the_cut_can_be_skipped():
    """Sinks moving at twice the escape speed of the sinks alone (as if bound
    by gas that is not in the files): the boundness cut removes the cluster;
    `trace` says so and check_bound=False (settable from the command line and
    the TOML file) keeps it."""
    sph = sy.plummer_sphere(80, 1000.0, 0.1, seed=4)
    snaps = [Snapshot(k * DT, sinks={"id": np.arange(80), "pos": sph.pos,
                                     "vel": 2.5 * sph.vel, "mass": sph.mass})
             for k in range(3)]
    with pytest.warns(UserWarning, match="check_bound=False"):
        cut = trace(snaps)
    assert len(cut.tracks) == 0
    kept = trace(snaps, check_bound=False)
    assert kept.tracks["cluster"].nunique() == 1 and (kept.tracks["n_members"] > 60).all()
    from workflows.config import load_config
    cfg = load_config(overrides=["finder.check_bound=false", "tracing.gap=3"])
    assert cfg["finder"]["check_bound"] is False and cfg["tracing"]["gap"] == 3


def test_config_default_gap_is_the_library_default():
    from clustertrace.tracing import DEFAULT_GAP
    from workflows.config import DEFAULTS
    assert DEFAULTS["tracing"]["gap"] == DEFAULT_GAP


@pytest.mark.parametrize("direction", ["backward", "forward"])
def test_cluster_lost_while_it_falls_into_another_is_a_merger(direction):
    # B vanishes at snapshots 3-4 (a flicker of the background cut) and its
    # sinks are back inside A at 5: a merger of B into A seen at 5, not a
    # dissolution; its sinks are merged mass, not accretion
    snaps, al = _scene(8, hidden=(3, 4), moved=(5, 60))
    res = trace(snaps, direction=direction)
    a0, b0 = _id_of(res, 0, al, 0), _id_of(res, 0, al, 1)
    assert _id_of(res, 5, al, 1) == a0
    assert not len(res.events_of("dissolution")), res.events
    mer = res.events_of("merger")
    assert len(mer) == 1
    m = mer.iloc[0]
    assert (m["cluster"], m["other"], m["snapshot"]) == (a0, b0, 5)
    assert m["t_before"] == pytest.approx(2 * DT) and m["time"] == pytest.approx(5 * DT)
    in_a = res.labels[5].to_numpy()[al.tag == 1] == a0
    assert m["mass"] == pytest.approx(al.mass[al.tag == 1][in_a].sum())
    assert m["mass"] > 0.9 * 800.0 and bool(m["major"])
    assert not len(res.events_of("accretion").query("snapshot == 5"))
    bud = res.budget.set_index(["cluster", "snapshot"]).loc[(a0, 5)]
    assert bud["merged_in"] == pytest.approx(m["mass"]) and bud["accreted"] == 0
    assert abs(bud["residual"]) < 1e-9 * bud["mass_after"]
    # the tree: B's branch bridged over 3-4, then a merger edge into A at 5
    g = res.tree
    assert all(g.nodes[(b0, k)]["bridged"] for k in (3, 4))
    assert g.edges[(b0, 4), (a0, 5)]["kind"] == "merger"
    assert nx.has_path(g, (b0, 0), (a0, 7))
    assert res.lifetimes.set_index("cluster").loc[b0, "end"] == "merger"
    # with gap=0 the thesis's snapshot-to-snapshot rule sees a dissolution
    res0 = trace(snaps, direction=direction, gap=0)
    assert len(res0.events_of("dissolution")) == 1 and not len(res0.events_of("merger"))
