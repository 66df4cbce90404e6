"""Accretion-history reconstruction: synthetic cases with known answers, and
the mass budget on the shared Phantom run."""
import os

import numpy as np
import pytest

import clustertrace as ct
from clustertrace import Snapshot
from clustertrace.core.errors import SnapshotError
from clustertrace.assignment import capacitated_assignment, slot_assignment_dense
from clustertrace.reconstruct import reconstruct
from clustertrace.reconstruct_validation import accuracy, validate_reconstruction
from clustertrace.sink_identity import SinkTracks, match_sinks

from conftest import SHARED_DATA

CLUSTER = os.path.join(SHARED_DATA, "phantom-cluster")
RACC = 0.03
MP = 0.02


def make_series(seed=0, nsnap=4, n=400):
    """Two sinks on straight lines (a third forms later); gas accreted where a
    sink passes, frozen there; returns snapshots and the true owner of each id."""
    rng = np.random.default_rng(seed)
    times = np.arange(nsnap) * 0.05
    x0 = np.array([[0.0, 0, 0], [0.5, 0, 0], [0.0, 0.5, 0]])
    v = np.array([[1.0, 0, 0], [-1.0, 0.2, 0], [0, -0.5, 0.3]])
    born = [0.0, 0.0, 0.06]
    pos = rng.uniform(-0.2, 0.8, (n, 3))
    acc_time = np.full(n, np.inf)
    owner = np.full(n, -1)
    # place particles just inside an accretion radius at a random time
    k = 0
    truth = {}
    for i in range(n // 2):
        j = rng.integers(0, 3 if times[-1] > born[2] else 2)
        t = rng.uniform(max(born[j], 0.001), times[-1])
        c = x0[j] + v[j] * t
        d = rng.normal(size=3)
        pos[i] = c + 0.8 * RACC * d / np.linalg.norm(d)
        acc_time[i] = t
        owner[i] = j + 1
    # one ambiguous particle at the protosink of sink 3
    snaps = []
    for t in times:
        accreted = acc_time <= t
        gas = {"id": np.arange(1, n + 1), "pos": pos, "vel": np.zeros((n, 3)),
               "mass": np.full(n, MP), "accreted": accreted}
        alive = [j for j in range(3) if born[j] <= t]
        m = [MP * (1 + np.sum(accreted & (owner == j + 1))) for j in alive]
        sinks = {"pos": np.array([x0[j] + v[j] * t for j in alive]).reshape(-1, 3),
                 "vel": v[alive].reshape(-1, 3), "mass": np.array(m),
                 "r_acc": np.full(len(alive), RACC),
                 "t_form": np.array([born[j] for j in alive])}
        snaps.append(Snapshot(t, gas, sinks))
    truth = {i + 1: int(owner[i]) for i in range(n) if owner[i] > 0}
    return snaps, truth


def test_synthetic_exact_answer():
    snaps, truth = make_series()
    r = reconstruct(snaps)
    assert len(r.formation) == 3
    assert r.formation["sink_id"].tolist() == [1, 2, 3]
    assert r.formation.loc[2, "snapshot"] == 2
    acc = accuracy(r, truth)
    assert acc["mass_fraction_correct"] > 0.99
    # budgets: the particles explain each sink's growth
    b = r.budget[r.budget["dm"] > 0]
    assert np.allclose(b["explained"], 1.0, atol=0.05)


def test_sink_order_shuffled_is_recovered():
    snaps, _ = make_series(nsnap=2)
    a, b = snaps
    perm = np.array([1, 0])
    sinks = {k: b.sinks[k][perm] for k in b.sinks.columns}
    b2 = Snapshot(b.time, {k: b.gas[k] for k in b.gas.columns}, sinks)
    np.testing.assert_array_equal(match_sinks(a, b2), perm)


def test_ids_that_jump_are_refused():
    snaps, _ = make_series(nsnap=2)
    a, b = snaps
    gas = {k: b.gas[k] for k in b.gas.columns}
    gas["id"] = gas["id"] + 10**6
    with pytest.raises(SnapshotError, match="ids jump"):
        reconstruct([a, Snapshot(b.time, gas, {k: b.sinks[k] for k in b.sinks.columns})])


@pytest.fixture
def cluster():
    if not os.path.exists(os.path.join(CLUSTER, "cluster_00080")):
        pytest.skip(f"shared Phantom run not present at {CLUSTER}")
    return ct.open_series(CLUSTER)


def test_phantom_run_last_dumps(cluster):
    r = reconstruct(cluster[-6:])
    b = r.budget
    assert b["m_assigned"].sum() / b["dm"].sum() > 0.97
    assert r.sinks.groupby("snapshot").size().iloc[-1] == 49


@pytest.mark.slow
def test_phantom_run_full(cluster):
    r = reconstruct(cluster)
    b = r.budget
    assert len(r.formation) == 49                      # 49 sinks at the end, none lost
    assert r.formation["t_form"].min() == pytest.approx(0.847, abs=1e-3)
    assert b["m_assigned"].sum() / b["dm"].sum() > 0.99


# --------------------------------------------------- gas that vanishes
def test_vanished_gas_counts_as_accreted():
    snaps, truth = make_series()
    out = []
    for s in snaps:                       # drop accreted gas instead of flagging it
        keep = ~s.gas["accreted"]
        gas = {k: s.gas[k][keep] for k in ("id", "pos", "vel", "mass")}
        out.append(Snapshot(s.time, gas, {k: s.sinks[k] for k in s.sinks.columns}))
    r = reconstruct(out, vanished_path="frozen")
    assert r.accretion["vanished"].all()
    assert accuracy(r, truth)["mass_fraction_correct"] > 0.99


# ------------------------------------------- validation on exact logs
@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from toyseries import write_toy_series
    d = tmp_path_factory.mktemp("toy")
    # a compact cloud, so that the toy's nearest-particle accretion stays
    # inside the sinks' accretion radius (0.1 pc); the defaults accrete at
    # 2.7-4.7 r_acc, which no radius-based reconstruction can follow
    write_toy_series(str(d), n_gas=4000, radius=0.3, accrete_per_step=40)
    return ct.open_series(str(d))


def test_validation_on_exact_logs(toy):
    v1 = validate_reconstruction(toy, every=1)
    assert v1["n_true"] == 280 and v1["n_missed"] == 0 and v1["n_spurious"] == 0
    assert v1["mass_fraction_correct"] == pytest.approx(260 / 280)      # 92.9 %
    assert v1["sink_map"] == {1: 1, 2: 2, 3: 3, 4: 4}
    assert v1["confusion"].to_numpy().sum() == 280
    fr = [v1["mass_fraction_correct"]] + [
        validate_reconstruction(toy, every=e)["mass_fraction_correct"] for e in (2, 3)]
    assert fr[0] >= fr[1] >= fr[2]
    # holding vanished gas at its last-seen place suits this toy (its gas
    # drifts at a tenth of its velocity, feeling no gravity): 97.9 %
    vf = validate_reconstruction(toy, every=1, vanished_path="frozen")
    assert vf["mass_fraction_correct"] == pytest.approx(274 / 280)
    # the toy accretes the nearest gas whether bound or not: the accretion-rule
    # bonus of the cost (w_rule, right for solvers) costs it 6 and 4 particles
    v0 = validate_reconstruction(toy, every=1, w_rule=0)
    assert v0["mass_fraction_correct"] == pytest.approx(266 / 280)
    v0f = validate_reconstruction(toy, every=1, w_rule=0, vanished_path="frozen")
    assert v0f["mass_fraction_correct"] == pytest.approx(278 / 280)


# ------------------------------------------------------ sink tracks
def test_sink_tracks_replace_hermite_paths():
    """A sink that loops between snapshots: the Hermite path of the two end
    states misses the gas it took mid-interval; a sampled track does not."""
    t0, t1 = 0.0, 0.1
    om = 2 * np.pi / (t1 - t0)
    R = 0.2
    ts = np.linspace(t0, t1, 17)
    table = __import__("pandas").DataFrame({
        "sink_id": 1, "time": ts, "x": R * np.cos(om * ts), "y": R * np.sin(om * ts),
        "z": 0.0, "vx": -R * om * np.sin(om * ts), "vy": R * om * np.cos(om * ts),
        "vz": 0.0})
    tacc = np.array([0.02, 0.04, 0.06])
    n = 10
    pos = np.full((n, 3), 5.0)
    pos[:3, 0] = R * np.cos(om * tacc)
    pos[:3, 1] = R * np.sin(om * tacc)
    pos[:3, 2] = 0.0
    gas = lambda acc: {"id": np.arange(1, n + 1), "pos": pos, "vel": np.zeros((n, 3)),
                       "mass": np.full(n, MP), "accreted": acc}
    sink = lambda m, t: {"pos": [[R * np.cos(om * t), R * np.sin(om * t), 0.0]],
                         "vel": [[-R * om * np.sin(om * t), R * om * np.cos(om * t), 0]],
                         "mass": [m], "r_acc": [RACC]}
    a = Snapshot(t0, gas(np.zeros(n, bool)), sink(1.0, t0))
    b = Snapshot(t1, gas(np.arange(n) < 3), sink(1.0 + 3 * MP, t1))
    plain = reconstruct([a, b])
    assert (plain.accretion["sink_id"] < 0).sum() == 3
    tracked = reconstruct([a, b], sink_tracks=SinkTracks(table))
    assert (tracked.accretion["sink_id"] == 1).all()
    assert tracked.meta["sink_tracks"] == {"rows_tied": 1, "rows_untied": 0}


@pytest.mark.slow
def test_phantom_run_full_with_sink_file(cluster):
    from clustertrace.io.phantom_sinkfile import read_phantom_sinkfile
    tracks = read_phantom_sinkfile([os.path.join(CLUSTER, "cluster02.sink"),
                                    os.path.join(CLUSTER, "cluster03.sink")])
    r = reconstruct(cluster, sink_tracks=tracks)
    assert (r.accretion["sink_id"] < 0).sum() == 0                    # 185 without
    assert r.budget["m_assigned"].sum() / r.budget["dm"].sum() == pytest.approx(1.0)


# ------------------------------------------- accretion rule, gas paths, creation
def test_rule_picks_the_most_bound_sink_or_the_one_inside_r_in():
    """`_rule_choice` on one sample: outside r_in the most bound sink within
    r_acc (if bound, with j^2 < G M r_acc); inside r_in of a sink, that one."""
    from clustertrace.core import units as cu
    from clustertrace.reconstruct import _rule_choice
    spos = np.array([[[-0.01, 0, 0]], [[0.01, 0, 0]]])           # (nB=2, K=1, 3)
    svel = np.zeros((2, 1, 3))
    smass = np.array([[1.0], [3.0]])
    born = np.ones((2, 1), bool)
    r_out, r_in = np.full(2, 0.03), np.full(2, 0.005)
    ppos = np.array([[[0.0, 0.0, 0.0]], [[-0.008, 0.0, 0.0]], [[0.0, 0.0, 0.0]]])
    pvel = np.zeros((3, 1, 3))
    pvel[2, 0] = [0.0, 5.0, 0.0]                                   # fast: bound to neither
    sink, when = _rule_choice(ppos, pvel, spos, svel, smass, born, r_out, r_in, cu.G)
    assert sink.tolist() == [1, 0, -1]                             # heavier; inside r_in; none
    assert when.tolist() == [0, 0, -1]
    # a new sink takes the gas near it at its birth when no old sink does
    sink, _ = _rule_choice(ppos[2:], pvel[2:], spos, svel, smass, born, r_out, r_in, cu.G,
                           new=np.array([False, True]), r_new=np.full(2, 0.03))
    assert sink.tolist() == [1]


def _kepler_case(rp=0.01, r0=0.1, M=10.0, racc=0.02):
    """A sink at rest; a gas particle at apocentre r0 moving tangentially on an
    orbit of pericentre rp < racc, accreted (vanished) before the next snapshot."""
    from clustertrace.core import units as cu
    vt = np.sqrt(2 * cu.G * M * rp / (r0 * (r0 + rp)))
    a = 0.5 * (r0 + rp)
    t_peri = np.pi * np.sqrt(a**3 / (cu.G * M))
    n = 4
    pos = np.array([[r0, 0, 0], [5, 0, 0], [0, 5, 0], [0, 0, 5]], float)
    vel = np.zeros((n, 3))
    vel[0] = [0, vt, 0]
    gas = {"id": np.arange(1, n + 1), "pos": pos, "vel": vel, "mass": np.full(n, MP)}
    sink = lambda m: {"pos": [[0.0, 0, 0]], "vel": [[0.0, 0, 0]], "mass": [m],
                      "r_acc": [racc]}
    a_ = Snapshot(0.0, gas, sink(M))
    keep = np.arange(n) > 0
    b_ = Snapshot(1.3 * t_peri, {k: v[keep] for k, v in gas.items()}, sink(M + MP))
    return a_, b_


def test_vanished_gas_falls_in_the_sinks_gravity():
    """Gas last seen at 5 r_acc on a plunging orbit: a straight path never
    comes within r_acc of the sink; the path in the sink's gravity does."""
    a, b = _kepler_case()
    straight = reconstruct([a, b], vanished_path="ballistic")
    assert straight.accretion["sink_id"].tolist() == [-1]
    assert straight.accretion["d_over_racc"].iloc[0] > 4.9
    bent = reconstruct([a, b], nsamp=129)
    assert bent.accretion["sink_id"].tolist() == [1]
    assert bent.accretion["d_over_racc"].iloc[0] < 1.0
    assert bent.budget["explained"].iloc[0] == pytest.approx(1.0)


def _creation_case(offset):
    """Gas within r_acc of a protosink (the densest particle, at the origin)
    forms a sink at its centre of mass, which ``offset`` pushes off the
    protosink; a far sink exists already."""
    rng = np.random.default_rng(3)
    k = 30
    d = rng.normal(size=(k, 3))
    members = 0.95 * RACC * rng.random(k)[:, None] ** (1 / 3) * d / np.linalg.norm(
        d, axis=1)[:, None]
    members[0] = 0.0                                              # the protosink
    # a lopsided clump: most of it bunched at ``offset`` r_acc along +x, which
    # pulls the centre of mass off the protosink, and 5 members on the far side
    members[1:25] = members[1:25] * 0.15 + offset * RACC * np.array([1.0, 0, 0])
    members[25:] = 0.9 * RACC * np.array([-1.0, 0, 0]) + 0.05 * RACC * d[25:]
    far = rng.uniform(2, 3, (20, 3))
    pos = np.concatenate([members, far])
    n = len(pos)
    rho = np.full(n, 100.0)
    rho[0] = 1000.0
    rho[1:k] = 500.0 - np.linalg.norm(members[1:], axis=1) * 1e3
    gas = {"id": np.arange(1, n + 1), "pos": pos, "vel": np.zeros((n, 3)),
           "mass": np.full(n, MP), "rho": rho}
    old = {"pos": [[-1.0, -1, -1]], "vel": [[0.0, 0, 0]], "mass": [1.0], "r_acc": [RACC]}
    a = Snapshot(0.0, gas, old)
    com = members.mean(axis=0)
    live = np.arange(n) >= k
    new = {"pos": [[-1.0, -1, -1], com], "vel": [[0.0, 0, 0]] * 2,
           "mass": [1.0, k * MP], "r_acc": [RACC, RACC], "t_form": [0.0, 0.05]}
    b = Snapshot(0.1, {c: v[live] for c, v in gas.items()}, new)
    return a, b, k, np.linalg.norm(members - com, axis=1) / RACC


def test_new_sink_takes_its_gas_beyond_r_acc_of_its_centre_of_mass():
    a, b, k, q = _creation_case(offset=0.6)
    assert q.max() > 1.05                               # some members beyond r_acc of the sink
    r = reconstruct([a, b])
    assert (r.accretion["sink_id"] == 2).sum() == k
    assert r.formation["protosink_id"].tolist() == [-1, 1]   # the densest member
    assert r.formation["t_form"].iloc[1] == pytest.approx(0.05)
    tight = reconstruct([a, b], tol_new=0.05)           # the previous slack
    assert (tight.accretion["sink_id"] == 2).sum() == np.sum(q <= 1.05) < k


def test_protosink_without_densities_is_the_member_nearest_the_sink():
    a, b, k, q = _creation_case(offset=0.0)
    strip = lambda s: Snapshot(s.time, {c: s.gas[c] for c in ("id", "pos", "vel", "mass")},
                               {c: s.sinks[c] for c in s.sinks.columns})
    r = reconstruct([strip(a), strip(b)])
    near = int(np.argmin(q)) + 1
    assert r.formation["protosink_id"].tolist() == [-1, near]


# ------------------------------------------------------------- sink mergers
def _merger_dumps(tmp_path, merged_h=-1.0):
    """Three Phantom dumps built byte by byte: sinks 1 and 2 (0.01 pc apart)
    merge between the first two (Phantom's merge_sinks tags the absorbed
    sink 2 with a negative mass and keeps it in its slot; splash expects h =
    -1 as well: ``merged_h``); sink 1 takes 3 gas particles, sink 3 (1 pc
    away) 2, then 1 and 2 more."""
    from dumpbuilders import PC_CM, MSUN_G, phantom_dump
    n = 40
    mp = 2e-5                                           # x umass = 0.02 Msun
    rng = np.random.default_rng(5)
    x0 = rng.uniform(3, 4, (n, 3))                      # far gas
    near1 = [[0.015, 0.0, 0.0], [0.0, 0.012, 0.0], [0.0, 0.0, -0.01], [-0.012, 0, 0]]
    near3 = [[1.015, 0, 0], [1.0, -0.01, 0], [1.0, 0.0, 0.012], [0.99, 0, 0.0],
             [1.0, 0.01, 0.005]]
    x0[:4], x0[4:9] = near1, near3
    acc_in = {1: [0, 1, 2, 4, 5], 2: [3, 6, 7]}         # dump -> rows flagged accreted then
    sm = {0: [0.001, 0.0005, 0.002],
          1: [0.001 + 0.0005 + 3 * mp, -0.0005, 0.002 + 2 * mp],
          2: [0.001 + 0.0005 + 4 * mp, -0.0005, 0.002 + 4 * mp]}
    sx = {0: [0.0, 0.01, 1.0], 1: [0.01 / 3, 0.01, 1.0], 2: [0.01 / 3, 0.01, 1.0]}
    paths, h = [], np.full(n, 0.05, np.float32)
    for k in range(3):
        for row in acc_in.get(k, []):
            h[row] = -abs(h[row])
        t = dict(udist=PC_CM, umass=1000 * MSUN_G, utime=1.4881140623620354e13,
                 time=1.0 + 0.1 * k, hfact=1.2, massoftype=[mp] + [0.0] * 7,
                 x=x0[:, 0], y=x0[:, 1], z=x0[:, 2], vx=np.zeros(n), vy=np.zeros(n),
                 vz=np.zeros(n), h=h.copy(), iorig=np.arange(1, n + 1, dtype=np.int64),
                 sx=np.array(sx[k]), sy=np.zeros(3), sz=np.zeros(3), sm=np.array(sm[k]),
                 sh=np.array([0.0339, 0.0339 if k == 0 else merged_h, 0.0339]),
                 svx=np.zeros(3), svy=np.zeros(3), svz=np.zeros(3), n=n, nsink=3)
        p = tmp_path / f"merge_{k:05d}"
        p.write_bytes(phantom_dump(t))
        paths.append(str(p))
    return paths


@pytest.mark.parametrize("merged_h", [-1.0, 0.0339])
def test_phantom_sink_merger_keeps_identities_and_budgets(tmp_path, merged_h):
    """(Before: h = -1 raised "positive accretion radii"; with h kept, the
    absorbed sink came back as a new sink in every later snapshot, and sink
    1's budget counted the absorbed 0.5 Msun as 25 particles of gas.)"""
    series = ct.open_series([*_merger_dumps(tmp_path, merged_h)])
    assert series[1].sinks["merged"].tolist() == [False, True, False]
    r = reconstruct(series)
    # the absorbed sink keeps its id in its slot; nothing new forms
    assert r.sinks.groupby("snapshot")["sink_id"].apply(list).tolist() == [[1, 2, 3]] * 3
    assert r.formation["sink_id"].tolist() == [1, 2, 3]
    m = r.mergers
    assert len(m) == 1
    assert (m["pair"].iloc[0], m["sink_id"].iloc[0], m["into"].iloc[0]) == (0, 2, 1)
    assert m["mass"].iloc[0] == pytest.approx(0.5)                # 0.0005 x 1000 Msun
    assert bool(m["flagged"].iloc[0])
    # sink 1's growth is 0.5 Msun of sink and 3 particles of gas: the budget
    # gives it 3 slots (not 28), so it takes exactly its own gas
    b = r.budget.set_index(["pair", "sink_id"])
    assert b.loc[(0, 1), "absorbed"] == pytest.approx(0.5)
    assert b.loc[(0, 1), "n_expected"] == 3 and b.loc[(0, 1), "explained"] == pytest.approx(1)
    assert bool(b.loc[(0, 2), "merged"]) and b.loc[(0, 2), "dm"] == 0.0
    truth = {1: 1, 2: 1, 3: 1, 5: 3, 6: 3, 4: 1, 7: 3, 8: 3}
    got = dict(zip(r.accretion["gas_id"], r.accretion["sink_id"]))
    assert got == truth
    assert not (r.accretion["sink_id"] == 2).any()                # a merged sink accretes nothing


def test_sink_that_vanishes_is_merged_into_the_one_that_took_its_mass():
    """Codes that remove an absorbed sink: it is unmatched in the next
    snapshot; its mass went to the nearest sink whose mass grew by as much."""
    gas = {"id": np.arange(1, 5), "pos": np.full((4, 3), 5.0), "vel": np.zeros((4, 3)),
           "mass": np.full(4, MP)}
    s0 = {"pos": [[0.0, 0, 0], [0.01, 0, 0], [1.0, 0, 0]], "vel": np.zeros((3, 3)),
          "mass": [1.0, 0.5, 2.0], "r_acc": [RACC] * 3}
    s1 = {"pos": [[0.01 / 3, 0, 0], [1.0, 0, 0]], "vel": np.zeros((2, 3)),
          "mass": [1.5, 2.0], "r_acc": [RACC] * 2}
    r = reconstruct([Snapshot(0.0, gas, s0), Snapshot(0.1, gas, s1)])
    assert r.sinks[r.sinks["snapshot"] == 1]["sink_id"].tolist() == [1, 3]
    assert r.mergers[["sink_id", "into", "flagged"]].values.tolist() == [[2, 1, False]]
    b = r.budget.set_index("sink_id")
    assert b.loc[1, "absorbed"] == pytest.approx(0.5) and b.loc[1, "n_expected"] == 0


# ------------------------------------------- streamed assignment (issue #16)
def crowded_interval(n_gas=50_000, n_sinks=12, n_acc=8_000, seed=3, dt=0.25):
    """Two snapshots of a crowded interval, as a sparse cadence gives: ``n_acc``
    of ``n_gas`` gas particles flagged accreted (frozen where they were taken,
    as in Phantom dumps) within 0.8 r_acc of one of ``n_sinks`` sinks on
    straight lines in a 0.02 pc clump, so that accretion radii overlap; each
    sink's mass grows by 95 % of what it took."""
    rng = np.random.default_rng(seed)
    n = int(n_gas)
    x0 = rng.normal(0.0, 0.02, (n_sinks, 3))
    v = rng.normal(0.0, 0.3, (n_sinks, 3))
    pos = rng.uniform(-1.0, 1.0, (n, 3))
    owner = rng.integers(0, n_sinks, n_acc)
    t = rng.uniform(0.0, dt, n_acc)
    d = rng.normal(size=(n_acc, 3))
    r = 0.8 * RACC * rng.random(n_acc) ** (1 / 3)
    pos[:n_acc] = x0[owner] + v[owner] * t[:, None] + (r / np.linalg.norm(d, axis=1))[:, None] * d
    vel = rng.normal(0.0, 0.2, (n, 3))
    rho = np.exp(rng.normal(0.0, 1.0, n))
    snaps = []
    for k, tk in enumerate((0.0, dt)):
        acc = np.zeros(n, bool)
        if k:
            acc[:n_acc] = True
        # the budgets are 5 % short of what was taken: the assignment must choose
        m = 1.0 + (MP * np.rint(0.95 * np.bincount(owner, minlength=n_sinks)) if k else 0.0)
        gas = {"id": np.arange(1, n + 1), "pos": pos, "vel": vel, "mass": np.full(n, MP),
               "rho": rho, "accreted": acc}
        sinks = {"pos": x0 + v * tk, "vel": v.copy(), "mass": np.full(n_sinks, 1.0) * m,
                 "r_acc": np.full(n_sinks, RACC), "t_form": np.full(n_sinks, -0.1)}
        snaps.append(Snapshot(tk, gas, sinks))
    return snaps


def _random_problem(rng, n, m):
    deg = np.minimum(rng.integers(0, 4, n), m)       # 0-3 candidate sinks per particle
    ei = np.repeat(np.arange(n), deg)
    ej = np.concatenate([np.sort(rng.choice(m, k, replace=False)) for k in deg]
                        ).astype(np.int64) if deg.sum() else np.zeros(0, np.int64)
    cost = rng.normal(0.0, 1.0, len(ei))
    per_sink = np.bincount(ej, minlength=m)
    cap = rng.integers(0, 12, m)
    roomy = rng.random(m) < 0.2
    cap[roomy] = per_sink[roomy]                     # room for every candidate
    return ei, ej, cost, np.minimum(cap, per_sink)


def test_capacitated_assignment_is_the_dense_slot_assignment():
    """The streamed assignment finds the optimum of the dense slot matrix
    (`linear_sum_assignment`, the method before): on random problems with
    more particles than slots, fewer, empty sinks and sinks with room to spare."""
    rng = np.random.default_rng(16)
    for trial in range(60):
        n, m = int(rng.integers(1, 120)), int(rng.integers(1, 9))
        ei, ej, cost, cap = _random_problem(rng, n, m)
        got = capacitated_assignment(ei, ej, cost, cap, n)
        ref = slot_assignment_dense(ei, ej, cost, cap, n)
        assert np.array_equal(got, ref), trial
        assert np.all(np.bincount(got[got >= 0], minlength=m) <= cap)
    # nothing to assign
    z = np.zeros(0, np.int64)
    assert np.array_equal(capacitated_assignment(z, z, np.zeros(0), np.zeros(3, int), 4),
                          np.full(4, -1))


def _same_reconstruction(r1, r2):
    a1, a2 = r1.accretion, r2.accretion
    for c in ("gas_id", "sink_id", "n_candidates", "vanished"):
        assert np.array_equal(a1[c].to_numpy(), a2[c].to_numpy()), c
    for c in ("d_over_racc", "confidence", "mass"):
        np.testing.assert_allclose(a1[c].to_numpy(), a2[c].to_numpy(), rtol=1e-12, atol=0)
    np.testing.assert_allclose(r1.budget["m_assigned"].to_numpy(float),
                               r2.budget["m_assigned"].to_numpy(float), rtol=1e-12)
    assert r1.formation[["sink_id", "protosink_id"]].equals(
        r2.formation[["sink_id", "protosink_id"]])


@pytest.mark.parametrize("case", ["synthetic", "crowded", "phantom_sparse"])
def test_streamed_reconstruction_same_as_dense_assignment(case, monkeypatch, request):
    """The whole reconstruction with the streamed assignment gives the same
    accretion table as with the dense slot assignment it replaces: the
    synthetic series, a crowded interval (a quarter of the particles within
    two radii, budgets 5 % short) and the shared Phantom run at a sparse
    cadence (dumps 74 and 80, 0.14 Myr apart: 2,600 particles, 49 sinks; the
    dense matrix makes it the slow one).  benchmarks/bench_reconstruction.py
    --phantom compares the whole run at 0.05 and 0.24 Myr with the code
    before."""
    import clustertrace.reconstruct as rc
    if case == "synthetic":
        series = make_series(seed=2, nsnap=5, n=600)[0]
    elif case == "crowded":
        series = crowded_interval(n_gas=4000, n_sinks=8, n_acc=1500)
    else:
        series = request.getfixturevalue("cluster")
        series = [series[i] for i in (-4, -1)]             # dumps 74 and 80
    streamed = rc.reconstruct(series)
    monkeypatch.setattr(rc, "capacitated_assignment", slot_assignment_dense)
    dense = rc.reconstruct(series)
    _same_reconstruction(streamed, dense)
    acc = streamed.accretion
    assert (acc["sink_id"] >= 0).mean() > 0.5
    if case != "synthetic":
        assert (acc["n_candidates"] >= 2).mean() > 0.1      # ambiguous particles to decide


def test_streamed_blocks_do_not_change_the_answer(monkeypatch):
    """Blocks of one particle, or of all, give the same assignment."""
    import clustertrace.reconstruct as rc
    series = crowded_interval(n_gas=3000, n_sinks=6, n_acc=600, seed=5)
    ref = rc.reconstruct(series)
    for block in (1, 1 << 24):
        monkeypatch.setattr(rc, "_PAIR_BLOCK", block)
        monkeypatch.setattr(rc, "_RULE_BLOCK", block)
        _same_reconstruction(rc.reconstruct(series), ref)
