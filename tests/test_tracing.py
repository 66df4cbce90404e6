"""Known-answer tests of cluster tracing and merger trees (thesis 4.2).

Snapshots are made here: direct N-body runs (`clustertrace.synthetic`) for
the collision and dissolution, hand-placed sinks for ejection/return.
"""
import json

import networkx as nx
import numpy as np
import pytest

from clustertrace import synthetic as sy
from clustertrace.core.snapshot import Snapshot
from clustertrace.tracing import EVENT_KINDS, THESIS_EVENT_KINDS, trace

DT_OUT = 0.05   # Myr between snapshots, as in the thesis


def snapshots(ts, P, V, mass, ids=None):
    ids = np.arange(len(mass)) if ids is None else ids
    return [Snapshot(t, sinks={"id": ids, "pos": P[k], "vel": V[k], "mass": mass})
            for k, t in enumerate(ts)]


def collision(m2, a2, n2, seed=0):
    """1500 Msun sphere and an (m2, a2) sphere 4 pc apart, falling together."""
    a = sy.plummer_sphere(150, 1500.0, 0.1, centre=(-2.0, 0.2, 0), tag=0, seed=seed)
    b = sy.plummer_sphere(n2, m2, a2, centre=(2.0, -0.2, 0), tag=1, seed=seed + 1)
    al = sy.concat(a, b)
    mt = 1500.0 + m2
    vrel = np.array([-1.0, 0.0, 0.0])          # bound orbit (v_esc at 4 pc ~ 2.3 pc/Myr)
    al.vel[al.tag == 0] -= vrel * m2 / mt
    al.vel[al.tag == 1] += vrel * 1500.0 / mt
    ts, P, V = sy.nbody_leapfrog(al.pos, al.vel, al.mass, t_end=2.5, dt=1e-3, softening=0.01,
                                 out_times=np.arange(0, 2.5001, DT_OUT))
    sep = np.linalg.norm(P[:, al.tag == 0].mean(1) - P[:, al.tag == 1].mean(1), axis=1)
    return snapshots(ts, P, V, al.mass), sep, al


@pytest.fixture(scope="module")
def major():
    return collision(800.0, 0.08, 100, seed=0)      # child 800 / 2300 = 35 %


@pytest.fixture(scope="module")
def minor():
    return collision(500.0, 0.05, 60, seed=3)       # child 500 / 2000 = 25 %


@pytest.mark.parametrize("case, expect_major", [("major", True), ("minor", False)])
def test_collision_gives_one_merger_at_the_right_time(case, expect_major, request):
    snaps, sep, al = request.getfixturevalue(case)
    # both spheres are clusters from the start
    for direction in ("backward", "forward"):
        res = trace(snaps, direction=direction)
        first = res.labels[0].to_numpy()
        ida = np.bincount(first[al.tag == 0][first[al.tag == 0] >= 0]).argmax()
        idb = np.bincount(first[al.tag == 1][first[al.tag == 1] >= 0]).argmax()
        assert ida != idb
        mergers = res.events_of("merger")
        assert len(mergers) == 1, mergers
        ev = mergers.iloc[0]
        # the right time: not before the centres come within R_pot_out = 2 pc,
        # not after the first pericentre (measured: snapshot 34, sep 0.56 pc, for
        # the major case; 36, sep 0.48 pc, for the minor; pericentre at 36 / 37;
        # centres within 2 pc from 26 / 27)
        s_close = int(np.argmax(sep < 2.0))
        s_peri = int(np.argmin(sep[:45]))
        assert s_close <= ev.snapshot <= s_peri, (ev.snapshot, s_close, s_peri)
        assert ev.time == pytest.approx(ev.snapshot * DT_OUT)
        assert bool(ev.major) is expect_major
        # the fraction is on its side of the 30 % line with a margin: over 15
        # realisations (perturbed ICs, another CPU and BLAS) 0.335-0.380
        # (major, built 800/2300 = 0.348) and 0.229-0.257 (minor, 0.25)
        if expect_major:
            assert 0.30 < ev.fraction < 0.45
        else:
            assert 0.15 < ev.fraction < 0.28
        # the more massive parent keeps its identity, the child ends in the merger
        assert ev.cluster == ida and ev.other == idb
        lt = res.lifetimes.set_index("cluster")
        assert lt.loc[idb, "end"] == "merger"
        assert lt.loc[idb, "t_end"] == pytest.approx((ev.snapshot - 1) * DT_OUT)
        assert lt.loc[ida, "end"] == "survives"
        assert lt.loc[ida, "lifetime"] == pytest.approx(2.5)
        # no dissolution or split anywhere in a clean collision
        assert not len(res.events_of("dissolution")) and not len(res.events_of("split"))
        after = res.labels[-1].to_numpy()
        # measured over 15 realisations: 62-74 % (major) / 45-62 % (minor) of the
        # child's sinks are in the merged cluster at 2.5 Myr, the rest heated
        # above Phi_bg; none elsewhere
        assert np.mean(after[al.tag == 1] == ida) > 0.3
        assert set(after[al.tag == 1]) <= {ida, -1}


