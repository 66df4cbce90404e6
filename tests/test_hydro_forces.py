"""SPH forces (refsolver.sph_forces) and the equation of state.

Reference: an all-pairs numpy implementation of the same equations
(thesis eqs. 2.23, 2.24-2.25 with the standard mu_ij, 2.28, 2.42 plus the
viscous heating; signal speed and div v as documented in docs/solver.md).
"""
import numpy as np
import pytest
from scipy.spatial import cKDTree

import refsolver
from refsolver.hydro import BETA_SIG, equation_of_state, sph_forces


def dwdr(r, h):
    q = r / h
    df = np.where(q < 1, -3 * q + 2.25 * q**2, np.where(q < 2, -0.75 * (2 - q) ** 2, 0.0))
    return df / (np.pi * h**4)


def brute_forces(x, m, v, h, rho, om, P, cs, alpha=1.0, beta=2.0, beta_sig=BETA_SIG):
    """acc, du/dt, vsig, div v by all-pairs numpy sums (N^2 memory)."""
    dx = x[:, None, :] - x[None, :, :]
    r = np.sqrt(np.einsum("ijk,ijk->ij", dx, dx))
    hi, hj = h[:, None], h[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        rhat = np.where(r[..., None] > 0, dx / r[..., None], 0.0)
    Fi, Fj = dwdr(r, hi), dwdr(r, hj)
    A = P / (om * rho**2)
    dv = v[:, None, :] - v[None, :, :]
    vdr = np.einsum("ijk,ijk->ij", dv, dx)
    hb = 0.5 * (hi + hj)
    mu = hb * vdr / (r**2 + 0.01 * hb**2)
    cb = 0.5 * (cs[:, None] + cs[None, :])
    rb = 0.5 * (rho[:, None] + rho[None, :])
    Pi = np.where(vdr < 0, (-alpha * cb * mu + beta * mu**2) / rb, 0.0)
    Fb = 0.5 * (Fi + Fj)
    mj = m[None, :]
    acc = -np.einsum("ij,ijk->ik", mj * (A[:, None] * Fi + A[None, :] * Fj + Pi * Fb), rhat)
    vr = np.einsum("ijk,ijk->ij", dv, rhat)
    S = np.sum(mj * Fi * vr, axis=1)
    dudt = A * S + 0.5 * np.sum(mj * Pi * Fb * vr, axis=1)
    divv = -S / (om * rho)
    inside = r < 2 * np.maximum(hi, hj)
    vsig = np.where(inside, cs[:, None] + cs[None, :] - beta_sig * np.minimum(0, vr),
                    -np.inf).max(axis=1)
    return acc, dudt, vsig, divv, inside


@pytest.fixture(scope="module")
def random_gas():
    """300 particles with unrelated random inputs: h varies by a factor 2.3
    so that many pairs lie inside only one of the two kernels."""
    rng = np.random.default_rng(7)
    n = 300
    x = rng.random((n, 3))
    m = (0.5 + rng.random(n)) / n
    rho, h, om, _ = refsolver.sph_density(x, m, 0.1)
    h = h * (0.6 + 0.8 * rng.random(n))
    rho = rho * (0.5 + rng.random(n))
    om = 0.7 + 0.5 * rng.random(n)
    P = rng.random(n)
    cs = 0.2 + rng.random(n)
    v = rng.normal(size=(n, 3))
    return x, m, v, h, rho, om, P, cs


def test_matches_brute_force(random_gas):
    x, m, v, h, rho, om, P, cs = random_gas
    got = sph_forces(x, m, v, h, rho, om, P, cs, alpha=1.0, beta=2.0)
    *ref, inside = brute_forces(x, m, v, h, rho, om, P, cs)
    r = np.linalg.norm(x[:, None] - x[None], axis=-1)
    one_sided = inside & (r >= 2 * np.minimum(h[:, None], h[None, :]))
    assert one_sided.sum() > 1000          # the max(h_i, h_j) rule is exercised
    approaching = np.einsum("ijk,ijk->ij", v[:, None] - v[None], x[:, None] - x[None]) < 0
    assert (approaching & inside).sum() > 1000   # and the viscosity
    for name, a, b in zip(("acc", "dudt", "vsig", "divv"), got, ref):
        scale = np.abs(b).max()
        err = np.abs(a - b).max() / scale
        print(f"{name}: max |C - numpy| / max |numpy| = {err:.2e}")
        assert err < 1e-10, name
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12 * scale)


