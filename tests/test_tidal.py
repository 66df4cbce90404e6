"""Known-answer tests of the tidal force of thesis 7.6 (clustertrace.tidal).

Setup: an equal-mass Plummer sphere (2000 members, M = 1000 Msun, a = 1 pc,
truncated at 10 a so <r^2> is finite) next to a point mass M_p = 1e4 Msun at
distance D along a direction d not aligned with the axes.  The analytic tidal
acceleration of member i is T r_i with T = G M_p (3 d d^T - I) / D^3.

Measured precision (seed 1): the error |a_tid - T r| of every member stays
below 3.5 G M_p (r_i^2 + <r^2>) / D^4 for D >= 100 a (the second-order term
of the point-mass field plus the offset of the mean pull from the pull at the
centre of mass); the median relative error |a_tid - T r| / |T r| is
1.5 a / D (0.0154 at D = 100 a, 0.00154 at D = 1000 a), i.e. linear in a/D.
"""
import numpy as np
import pytest
import astropy.units as u

from clustertrace.core import units as cu
from clustertrace.gravity import system_gravity
from clustertrace.tidal import external_sources, tidal_forces, tidal_table

from plummer_samples import plummer

G = cu.G
M_SYS = 1000.0
M_P = 1.0e4
A = 1.0
DIR = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])


@pytest.fixture(scope="module")
def sphere():
    pos, vel, m = plummer(2000, mass=M_SYS, a=A, G=G, seed=1, rmax=10.0 * A)
    return pos, vel, m


def tensor(mass, d, D):
    return G * mass * (3.0 * np.outer(d, d) - np.eye(3)) / D ** 3


@pytest.mark.parametrize("D", [100.0, 300.0, 1000.0])
def test_tidal_acceleration_matches_point_mass_tensor(sphere, D):
    pos, _, m = sphere
    com = (m[:, None] * pos).sum(0) / m.sum()
    ext = (com + D * DIR)[None]
    tf = tidal_forces(pos, m, ext, [M_P])
    pred = tf.offset @ tensor(M_P, DIR, D).T
    err = np.linalg.norm(tf.tidal - pred, axis=1)
    r2 = (tf.offset ** 2).sum(1)
    bound = 3.5 * G * M_P * (r2 + r2.mean()) / D ** 4
    assert np.all(err < bound)
    rel = np.median(err / np.linalg.norm(pred, axis=1))
    assert 1.0 * A / D < rel < 2.0 * A / D
    # COM reading: the tidal forces sum to zero over members
    assert np.allclose((m[:, None] * tf.tidal).sum(0), 0.0,
                       atol=1e-12 * np.abs(tf.tidal).max() * m.sum())


def test_expansive_on_axis_compressive_perpendicular(sphere):
    """Thesis Fig. 7.9: stretching along the axis to the mass, squeezing at 90 deg."""
    pos, _, m = sphere
    D = 100.0
    tf = tidal_forces(pos, m, (D * DIR)[None], [M_P])
    r = np.linalg.norm(tf.offset, axis=1)
    mu = tf.offset @ DIR / r
    axis, perp = np.abs(mu) > 0.99, np.abs(mu) < 0.1
    assert axis.sum() >= 5 and perp.sum() >= 100
    assert np.all(tf.radial[axis] > 0) and np.all(tf.expansive[axis])
    assert np.all(tf.radial[perp] < 0) and not np.any(tf.expansive[perp])
    amag = np.linalg.norm(tf.tidal, axis=1)
    cos = tf.radial / amag
    # linear theory: cos(a_tid, r_hat) = (3 mu^2 - 1) / sqrt(1 + 3 mu^2), i.e.
    # >= 0.978 for |mu| > 0.99 and <= -0.956 for |mu| < 0.1; finite a/D (the
    # mean pull differs from the pull at the COM) adds up to 0.03 at D = 100 a
    assert np.all(cos[axis] > 0.97)          # along +r_hat
    assert np.all(cos[perp] < -0.9)          # along -r_hat
    # |T r| / r = G M_p / D^3 sqrt(1 + 3 mu^2): 2 on the axis, 1 at 90 degrees
    k = amag / r / (G * M_P / D ** 3)
    assert np.median(k[axis]) == pytest.approx(2.0, rel=0.02)
    assert np.median(k[perp]) == pytest.approx(1.0, rel=0.02)
    # expansive region is the double cone 3 mu^2 > 1 (to O(a/D))
    clear = np.abs(3 * mu ** 2 - 1) > 0.2
    assert np.all(tf.expansive[clear] == (3 * mu[clear] ** 2 > 1))


def test_ratio_to_self_gravity_median(sphere):
    """Fig. 7.10 quantity against analytic tidal / Plummer self-gravity."""
    pos, _, m = sphere
    D = 30.0
    table = tidal_table(pos, m, (D * DIR)[None], [M_P])
    tf = table.forces
    r = np.linalg.norm(tf.offset, axis=1)
    frac = (10.0 ** 3) / (10.0 ** 2 + 1.0) ** 1.5     # M(<10a)/M of the untruncated law
    a_self = G * M_SYS * r / (r ** 2 + A ** 2) ** 1.5 / frac
    pred = np.linalg.norm(tf.offset @ tensor(M_P, DIR, D).T, axis=1) / a_self
    assert table.summary["median_ratio"] == pytest.approx(np.median(pred), rel=0.05)
    # measured: 2.13e-3 (analytic 2.10e-3)
    assert 1.9e-3 < table.summary["median_ratio"] < 2.4e-3
    # self-gravity is the pull of the other members only
    _, acc = system_gravity(pos, m)
    assert np.allclose(tf.self_gravity, acc)
    df = table.members
    assert len(df) == 2000 and df.attrs["units"]["a_tid"] == "pc Myr-2"
    assert np.allclose(df["ratio"], df["a_tid"] / df["a_self"])
    assert table.summary["n_external"] == 1
    assert table.summary["fraction_expansive"] == pytest.approx(
        np.mean(3 * ((tf.offset @ DIR) / r) ** 2 > 1), abs=0.01)


