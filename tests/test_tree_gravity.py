"""Tree gravity (refsolver.tree_gravity / refsolver.Tree) against direct
summation, analytic potentials, and neighbour search against cKDTree.

Accuracy statements (N = 20000, uniform softening h = 0.01, 2000 random
targets): the median and 99th-percentile relative force errors for each
opening angle are asserted below fixed bounds that were measured with margin
(see docs/benchmarks_tree.md for the numbers); the 99th percentile at the
default theta must be < 1e-2.
"""
import numpy as np
import pytest
from scipy.spatial import cKDTree

import refsolver
from refsolver.tree import DEFAULT_THETA

N = 20000


def uniform_sphere(n, rng, R=1.0):
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1)[:, None]
    return R * x * rng.random(n)[:, None] ** (1 / 3)


def plummer_sphere(n, rng, a=1.0, rmax=30.0):
    u = rng.random(n) * (1 - 1e-6) + 1e-6
    r = np.minimum(a / np.sqrt(u ** (-2 / 3) - 1), rmax)
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1)[:, None]
    return x * r[:, None]


def rel_err(acc, ref):
    return np.linalg.norm(acc - ref, axis=1) / np.linalg.norm(ref, axis=1)


@pytest.fixture(scope="module", params=["uniform", "plummer"])
def system(request):
    rng = np.random.default_rng(7 if request.param == "uniform" else 8)
    x = uniform_sphere(N, rng) if request.param == "uniform" else plummer_sphere(N, rng)
    m = np.full(N, 1.0 / N)
    h = np.full(N, 0.01)
    idx = rng.choice(N, 2000, replace=False)
    phi_d, acc_d = refsolver.direct_gravity(x, m, h, targets=x[idx], target_softening=h[idx],
                                            self_index=idx)
    return request.param, x, m, h, idx, phi_d, acc_d


# theta: (bound on median, bound on 99th percentile); measured values are
# about 2-5x below these bounds (uniform / Plummer, N = 2e4).
BOUNDS = {0.3: (2e-4, 1e-3), 0.5: (1e-3, 5e-3), 0.7: (3e-3, 1e-2), 1.0: (1e-2, 5e-2)}


def test_force_error_per_theta(system):
    name, x, m, h, idx, phi_d, acc_d = system
    tree = refsolver.Tree(x, m, h)
    p99s = []
    for theta, (bmed, b99) in BOUNDS.items():
        phi, acc = tree.gravity(theta=theta)
        e = rel_err(acc[idx], acc_d)
        med, p99 = np.median(e), np.percentile(e, 99)
        print(f"{name} theta={theta}: median {med:.2e}  p99 {p99:.2e}")
        assert med < bmed and p99 < b99
        # potential is more accurate than the force
        assert np.percentile(np.abs(phi[idx] - phi_d) / np.abs(phi_d), 99) < p99
        p99s.append(p99)
    assert np.all(np.diff(p99s) > 0), "error must grow with theta"


def test_default_theta_below_1e_2(system):
    name, x, m, h, idx, _, acc_d = system
    _, acc = refsolver.tree_gravity(x, m, h)
    e = rel_err(acc[idx], acc_d)
    assert DEFAULT_THETA >= 0.5
    assert np.percentile(e, 99) < 1e-2


def test_method_direct_is_exact(system):
    _, x, m, h, idx, phi_d, acc_d = system
    phi, acc = refsolver.tree_gravity(x, m, h, targets=x[idx], target_softening=h[idx],
                                      self_index=idx, method="direct")
    np.testing.assert_array_equal(acc, acc_d)
    np.testing.assert_array_equal(phi, phi_d)


def test_explicit_targets_match_self_call(system):
    _, x, m, h, idx, _, _ = system
    tree = refsolver.Tree(x, m, h)
    phi_s, acc_s = tree.gravity(theta=0.5)
    phi_t, acc_t = tree.gravity(x[idx], h[idx], self_index=idx, theta=0.5)
    # different target groups (Morton chunks vs tree nodes): same error level
    e = rel_err(acc_t, acc_s[idx])
    assert np.percentile(e, 99) < 5e-3
    np.testing.assert_allclose(phi_t, phi_s[idx], rtol=1e-3)


