"""Scale of the cluster finder (issue #16): bounded memory, same results.

The local potential (eq. 4.1), the ratio test of the walk (eq. 4.2) and the
boundness energy were rewritten to reach 1e6 dense sinks.  These tests hold
them to the implementations they replaced, kept here as references:

* ``pair_list_potential``: eq. 4.1 from `cKDTree.query_pairs` (all pairs at
  once), the implementation before the change;
* `clustertrace.potentials.local_potential_naive` (all pairs, O(N^2));
* `clustertrace.finder.reference_walk` (steps 1-8 written plainly, O(N) per
  ratio test) followed by ``reference_cuts`` (step 9 with the all-pairs
  `pdist` energy of the former `_pair_energy`).

Labels must be identical, potentials and virial ratios equal to rtol 1e-12
(the order of the additions differs).  All sinks are made here.
"""
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from clustertrace import synthetic as sy
from clustertrace.core import units as cu
from clustertrace.finder import (FinderParameters, _Clusters, _pair_energy, _potential_walk,
                                 find_clusters, reference_walk)
from clustertrace.potentials import (local_potential, local_potential_naive,
                                     local_potential_sorted, spatial_order)


# --------------------------------------------------------------------------
# references (the code before the change)
# --------------------------------------------------------------------------
def pair_list_potential(pos, mass, r_pot_out=2.0, epsilon=0.05):
    """Eq. 4.1 from all pairs of `query_pairs` at once [(pc/Myr)^2]."""
    pos = np.asarray(pos, float)
    mass = np.asarray(mass, float)
    n = len(pos)
    phi = np.zeros(n)
    if n < 2:
        return phi
    pairs = cKDTree(pos).query_pairs(r_pot_out, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    r2 = np.zeros(len(i))
    for a in range(3):
        d = pos[i, a] - pos[j, a]
        r2 += d * d
    r = np.sqrt(r2)
    keep = r < r_pot_out
    i, j, r = i[keep], j[keep], r[keep]
    w = 1.0 / (r + epsilon)
    phi -= np.bincount(i, weights=w * mass[j], minlength=n)
    phi -= np.bincount(j, weights=w * mass[i], minlength=n)
    return cu.G * phi


def pdist_energy(pos, mass, epsilon):
    """-G sum_{i<j} m_i m_j / sqrt(r^2 + eps^2) over all pairs (`pdist`)."""
    if len(mass) < 2:
        return 0.0
    r2 = pdist(pos, "sqeuclidean")
    iu, ju = np.triu_indices(len(mass), 1)
    return -cu.G * float(np.sum(mass[iu] * mass[ju] / np.sqrt(r2 + epsilon ** 2)))


def reference_cuts(raw, pos, mass, vel, min_members=6, epsilon=0.05):
    """Step 9 with `pdist_energy`: labels 0.. in seeding order and T/|W|."""
    out = np.full(len(raw), -1, np.int64)
    virial = []
    for c in np.unique(raw[raw >= 0]):
        idx = np.flatnonzero(raw == c)
        if len(idx) < min_members:
            continue
        m, v = mass[idx], vel[idx]
        vcom = np.average(v, axis=0, weights=m)
        t = 0.5 * float(np.sum(m * np.sum((v - vcom) ** 2, axis=1)))
        w = pdist_energy(pos[idx], m, epsilon)
        if t + w < 0:
            out[idx] = len(virial)
            virial.append(t / abs(w))
    return out, np.array(virial)


def dense_spheres(per=1000, k=3, field=500, seed=4):
    """k dense Plummer spheres (5000 Msun, a = 0.3-0.5 pc) 8 pc apart + a field."""
    rng = np.random.default_rng(seed)
    sets = [sy.plummer_sphere(per, 5000.0, rng.uniform(0.3, 0.5), centre=(8.0 * c, 0.5 * c, 0.0),
                              tag=c, seed=int(rng.integers(2 ** 31))) for c in range(k)]
    if field:
        sets.append(sy.uniform_field(field, 24.0, origin=(-6.0, -12.0, -12.0), sigma_v=1.0,
                                     seed=int(rng.integers(2 ** 31))))
    return sy.concat(*sets)


@pytest.fixture(scope="module")
def dense():
    return dense_spheres()


@pytest.fixture(scope="module")
def clumpy():
    return sy.clumpy_population(3000, seed=7)


# --------------------------------------------------------------------------
# the local potential (eq. 4.1)
# --------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["dense", "clumpy"])
def test_local_potential_equals_pair_list_and_all_pairs(case, request):
    p = request.getfixturevalue(case)
    ref = pair_list_potential(p.pos, p.mass)
    phi = local_potential(p.pos, p.mass)
    np.testing.assert_allclose(phi, ref, rtol=1e-12, atol=0)
    np.testing.assert_allclose(phi, local_potential_naive(p.pos, p.mass), rtol=1e-12, atol=0)
    assert np.array_equal(phi == 0, ref == 0)


def test_local_potential_exact_at_the_cut_and_for_coincident_sinks():
    # a lattice of spacing 1 and 2/3 pc has pairs at exactly R_pot_out = 2 pc
    # (excluded: R < R_pot_out), and two sinks on top of each other count
    # with 1 / eps
    g = np.arange(8.0)
    lat = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(3)
    for pos in (lat, lat * (2.0 / 3.0) + 50.0):
        m = rng.uniform(1.0, 2.0, len(pos))
        for kw in ({}, {"dense_min": 1}, {"dense_min": 10 ** 9}):
            np.testing.assert_allclose(local_potential_sorted(pos, m, **kw),
                                       pair_list_potential(pos, m), rtol=1e-12, atol=0)
    pos = rng.normal(size=(400, 3)) * 0.2
    pos[200:220] = pos[:20]
    m = rng.uniform(1.0, 2.0, 400)
    np.testing.assert_allclose(local_potential(pos, m), pair_list_potential(pos, m),
                               rtol=1e-12, atol=0)
    assert local_potential(np.zeros((1, 3)), np.ones(1))[0] == 0.0


def test_local_potential_without_cell_keys(dense):
    # sinks spread over more than ~1e6 cells per axis cannot be keyed in
    # int64: every sink is then summed one-sided against a KD-tree, chunked by
    # its exact neighbour count
    far = np.array([[2e6, 0, 0], [0, 2e6, 0], [0, 0, 2e6], [2e6, 2e6, 1.0]])
    pos = np.vstack([dense.pos[:800], far, far[3] + 0.5])
    m = np.append(dense.mass[:800], np.ones(5))
    st = {}
    phi = local_potential_sorted(pos, m, max_pairs=5000, stats=st)
    assert st["n_dense_cells"] == 0 and 0 < st["max_chunk_pairs"] <= 5000
    np.testing.assert_allclose(phi, pair_list_potential(pos, m), rtol=1e-12, atol=0)
    assert (phi[800:803] == 0).all() and phi[803] < 0


@pytest.mark.parametrize("case", ["dense", "clumpy"])
def test_local_potential_independent_of_chunks_and_order(case, request):
    p = request.getfixturevalue(case)
    base = local_potential_sorted(p.pos, p.mass)
    perm = spatial_order(p.pos)
    runs = [dict(max_pairs=1000), dict(max_pairs=97, dense_min=5), dict(dense_min=1),
            dict(dense_min=10 ** 9), dict(max_pairs=5000, dense_min=200)]
    for kw in runs:
        np.testing.assert_allclose(local_potential_sorted(p.pos, p.mass, **kw), base,
                                   rtol=1e-13, atol=0, err_msg=str(kw))
    sphi = np.empty(len(base))
    sphi[perm] = local_potential_sorted(p.pos[perm], p.mass[perm], max_pairs=777)
    np.testing.assert_allclose(sphi, base, rtol=1e-13, atol=0)


def test_local_potential_memory_bound(dense):
    # the largest dense block and the largest sparse chunk hold at most
    # max_pairs pairs; with the default limit the dense spheres make blocks
    # far above the small limits, so the limit is what bounds them
    st = {}
    local_potential_sorted(dense.pos, dense.mass, stats=st)
    assert st["max_block_pairs"] > 20000 and st["n_dense_cells"] > 0
    assert st["n_sparse_sinks"] > 0
    for limit in (20000, 3000, 500):
        st = {}
        local_potential_sorted(dense.pos, dense.mass, max_pairs=limit, stats=st)
        assert 0 < st["max_block_pairs"] <= limit
        assert st["max_chunk_pairs"] <= limit
        assert st["max_pairs"] == limit
    with pytest.raises(ValueError, match="max_pairs"):
        local_potential_sorted(dense.pos, dense.mass, max_pairs=0)


def test_local_potential_peak_memory_is_bounded_by_the_chunk(dense):
    # tracemalloc sees numpy's buffers: the peak is O(N) plus a few arrays of
    # max_pairs; the pair list of the former version (1.4e6 pairs within
    # 2 pc here, 16 bytes each, and its temporaries) peaked at 80 MB
    import tracemalloc
    n = len(dense.mass)
    limit = 1 << 15
    tracemalloc.start()
    try:
        local_potential_sorted(dense.pos, dense.mass, max_pairs=limit)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 40 * limit + 1000 * n, peak          # 1.7 MB measured; bound 4.8 MB


# --------------------------------------------------------------------------
# the whole finder against the references
# --------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["dense", "clumpy"])
def test_labels_identical_to_reference(case, request):
    p = request.getfixturevalue(case)
    res = find_clusters(p.pos, p.mass, p.vel)
    raw, phi = reference_walk(p.pos, p.mass)
    labels, virial = reference_cuts(raw, p.pos, p.mass, p.vel)
    assert res.n_clusters >= 3
    assert np.array_equal(res.labels, labels)
    np.testing.assert_allclose(res.local_potential, phi, rtol=1e-12, atol=0)
    np.testing.assert_allclose(res.table["virial_ratio"], virial, rtol=1e-12)


def test_walk_labels_independent_of_chunks(dense):
    prm = FinderParameters()
    perm = spatial_order(dense.pos)
    spos, smass = dense.pos[perm], dense.mass[perm]
    tree = cKDTree(spos)
    walks = [_potential_walk(spos, smass, local_potential_sorted(spos, smass, **kw), prm, tree,
                             tiebreak=perm) for kw in ({}, {"max_pairs": 300, "dense_min": 3})]
    assert (walks[0] >= 0).sum() > 2500
    assert np.array_equal(walks[0], walks[1])


# --------------------------------------------------------------------------
# the ratio test from bounds (eq. 4.2)
# --------------------------------------------------------------------------
def test_ratio_test_bounds_agree_with_the_exact_sum(dense):
    # grow cluster 0 from the deepest sink of sphere 0, make its bounds, let
    # its centre move on (270 more members, s = 0.04 pc), then set p on both
    # sides of the threshold ratio * Phi_enc for candidates at rk < R_pot_out:
    # a decided test must have the exact result, the bounds must decide 10 %
    # away from the threshold and never at it
    prm = FinderParameters()
    pos, mass = dense.pos, dense.mass
    cl = _Clusters(pos, mass, cKDTree(pos), prm)
    phi = local_potential(pos, mass)
    first = np.flatnonzero(dense.tag == 0)
    order = first[np.argsort(phi[first])]
    c = cl.seed(int(order[0]))
    for i in order[1:30]:
        cl.join(c, int(i))
    b = cl._build_bounds(c)
    for i in order[30:300]:
        cl.join(c, int(i))
    assert cl.bounds[c] is b                     # the cache, hence the bounds, kept
    s = np.linalg.norm(np.array([cl.comx[c], cl.comy[c], cl.comz[c]]) - np.array(b[:3]))
    assert 0.01 < s < cl.delta
    rng = np.random.default_rng(5)
    factors = (0.3, 0.9, 0.999, 1.0, 1.001, 1.1, 3.0)
    decided = dict.fromkeys(factors, 0)
    wrong = n = 0
    for i in rng.choice(order[300:], 200, replace=False):
        i = int(i)
        dx = pos[i] - np.array([cl.comx[c], cl.comy[c], cl.comz[c]])
        rk = float(np.sqrt(dx @ dx))
        if rk >= prm.r_pot_out:
            continue
        n += 1
        pe = cl.enclosed(c, i, rk)
        for f in factors:
            p = prm.ratio * pe * f
            got = cl._decide(b, c, i, rk, p, prm.ratio)
            if got is not None:
                decided[f] += 1
                wrong += got != (p >= prm.ratio * pe)
    assert n > 150 and wrong == 0
    assert decided[0.9] == decided[1.1] == n     # 187 of 187 measured
    assert decided[1.0] == 0


# --------------------------------------------------------------------------
# the boundness energy
# --------------------------------------------------------------------------
def test_pair_energy_equals_all_pairs_for_any_block(dense):
    rng = np.random.default_rng(2)
    for n in (2, 3, 50, 1000):
        pos = dense.pos[rng.choice(len(dense.mass), n, replace=False)]
        m = rng.uniform(0.5, 2.0, n)
        for eps in (0.05, 0.0):
            ref = pdist_energy(pos, m, eps)
            for blk in ((None, 1, 7, 4000) if n < 100 else (None, 999, 50000)):
                st = {}
                w = _pair_energy(pos, m, eps, block=blk, stats=st)
                np.testing.assert_allclose(w, ref, rtol=1e-12)
                assert st["max_block_pairs"] <= (blk or 1 << 17)
    assert _pair_energy(np.zeros((1, 3)), np.ones(1), 0.05) == 0.0