@pytest.mark.parametrize("k", [20, 100])
def test_given_tree_and_subset_match_full(random_gas, k):
    """Subsets up to n/8 derive their neighbours' fields as they are gathered,
    larger ones from the table of every particle: both as the full call."""
    x, m, v, h, rho, om, P, cs = random_gas
    assert 20 * 8 < len(x) < 100 * 8
    full = sph_forces(x, m, v, h, rho, om, P, cs)
    tree = refsolver.Tree(x, m)          # softening is set to h by sph_forces
    rng = np.random.default_rng(3)
    idx = rng.choice(len(x), k, replace=False)
    sub = sph_forces(tree, None, v, h, rho, om, P, cs, active=idx)
    mask = np.zeros(len(x), bool)
    mask[idx] = True
    sub_mask = sph_forces(tree, m, v, h, rho, om, P, cs, active=mask)
    for a, b, c in zip(full, sub, sub_mask):
        np.testing.assert_allclose(b, a[idx], rtol=1e-13, atol=1e-14 * np.abs(a).max())
        np.testing.assert_allclose(c, a[np.sort(idx)], rtol=1e-13,
                                   atol=1e-14 * np.abs(a).max())
    empty = sph_forces(tree, None, v, h, rho, om, P, cs, active=[])
    assert empty[0].shape == (0, 3) and empty[1].shape == (0,)


def uniform_sphere(n, seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1)[:, None]
    x *= rng.random(n)[:, None] ** (1 / 3)
    return x


@pytest.fixture(scope="module")
def sphere_gas():
    """3000 particles in a unit sphere, consistent h/rho/Omega, adiabatic
    gas with a random u and random velocities (many approaching pairs)."""
    n = 3000
    rng = np.random.default_rng(21)
    x = uniform_sphere(n, 22)
    m = (0.5 + rng.random(n)) / n
    rho, h, om, _ = refsolver.sph_density(x, m, 0.1)
    u = 0.5 + rng.random(n)
    P, cs = equation_of_state(rho, u, eos="adiabatic", gamma=5 / 3)
    v = rng.normal(size=(n, 3))
    return x, m, v, h, rho, om, P, cs


def test_momentum_conserved(sphere_gas):
    x, m, v, h, rho, om, P, cs = sphere_gas
    acc, _, _, _ = sph_forces(x, m, v, h, rho, om, P, cs)
    rel = np.abs((m[:, None] * acc).sum(0)).max() / np.sum(m * np.linalg.norm(acc, axis=1))
    print("|sum m a| / sum m |a| =", rel)
    assert rel < 1e-13


def test_energy_conserved_with_viscosity(sphere_gas):
    x, m, v, h, rho, om, P, cs = sphere_gas
    acc, dudt, _, _ = sph_forces(x, m, v, h, rho, om, P, cs, alpha=1.0, beta=2.0)
    acc0, dudt0, _, _ = sph_forces(x, m, v, h, rho, om, P, cs, alpha=0.0, beta=0.0)
    heat = dudt - dudt0
    assert np.sum(m * heat) > 0.05 * np.sum(m * np.abs(dudt))   # viscosity matters here
    terms = m * (np.einsum("ij,ij->i", v, acc) + dudt)
    rel = abs(terms.sum()) / np.sum(m * (np.abs(np.einsum("ij,ij->i", v, acc)) + np.abs(dudt)))
    print("dE/dt relative to sum m (|v.a| + |du/dt|):", rel)
    assert rel < 1e-12
    # without viscosity too (pressure and pdV work alone balance)
    terms0 = m * (np.einsum("ij,ij->i", v, acc0) + dudt0)
    assert abs(terms0.sum()) < 1e-12 * np.sum(np.abs(terms0))


