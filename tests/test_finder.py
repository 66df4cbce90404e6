"""Known-answer tests of the potential-based cluster finder (thesis 4.1).

All sinks are made here (`clustertrace.synthetic`).  Numbers quoted in the
comments were measured with these seeds; the assertions leave a margin.
"""
import numpy as np
import pytest
import astropy.units as u
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from clustertrace import synthetic as sy
from clustertrace.core import units as cu
from clustertrace.finder import (FinderParameters, _potential_walk, apply_cuts,
                                 find_clusters, find_clusters_snapshot, is_bound,
                                 reference_walk)
from clustertrace.potentials import (enclosed_potential, local_potential,
                                     local_potential_naive, potential_change_data,
                                     potential_change_scatter)
from clustertrace.core.snapshot import Snapshot

PHI_BG = cu.potential_from_cgs(-1e11)      # thesis threshold in code units, -10.46


def precision_recall(labels, truth, tag):
    """Precision and recall of the cluster holding most of component ``tag``."""
    mem = truth == tag
    got = labels[mem]
    got = got[got >= 0]
    if not len(got):
        return 0.0, 0.0, -1
    c = np.bincount(got).argmax()
    found = labels == c
    tp = np.sum(found & mem)
    return tp / found.sum(), tp / mem.sum(), c


def spheres_and_field(separation=6.0, seed=0, field=1500):
    # masses and sizes chosen so that the whole truncated sphere (r < 5 a) lies
    # below the thesis Phi_bg: Plummer potential at 5 a is checked in the test
    spec = [(200, 2000.0, 0.10), (150, 1200.0, 0.06), (120, 1500.0, 0.08)]
    sets = []
    for k, (n, m, a) in enumerate(spec):
        sets.append(sy.plummer_sphere(n, m, a, centre=(k * separation, 0.3 * k, 0), tag=k,
                                      seed=seed + k))
    f = sy.uniform_field(field, 30.0, origin=(-9, -15, -15), sigma_v=1.0, seed=seed + 9)
    return sy.concat(*sets, f), spec


# --------------------------------------------------------------------------
# potentials
# --------------------------------------------------------------------------
def test_local_potential_matches_all_pairs_and_is_zero_when_isolated():
    p = sy.clumpy_population(3000, clump_size=30, a=0.1, spacing=3.0, seed=2)
    pos = np.vstack([p.pos, [[500.0, 500.0, 500.0]]])        # one isolated sink
    mass = np.append(p.mass, 3.0)
    phi = local_potential(pos, mass)
    np.testing.assert_allclose(phi, local_potential_naive(pos, mass), rtol=1e-12, atol=1e-12)
    assert phi[-1] == 0.0
    assert (phi <= 0).all()
    # two sinks 1 pc apart: -G m / (1 + eps) each
    two = local_potential(np.array([[0, 0, 0], [1.0, 0, 0]]), np.array([2.0, 3.0]))
    np.testing.assert_allclose(two, [-cu.G * 3 / 1.05, -cu.G * 2 / 1.05])


def test_enclosed_potential_readings_on_a_shell():
    # 1000 Msun on a thin shell of radius 0.5 pc, no smoothing
    r = np.full(1000, 0.5)
    m = np.ones(1000)
    sph = enclosed_potential(np.array([0.2, 1.0, 3.0]), r, m, 2.0, 0.0, "spherical", "flat")
    # inside the shell: constant -G M / R_shell; outside: -G M / R_k; flat beyond R_out
    np.testing.assert_allclose(sph, -cu.G * 1000 * np.array([1 / 0.5, 1 / 1.0, 1 / 2.0]))
    lit = enclosed_potential(np.array([0.2, 1.0, 3.0]), r, m, 2.0, 0.0, "literal", "flat")
    # printed form: inside the shell -G M / R_k, outside -G M / R_shell (reversed)
    np.testing.assert_allclose(lit, -cu.G * 1000 * np.array([1 / 0.2, 1 / 0.5, 1 / 0.5]))
    none = enclosed_potential(3.0, r, m, 2.0, 0.0, "spherical", "none")
    assert none == 0.0


