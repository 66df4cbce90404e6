"""Adaptive gravitational softening: the Price & Monaghan (2007) correction.

The gas self-gravity is softened by the smoothing length h, which follows
the density.  The fixed-h pair forces miss the change of the potential
energy through h, sum_i (dW/dh_i) dh_i/dt; the zeta terms
(`refsolver.gravity.softening_zeta`, `softening_correction`, used by
`refsolver.physics.Physics` when ``gravity.grad_h_softening``) restore it.
Checked here: the closed form of dphi/dh, both terms against all-pairs numpy
sums, the semi-discrete energy identity, momentum and angular momentum, a
subset of targets, and a short collapse whose energy drift falls by more
than an order of magnitude with the correction (docs/solver.md).
"""
import numpy as np
import pytest

import refsolver
from refsolver.gravity import softening_correction, softening_zeta
from refsolver.integrator import Integrator
from refsolver.kernel import kernel_dwdr, soft_dphidh, soft_phi
from refsolver.params import SimParams
from refsolver.physics import Physics
from refsolver.problems import make_problem
from refsolver.state import State

G = SimParams().gravity.G


def test_dphidh_closed_form():
    h = 0.37
    r = np.linspace(0.0, 1.0, 4001)
    eps = 1e-6 * h
    num = (soft_phi(r, h + eps) - soft_phi(r, h - eps)) / (2 * eps)
    np.testing.assert_allclose(soft_dphidh(r, h), num, rtol=0, atol=1e-7 / h ** 2)
    assert soft_dphidh(0.0, h) == pytest.approx(1.4 / h ** 2, rel=1e-15)
    assert np.all(soft_dphidh(r, h) >= 0) and soft_dphidh(2 * h, h) == 0.0
    np.testing.assert_allclose(soft_dphidh(h * (1 - 1e-12), h), 0.3 / h ** 2, rtol=1e-9)


@pytest.fixture(scope="module")
def blob():
    """400 particles with an uneven density (h ratio ~3), SPH h, rho, Omega."""
    rng = np.random.default_rng(11)
    n = 400
    x = rng.normal(size=(n, 3)) * np.where(rng.random(n) < 0.5, 0.3, 0.8)[:, None]
    m = (0.5 + rng.random(n)) / n
    v = rng.normal(size=(n, 3))
    rho, h, omega, _ = refsolver.sph_density(x, m, np.full(n, 0.3), tol=1e-12)
    return x, v, m, h, rho, omega


def _brute_zeta(x, m, h, rho):
    d = x[:, None, :] - x[None, :, :]
    r = np.sqrt((d ** 2).sum(-1))
    s = m[None, :] * soft_dphidh(r, h[:, None])
    np.fill_diagonal(s, 0.0)
    return -h / (3 * rho) * s.sum(1), r, d


def test_zeta_and_correction_match_all_pairs(blob):
    x, v, m, h, rho, omega = blob
    tree = refsolver.Tree(x, m, h)
    zeta = softening_zeta(tree, x, m, h, rho)
    zb, r, d = _brute_zeta(x, m, h, rho)
    np.testing.assert_allclose(zeta, zb, rtol=1e-12)
    assert np.all(zeta < 0)
    acc = softening_correction(tree, v, h, rho, omega, zeta, G)
    with np.errstate(invalid="ignore", divide="ignore"):
        rhat = np.where(r[..., None] > 0, d / r[..., None], 0.0)
    gi = kernel_dwdr(r, h[:, None])           # F(r_ij, h_i)
    gj = kernel_dwdr(r, h[None, :])           # F(r_ij, h_j)
    coef = (zeta / omega)[:, None] * gi + (zeta / omega)[None, :] * gj
    ab = -0.5 * G * (m[None, :, None] * coef[..., None] * rhat).sum(1)
    np.testing.assert_allclose(acc, ab, rtol=1e-10, atol=1e-12 * np.abs(ab).max())


def test_correction_conserves_energy_and_momenta(blob):
    x, v, m, h, rho, omega = blob
    tree = refsolver.Tree(x, m, h)
    zeta = softening_zeta(tree, x, m, h, rho)
    acc = softening_correction(tree, v, h, rho, omega, zeta, G)
    # div v as the physics computes it (grad-h consistent), dh/dt = h div v / 3
    _, _, _, divv = refsolver.sph_forces(tree, None, v, h, rho, omega, np.zeros(len(m)),
                                         np.zeros(len(m)), alpha=0.0, beta=0.0)
    _, r, _ = _brute_zeta(x, m, h, rho)
    s = m[None, :] * soft_dphidh(r, h[:, None])
    np.fill_diagonal(s, 0.0)
    dW_dh = 0.5 * G * m * s.sum(1)            # d(E_pot)/dh_i, E_pot = sum over pairs
    power_h = np.sum(dW_dh * h * divv / 3)    # energy change through h
    power_a = np.sum(m * np.einsum("ij,ij->i", v, acc))
    scale = np.sum(np.abs(m * np.einsum("ij,ij->i", v, acc)))
    print(f"correction power {power_a:.6e}, dE_pot/dh dh/dt {power_h:.6e}")
    assert abs(power_a + power_h) < 1e-12 * scale
    fsum = np.abs((m[:, None] * acc).sum(0)).max()
    tsum = np.abs((m[:, None] * np.cross(x, acc)).sum(0)).max()
    mag = np.sum(m * np.linalg.norm(acc, axis=1))
    assert fsum < 1e-14 * mag and tsum < 1e-14 * mag * np.abs(x).max()