def test_merger_tree_structure_and_export(major, tmp_path):
    snaps, sep, al = major
    res = trace(snaps)
    g = res.tree
    assert isinstance(g, nx.DiGraph) and nx.is_directed_acyclic_graph(g)
    ev = res.events_of("merger").iloc[0]
    parent = (int(ev.cluster), int(ev.snapshot))
    preds = {p: g.edges[p, parent] for p in g.predecessors(parent)}
    kinds = {p[0]: d["kind"] for p, d in preds.items()}
    assert kinds[int(ev.cluster)] == "continuation" and kinds[int(ev.other)] == "merger"
    assert preds[(int(ev.other), int(ev.snapshot) - 1)]["mass"] == pytest.approx(ev.mass)
    node = g.nodes[parent]
    assert {"mass", "n_members", "x", "y", "z", "time"} <= set(node)
    row = res.tracks[(res.tracks.cluster == ev.cluster) & (res.tracks.snapshot == ev.snapshot)]
    assert row.mass.iloc[0] == pytest.approx(node["mass"])
    assert list(res.tracks.columns) == ["cluster", "snapshot", "time", "mass", "n_members",
                                        "x", "y", "z", "vx", "vy", "vz"]
    res.to_graphml(tmp_path / "tree.graphml")
    res.to_json(tmp_path / "tree.json")
    back = nx.read_graphml(tmp_path / "tree.graphml")
    assert back.number_of_nodes() == g.number_of_nodes()
    assert back.number_of_edges() == g.number_of_edges()
    data = json.loads((tmp_path / "tree.json").read_text())
    assert len(data["tree"]["nodes"]) == g.number_of_nodes()
    assert sum(e["kind"] == "merger" for e in data["events"]) == 1
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]


def test_escaping_sphere_dissolves():
    sph = sy.plummer_sphere(80, 1500.0, 0.06, seed=5)
    t1, P1, V1 = sy.nbody_leapfrog(sph.pos, sph.vel, sph.mass, t_end=0.15, dt=1e-3,
                                   softening=0.01, out_times=np.arange(0, 0.1501, DT_OUT))
    # at t = 0.15 Myr every sink gets an outward speed of twice the escape speed
    r = P1[-1] - P1[-1].mean(0)
    vesc = np.sqrt(2 * 4.4985e-3 * 1500.0 / np.linalg.norm(r, axis=1).clip(0.01))
    vel = V1[-1] + 2 * vesc[:, None] * r / np.linalg.norm(r, axis=1)[:, None]
    t2, P2, V2 = sy.nbody_leapfrog(P1[-1], vel, sph.mass, t_end=0.2, dt=1e-3, softening=0.01,
                                   out_times=np.arange(DT_OUT, 0.2001, DT_OUT))
    ts = np.concatenate([t1, 0.15 + t2])
    snaps = snapshots(ts, np.concatenate([P1, P2]), np.concatenate([V1, V2]), sph.mass)
    res = trace(snaps)
    d = res.events_of("dissolution")
    assert len(d) == 1 and d.iloc[0].snapshot == 4          # first snapshot after the kick
    assert d.iloc[0].mass == pytest.approx(res.tracks[res.tracks.snapshot == 3].mass.iloc[0])
    assert (res.labels[-1] == -1).all()
    assert res.lifetimes.iloc[0].end == "dissolution"


def _static_sphere_with_wanderer(gap):
    """A sphere held still; sink 0 leaves for ``gap`` snapshots, then returns."""
    sph = sy.plummer_sphere(100, 1500.0, 0.08, seed=7)
    home = sph.pos[np.argmin(np.linalg.norm(sph.pos, axis=1))].copy()
    k0 = np.argmin(np.linalg.norm(sph.pos, axis=1))
    snaps = []
    for k in range(6):
        pos = sph.pos.copy()
        if 2 <= k < 2 + gap:
            pos[k0] = home + [4.0, 0, 0]
        snaps.append(Snapshot(k * DT_OUT, sinks={"id": np.arange(100) + 10, "pos": pos,
                                                 "vel": sph.vel, "mass": sph.mass}))
    return snaps, int(k0) + 10