def test_ratio_test_fails_for_sink_deep_in_another_cluster():
    # sink at the centre of cluster B, 5 pc from the centre of cluster A:
    # its deep local potential is B's, so the ratio test against A must fail
    a = sy.plummer_sphere(200, 2000.0, 0.1, seed=1)
    b = sy.plummer_sphere(200, 2000.0, 0.1, centre=(5, 0, 0), seed=2)
    al = sy.concat(a, b)
    phi = local_potential(al.pos, al.mass)
    k = 200 + np.argmin(phi[200:])                    # deepest sink of B
    com_a = np.average(a.pos, axis=0, weights=a.mass)
    others = np.arange(len(al)) != k
    r_all = np.linalg.norm(al.pos[others] - com_a, axis=1)
    rk = np.linalg.norm(al.pos[k] - com_a)
    ratios = {}
    for form in ("spherical", "literal"):
        pe = enclosed_potential(rk, r_all, al.mass[others], 2.0, 0.05, form, "flat")
        ratios[form] = phi[k] / pe
    # measured: spherical 12.6, literal 1.01
    assert ratios["spherical"] > 2, ratios
    assert ratios["literal"] < 2, ratios


# --------------------------------------------------------------------------
# the walk is exact
# --------------------------------------------------------------------------
@pytest.mark.parametrize("enclosed", ["spherical", "literal"])
@pytest.mark.parametrize("beyond", ["none", "flat"])
def test_fast_walk_equals_reference(enclosed, beyond):
    base = sy.clumpy_population(1200, clump_size=30, a=0.1, spacing=2.0, seed=3)
    # a massive cluster and small deep groups far away exercise the flat branch
    big = sy.plummer_sphere(300, 20000.0, 0.2, centre=(-30, 0, 0), seed=5)
    groups = [sy.plummer_sphere(8, 400.0, 0.03, centre=(-20 + 5 * g, 0, 0), seed=6 + g)
              for g in range(3)]
    al = sy.concat(base, big, *groups)
    prm = FinderParameters(enclosed=enclosed, beyond=beyond)
    ref, phi_ref = reference_walk(al.pos, al.mass, prm)
    fast = _potential_walk(al.pos, al.mass, local_potential(al.pos, al.mass), prm,
                           cKDTree(al.pos))
    assert (ref >= 0).sum() > 300
    np.testing.assert_array_equal(fast, ref)


# --------------------------------------------------------------------------
# known answers
# --------------------------------------------------------------------------
def test_thesis_defaults():
    p = FinderParameters()
    assert (p.phi_bg, p.ratio, p.r_pot_out, p.epsilon, p.min_members) == (-1e11, 2.0, 2.0, 0.05, 6)
    assert p.phi_bg_code == pytest.approx(-10.4594, rel=1e-4)
    q = FinderParameters(phi_bg=-1e11 * u.erg / u.g, r_pot_out=2 * u.pc, epsilon=50 * u.mpc)
    assert q == p


def test_separated_spheres_recovered_field_not_clustered():
    al, spec = spheres_and_field(separation=6.0)
    for n, m, a in spec:            # the whole sphere lies below Phi_bg
        assert sy.plummer_potential(5 * a, m, a) < PHI_BG
    res = find_clusters(al.pos, al.mass, al.vel)
    assert res.n_clusters == 3
    used = set()
    for k in range(3):
        prec, rec, c = precision_recall(res.labels, al.tag, k)
        # measured: precision 1.000 and recall 1.000 for all three spheres
        assert prec > 0.95 and rec > 0.95, (k, prec, rec)
        used.add(c)
        row = res.table.loc[res.table.cluster == c].iloc[0]
        assert row.n_members == np.sum(res.labels == c)
        assert row.mass == pytest.approx(al.mass[res.labels == c].sum())
    assert len(used) == 3
    field = al.tag == -1
    # measured: 0 of 1500 field sinks clustered
    assert np.mean(res.labels[field] >= 0) < 0.01
    # labels follow the seeding order: cluster 0 holds the deepest sink
    assert res.labels[np.argmin(res.local_potential)] == 0
    assert res.table.attrs["units"]["mass"] == "Msun"
    assert res.bound_checked


def test_literal_reading_merges_or_shreds_separated_spheres():
    al, _ = spheres_and_field(separation=6.0)
    res = find_clusters(al.pos, al.mass, al.vel, enclosed="literal", beyond="flat")
    recalls = [precision_recall(res.labels, al.tag, k)[1] for k in range(3)]
    # measured: no cluster survives (mixed clusters are unbound): recall 0, 0, 0
    assert max(recalls) < 0.5, recalls


