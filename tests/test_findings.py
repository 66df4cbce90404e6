"""The findings rules (clustertrace.findings) on seeded synthetic tables whose
answer is known both ways, and findings.md written by a pipeline run."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from clustertrace import findings as fd

H, NO, NT = fd.HOLDS, fd.DOES_NOT_HOLD, fd.NOT_TESTABLE


def totals(t, n_sinks, n_clusters, frac):
    m = np.where(np.asarray(n_sinks) > 0, 1000.0, 0.0)
    return pd.DataFrame({"time": t, "n_sinks": n_sinks, "n_clusters": n_clusters,
                         "m_sinks_total": m, "m_clustered": m * np.asarray(frac)})


T = np.round(np.arange(0, 5.01, 0.1), 6)


def test_cluster_onset_both_ways():
    ns = (T >= 0.2).astype(int) * 10
    assert fd.cluster_onset(totals(T, ns, (T >= 3).astype(int), 0.1)).verdict == H
    assert fd.cluster_onset(totals(T, ns, (T >= 0.2).astype(int), 0.1)).verdict == NO
    assert fd.cluster_onset(totals(T, ns, 0 * ns, 0.0)).verdict == NT


def test_clustered_fraction_plateau_both_ways():
    ns = np.full(len(T), 10)
    nc = (T >= 3).astype(int)
    rng = np.random.default_rng(1)
    flat = np.where(T >= 3, 0.15 + 0.01 * rng.standard_normal(len(T)), 0.0)
    assert fd.clustered_fraction_plateau(totals(T, ns, nc, flat)).verdict == H  # 2 Myr left
    nc = (T >= 2).astype(int)
    flat = np.where(T >= 2, 0.15 + 0.01 * rng.standard_normal(len(T)), 0.0)
    assert fd.clustered_fraction_plateau(totals(T, ns, nc, flat)).verdict == H
    rising = np.where(T >= 2, (T - 2) / 3, 0.0)
    f = fd.clustered_fraction_plateau(totals(T, ns, nc, rising))
    assert f.verdict == NO and "no plateau" in f.reason
    high = np.where(T >= 2, 0.6, 0.0)
    assert fd.clustered_fraction_plateau(totals(T, ns, nc, high)).verdict == NO
    short = T <= 1.7
    f = fd.clustered_fraction_plateau(totals(T[short], ns[short], (T[short] >= 1).astype(int),
                                             0.2))
    assert f.verdict == NT and "no plateau can be seen" in f.reason


def reservoirs(ratio, n=8, seed=2, spread=0.1):
    rng = np.random.default_rng(seed)
    r_end = rng.uniform(0.5, 2.0, n)
    r0 = r_end * ratio * rng.uniform(1 - spread, 1 + spread, n)
    rows = [{"time": 0.0, "cluster_id": i, "hmr_conserved": r0[i], "hmr_sinks": np.nan}
            for i in range(n)]
    rows += [{"time": 5.0, "cluster_id": i, "hmr_conserved": r_end[i], "hmr_sinks": r_end[i]}
             for i in range(n)]
    return pd.DataFrame(rows)


INSIDE = (0.3, 0)        # every reservoir 30 % of the side from the edges of the gas


def test_reservoir_extent_both_ways():
    assert fd.reservoir_extent(reservoirs(10.0), INSIDE).verdict == H
    assert fd.reservoir_extent(reservoirs(1.5), INSIDE).verdict == NO
    assert fd.reservoir_extent(reservoirs(1.5).iloc[:0], INSIDE).verdict == NT
    f = fd.reservoir_extent(reservoirs(3.0, n=6, spread=0.5, seed=1), INSIDE)  # straddles
    assert f.verdict == NT and "straddles" in f.reason


def test_reservoir_extent_checks_the_box_edges():
    # a reservoir 4 % of the side from the z edge: clipped, whatever the ratio says
    f = fd.reservoir_extent(reservoirs(10.0), (0.04, 2))
    assert f.verdict == NT
    assert "reservoir within 4 % of the box edge: clipped (z axis" in f.reason
    assert "nearest edge 4 % of the side (z)" in f.value
    f = fd.reservoir_extent(reservoirs(10.0), (fd.RESERVOIR_EDGE_MIN, 1))   # exactly 10 %: kept
    assert f.verdict == H and "every reservoir >= 10%" in f.reason
    f = fd.reservoir_extent(reservoirs(10.0), (-0.01, 0))      # outside the gas box
    assert f.verdict == NT and "within 0 % of the box edge" in f.reason
    for edge in (None, "the first snapshot x.h5 cannot be read: gone"):
        f = fd.reservoir_extent(reservoirs(10.0), edge)
        assert f.verdict == NT and f.reason.startswith("box edges not checked")
        assert (edge or "not measured") in f.reason
    assert fd.reservoir_extent(reservoirs(10.0), (np.nan, -1)).verdict == NT


def test_box_edge_distance_known_answers():
    lo, hi = (0.0, 0.0, 0.0), (10.0, 20.0, 5.0)
    assert fd.box_edge_distance([[5.0, 10.0, 2.5]], lo, hi) == pytest.approx((0.5, 0))
    frac, axis = fd.box_edge_distance([[1.0, 10.0, 2.5], [5.0, 19.0, 2.5]], lo, hi)
    assert (frac, axis) == (pytest.approx(0.05), 1)          # 1 pc of 20 in y beats 1 of 10 in x
    frac, axis = fd.box_edge_distance([[5.0, 10.0, 5.5]], lo, hi)
    assert (frac, axis) == (pytest.approx(-0.1), 2)          # outside the box
    # a flat box: the axis without extent is ignored
    assert fd.box_edge_distance([[2.0, 10.0, 0.0]], lo, (10.0, 20.0, 0.0)) == \
        pytest.approx((0.2, 0))
    frac, axis = fd.box_edge_distance(np.zeros((0, 3)), lo, hi)
    assert np.isnan(frac) and axis == -1


def test_edge_band_fraction_known_answers():
    lo, hi = (0.0, 0.0, 0.0), (10.0, 20.0, 5.0)
    pts = [[5.0, 10.0, 2.5],      # centre
           [0.5, 10.0, 2.5],      # 0.05 of x from a side
           [5.0, 19.5, 2.5],      # 0.025 of y
           [5.0, 10.0, 5.5]]      # outside in z
    assert fd.edge_band_fraction(pts, lo, hi) == pytest.approx(0.75)
    assert fd.edge_band_fraction(pts, lo, hi, band=0.04) == pytest.approx(0.5)
    assert fd.edge_band_fraction(pts[:1], lo, hi) == 0.0
    assert np.isnan(fd.edge_band_fraction(np.zeros((0, 3)), lo, hi))
    # in the finding's value, next to the nearest approach
    f = fd.reservoir_extent(reservoirs(10.0), (0.01, 2, 0.25))
    assert f.verdict == NT and "25 % of the reservoir particles within 10% of a side" in f.value


def density_mass(sfe_high, sfe_1e3, window=2.0):
    n_mid = np.logspace(1, 6, 21)
    sfe = np.where(n_mid >= 1e4, sfe_high, np.where(n_mid >= 5e2, sfe_1e3, 0.001))
    dm = pd.DataFrame({"n_mid": n_mid, "m_all": 100.0, f"sfe_ff_{window:g}": sfe})
    dm.attrs["times"] = [window]
    return dm


def test_sfe_per_free_fall_both_ways():
    assert fd.sfe_per_free_fall(density_mass(0.3, 0.025)).verdict == H
    assert fd.sfe_per_free_fall(density_mass(0.3, 0.25)).verdict == NO    # no drop
    assert fd.sfe_per_free_fall(density_mass(0.02, 0.002)).verdict == NO  # far below 30 %
    assert fd.sfe_per_free_fall(density_mass(0.3, 0.02, window=5.0)).verdict == NT
    assert fd.sfe_per_free_fall(density_mass(0.0, 0.02)).verdict == NT    # nothing above 1e4


def timescales(r_at_1e3, n_per_bin=200, seed=3):
    edges = np.logspace(2, 5, 10)
    rng = np.random.default_rng(seed)
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        mid = np.sqrt(lo * hi)
        r = r_at_1e3 if 1e3 <= mid <= 1e4 else 5.0
        n = rng.uniform(lo, hi, n_per_bin)
        rows.append(pd.DataFrame({"n": n, "r_core": r * rng.lognormal(0, 0.3, n_per_bin),
                                  "centre": False}))
    bins = pd.DataFrame({"n_lo": edges[:-1], "n_hi": edges[1:],
                         "n_mid": np.sqrt(edges[:-1] * edges[1:])})
    return pd.concat(rows, ignore_index=True), bins


def test_core_timescale_both_ways():
    assert fd.core_timescale(*timescales(0.5)).verdict == H
    assert fd.core_timescale(*timescales(2.0)).verdict == NO
    assert fd.core_timescale(*timescales(0.5, n_per_bin=5)).verdict == NT


def clusters(n, slope, span_dex=1.5, seed=4, noise=0.1):
    rng = np.random.default_rng(seed)
    m = 10 ** rng.uniform(2.7, 2.7 + span_dex, n)
    y = m ** slope * rng.lognormal(0, noise, n)
    return m, y


@pytest.mark.parametrize("key", sorted(fd.MASS_TRENDS))
def test_mass_trends_both_ways(key):
    assert fd.mass_trend(key, *clusters(20, 0.5)).verdict == H
    f = fd.mass_trend(key, *clusters(20, -0.5))
    assert f.verdict == NO and "opposite" in f.reason
    f = fd.mass_trend(key, *clusters(20, 0.0, noise=1.0))
    assert f.verdict == NO and "no significant" in f.reason
    f = fd.mass_trend(key, *clusters(5, 0.5))
    assert f.verdict == NT and "5 clusters: too few" in f.reason
    f = fd.mass_trend(key, *clusters(20, 0.5, span_dex=0.5))
    assert f.verdict == NT and "too narrow" in f.reason


def test_mass_radius_sign():
    assert fd.mass_radius(*clusters(8, 0.4)).verdict == H
    f = fd.mass_radius(*clusters(8, -0.4))
    assert f.verdict == NO and "opposite" in f.reason
    assert fd.mass_radius(*clusters(4, 0.4)).verdict == NT


def test_age_spread_both_ways():
    final = pd.DataFrame({"sf_age_dispersion": [0.4, 1.2, 0.8]})
    assert fd.age_spread(final, 0.5, 5.6).verdict == H
    small = pd.DataFrame({"sf_age_dispersion": [0.2, 0.3]})
    assert fd.age_spread(small, 0.5, 5.6).verdict == NO
    f = fd.age_spread(small, 0.2, 1.7)
    assert f.verdict == NT and "at most 0.75 Myr" in f.reason


def test_angular_momentum_directions_both_ways():
    rng = np.random.default_rng(5)
    iso = rng.standard_normal((30, 3)) * rng.uniform(1, 100, (30, 1))
    assert fd.angular_momentum_directions(iso).verdict == H
    aligned = np.c_[0.1 * rng.standard_normal((30, 2)), rng.uniform(1, 2, 30)]
    assert fd.angular_momentum_directions(aligned).verdict == NO
    f = fd.angular_momentum_directions(iso[:5])
    assert f.verdict == NT and "5 vectors" in f.reason


def test_association_expansion_both_ways():
    ev = pd.DataFrame({"system": [0, 1], "t_min": [4.0, 3.0], "expansion_factor": [2.5, 1.1],
                       "candidate": [True, False]})
    assert fd.association_expansion(ev, 5.6).verdict == H
    ev2 = ev.assign(candidate=False)
    assert fd.association_expansion(ev2, 5.6).verdict == NO
    late = ev.assign(t_min=[1.65, 1.7])
    f = fd.association_expansion(late, 1.7)
    assert f.verdict == NT and "no expansion can be seen" in f.reason


def test_sink_reservoir_scale_both_ways():
    m, y = clusters(40, 0.5, span_dex=1.0)
    prof = pd.DataFrame({"sink_id": np.arange(40), "m_final": m, "hmr": y})
    assert fd.sink_reservoir_scale(prof).verdict == H
    assert fd.sink_reservoir_scale(prof.assign(hmr=1 / y)).verdict == NO
    f = fd.sink_reservoir_scale(prof.iloc[:5])
    assert f.verdict == NT and "5 sinks" in f.reason


def velocity_map(jump, *, n=2000, pre_dense=False, seed=7, empty=0):
    """A Fig. 5.1 map: half the pixels diffuse pre-shock gas at +3/4 of the jump,
    half dense post-shock gas at -1/4 of it (column densities 5x apart)."""
    rng = np.random.default_rng(seed)
    pre = np.arange(n) < n // 2
    sig_pre, sig_post = (5.0, 1.0) if pre_dense else (1.0, 5.0)
    sigma = np.where(pre, sig_pre, sig_post) * rng.lognormal(0, 0.3, n)
    vy = np.where(pre, 0.75 * jump, -0.25 * jump) + rng.normal(0, 1.5, n)
    sigma[:empty] = 0.0
    vy[:empty] = np.nan
    return pd.DataFrame({"sigma": sigma, "vy_kms": vy})


def test_shock_velocity_both_ways():
    f = fd.shock_velocity(velocity_map(22.0))
    assert f.verdict == H
    dv = float(f.value.split()[0])
    assert 22.0 < dv < 22.0 + 4 * 1.5          # the jump plus the tails' spread
    f = fd.shock_velocity(velocity_map(0.0))    # no shock: turbulence only
    assert f.verdict == NO and "outside 20-40" in f.reason
    assert fd.shock_velocity(velocity_map(80.0)).verdict == NO
    f = fd.shock_velocity(velocity_map(22.0, pre_dense=True))   # the fast gas is the dense one
    assert f.verdict == NO and "not the lower-column-density" in f.reason
    f = fd.shock_velocity(velocity_map(22.0, empty=1950))
    assert f.verdict == NT and "50 map pixels" in f.reason


def density_mass_two_phase(log_early, log_late, *, early=100.0, late=100.0, times=(0.5, 1.0)):
    """density_mass with the gas accreted within 0.5 Myr peaked at 10**log_early and
    the gas accreted later at 10**log_late (Gaussians in log n, 0.3 dex wide)."""
    edges = np.logspace(-2, 7, 37)
    mid = np.sqrt(edges[:-1] * edges[1:])
    lg = np.log10(mid)
    pe = np.exp(-0.5 * ((lg - log_early) / 0.3) ** 2)
    pl = np.exp(-0.5 * ((lg - log_late) / 0.3) ** 2)
    m_early = early * pe / pe.sum()
    m_late = late * pl / pl.sum() if late else 0 * pl
    dm = pd.DataFrame({"n_lo": edges[:-1], "n_hi": edges[1:], "n_mid": mid,
                       "m_all": 1e4, "m_acc": m_early + m_late})
    for T in times:
        dm[f"m_acc_{T:g}"] = m_early if T == 0.5 else m_early + m_late
    dm.attrs["times"] = list(times)
    return dm


def test_accretion_densities_both_ways():
    f = fd.accretion_densities(density_mass_two_phase(4.0, 2.5))
    assert f.verdict == H
    assert float(f.value.split()[0]) == pytest.approx(10 ** 1.5, rel=0.15)
    assert fd.accretion_densities(density_mass_two_phase(4.0, 4.0)).verdict == NO
    assert fd.accretion_densities(density_mass_two_phase(3.0, 4.0)).verdict == NO  # rises
    f = fd.accretion_densities(density_mass_two_phase(4.0, 3.5))    # x3.2 +- a bin
    assert f.verdict == NT and "straddles" in f.reason
    f = fd.accretion_densities(density_mass_two_phase(4.0, 2.5, late=0.0))
    assert f.verdict == NT and "no gas accreted after 0.5 Myr" in f.reason
    f = fd.accretion_densities(density_mass_two_phase(4.0, 2.5, times=(1.0, 2.0)))
    assert f.verdict == NT and "no accretion window" in f.reason


def test_accretion_densities_early_window_starts_at_the_first_sink():
    """Sinks from 0.7 Myr on: the 0.5 Myr window from the first snapshot is
    empty, the 1 Myr one holds the first 0.3 Myr of accretion and is used;
    with the first sink at 0.3 Myr no window ends within 0.5 Myr of it."""
    def shifted(log_early, log_late):
        dm = density_mass_two_phase(log_early, log_late)    # windows 0.5 (early), 1 (all)
        dm["m_acc_2"] = dm["m_acc_1"]
        dm["m_acc_1"] = dm["m_acc_0.5"]
        dm["m_acc_0.5"] = 0.0
        dm.attrs["times"] = [0.5, 1.0, 2.0]
        return dm

    f = fd.accretion_densities(shifted(4.0, 2.5), first_sink_lag=0.7)
    assert f.verdict == H and "within 1 Myr" in f.value
    f = fd.accretion_densities(shifted(4.0, 2.5), first_sink_lag=0.3)
    assert f.verdict == NT and "no gas accreted within 0.5 Myr of the first sink" in f.reason
    assert fd.accretion_densities(shifted(4.0, 4.0), first_sink_lag=0.7).verdict == NO
    # from the first snapshot (the old reading) the early window is empty
    assert fd.accretion_densities(shifted(4.0, 2.5)).verdict == NT


def low_density_timescales(r_clump, r_core, r_flow, n_per_bin=200, seed=8):
    """Later-accreted gas in bins 1-1e4 cm^-3; the bins <= 1e2 have the given
    median ratios (10 % of the flow times infinite: receding gas), the others 0.5."""
    edges = np.logspace(0, 4, 9)
    rng = np.random.default_rng(seed)
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        low = np.sqrt(lo * hi) <= 1e2
        scat = rng.lognormal(0, 0.3, (3, n_per_bin))
        rf = (r_flow if low else 0.5) * scat[2]
        rf[: n_per_bin // 10] = np.inf
        rows.append(pd.DataFrame({
            "n": rng.uniform(lo, hi, n_per_bin), "centre": False,
            "r_clump": (r_clump if low else 0.5) * scat[0],
            "r_core": (r_core if low else 0.5) * scat[1], "r_flow": rf}))
    bins = pd.DataFrame({"n_lo": edges[:-1], "n_hi": edges[1:],
                         "n_mid": np.sqrt(edges[:-1] * edges[1:])})
    return pd.concat(rows, ignore_index=True), bins


def test_low_density_flow_both_ways():
    f = fd.low_density_flow(*low_density_timescales(5.0, 8.0, 0.4))
    assert f.verdict == H and "4 of 4 bins" in f.reason
    f = fd.low_density_flow(*low_density_timescales(5.0, 8.0, 3.0))   # the flow is too slow
    assert f.verdict == NO and "0 of 4 bins" in f.reason
    assert fd.low_density_flow(*low_density_timescales(0.5, 8.0, 0.4)).verdict == NO  # gravity
    f = fd.low_density_flow(*low_density_timescales(5.0, 8.0, 0.4, n_per_bin=10))
    assert f.verdict == NT and "0 bins" in f.reason


def presink_profiles_table(low_hmr, high_hmr, n_low=20, n_high=8, seed=9):
    """Two rows (radii) per sink: low-mass sinks (< 100 Msun), some 100-300 Msun,
    and high-mass ones (>= 1000 Msun) with the given median half-mass radii [pc]."""
    rng = np.random.default_rng(seed)
    m = np.concatenate([rng.uniform(30, 90, n_low), rng.uniform(120, 280, 6),
                        rng.uniform(1100, 3000, n_high)])
    h = np.concatenate([low_hmr * rng.lognormal(0, 0.2, n_low), rng.uniform(0.3, 1.0, 6),
                        high_hmr * rng.lognormal(0, 0.2, n_high)])
    ids = np.arange(len(m))
    one = pd.DataFrame({"sink_id": ids, "m_final": m, "hmr": h})
    return pd.concat([one.assign(r=0.1), one.assign(r=1.0)], ignore_index=True)


BINS = (100.0, 300.0, 1000.0)


def test_sink_formation_mass_both_ways():
    f = fd.sink_formation_mass(presink_profiles_table(0.15, 2.0), 0.25, BINS)
    assert f.verdict == H and "(< 100 Msun, N=20)" in f.value and ">= 1000" in f.value
    f = fd.sink_formation_mass(presink_profiles_table(0.8, 2.0), 0.25, BINS)
    assert f.verdict == NO and "low-mass R_h interval outside" in f.reason
    f = fd.sink_formation_mass(presink_profiles_table(0.15, 0.1), 0.25, BINS)
    assert f.verdict == NO and "high-mass R_h interval inside" in f.reason
    f = fd.sink_formation_mass(presink_profiles_table(0.15, 2.0, n_low=2), 0.25, BINS)
    assert f.verdict == NT and "2 sinks below 100 Msun" in f.reason
    # without >= 1000 Msun sinks the highest group with enough sinks (100-300) is used
    f = fd.sink_formation_mass(presink_profiles_table(0.15, 2.0, n_high=0), 0.25, BINS)
    assert f.verdict == H and "(100-300 Msun, N=6)" in f.value


def accretion_rows(times, t_form=0.5):
    """A history: 5 sinks formed at t_form (20 particles each), one particle
    accreted at each of ``times``."""
    cre = pd.DataFrame({"gas_id": np.arange(100), "sink_id": np.repeat(np.arange(5), 20),
                        "time": t_form, "mass": 1.0, "at_creation": True})
    times = np.asarray(times, float)
    acc = pd.DataFrame({"gas_id": 100 + np.arange(len(times)), "sink_id": 0, "time": times,
                        "mass": 1.0, "at_creation": False})
    return pd.concat([cre, acc], ignore_index=True)


def test_continuous_accretion_both_ways():
    steady = np.arange(0.55, 5.0, 0.05)
    f = fd.continuous_accretion(accretion_rows(steady), 5.0)
    assert f.verdict == H and f.value.startswith("4.5 Myr of 4.5 Myr")
    gaps = np.r_[np.arange(0.55, 1.5, 0.05), np.arange(3.0, 4.0, 0.05)]
    f = fd.continuous_accretion(accretion_rows(gaps), 5.0)
    assert f.verdict == NO and f.value.startswith("1 Myr of 4.5 Myr")   # 0.5-1.5, 3-4 Myr
    f = fd.continuous_accretion(accretion_rows(steady[steady < 1.5]), 1.5)
    assert f.verdict == NT and "1 Myr after the first sink formation" in f.reason
    assert fd.continuous_accretion(accretion_rows([]).iloc[:0], 5.0).verdict == NT


def test_cluster_count_both_ways():
    life = pd.DataFrame({"cluster": np.arange(40)})
    assert fd.cluster_count(life).verdict == H
    assert fd.cluster_count(life.iloc[:5]).verdict == NO
    f = fd.cluster_count(life.iloc[:24])                  # 24 +- 4.9 straddles two dozen
    assert f.verdict == NT and "straddles" in f.reason
    assert fd.cluster_count(life.iloc[:0]).verdict == NO


def density_profiles(slope, n_clusters=3, n_members=30, noise=0.1, seed=10):
    """Fig. 6.8 rows: member sinks with rho = 1e4 r^slope (log-normal noise) and
    non-members (which must be ignored) at random densities."""
    rng = np.random.default_rng(seed)
    rows = []
    for rank in range(n_clusters):
        r = 10 ** rng.uniform(-1.3, 0.5, n_members)
        rho = 1e4 * r ** slope * rng.lognormal(0, noise, n_members)
        rows.append(pd.DataFrame({"cluster_id": 10 + rank, "rank": rank, "r": r,
                                  "rho_local": rho, "member": True}))
        rows.append(pd.DataFrame({"cluster_id": 10 + rank, "rank": rank,
                                  "r": rng.uniform(5, 50, 20),
                                  "rho_local": 10 ** rng.uniform(-2, 5, 20), "member": False}))
    return pd.concat(rows, ignore_index=True)


def test_density_slope_both_ways():
    f = fd.density_slope(density_profiles(-3.2))
    assert f.verdict == H and "3 clusters" in f.reason
    assert float(f.value.split()[0]) == pytest.approx(-3.2, abs=0.1)
    f = fd.density_slope(density_profiles(-1.0))
    assert f.verdict == NO and "outside" in f.reason
    f = fd.density_slope(density_profiles(-2.7, noise=1.0, seed=3))   # at the band's edge
    assert f.verdict == NT and "crosses an edge" in f.reason
    f = fd.density_slope(density_profiles(-3.2, n_members=5))
    assert f.verdict == NT and ">= 6 members" in f.reason
    # only the three most massive count: a fourth with another slope changes nothing
    four = pd.concat([density_profiles(-3.2), density_profiles(-1.0, n_clusters=4).query(
        "rank == 3")], ignore_index=True)
    assert fd.density_slope(four).value == fd.density_slope(density_profiles(-3.2)).value


def test_merger_age_spread_both_ways():
    rng = np.random.default_rng(12)
    k = np.repeat([0, 1, 2, 3], 5)
    assert fd.merger_age_spread(0.2 + 0.3 * k + rng.normal(0, 0.1, 20), k).verdict == H
    f = fd.merger_age_spread(1.5 - 0.3 * k + rng.normal(0, 0.1, 20), k)
    assert f.verdict == NO and "opposite" in f.reason
    f = fd.merger_age_spread(rng.uniform(0.2, 1.5, 20), k)
    assert f.verdict == NO and "no significant" in f.reason
    one = np.r_[np.zeros(19), 2]
    f = fd.merger_age_spread(rng.uniform(0.2, 1.5, 20), one)
    assert f.verdict == NT and "1 of 20 clusters have merged" in f.reason
    assert fd.merger_age_spread(np.ones(5), k[:5]).verdict == NT


def tidal_systems(q_tid_assoc=1.8, q_kin_assoc=0.6, q_tid_comp=(0.4, 0.5)):
    """Chapter 7 diagnostics: association 0 unbound with tides after 4 Myr (as
    Fig. 7.12), comparisons 1 and 2 with the given ratios throughout."""
    t = np.round(np.arange(0, 5.61, 0.1), 6)
    rows = [pd.DataFrame({"time": t, "system": 0, "q_kin_sph": q_kin_assoc,
                          "q_tid_sph": np.where(t >= 4.0, q_tid_assoc, 0.5)})]
    rows += [pd.DataFrame({"time": t, "system": i + 1, "q_kin_sph": 0.3, "q_tid_sph": q})
             for i, q in enumerate(q_tid_comp)]
    return pd.concat(rows, ignore_index=True)


def tidal_choice(flagged=True, t_min=4.0, comparisons="1 2"):
    return pd.DataFrame({"system": [0], "flagged": [flagged], "t_min": [t_min],
                         "comparisons": [comparisons]})


def test_tidal_unbinding_both_ways():
    f = fd.tidal_unbinding(tidal_systems(), tidal_choice())
    assert f.verdict == H and "2 comparisons" in f.reason
    assert "q_kin 0.6, q_tid 1.8" in f.value
    f = fd.tidal_unbinding(tidal_systems(q_tid_comp=(0.4, 1.5)), tidal_choice())
    assert f.verdict == NO and "comparison(s) 2 unbound" in f.reason
    f = fd.tidal_unbinding(tidal_systems(q_kin_assoc=1.3, q_tid_assoc=2.0), tidal_choice())
    assert f.verdict == NO and "unbound already without tides" in f.reason
    f = fd.tidal_unbinding(tidal_systems(q_tid_assoc=0.9), tidal_choice())
    assert f.verdict == NO and "still bound with tides" in f.reason
    f = fd.tidal_unbinding(tidal_systems(), tidal_choice(flagged=False))
    assert f.verdict == NT and "no association candidate" in f.reason
    f = fd.tidal_unbinding(tidal_systems(), tidal_choice(t_min=5.4))
    assert f.verdict == NT and "maximum compactness (needs 0.5)" in f.reason
    f = fd.tidal_unbinding(tidal_systems(), tidal_choice(comparisons=""))
    assert f.verdict == NT and "no comparison cluster" in f.reason


def test_bootstrap_interval_is_seeded_and_brackets_the_median():
    x = np.random.default_rng(6).normal(10, 1, 200)
    lo, hi = fd.bootstrap_interval(x)
    assert lo < np.median(x) < hi and (lo, hi) == fd.bootstrap_interval(x)


def test_bootstrap_draws_in_blocks_give_the_same_intervals(monkeypatch):
    """Large samples are resampled in blocks (bounded memory): same draws, same answer."""
    x = np.random.default_rng(6).normal(10, 1, 200)
    whole = fd.bootstrap_interval(x), fd.density_slope(density_profiles(-3.2)).uncertainty
    monkeypatch.setattr(fd, "_BOOT_BLOCK", 1000)          # 5 resamples of 200 per block
    assert (fd.bootstrap_interval(x), fd.density_slope(density_profiles(-3.2)).uncertainty) \
        == whole


def test_the_pipeline_writes_findings_md(tmp_path_factory):
    from tracerun import cluster_run
    from workflows.findings_report import FINDINGS_FILE, compute_findings
    from workflows.result import PipelineResult
    _, res = cluster_run(tmp_path_factory)
    path = f"{res.out}/{FINDINGS_FILE}"
    text = open(path).read()
    rows = compute_findings(PipelineResult.from_dir(res.out))
    assert len(rows) >= 24
    for r in rows:
        assert r.verdict in (H, NO, NT) and r.reason
        assert f"**{r.verdict}** |" in text
    for sec in ("| 6.1 |", "| 5.4 |", "| 5.3 |", "| 6.6.5 |", "| 6.6.7 |", "| 7 |",
                "| 5.1.1 |", "| 5.2.1 |", "| 6.6.2 |", "| 6.8 |", "| 7.7 |", "| 8.1 |"):
        assert sec in text
    by = {r.key: r for r in rows}
    assert set(by) >= {"shock_velocity", "density_slope", "tidal_unbinding", "sink_formation",
                       "accretion_densities", "low_density_flow", "continuous_accretion",
                       "cluster_count", "merger_age_spread"}
    # three clusters traced (A and B merge), far from two dozen
    assert by["cluster_count"].value == "3" and by["cluster_count"].verdict == NO
    # rigid clumps with 0.3 pc/Myr dispersions: no shock in the first snapshot
    assert by["shock_velocity"].verdict == NO


def test_the_reservoir_box_edge_is_measured_on_the_first_snapshot(tmp_path_factory):
    """The edge check of the pipeline's reservoir row against a direct computation
    from the series file and the exact event logs' history."""
    from tracerun import cluster_run
    from clustertrace.io import open_series
    from workflows.findings_report import compute_findings
    series, res = cluster_run(tmp_path_factory)
    snap = open_series(series)[0]
    pos, gid = np.asarray(snap.gas["pos"], float), np.asarray(snap.gas["id"], np.int64)
    members = res.table("cluster_table", "members")["sink_id"].to_numpy()
    acc = res.table("history", "accretion")
    later = acc[acc["sink_id"].isin(members) & (acc["time"] > snap.time)]["gas_id"]
    p = pos[np.isin(gid, later.to_numpy())]
    assert len(p) and not len(snap.sinks)           # gas only at t = 0 in this series
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    d = np.minimum(p - lo, hi - p) / (hi - lo)
    expect = d.min()
    row = {r.key: r for r in compute_findings(res)}["reservoir_extent"]
    axis = "xyz"[int(np.argmin(d.min(axis=0)))]
    assert f"nearest edge {100 * expect:.3g} % of the side ({axis})" in row.value
    # the clumps are the whole gas, so their reservoirs reach its edges: clipped
    assert expect < fd.RESERVOIR_EDGE_MIN
    assert row.verdict == NT and "of the box edge: clipped" in row.reason


def test_merger_counts_follow_the_merger_tree():
    """A cluster's mergers include those of the clusters merged into it."""
    from workflows.findings_report import _merger_counts

    class Res:
        def trace_table(self, name):
            assert name == "events"
            return pd.DataFrame({"kind": ["formation", "merger", "merger", "merger", "split"],
                                 "cluster": [5, 1, 2, 1, 1], "other": [-1, 2, 3, 4, 6]})
    # 1 <- 2 <- 3 and 1 <- 4: three mergers for 1; 2 has one; 5 none; the split is not one
    assert _merger_counts(Res(), [1, 2, 5]).tolist() == [3.0, 1.0, 0.0]
