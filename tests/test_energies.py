"""Known-answer tests of the energies of thesis 7.7 (clustertrace.energies).

Plummer sphere M = 1000 Msun, a = 1 pc, G in code units (pc, Msun, Myr).
Sampling scatter measured over 20 seeds with N = 2000: E_kin/|E_grav,pair|
0.5001 +- 0.0081; E_grav,pair / (-3 pi G M^2 / 32 a) 0.999 +- 0.014;
E_grav,sph / (-G M^2 / a) 0.995 +- 0.025 (1/sqrt(N) for <1/r>, whose
variance is 1/a^2), so the tolerances below are about 4 sigma.
"""
import numpy as np
import pytest
import astropy.units as u

from clustertrace.core import units as cu
from clustertrace import energies as en
from clustertrace.gravity import system_gravity
from clustertrace.tidal import tidal_forces

from plummer_samples import half_mass_radius, plummer

G = cu.G
M = 1000.0
A = 1.0
W_PLUMMER = -3.0 * np.pi * G * M ** 2 / (32.0 * A)


@pytest.fixture(scope="module")
def virial():
    return plummer(2000, mass=M, a=A, G=G, seed=11)


def test_virialised_plummer_pairwise(virial):
    pos, vel, m = virial
    e_kin = en.kinetic_energy(m, vel)
    e_grav = en.gravitational_energy_pairwise(pos, m)
    assert e_grav < 0 < e_kin
    assert e_kin / abs(e_grav) == pytest.approx(0.5, abs=0.03)
    assert e_grav == pytest.approx(W_PLUMMER, rel=0.06)
    q_kin, q_tid = en.binding_ratios(e_kin, e_grav)
    assert q_kin == q_tid == pytest.approx(e_kin / abs(e_grav))
    # pairwise = 1/2 sum m phi = -G sum_{i<j} m_i m_j / r_ij (brute force on a subset)
    sub = slice(0, 300)
    d = np.linalg.norm(pos[sub, None] - pos[None, sub], axis=2)
    iu = np.triu_indices(300, 1)
    brute = -G * (m[sub, None] * m[None, sub])[iu].dot(1.0 / d[iu])
    assert en.gravitational_energy_pairwise(pos[sub], m[sub]) == pytest.approx(brute, rel=1e-12)


def test_spherical_form_against_analytic():
    # O(N): use 20000 members, sampling error 0.7 %
    pos, _, m = plummer(20000, mass=M, a=A, G=G, seed=4, velocities=False)
    e_sph = en.gravitational_energy_spherical(pos, m)
    assert e_sph == pytest.approx(-G * M ** 2 / A, rel=0.03)
    # explicit formula: -G sum_i m_i M / |x_i - x_com|
    com = (m[:, None] * pos).sum(0) / m.sum()
    assert e_sph == pytest.approx(-G * M * (m / np.linalg.norm(pos - com, axis=1)).sum(),
                                  rel=1e-13)
    ex = en.gravitational_energy_spherical(pos, m, exclude_self=True)
    assert ex / e_sph == pytest.approx(1.0 - 1.0 / 20000, rel=1e-12)
    # softened: finite with a member exactly at the centre of mass
    p2 = np.array([[0.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0]])
    assert en.gravitational_energy_spherical(p2, [1.0, 1.0, 1.0]) == -np.inf
    soft = en.gravitational_energy_spherical(p2, [1.0, 1.0, 1.0], softening=0.1)
    assert soft == pytest.approx(-G * 3.0 * (7.0 / (5 * 0.1) + 2.0), rel=1e-12)


def test_twice_escape_speed_is_unbound(virial):
    pos, _, m = virial
    phi, _ = system_gravity(pos, m)
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=pos.shape)
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    vel = 2.0 * np.sqrt(-2.0 * phi)[:, None] * dirs
    row = en.system_energetics(pos, vel, m, np.zeros((0, 3)), [], r_half=half_mass_radius(A))
    # E_kin = 4 sum m |phi| = 8 |E_grav,pair| (less the tiny COM motion)
    assert row["q_kin_pair"] == pytest.approx(8.0, rel=0.01)
    assert row["q_kin_sph"] > 1 and not row["bound_kin"] and not row["bound_tid"]
    # the virialised sphere is bound in both forms
    pos, vel, m = virial
    ok = en.system_energetics(pos, vel, m, np.zeros((0, 3)), [], r_half=half_mass_radius(A))
    assert ok["bound_kin"] and ok["bound_tid"]
    assert ok["q_kin_pair"] == pytest.approx(0.5, abs=0.03)
    # spherical |E_grav| is 32/(3 pi) = 3.40 times the pairwise one
    assert ok["q_kin_sph"] == pytest.approx(0.5 * 3 * np.pi / 32, rel=0.06)
    assert ok["e_tid_sph"] == 0.0 and ok["e_tid_vec"] == 0.0