def test_ejection_then_accretion_removed_by_smoothing():
    snaps, sink = _static_sphere_with_wanderer(gap=1)
    raw = trace(snaps, smooth_window=0)
    ev = raw.events[raw.events.sink == sink]
    assert list(ev.kind) == ["ejection", "accretion"]
    assert list(ev.snapshot) == [2, 3]
    assert raw.labels[2].loc[sink] == -1
    assert len(raw.events) == 2                 # nothing else happens
    smooth = trace(snaps, smooth_window=2)
    assert not len(smooth.events)
    assert smooth.labels[2].loc[sink] == smooth.labels[1].loc[sink] >= 0
    assert smooth.tracks.n_members.tolist() == [100] * 6


def test_smoothing_window_length():
    snaps, sink = _static_sphere_with_wanderer(gap=2)
    assert len(trace(snaps, smooth_window=2).events) == 2      # gap of 2 not bridged
    res = trace(snaps, smooth_window=3)
    assert not len(res.events)
    assert res.labels[3].loc[sink] >= 0


def test_formation_and_split():
    a = sy.plummer_sphere(100, 1500.0, 0.08, tag=0, seed=1)
    b = sy.plummer_sphere(60, 800.0, 0.06, tag=1, seed=2)
    snaps = []
    offsets = [None, None, 0.3, 0.3, 6.0, 6.0]      # b appears at 2, close; moves away at 4
    for k, off in enumerate(offsets):
        if off is None:
            sinks = a.sinks()
        else:
            al = sy.concat(a, b)
            pos = al.pos.copy()
            pos[al.tag == 1] += [off, 0, 0]
            sinks = {"id": np.arange(len(al)), "pos": pos, "vel": al.vel, "mass": al.mass}
        snaps.append(Snapshot(k * DT_OUT, sinks=sinks))
    res = trace(snaps, smooth_window=0)
    # b's sinks are new at 2 and join a (close): accretion of new sinks
    acc = res.events_of("accretion")
    assert (acc.snapshot == 2).sum() == 60 and acc.new_sink.all()
    sp = res.events_of("split")
    assert len(sp) == 1 and sp.iloc[0].snapshot == 4
    assert sp.iloc[0].mass == pytest.approx(800.0)
    parent = res.labels[0].iloc[0]
    assert sp.iloc[0].other == parent and sp.iloc[0].cluster != parent
    assert (res.labels[5].to_numpy()[:100] == parent).all()
    # a sphere appearing on its own is a formation
    c = sy.plummer_sphere(60, 800.0, 0.06, centre=(20, 0, 0), seed=9)
    snaps2 = snaps[:2] + [Snapshot(2 * DT_OUT, sinks={
        "id": np.arange(160), "pos": np.vstack([a.pos, c.pos]),
        "vel": np.vstack([a.vel, c.vel]), "mass": np.concatenate([a.mass, c.mass])})]
    f = trace(snaps2).events_of("formation")
    assert len(f) == 1 and f.iloc[0].snapshot == 2 and f.iloc[0].mass == pytest.approx(800.0)


def test_event_kinds_and_bad_arguments():
    assert set(THESIS_EVENT_KINDS) == {"merger", "split", "formation", "dissolution",
                                       "accretion", "ejection"}
    assert set(EVENT_KINDS) == set(THESIS_EVENT_KINDS) | {"transfer"}
    snaps, _ = _static_sphere_with_wanderer(gap=1)
    with pytest.raises(ValueError, match="direction"):
        trace(snaps, direction="sideways")
    with pytest.raises(ValueError, match="smooth_window"):
        trace(snaps, smooth_window=-1)
    with pytest.raises(ValueError, match="increasing"):
        trace(snaps[::-1])
    with pytest.raises(ValueError, match="events_of|kind"):
        trace(snaps).events_of("explosion")


def test_trace_on_snapshot_series_files(tmp_path):
    from clustertrace import open_series, write_snapshot
    snaps, sink = _static_sphere_with_wanderer(gap=1)
    for k, s in enumerate(snaps):
        write_snapshot(tmp_path / f"snap_{k:03d}.h5", s)
    series = open_series(tmp_path)
    a = trace(series, smooth_window=0)
    b = trace(snaps, smooth_window=0)
    assert a.events.equals(b.events)