def test_close_spheres_are_separated_but_merge_in_literal_reading():
    # 3000 and 1500 Msun spheres 1.5 pc apart, inside R_pot_out = 2 pc
    a = sy.plummer_sphere(200, 3000.0, 0.1, tag=0, seed=11)
    b = sy.plummer_sphere(100, 1500.0, 0.06, centre=(1.5, 0, 0), tag=1, seed=12)
    al = sy.concat(a, b)
    res = find_clusters(al.pos, al.mass, al.vel)
    pr = [precision_recall(res.labels, al.tag, k) for k in range(2)]
    # measured: precision 1.00, 1.00; recall 1.00, 1.00
    assert pr[0][2] != pr[1][2]
    for prec, rec, _ in pr:
        assert prec > 0.95 and rec > 0.95, pr
    lit = find_clusters(al.pos, al.mass, al.vel, enclosed="literal")
    # measured literal: one cluster of all 300 sinks (precision 0.667 / 0.333)
    assert lit.n_clusters == 1 and np.all(lit.labels == 0)


def test_flat_continuation_lets_a_massive_cluster_capture_far_groups():
    big = sy.plummer_sphere(400, 20000.0, 0.2, tag=0, seed=1)
    groups = [sy.plummer_sphere(8, 400.0, 0.03, centre=(10 + 5 * g, 0, 0), tag=g + 1,
                                seed=10 + g) for g in range(4)]
    al = sy.concat(big, *groups)
    flat = find_clusters(al.pos, al.mass, al.vel, beyond="flat")
    none = find_clusters(al.pos, al.mass, al.vel)
    c_big = flat.labels[np.flatnonzero(al.tag == 0)[0]]
    captured = [np.mean(flat.labels[al.tag == g] == c_big) for g in range(1, 5)]
    # measured: with "flat" all four groups (10-25 pc away) lose their deep
    # sinks to the big cluster; with "none" two stay clusters of their own
    # (the other two have fewer than 6 sinks below Phi_bg)
    assert min(captured) > 0.5, captured
    c_big = none.labels[np.flatnonzero(al.tag == 0)[0]]
    assert all(np.all(none.labels[al.tag == g] != c_big) for g in range(1, 5))
    assert none.n_clusters >= 2


def filament_and_sphere(radius, seed=3):
    sph = sy.plummer_sphere(200, 2000.0, 0.1, tag=0, seed=1)
    r_half = 1.305 * 0.1
    n_half = 100 / (4 / 3 * np.pi * r_half ** 3)      # sphere's half-mass number density
    length = 20.0
    n = int(n_half * np.pi * radius ** 2 * length)
    fil = sy.filament(n, length, radius, mass=10.0, sigma_v=float(np.std(sph.vel[:, 0])),
                      centre=(0, 10, 0), seed=seed)
    return sy.concat(sph, fil)


def test_filament_with_sphere_density_is_not_a_cluster():
    al = filament_and_sphere(0.05)          # 1687 sinks, 20 pc long
    res = find_clusters(al.pos, al.mass, al.vel)
    fil = al.tag == -1
    prec, rec, _ = precision_recall(res.labels, al.tag, 0)
    # measured: filament 0.0 % clustered; sphere precision = recall = 1.0
    assert np.mean(res.labels[fil] >= 0) < 0.05
    assert prec > 0.95 and rec > 0.95
    # HDBSCAN, for contrast, takes the whole filament as one cluster
    hd = find_clusters(al.pos, al.mass, al.vel, method="hdbscan")
    assert np.bincount(hd.labels[fil][hd.labels[fil] >= 0]).max() > 0.9 * fil.sum()