def test_subset_targets_match_full(blob):
    x, v, m, h, rho, omega = blob
    tree = refsolver.Tree(x, m, h)
    zeta = softening_zeta(tree, x, m, h, rho)
    idx = np.arange(3, 400, 7)
    np.testing.assert_array_equal(softening_zeta(tree, x, m, h, rho, idx), zeta[idx])
    full = softening_correction(tree, v, h, rho, omega, zeta, G)
    sub = softening_correction(tree, v, h, rho, omega, zeta, G, active=idx)
    np.testing.assert_allclose(sub, full[idx], rtol=1e-14, atol=1e-16 * np.abs(full).max())


def test_zeta_from_the_density_gather(blob):
    """sph_density(with_zeta=True) gives softening_zeta at the converged h, rho,
    for all particles and for a subset."""
    x, v, m, h, rho, omega = blob
    rho2, h2, om2, _, z = refsolver.sph_density(x, m, h, with_zeta=True)
    tree = refsolver.Tree(x, m, h2)
    np.testing.assert_allclose(z, softening_zeta(tree, x, m, h2, rho2), rtol=1e-13)
    idx = np.arange(5, 300, 11)
    sub = refsolver.sph_density(x, m, 1.02 * h2, with_zeta=True, active=idx)
    hs, rs = h2.copy(), rho2.copy()
    hs[idx], rs[idx] = sub[1], sub[0]           # the subset's own converged values
    np.testing.assert_allclose(sub[4], softening_zeta(tree, x, m, hs, rs, idx),
                               rtol=1e-13)


def test_fused_with_the_hydro_forces(blob, rng):
    """grav_coef folds the correction into the hydro pair loop: acceleration =
    hydro + correction to round-off, du/dt, v_sig and div v unchanged."""
    from refsolver.gravity import softening_coefficient
    x, v, m, h, rho, omega = blob
    tree = refsolver.Tree(x, m, h)
    zeta = softening_zeta(tree, x, m, h, rho)
    P = rng.uniform(0.5, 2.0, len(m)) * rho
    cs = np.sqrt(P / rho)
    hydro = refsolver.sph_forces(tree, None, v, h, rho, omega, P, cs)
    fused = refsolver.sph_forces(tree, None, v, h, rho, omega, P, cs,
                                 grav_coef=softening_coefficient(zeta, omega, G))
    corr = softening_correction(tree, v, h, rho, omega, zeta, G)
    scale = np.abs(hydro[0]).max() + np.abs(corr).max()
    np.testing.assert_allclose(fused[0], hydro[0] + corr, rtol=0, atol=1e-13 * scale)
    for a, b in zip(fused[1:], hydro[1:]):
        np.testing.assert_array_equal(a, b)


def test_physics_adds_the_correction_to_self_gravity(blob):
    x, v, m, h, rho, omega = blob
    st = State(t=0.0, pos=x, vel=v, mass=m, u=0.0, h=h, id=np.arange(len(m)))
    on = Physics(SimParams().updated({"hydro.enabled": False}))
    off = Physics(SimParams().updated({"hydro.enabled": False,
                                      "gravity.grad_h_softening": False}))
    d_on, d_off = on.derivatives(st.copy()), off.derivatives(st.copy())
    tree = refsolver.Tree(x, m, d_on.h)
    zeta = softening_zeta(tree, x, m, d_on.h, d_on.rho)
    corr = softening_correction(tree, v, d_on.h, d_on.rho, d_on.omega, zeta, G)
    np.testing.assert_allclose(d_on.acc - d_off.acc, corr, rtol=1e-9,
                               atol=1e-12 * np.abs(d_off.acc).max())


def _collapse_drift(grad_h):
    """Max |E - E0| / |E0| of a cold uniform sphere (N = 600, global steps)
    over 0.6 free-fall times: pure gravity, softening h(rho) shrinking 2x."""
    prob = make_problem("freefall", 600)
    p = prob.params.updated({"integrator.individual": False,
                             "gravity.grad_h_softening": grad_h})
    phys = Physics(p)
    it = Integrator(phys, p)
    st = prob.state.copy()
    it.initialize(st)
    e0 = phys.energies(st)["total"]
    worst = 0.0
    for k in range(1, 7):
        it.advance(st, 0.1 * k * prob.info["t_ff"])
        worst = max(worst, abs(phys.energies(st)["total"] / e0 - 1))
    return worst


def test_collapse_energy_with_and_without_correction():
    with_c, without = _collapse_drift(True), _collapse_drift(False)
    print(f"cold collapse to 0.6 t_ff, N = 600: max |dE/E0| = {with_c:.2e} with the "
          f"zeta terms, {without:.2e} without")
    assert without > 3e-3           # the missing dW/dh dh/dt term
    assert with_c < without / 10