def test_uniform_sphere_potential_energy():
    """W = 1/2 sum m phi against -(3/5) G M^2 / R (1 - 1/N) for random points."""
    rng = np.random.default_rng(3)
    n, M, R, G = 50000, 2.0, 1.5, 0.7
    x = uniform_sphere(n, rng, R)
    m = np.full(n, M / n)
    phi, _ = refsolver.tree_gravity(x, m, 1e-4, G=G)
    W = 0.5 * np.sum(m * phi)
    W0 = -0.6 * G * M ** 2 / R * (1 - 1 / n)
    print("W/W0 - 1 =", W / W0 - 1)
    assert abs(W / W0 - 1) < 5e-3


def test_far_field_is_point_mass():
    rng = np.random.default_rng(4)
    x = uniform_sphere(5000, rng, 0.1)
    m = rng.random(5000)
    targets = np.array([[10.0, 0, 0], [0, -20.0, 3.0], [5.0, 5.0, 5.0]])
    phi, acc = refsolver.tree_gravity(x, m, 0.01, targets=targets, G=2.0)
    com = (m[:, None] * x).sum(0) / m.sum()
    d = targets - com
    r = np.linalg.norm(d, axis=1)
    # point mass to the quadrupole order (relative size (0.1/r)^2)
    np.testing.assert_allclose(phi, -2.0 * m.sum() / r, rtol=1e-4)
    assert np.all(rel_err(acc, -2.0 * m.sum() * d / r[:, None] ** 3) < 1e-3)
    # and the multipole expansion through quadrupole agrees with the exact sum
    # to the octupole order, (0.1/r)^3 ~ 1e-6
    phi_d, acc_d = refsolver.direct_gravity(x, m, 0.01, targets=targets, G=2.0)
    assert np.all(rel_err(acc, acc_d) < 1e-5)
    np.testing.assert_allclose(phi, phi_d, rtol=1e-6)


def test_single_precision_far_field_is_translation_and_unit_invariant():
    """The far field is summed in single precision relative to each group's
    centre, in units of the root cube and the total mass (walk.c): moving the
    system 1e4 sizes away, or expressing it in cgs units (lengths x 3.1e18,
    masses x 2e33), changes the result only at float round-off (~1e-7),
    far below the tree error itself (~1e-3)."""
    rng = np.random.default_rng(21)
    n = 20000
    x = plummer_sphere(n, rng)
    m = rng.random(n) / n
    h = np.full(n, 0.02)
    phi, acc = refsolver.tree_gravity(x, m, h)
    phi_s, acc_s = refsolver.tree_gravity(x + 1e4, m, h)
    e_shift = rel_err(acc_s, acc)
    L, M, G = 3.086e18, 1.989e33, 6.674e-8
    phi_c, acc_c = refsolver.tree_gravity(x * L, m * M, h * L, G=G)
    e_units = rel_err(acc_c / (G * M / L ** 2), acc)
    print("shift: median, max", np.median(e_shift), e_shift.max(),
          "cgs: median, max", np.median(e_units), e_units.max())
    assert np.all(np.isfinite(acc_c)) and np.all(np.isfinite(phi_c))
    assert np.median(e_shift) < 1e-6 and e_shift.max() < 1e-5
    assert np.median(e_units) < 1e-6 and e_units.max() < 1e-5
    np.testing.assert_allclose(phi_s, phi, rtol=1e-6)
    np.testing.assert_allclose(phi_c / (G * M / L), phi, rtol=1e-6)


def test_close_source_of_a_wide_group_is_summed_in_double_precision():
    """Targets spread over a large box form one group; a source 1e-4 outside
    the box, next to one target, would lose ~1e-3 of its force in single
    precision (offsets of size 10, separation 1e-4), so the walk keeps such
    entries in double precision: the result equals direct summation."""
    rng = np.random.default_rng(22)
    src = np.vstack([[-1e-4, 0.0, 0.0], 20.0 + rng.random((300, 3))])
    m = np.concatenate([[1.0], np.full(300, 1e-3)])
    targets = np.vstack([[0.0, 0.0, 0.0], 10.0 * rng.random((40, 3))])
    phi, acc = refsolver.tree_gravity(src, m, 0.0, targets=targets, theta=0.5)
    phi_d, acc_d = refsolver.direct_gravity(src, m, 0.0, targets=targets)
    print("close target: rel. error", rel_err(acc[:1], acc_d[:1]))
    assert rel_err(acc[:1], acc_d[:1])[0] < 1e-9
    assert abs(phi[0] / phi_d[0] - 1) < 1e-9


