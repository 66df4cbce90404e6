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


def test_reservoir_extent_both_ways():
    assert fd.reservoir_extent(reservoirs(10.0)).verdict == H
    assert fd.reservoir_extent(reservoirs(1.5)).verdict == NO
    assert fd.reservoir_extent(reservoirs(1.5).iloc[:0]).verdict == NT
    f = fd.reservoir_extent(reservoirs(3.0, n=6, spread=0.5, seed=1))      # straddles the threshold
    assert f.verdict == NT and "straddles" in f.reason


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


def test_bootstrap_interval_is_seeded_and_brackets_the_median():
    x = np.random.default_rng(6).normal(10, 1, 200)
    lo, hi = fd.bootstrap_interval(x)
    assert lo < np.median(x) < hi and (lo, hi) == fd.bootstrap_interval(x)


def test_the_pipeline_writes_findings_md(tmp_path_factory):
    from tracerun import cluster_run
    from workflows.findings_report import FINDINGS_FILE, compute_findings
    from workflows.result import PipelineResult
    _, res = cluster_run(tmp_path_factory)
    path = f"{res.out}/{FINDINGS_FILE}"
    text = open(path).read()
    rows = compute_findings(PipelineResult.from_dir(res.out))
    assert len(rows) >= 15
    for r in rows:
        assert r.verdict in (H, NO, NT) and r.reason
        assert f"**{r.verdict}** |" in text
    for sec in ("| 6.1 |", "| 5.4 |", "| 5.3 |", "| 6.6.5 |", "| 6.6.7 |", "| 7 |"):
        assert sec in text
