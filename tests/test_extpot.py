"""Galactic potential of thesis 3.1 (eqs. 3.1-3.3): refsolver.extpot."""
import astropy.units as u
import numpy as np
import pytest
from scipy.integrate import quad

from clustertrace.core import units as cu
from refsolver._lib import RefsolverError
from refsolver.extpot import RHO0_SPHNG, V0_SPHNG, GalacticPotential

KMS = (1 * u.pc / u.Myr).to_value(u.km / u.s)      # km/s per pc/Myr
KPC = 1000.0


def sample_points(rng, m=400):
    """Points at 1 < R < 15 kpc, |z| < 0.6 kpc (the disc), all azimuths."""
    R = rng.uniform(1.0, 15.0, m) * KPC
    th = rng.uniform(0, 2 * np.pi, m)
    z = rng.uniform(-0.6, 0.6, m) * KPC
    return np.column_stack([R * np.cos(th), R * np.sin(th), z])


def numerical_gradient(pot, x, t, h=0.5):
    """Fourth-order central differences of pot.potential, step h [pc]."""
    g = np.empty_like(x)
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        f = lambda s: pot.potential(x + s * e, t)
        g[:, d] = (8 * (f(1) - f(-1)) - (f(2) - f(-2))) / (12 * h)
    return g


COMPONENTS = {
    "disc": dict(halo=False, spiral=False),
    "halo": dict(disc=False, spiral=False),
    "spiral": dict(disc=False, halo=False),
    "spiral-midplane": dict(disc=False, halo=False, spiral_vertical=False),
    "all": dict(),
}


@pytest.mark.parametrize("name", sorted(COMPONENTS))
def test_force_is_minus_gradient(rng, name):
    pot = GalacticPotential(**COMPONENTS[name])
    x = sample_points(rng)
    t = 37.3
    acc = pot.acceleration(x, t)
    gnum = numerical_gradient(pot, x, t)
    err = np.linalg.norm(acc + gnum, axis=1) / np.linalg.norm(acc, axis=1).max()
    # relative to the largest force of the component: < 1e-8
    assert err.max() < 1e-8, err.max()
    phi2, acc2 = pot.evaluate(x, t)
    np.testing.assert_array_equal(acc2, acc)
    np.testing.assert_array_equal(phi2, pot.potential(x, t))


def test_disc_circular_speed_flat_near_v0():
    disc = GalacticPotential(halo=False, spiral=False)
    v0 = V0_SPHNG.to_value(u.km / u.s)
    assert v0 == pytest.approx(214.94, abs=0.01)
    R = np.array([2.0, 5.0, 8.0, 12.0]) * KPC
    vc = disc.circular_speed(R) * KMS
    # eq. 3.1: v_c = v0 R / sqrt(R^2 + R_c^2)
    np.testing.assert_allclose(vc, v0 * R / np.hypot(R, KPC), rtol=1e-12)
    np.testing.assert_allclose(vc, [192.25, 210.77, 213.28, 214.20], atol=0.01)
    Rf = np.linspace(5, 15, 101) * KPC
    vf = disc.circular_speed(Rf) * KMS
    assert vf.max() / vf.min() < 1.02 and np.all(np.abs(vf / v0 - 1) < 0.02)
    # the same from the 3-D acceleration at z = 0
    x = np.column_stack([R / np.sqrt(2), R / np.sqrt(2), np.zeros(4)])
    a = disc.acceleration(x)
    np.testing.assert_allclose(np.sqrt(R * np.linalg.norm(a, axis=1)) * KMS, vc, rtol=1e-12)
    # the quoted 220 km/s is a parameter away
    q = GalacticPotential(halo=False, spiral=False, v0=220 * u.km / u.s)
    assert q.circular_speed(100 * KPC)[0] * KMS == pytest.approx(220.0, rel=1e-4)