def test_dense_filament_does_not_become_one_long_cluster():
    al = filament_and_sphere(0.1)           # 6749 sinks, 4 x the line mass
    fil = al.tag == -1
    res = find_clusters(al.pos, al.mass, al.vel)
    labs = res.labels[fil]
    biggest = np.bincount(labs[labs >= 0]).max() / fil.sum()
    extent = max(np.ptp(al.pos[res.labels == c, 0]) for c in np.unique(labs[labs >= 0]))
    # measured: 13 pieces, the largest 10.8 % of the filament and 2.06 pc long
    assert biggest < 0.2 and extent < 2.5 * 2.0 / 2, (biggest, extent)
    lit = find_clusters(al.pos, al.mass, al.vel, enclosed="literal")
    labs = lit.labels[fil]
    # measured literal: largest piece 17.8 % and 3.5 pc long
    assert np.bincount(labs[labs >= 0]).max() / fil.sum() > biggest


def test_alternative_finders_find_separated_spheres_with_same_cuts():
    al, _ = spheres_and_field(separation=6.0)
    for method, kw in [("fof", {"linking_length": 0.2}), ("hdbscan", {})]:
        res = find_clusters(al.pos, al.mass, al.vel, method=method, **kw)
        for k in range(3):
            prec, rec, _ = precision_recall(res.labels, al.tag, k)
            # measured fof (b = 0.2 pc): precision 1.0, recall 0.99-1.0;
            # hdbscan: precision 0.94-0.95 (field sinks near spheres), recall 1.0
            assert prec > 0.9 and rec > 0.95, (method, k, prec, rec)
        assert res.parameters["min_members"] == 6
        assert (res.table.n_members >= 6).all()


def test_cuts_remove_small_and_unbound_clusters():
    tight = sy.plummer_sphere(5, 500.0, 0.02, seed=1)               # 5 < 6 sinks
    hot = sy.plummer_sphere(60, 1500.0, 0.05, centre=(8, 0, 0), seed=2)
    hot.vel *= 3.0                                                  # T/|W| ~ 4.5
    ok = sy.plummer_sphere(60, 1500.0, 0.05, centre=(-8, 0, 0), seed=3)
    al = sy.concat(tight, hot, ok)
    assert not is_bound(hot.pos, hot.vel, hot.mass)[0]
    for method in ("potential", "fof", "hdbscan"):
        kw = {"linking_length": 0.1} if method == "fof" else {}
        res = find_clusters(al.pos, al.mass, al.vel, method=method, **kw)
        assert res.n_clusters == 1, method
        assert set(np.flatnonzero(res.labels >= 0)) <= set(range(65, 125))
        kept = find_clusters(al.pos, al.mass, al.vel, method=method, check_bound=False, **kw)
        assert kept.n_clusters == 2, method
    # without velocities the boundness cut cannot be applied
    nov = find_clusters(al.pos, al.mass)
    assert not nov.bound_checked and nov.n_clusters == 2
    assert nov.table.vx.isna().all()


def test_apply_cuts_renumbers_in_order():
    pos = np.random.default_rng(0).normal(size=(30, 3))
    labels = np.array([5] * 10 + [2] * 3 + [9] * 7 + [-1] * 10)
    out, _ = apply_cuts(labels, pos, np.ones(30), None, min_members=6)
    # raw labels 5 and 9 survive and become 0 and 1 (order kept); 2 is too small
    assert set(out[:10]) == {0} and set(out[10:13]) == {-1} and set(out[13:20]) == {1}


# --------------------------------------------------------------------------
# invariance
# --------------------------------------------------------------------------
def _partition(labels):
    return {frozenset(np.flatnonzero(labels == c)) for c in np.unique(labels[labels >= 0])}


def test_invariance_permutation_translation_rotation_units():
    al, _ = spheres_and_field(separation=5.0, seed=4)
    base = find_clusters(al.pos, al.mass, al.vel)
    assert base.n_clusters == 3
    n = len(al)
    perm = np.random.default_rng(1).permutation(n)
    res = find_clusters(al.pos[perm], al.mass[perm], al.vel[perm])
    back = np.empty(n, int)
    back[perm] = res.labels
    np.testing.assert_array_equal(back, base.labels)          # same labels, not just partition
    shifted = find_clusters(al.pos + [123.4, -56.7, 8.9], al.mass, al.vel + [3, 0, 1])
    assert _partition(shifted.labels) == _partition(base.labels)
    rot = Rotation.from_euler("zyx", [30, 50, -20], degrees=True).as_matrix()
    rotated = find_clusters(al.pos @ rot.T, al.mass, al.vel @ rot.T)
    assert _partition(rotated.labels) == _partition(base.labels)
    inunits = find_clusters((al.pos * u.pc).to(u.km), (al.mass * u.Msun).to(u.kg),
                            (al.vel * u.pc / u.Myr).to(u.km / u.s),
                            r_pot_out=(2 * u.pc).to(u.au), epsilon=(0.05 * u.pc).to(u.au),
                            phi_bg=(-1e11 * u.cm ** 2 / u.s ** 2).to(u.km ** 2 / u.s ** 2))
    assert _partition(inunits.labels) == _partition(base.labels)
    np.testing.assert_allclose(inunits.table.mass, base.table.mass, rtol=1e-10)