def test_very_distant_targets_keep_their_far_field():
    """Targets 1e13 system sizes away: in single precision (units of the
    root cell) r^-3 is in the float underflow range and loses digits (1e-8
    here without the guard), so entries beyond 1e6 root cells are summed in
    double and the result equals direct summation to round-off."""
    rng = np.random.default_rng(23)
    x = uniform_sphere(3000, rng)
    m = rng.random(3000)
    d = np.array([[1e13, 0.0, 0.0], [1e13, 1.0, 0.0], [1e13, 0.0, 2.0]])
    phi, acc = refsolver.tree_gravity(x, m, 0.01, targets=d)
    phi_d, acc_d = refsolver.direct_gravity(x, m, 0.01, targets=d)
    print("distant targets: rel. errors", rel_err(acc, acc_d), phi / phi_d - 1)
    assert np.all(rel_err(acc, acc_d) < 1e-9)
    np.testing.assert_allclose(phi, phi_d, rtol=1e-9)


def test_variable_softening_and_set_softening():
    rng = np.random.default_rng(5)
    n = 5000
    x = uniform_sphere(n, rng)
    m = rng.random(n) / n
    h = 0.02 + 0.1 * rng.random(n)
    tree = refsolver.Tree(x, m, np.zeros(n))
    tree.set_softening(h)
    phi, acc = tree.gravity(theta=0.3)
    phi_d, acc_d = refsolver.direct_gravity(x, m, h)
    assert np.percentile(rel_err(acc, acc_d), 99) < 1e-3
    assert np.max(np.abs(phi - phi_d) / np.abs(phi_d)) < 1e-3


def test_pairs_straddling_the_kernel_supports():
    """Pairs at r just inside and outside 2 h_i and 2 h_j (h_i != h_j, and
    h = 0 on either side): the near field splits a target's pairs into
    Newtonian ones (r >= 2 max(h_i, h_j)) and softened ones; each side of
    the split must give the direct sum's mean of the two kernel laws."""
    rng = np.random.default_rng(11)
    hi = 0.1
    hs = np.array([0.0, 0.05, 0.1, 0.15])
    r, h = [], []
    for hj in hs:
        for edge in {2 * hi, 2 * hj} - {0.0}:
            for f in (1 - 1e-9, 1 - 1e-3, 1.0, 1 + 1e-3, 1 + 1e-9, 0.5, 1.5):
                r.append(edge * f)
                h.append(hj)
    r, h = np.array(r), np.array(h)
    u = rng.normal(size=(len(r), 3))
    x = np.vstack([np.zeros(3), u / np.linalg.norm(u, axis=1)[:, None] * r[:, None]])
    h = np.concatenate([[hi], h])
    m = 0.5 + rng.random(len(x))
    phi_d, acc_d = refsolver.direct_gravity(x, m, h)
    for theta in (1e-3, DEFAULT_THETA):
        phi, acc = refsolver.tree_gravity(x, m, h, theta=theta)
        np.testing.assert_allclose(acc, acc_d, rtol=1e-12, atol=1e-12 * np.abs(acc_d).max())
        np.testing.assert_allclose(phi, phi_d, rtol=1e-12)
    # the same target with another softening length, through explicit
    # targets (a one-point group: its Newtonian sources are summed in single
    # precision, hence 1e-6; a pair on the wrong side of the split would be
    # off by more than 1e-3 at r = edge / 2 or 1.5 edge)
    for ht in (0.0, 0.07, 0.2):
        t = np.zeros((1, 3))
        phi_d, acc_d = refsolver.direct_gravity(x, m, h, targets=t, target_softening=ht,
                                                self_index=[0])
        phi, acc = refsolver.Tree(x, m, h).gravity(t, ht, self_index=[0])
        np.testing.assert_allclose(acc, acc_d, rtol=1e-6)
        np.testing.assert_allclose(phi, phi_d, rtol=1e-6)