def test_kinetic_energy_com_frame_and_units():
    m = np.array([1.0, 3.0])
    v = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    # v_com = -0.5: 1/2 (1 * 1.5^2 + 3 * 0.5^2) = 1.5
    assert en.kinetic_energy(m, v) == pytest.approx(1.5)
    assert en.kinetic_energy(m, v + [100.0, -7.0, 3.0]) == pytest.approx(1.5)
    kms = (v * cu.VELOCITY).to(u.km / u.s)
    assert en.kinetic_energy(m * u.Msun, kms) == pytest.approx(1.5, rel=1e-12)


# --------------------------------------------------------------------------
# tidal energies, eqs. 7.2-7.4
# --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tidal_case():
    pos, vel, m = plummer(2000, mass=M, a=A, G=G, seed=8, rmax=10.0)
    d = np.array([0.3, -1.0, 0.6]) / np.linalg.norm([0.3, -1.0, 0.6])
    return pos, vel, m, d


def test_eq72_vector_form_against_tidal_tensor(tidal_case):
    pos, _, m, d = tidal_case
    D, mp = 200.0, 1.0e5
    te = en.tidal_energy_vector(pos, m, (D * d)[None], [mp])
    com = (m[:, None] * pos).sum(0) / m.sum()
    r = pos - com
    T = G * mp * (3 * np.outer(d, d) - np.eye(3)) / D ** 3
    w = m * np.einsum("ij,ij->i", r, r @ T.T)
    # measured: 1.4e-4 and 1.3e-3 relative at a/D = 0.005
    assert te.expansive == pytest.approx(w[w > 0].sum(), rel=A / D)
    assert te.compressive == pytest.approx(w[w < 0].sum(), rel=A / D)
    assert te.expansive > 0 > te.compressive
    assert te.absolute == pytest.approx(te.expansive - te.compressive)
    # per-member definition against the tidal accelerations
    tf = tidal_forces(pos, m, (D * d)[None], [mp])
    wi = m * np.einsum("ij,ij->i", tf.offset, tf.tidal)
    assert te.expansive == pytest.approx(wi[wi > 0].sum(), rel=1e-12)


def _brute_73(mp, mm, ep, em, G):
    """Eq. 7.3 with the expansive pairs, as explicit loops (reference)."""
    com = (mm[:, None] * mp).sum(0) / mm.sum()
    a = np.zeros((len(mm), len(em), 3))
    for i in range(len(mm)):
        for j in range(len(em)):
            dx = ep[j] - mp[i]
            a[i, j] = G * em[j] * dx / np.linalg.norm(dx) ** 3
    exp = comp = 0.0
    for j in range(len(em)):
        ref = (mm[:, None] * a[:, j]).sum(0) / mm.sum()
        for i in range(len(mm)):
            ri = mp[i] - com
            e = G * mm[i] * em[j] * np.linalg.norm(ri) / np.linalg.norm(ep[j] - mp[i]) ** 2
            if ri @ (a[i, j] - ref) > 0:
                exp += e
            else:
                comp -= e
    return exp, comp


def test_eq73_pair_form_brute_force():
    rng = np.random.default_rng(21)
    mp = rng.normal(size=(12, 3))
    mm = rng.uniform(1, 20, 12)
    ep = rng.normal(scale=6.0, size=(7, 3))
    em = rng.uniform(5, 50, 7)
    exp, comp = _brute_73(mp, mm, ep, em, G)
    te = en.tidal_energy_pairwise(mp, mm, ep, em)
    assert te.expansive == pytest.approx(exp, rel=1e-12)
    assert te.compressive == pytest.approx(comp, rel=1e-12)
    # blocks over sources give the same answer
    te2 = en.tidal_energy_pairwise(mp, mm, ep, em, max_pairs=13)
    assert te2 == pytest.approx(te, rel=1e-12)
    # the softened pair law is the solver's: the pulls sum to direct_gravity
    from clustertrace.energies import _pair_pulls
    a = _pair_pulls(mp, np.full(12, 0.3), ep, np.linspace(0, 2, 7), em, G)
    _, acc = system_gravity(ep, em, np.linspace(0, 2, 7), targets=mp, target_softening=0.3)
    assert np.allclose(a.sum(1), acc, rtol=1e-10)