def test_halo_is_eq_3_2():
    halo = GalacticPotential(disc=False, spiral=False)
    rho_h, r_h = 0.0137, 7.8 * KPC
    rho = lambda r: rho_h / (1 + (r / r_h) ** 2)
    # v_c^2 = G M(<r) / r with M from integrating the density of eq. 3.2
    for r in (0.5 * KPC, 2 * KPC, 8 * KPC, 30 * KPC):
        M = quad(lambda s: 4 * np.pi * s * s * rho(s), 0, r, epsrel=1e-12)[0]
        assert halo.circular_speed(r)[0] == pytest.approx(np.sqrt(cu.G * M / r), rel=1e-10)
    # Poisson: the Laplacian of the potential is 4 pi G rho (finite differences)
    x0 = np.array([[3.1 * KPC, -2.0 * KPC, 0.4 * KPC]])
    h = 20.0
    lap = -6 * halo.potential(x0)[0]
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        lap += halo.potential(x0 + e)[0] + halo.potential(x0 - e)[0]
    lap /= h * h
    assert lap == pytest.approx(4 * np.pi * cu.G * rho(np.linalg.norm(x0)), rel=1e-5)
    # continuous through the small-radius series and zero at the centre
    r = np.array([0.0, 0.999e-3 * r_h, 1.001e-3 * r_h])
    phi = halo.potential(np.column_stack([r, 0 * r, 0 * r]))
    assert phi[0] == 0.0
    assert phi[2] / phi[1] == pytest.approx((1.001 / 0.999) ** 2, rel=1e-6)


def test_total_circular_speed():
    v = GalacticPotential().circular_speed(np.array([2.0, 5.0, 8.0, 12.0]) * KPC) * KMS
    np.testing.assert_allclose(v, [194.71, 222.29, 235.55, 248.62], atol=0.01)


def spiral_eq_3_3(x, t, N=4, alpha=np.radians(15), omega=-0.02, r0=8 * KPC, Rs=7 * KPC,
                  H=180.0, rho0=RHO0_SPHNG.value, vertical=False):
    """Thesis eq. 3.3 written out independently (sphNG sense); with
    ``vertical`` each term has CG02's factor [sech(K_n z / beta_n)]^beta_n."""
    R = np.hypot(x[:, 0], x[:, 1])
    th = np.arctan2(x[:, 1], x[:, 0])
    gam = N * (th - omega * t - np.log(R / r0) / np.tan(alpha))
    out = 0.0
    for n, C in zip((1, 2, 3), (8 / (3 * np.pi), 0.5, 8 / (15 * np.pi))):
        K = n * N / (R * np.sin(alpha))
        D = (1 + K * H + 0.3 * (K * H) ** 2) / (1 + 0.3 * K * H)
        beta = K * H * (1 + 0.4 * K * H)
        S = 1.0 / np.cosh(K * x[:, 2] / beta) ** beta if vertical else 1.0
        out = out + C / (K * D) * np.cos(n * gam) * S
    return -4 * np.pi * cu.G * H * rho0 * np.exp(-(R - r0) / Rs) * out


def test_spiral_is_eq_3_3(rng):
    x = sample_points(rng, 200)
    x[:, 2] = 0.0
    t = 12.5
    ref = spiral_eq_3_3(x, t)
    for vert in (True, False):
        sp = GalacticPotential(disc=False, halo=False, spiral_vertical=vert)
        np.testing.assert_allclose(sp.potential(x, t), ref, rtol=1e-12,
                                   atol=1e-14 * np.abs(ref).max())
    # off the plane: CG02 eq. 8 with its vertical factor; the mid-plane form
    # (spiral_vertical=False) is independent of z
    x[:, 2] = rng.uniform(-500.0, 500.0, len(x))
    ref = spiral_eq_3_3(x, t, vertical=True)
    sp = GalacticPotential(disc=False, halo=False)
    np.testing.assert_allclose(sp.potential(x, t), ref, rtol=1e-11,
                               atol=1e-13 * np.abs(ref).max())
    flat = GalacticPotential(disc=False, halo=False, spiral_vertical=False)
    np.testing.assert_allclose(flat.potential(x, t), spiral_eq_3_3(x, t), rtol=1e-12,
                               atol=1e-14 * np.abs(ref).max())
    # far above the plane the spiral dies away (as exp(-K_1 |z|) for |z| >> H):
    # below 1 % of its in-disc maximum at |z| = 5 kpc
    x[:, 2] = 5 * KPC
    assert np.abs(sp.potential(x, t)).max() < 1e-2 * np.abs(ref).max()
    # depth of the arm at R = r0, theta = 0, t = 0 (gamma = 0, all cos = 1):
    # -4 pi G H rho0 sum C_n/(K_n D_n) = -1.3825e12 cm^2 s^-2 = 0.30 % of v0^2
    # (measured; 1e-4), the deepest point of the ring
    phi_arm = sp.potential([8 * KPC, 0, 0], 0.0)[0]
    assert phi_arm * cu.POTENTIAL_CGS == pytest.approx(-1.3825e12, rel=1e-4)
    th = np.linspace(0, 2 * np.pi, 4001)
    ring = np.column_stack([8 * KPC * np.cos(th), 8 * KPC * np.sin(th), 0 * th])
    assert sp.potential(ring, 0.0).min() >= phi_arm