def test_uniform_pressure_lattice_has_no_force():
    """Open cubic lattice, uniform P: particles whose every possible
    neighbour (within 2 max h) has the bulk h, rho, Omega feel no force;
    the lattice's faces are pushed outwards."""
    a, k = 0.1, 20
    g = (np.arange(k) + 0.5) * a
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    n = len(x)
    m = np.full(n, a**3)
    rho, h, om, _ = refsolver.sph_density(x, m, 1.2 * a, tol=1e-12)
    P = np.full(n, 2.5)
    acc, dudt, _, divv = sph_forces(x, m, np.zeros((n, 3)), h, rho, om, P, np.ones(n))
    hb = np.median(h)
    bulk = np.abs(h / hb - 1) < 1e-9
    kd = cKDTree(x)
    clean = np.array([bulk[js].all() for js in kd.query_ball_point(x, 2 * h.max())])
    assert clean.sum() >= 27
    scale = P[0] / (rho[clean].mean() * hb)
    rel = np.linalg.norm(acc[clean], axis=1).max() / scale
    edge = np.linalg.norm(acc[~bulk], axis=1).max() / scale
    print("clean interior |a| / (P/(rho h)) =", rel, " edge particles:", edge)
    assert rel < 1e-12
    assert edge > 1e-2                      # a pressure jump at the faces
    assert np.all(dudt == 0) and np.all(divv == 0)   # at rest


def test_viscosity_only_for_approaching_pairs(sphere_gas):
    x, m, _, h, rho, om, P, cs = sphere_gas
    res = {}
    for c in (+0.8, -0.8):                     # Hubble-like expansion / collapse
        v = c * x
        on = sph_forces(x, m, v, h, rho, om, P, cs, alpha=1.0, beta=2.0)
        off = sph_forces(x, m, v, h, rho, om, P, cs, alpha=0.0, beta=0.0)
        res[c] = on
        if c > 0:                              # every pair recedes: no viscosity at all
            np.testing.assert_array_equal(on[0], off[0])
            np.testing.assert_array_equal(on[1], off[1])
        else:                                  # every pair approaches: heating everywhere
            assert np.all(on[1] - off[1] > 0)
            assert np.abs(on[0] - off[0]).max() > 1e-3 * np.abs(off[0]).max()
    # signal speed: receding pairs give c_i + c_j only (self term 2 c_i
    # included); approaching pairs add beta_sig |v_ij . rhat_ij|
    vs_out, vs_in = res[0.8][2], res[-0.8][2]
    assert np.all(vs_out >= 2 * cs) and np.all(vs_out <= cs + cs.max() + 1e-12)
    assert np.all(vs_in >= vs_out) and np.mean(vs_in > vs_out) > 0.9


def test_divv_of_linear_field(sphere_gas):
    """v = c x: div v = 3c.  With rho and Omega at the same h this is an
    identity of the kernel sums (sum_j m_j r_ij dW/dr = -3 rho Omega), so it
    holds to round-off for every particle, surface included."""
    x, m, _, h, rho, om, P, cs = sphere_gas
    c = 0.37
    _, _, _, divv = sph_forces(x, m, c * x + 5.0, h, rho, om, P, cs)
    inner = np.linalg.norm(x, axis=1) < 0.7
    err_in = np.abs(divv[inner] / (3 * c) - 1).max()
    err_all = np.abs(divv / (3 * c) - 1).max()
    print("div v: max rel error interior", err_in, "all", err_all)
    assert err_in < 1e-2
    assert err_all < 1e-9