def test_eq73_far_field_and_eq74(tidal_case):
    pos, _, m, d = tidal_case
    D, mp = 300.0, 1.0e5
    com = (m[:, None] * pos).sum(0) / m.sum()
    r = np.linalg.norm(pos - com, axis=1)
    mu = (pos - com) @ d / r
    te = en.tidal_energy_pairwise(pos, m, (com + D * d)[None], [mp])
    # eq. 7.3 as written: G m_p sum_i m_i |r_i| / R_i^2 -> G m_p M <r> / D^2
    # measured 6e-4 and 1.0e-3 relative at D = 300 a
    assert te.absolute == pytest.approx(G * mp * (m * r).sum() / D ** 2, rel=0.005)
    # expansive pairs -> the double cone 3 mu^2 > 1 of the tidal tensor
    cone = G * mp * (m * r)[3 * mu ** 2 > 1].sum() / D ** 2
    assert te.expansive == pytest.approx(cone, rel=0.005)
    # eq. 7.4: G M R_half sum_j m_j / D_j^2, with the radius selection
    rh = half_mass_radius(A)
    ext = np.array([com + D * d, com + [0.0, 0.0, 40.0]])
    t74 = en.tidal_energy_spherical(pos, m, ext, [mp, 2e3], r_half=rh)
    assert t74.expansive == pytest.approx(G * M * rh * (mp / D ** 2 + 2e3 / 40.0 ** 2),
                                          rel=1e-12)
    assert t74.compressive == 0.0 and t74.absolute == t74.expansive
    near = en.tidal_energy_spherical(pos, m, ext, [mp, 2e3], r_half=rh * u.pc,
                                     radius=100 * u.pc)
    assert near.expansive == pytest.approx(G * M * rh * 2e3 / 40.0 ** 2, rel=1e-12)


def test_binding_ratios_and_row(tidal_case):
    assert en.binding_ratios(2.0, -4.0, 3.0) == (0.5, 1.25)
    with pytest.raises(ValueError):
        en.binding_ratios(1.0, 2.0)
    assert en.binding_ratios(1.0, 0.0) == (np.inf, np.inf)
    pos, vel, m, d = tidal_case
    # a massive neighbour: bound on E_kin alone, unbound with the tidal energy
    ext, mp = (3.0 * d)[None], 1.0e4
    rh = half_mass_radius(A)
    row = en.system_energetics(pos, vel, m, ext, [mp], r_half=rh)
    assert row["bound_kin"] and not row["bound_tid"]
    e_sph = en.gravitational_energy_spherical(pos, m)
    e_kin = en.kinetic_energy(m, vel)
    com = np.array([row["com_x"], row["com_y"], row["com_z"]])
    e74 = G * M * rh * mp / np.sum((ext[0] - com) ** 2)
    assert row["e_tid_sph"] == pytest.approx(e74, rel=1e-12)
    assert row["q_kin_sph"] == pytest.approx(e_kin / abs(e_sph), rel=1e-12)
    assert row["q_tid_sph"] == pytest.approx((e_kin + e74) / abs(e_sph), rel=1e-12)
    assert row["q_kin_pair"] == pytest.approx(
        e_kin / abs(en.gravitational_energy_pairwise(pos, m)), rel=1e-12)
    assert row["q_tid_pair"] == pytest.approx(
        (e_kin + row["e_tid_vec"]) / abs(row["e_grav_pair"]), rel=1e-12)
    assert row["e_tid_vec_compressive"] < 0 < row["e_tid_vec"]
    assert row["e_tid_pair"] > row["e_tid_vec"]        # lever arm x full pull
    assert set(en.ENERGETICS_UNITS) <= set(row)
    no_rh = en.system_energetics(pos, vel, m, ext, [mp], r_half=None, pair_form=False)
    assert np.isnan(no_rh["e_tid_sph"]) and np.isnan(no_rh["q_tid_sph"])
    assert np.isnan(no_rh["e_tid_pair"])