# --------------------------------------------------------------------------
# interface
# --------------------------------------------------------------------------
def test_snapshot_input():
    al, _ = spheres_and_field()
    snap = Snapshot(1.0, sinks=al.sinks())
    a = find_clusters(snap)
    b = find_clusters_snapshot(snap)
    c = find_clusters(al.pos, al.mass, al.vel)
    np.testing.assert_array_equal(a.labels, c.labels)
    np.testing.assert_array_equal(b.labels, c.labels)
    with pytest.raises(ValueError, match="omit"):
        find_clusters(snap, al.mass)


@pytest.mark.parametrize("args, match", [
    ((np.zeros((5, 2)), np.ones(5)), "positions: expected an array of shape \\(N, 3\\)"),
    ((np.zeros((5, 3)), np.ones(4)), "masses: expected 5 values"),
    ((np.zeros((5, 3)), -np.ones(5)), "masses: expected positive"),
    ((np.full((5, 3), np.nan), np.ones(5)), "positions: expected finite"),
    ((np.zeros((5, 3)), np.ones(5), np.zeros((4, 3))), "velocities: expected 5 rows"),
])
def test_bad_input_names_the_argument(args, match):
    with pytest.raises(ValueError, match=match):
        find_clusters(*args)


def test_bad_parameters():
    with pytest.raises(ValueError, match="ratio"):
        FinderParameters(ratio=-1)
    with pytest.raises(ValueError, match="enclosed"):
        FinderParameters(enclosed="other")
    with pytest.raises(u.UnitConversionError, match="r_pot_out"):
        FinderParameters(r_pot_out=2 * u.s)
    with pytest.raises(ValueError, match="method"):
        find_clusters(np.zeros((3, 3)), np.ones(3), method="kmeans")
    with pytest.raises(TypeError, match="unknown"):
        find_clusters(np.zeros((3, 3)), np.ones(3), phibg=3)


def test_empty_and_tiny_inputs():
    for n in (0, 1, 2):
        res = find_clusters(np.zeros((n, 3)) + np.arange(n)[:, None], np.ones(n))
        assert res.n_clusters == 0 and len(res.labels) == n


# --------------------------------------------------------------------------
# Fig. 4.1 data
# --------------------------------------------------------------------------
def test_potential_change_data_separates_virialised_from_static():
    # a virialised sphere evolved with N-body plus a static sparse group
    sph = sy.plummer_sphere(80, 1000.0, 0.1, seed=2)
    ts, P, V = sy.nbody_leapfrog(sph.pos, sph.vel, sph.mass, t_end=0.2, dt=2e-3,
                                 softening=0.01, n_out=5)
    sparse = sy.uniform_field(60, 6.0, origin=(20, 0, 0), mass=1.0, seed=3)
    snaps = [Snapshot(t, sinks={"id": np.arange(140), "pos": np.vstack([P[k], sparse.pos]),
                                "mass": np.concatenate([sph.mass, sparse.mass])})
             for k, t in enumerate(ts)]
    df = potential_change_data(snaps)
    static = df[df.sink >= 80]
    assert len(static) and np.allclose(static.ratio, 1.0)
    assert (df.phi_mean_cgs < 0).all() and set(df.snapshot) == {0, 1, 2, 3}
    moving = df[df.sink < 80]
    assert np.std(np.log(moving.ratio)) > 0.01
    sc = potential_change_scatter(df, bins=np.array([1e7, 1e10, 1e13]))
    # deep (virialised) bin scatters; shallow (static) bin does not
    assert sc.scatter.iloc[1] > 0.01 and sc.scatter.iloc[0] < 1e-9
    assert sc.n.sum() == len(df)