def test_equation_of_state():
    rho = np.array([0.5, 1.0, 4.0])
    u = np.array([2.0, 3.0, 0.0])
    P, cs = equation_of_state(rho, u, eos="adiabatic", gamma=5 / 3)
    np.testing.assert_allclose(P, (2 / 3) * rho * u, rtol=1e-15)
    np.testing.assert_allclose(cs, np.sqrt(5 / 3 * P / rho), rtol=1e-15)
    P, cs = equation_of_state(rho, u, eos="isothermal", cs_iso=0.3)
    np.testing.assert_allclose(P, 0.09 * rho, rtol=1e-15)
    np.testing.assert_array_equal(cs, 0.3)
    with pytest.raises(ValueError, match="eos"):
        equation_of_state(rho, u, eos="polytropic")
    with pytest.raises(ValueError, match="gamma"):
        equation_of_state(rho, u, eos="adiabatic", gamma=1.0)
    with pytest.raises(ValueError, match="u:"):
        equation_of_state(rho, -u - 1, eos="adiabatic")


def test_density_active_subset():
    rng = np.random.default_rng(4)
    x = rng.random((3000, 3))
    m = np.full(3000, 1 / 3000)
    full = refsolver.sph_density(x, m, 0.06, tol=1e-10)
    idx = rng.choice(3000, 200, replace=False)
    sub = refsolver.sph_density(x, m, 0.06, tol=1e-10, active=idx)
    for a, b in zip(full, sub):
        np.testing.assert_allclose(b, a[idx], rtol=1e-9)   # same iteration per particle
    with pytest.raises(ValueError, match="distinct"):
        refsolver.sph_density(x, m, 0.06, active=[1, 1])
    with pytest.raises(ValueError, match=r"\[0, 3000\)"):
        refsolver.sph_density(x, m, 0.06, active=[3000])


def test_errors(random_gas):
    x, m, v, h, rho, om, P, cs = random_gas
    with pytest.raises(ValueError, match="vel"):
        sph_forces(x, m, v[:-1], h, rho, om, P, cs)
    with pytest.raises(ValueError, match="active"):
        sph_forces(x, m, v, h, rho, om, P, cs, active=np.ones(5, bool))
    with pytest.raises(refsolver.RefsolverError, match="rs_sph_forces"):
        sph_forces(x, m, v, h, -rho, om, P, cs)
    with pytest.raises(refsolver.RefsolverError, match="rs_sph_forces"):
        sph_forces(x, m, v, h, rho, om, P, cs, alpha=-1.0)
    bad = P.copy()
    bad[3] = np.nan
    with pytest.raises(refsolver.RefsolverError, match="rs_sph_forces"):
        sph_forces(x, m, v, h, rho, om, bad, cs)


def test_c_api_requires_tree_h(random_gas):
    """rs_sph_forces prunes with the tree's per-node h_max, so it refuses a
    tree whose softening is not h (the Python wrapper always sets it)."""
    from refsolver._lib import dptr, ffi, lib
    x, m, v, h, rho, om, P, cs = random_gas
    out = np.zeros((len(x), 3))
    args = [dptr(np.ascontiguousarray(a)) for a in (v, h, rho, om, P, cs)]
    stale = refsolver.Tree(x, m, 0.5 * h)
    st = lib.rs_sph_forces(stale._ptr, 0, ffi.NULL, *args, ffi.NULL, 1.0, 2.0, 3.0, dptr(out),
                           ffi.NULL, ffi.NULL, ffi.NULL)
    assert st == lib.RS_EINVAL and np.all(out == 0)
    stale.set_softening(h)
    st = lib.rs_sph_forces(stale._ptr, 0, ffi.NULL, *args, ffi.NULL, 1.0, 2.0, 3.0, dptr(out),
                           ffi.NULL, ffi.NULL, ffi.NULL)
    assert st == 0
    np.testing.assert_allclose(out, sph_forces(x, m, v, h, rho, om, P, cs)[0], rtol=1e-14)