def test_fully_opened_tree_is_the_direct_sum():
    """theta -> 0 opens every node: the tree's near-field pair sums (Newtonian
    and softened parts, variable h with point masses among them, coincident
    pairs) are then the direct sum, to the single-precision rounding of the
    Newtonian particles that are far enough (8e-7 of a term)."""
    rng = np.random.default_rng(12)
    n = 3000
    x = rng.random((n, 3))
    x[10:20] = x[0]                                  # coincident particles
    h = np.where(rng.random(n) < 0.2, 0.0, 0.01 + 0.1 * rng.random(n))
    h[10:15] = 0.0
    m = rng.random(n)
    phi_d, acc_d = refsolver.direct_gravity(x, m, h)
    phi, acc = refsolver.tree_gravity(x, m, h, theta=1e-3)
    assert np.max(rel_err(acc, acc_d)) < 1e-5
    np.testing.assert_allclose(phi, phi_d, rtol=1e-6)


def test_momentum_conservation():
    """Tree forces are not exactly antisymmetric, so sum m a != 0 exactly.

    Asserted: |sum_i m_i a_i| / sum_i m_i |a_i| < 2e-4 at the default theta
    (it falls with theta), and < 1e-13 for method="direct" (round-off).
    """
    rng = np.random.default_rng(6)
    n = 20000
    x = plummer_sphere(n, rng)
    m = rng.random(n) / n
    h = 0.02
    res = {}
    for theta in (0.3, DEFAULT_THETA):
        _, acc = refsolver.tree_gravity(x, m, h, theta=theta)
        res[theta] = np.linalg.norm((m[:, None] * acc).sum(0)) / np.sum(
            m * np.linalg.norm(acc, axis=1))
    _, acc = refsolver.tree_gravity(x[:4000], m[:4000], h, method="direct")
    res_d = np.linalg.norm((m[:4000, None] * acc).sum(0)) / np.sum(
        m[:4000] * np.linalg.norm(acc, axis=1))
    print("momentum residuals", res, res_d)
    assert res[DEFAULT_THETA] < 2e-4
    assert res[0.3] < res[DEFAULT_THETA]
    assert res_d < 1e-13


def test_neighbours_match_ckdtree():
    rng = np.random.default_rng(9)
    n = 20000
    x = rng.random((n, 3))
    tree = refsolver.Tree(x, np.ones(n))
    pts = np.vstack([x[:500], rng.random((500, 3)) * 1.2 - 0.1])
    rad = 0.02 + 0.08 * rng.random(1000)
    off, idx = tree.neighbours(pts, rad)
    kd = cKDTree(x)
    for i in range(len(pts)):
        got = idx[off[i]:off[i + 1]]
        want = np.sort([j for j in kd.query_ball_point(pts[i], rad[i])
                        if np.linalg.norm(x[j] - pts[i]) < rad[i]])
        np.testing.assert_array_equal(got, want)
    assert off[-1] > 10 * len(pts)


def test_errors():
    x = np.zeros((3, 3))
    with pytest.raises(ValueError):
        refsolver.Tree(np.zeros((3, 2)), np.ones(3))
    with pytest.raises(refsolver.RefsolverError):
        refsolver.tree_gravity(x + np.arange(3)[:, None], np.ones(3), theta=0.0)
    with pytest.raises(refsolver.RefsolverError):
        refsolver.tree_gravity(np.full((3, 3), np.nan), np.ones(3))
    with pytest.raises(ValueError):
        refsolver.tree_gravity(x, np.ones(3), method="fmm")


def test_coincident_point_masses_and_tiny_n():
    # single particle: no force; two coincident unsoftened: skipped (no NaN)
    phi, acc = refsolver.tree_gravity(np.zeros((1, 3)), [1.0])
    assert phi[0] == 0 and np.all(acc == 0)
    phi, acc = refsolver.tree_gravity(np.zeros((40, 3)), np.ones(40))
    assert np.all(np.isfinite(acc)) and np.all(acc == 0)