def test_sources_add_and_radius_selects(sphere):
    pos, _, m = sphere
    e1, e2 = 40.0 * DIR, np.array([0.0, -60.0, 10.0])
    both = tidal_forces(pos, m, np.array([e1, e2]), [M_P, 3 * M_P])
    one = tidal_forces(pos, m, e1[None], [M_P])
    two = tidal_forces(pos, m, e2[None], [3 * M_P])
    scale = np.abs(both.tidal).max()
    assert np.allclose(both.tidal, one.tidal + two.tidal, rtol=0, atol=1e-12 * scale)
    near = tidal_forces(pos, m, np.array([e1, e2]), [M_P, 3 * M_P], radius=50.0)
    assert near.external_used.tolist() == [True, False]
    assert np.allclose(near.tidal, one.tidal)
    # a far source gives an almost uniform pull: no tidal force, ratio -> 0
    far = tidal_forces(pos, m, (1e7 * DIR)[None], [M_P])
    assert far.median_ratio < 1e-12


def test_references_for_unequal_masses():
    rng = np.random.default_rng(3)
    pos = rng.normal(size=(50, 3))
    m = rng.uniform(1.0, 100.0, 50)
    ext = np.array([[1.0e6, 0.0, 0.0]])         # nearly uniform field
    com = tidal_forces(pos, m, ext, [1e8], reference="com")
    mean = tidal_forces(pos, m, ext, [1e8], reference="mean")
    force = tidal_forces(pos, m, ext, [1e8], reference="force")
    a_unif = G * 1e8 / 1e12
    assert np.allclose((m[:, None] * com.tidal).sum(0), 0, atol=1e-12 * a_unif * m.sum())
    assert np.allclose(mean.tidal.sum(0), 0, atol=1e-12 * a_unif * 50)
    assert np.abs(com.tidal).max() < 1e-4 * a_unif
    assert np.abs(mean.tidal).max() < 1e-4 * a_unif
    # the literal mean-of-forces reading leaves (1 - <m>/m_i) of the uniform pull
    lit = a_unif * (1.0 - m.mean() / m)
    assert np.allclose(force.tidal[:, 0], lit, rtol=1e-4)
    eq = np.full(50, 7.0)
    r1 = tidal_forces(pos, eq, [[5.0, 1.0, 0.0]], [10.0], reference="com").tidal
    for ref in ("mean", "force"):
        assert np.allclose(tidal_forces(pos, eq, [[5.0, 1.0, 0.0]], [10.0],
                                        reference=ref).tidal, r1, rtol=1e-12, atol=0)
    with pytest.raises(ValueError):
        tidal_forces(pos, m, ext, [1.0], reference="median")


def test_quantities_and_external_sources():
    rng = np.random.default_rng(5)
    pos = rng.normal(size=(30, 3))
    m = rng.uniform(1, 5, 30)
    ext = np.array([[8.0, 0.0, 0.0], [0.0, 9.0, 1.0]])
    base = tidal_forces(pos, m, ext, [50.0, 80.0], softening=0.05)
    q = tidal_forces((pos * u.pc).to(u.km), (m * u.Msun).to(u.kg),
                     (ext * u.pc).to(u.kpc), [50.0, 80.0] * u.Msun,
                     softening=0.05 * u.pc, radius=1 * u.kpc)
    assert np.allclose(q.tidal, base.tidal, rtol=1e-9)
    # non-member sinks plus gas
    spos = np.vstack([pos, ext])
    smass = np.concatenate([m, [50.0, 80.0]])
    members = np.arange(30)
    p, mm, h = external_sources(spos, smass, members, sink_softening=0.05,
                                gas_pos=[[0.0, 0.0, 20.0]], gas_mass=[3.0],
                                gas_softening=0.2)
    assert p.shape == (3, 3) and mm.tolist() == [50.0, 80.0, 3.0]
    assert h.tolist() == [0.05, 0.05, 0.2]
    mask = np.zeros(32, bool)
    mask[:30] = True
    p2, m2, _ = external_sources(spos, smass, mask)
    assert np.array_equal(p2, ext) and m2.tolist() == [50.0, 80.0]


def test_degenerate_inputs():
    one = tidal_forces([[0.0, 0.0, 0.0]], [1.0], [[5.0, 0.0, 0.0]], [1.0])
    assert np.allclose(one.tidal, 0.0) and np.isnan(one.ratio[0])
    none = tidal_forces(np.zeros((0, 3)), [], [[5.0, 0.0, 0.0]], [1.0])
    assert none.tidal.shape == (0, 3) and np.isnan(none.median_ratio)
    noext = tidal_forces([[0, 0, 0], [1.0, 0, 0]], [1.0, 1.0], np.zeros((0, 3)), [])
    assert np.allclose(noext.ratio, 0.0)