@pytest.mark.parametrize("clockwise", [True, False])
def test_spiral_rotates_at_omega_p(rng, clockwise):
    sp = GalacticPotential(disc=False, halo=False, clockwise=clockwise)
    om = sp.pattern_speed                       # rad/Myr, signed
    assert abs(om) == pytest.approx((2e-8 * u.rad / u.yr).to_value(u.rad / u.Myr), rel=1e-14)
    assert (om < 0) == clockwise
    x = sample_points(rng, 200)
    for t in (10.0, 123.0):
        c, s = np.cos(om * t), np.sin(om * t)
        xr = x @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])   # rotate by +om t
        np.testing.assert_allclose(sp.potential(xr, t), sp.potential(x, 0.0), rtol=1e-9,
                                   atol=1e-12 * np.abs(sp.potential(x)).max())
    # measured: azimuth of the potential minimum on the R = r0 ring moves at om
    M = 20000
    th = np.arange(M) * (2 * np.pi / 4 / M)          # one period of the pattern
    ring = np.column_stack([8 * KPC * np.cos(th), 8 * KPC * np.sin(th), 0 * th])

    def minimum(t):
        p = sp.potential(ring, t)
        i = np.argmin(p)
        a, b, c_ = p[(i - 1) % M], p[i], p[(i + 1) % M]    # parabolic refinement
        return th[i] + 0.5 * (a - c_) / (a - 2 * b + c_) * (th[1] - th[0])

    dt = 10.0
    period = 2 * np.pi / 4
    shift = (minimum(dt) - minimum(0.0) + period / 2) % period - period / 2
    measured = shift / dt
    assert measured == pytest.approx(om, rel=1e-4)
    # four-fold symmetry, arms along ln(R/r0) = tan(alpha) (theta - theta_0)
    np.testing.assert_allclose(sp.potential(x @ np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]])),
                               sp.potential(x), rtol=1e-9, atol=1e-12)


def test_moving_frames(rng):
    x = rng.normal(0, 100.0, (50, 3))            # a 100 pc region
    X0 = np.array([7.5 * KPC, 1.0 * KPC, 20.0])
    V = np.array([-20.0, 210.0, 1.0])             # pc/Myr
    t, t0 = 25.0, 5.0
    gal = GalacticPotential()
    fr = GalacticPotential(frame_origin=X0 * u.pc, frame_velocity=V * u.pc / u.Myr,
                           frame_t0=t0 * u.Myr)
    Xt = X0 + V * (t - t0)
    # translating frame: just the galactic field at X(t) + x
    phi, acc = fr.evaluate(x, t)
    phig, accg = gal.evaluate(Xt + x, t)
    np.testing.assert_allclose(phi, phig, rtol=1e-14)
    np.testing.assert_allclose(acc, accg, rtol=1e-14)
    # free-fall frame: tidal field, zero at the origin, and still -grad phi
    ff = GalacticPotential(frame="free-fall", frame_origin=X0, frame_velocity=V,
                           frame_t0=t0)
    phi, acc = ff.evaluate(x, t)
    a0 = gal.acceleration(Xt, t)
    np.testing.assert_allclose(acc, accg - a0, rtol=1e-9, atol=1e-12)
    p0, q0 = ff.evaluate(np.zeros(3), t)
    assert abs(p0[0]) < 1e-9 and np.abs(q0).max() < 1e-15
    gnum = numerical_gradient(ff, x, t, h=0.5)
    assert np.abs(acc + gnum).max() < 1e-6 * np.abs(acc).max()
    with pytest.raises(ValueError):
        GalacticPotential(frame="rotating").potential(x)


def test_invalid_input():
    with pytest.raises(RefsolverError):
        GalacticPotential().potential([[np.nan, 0, 0]])
    with pytest.raises(RefsolverError):
        GalacticPotential(q=0.0).potential([[1.0, 0, 0]])
    with pytest.raises(RefsolverError):
        GalacticPotential().circular_speed([-1.0])
    # the galactic centre is finite
    phi, acc = GalacticPotential().evaluate(np.zeros(3))
    assert np.isfinite(phi).all() and np.isfinite(acc).all()
