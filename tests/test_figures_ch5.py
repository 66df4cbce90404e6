"""Chapter 5 figures: each drawn from the stored tables of a run on the
known-answer cluster series; the tests check the data drawn, not just that
something was drawn."""
import matplotlib.pyplot as plt
import numpy as np
import pytest

import pandas as pd

from clusterseries import final_sink_masses
from figure_checks import legend_off_axes
from figures import ch5
from figures.style import map_image
from tracerun import cluster_run

M_GAS_TOTAL = 3 * 900 * 8.0          # gas mass of the first snapshot [Msun]
FINAL = final_sink_masses()           # sink id -> final mass [Msun]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return cluster_run(tmp_path_factory)[1]


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def test_5_1_draws_the_vy_map_in_kms(run):
    vmap = run.table("maps", "t0_xy")
    fig = ch5.fig_5_1(vmap)
    ax = fig.axes[0]
    drawn = np.ma.filled(ax.images[0].get_array().astype(float), np.nan)
    vy, _ = map_image(vmap, "vy_kms")
    shown = np.isfinite(drawn)
    assert shown.sum() > 0.05 * drawn.size            # the three clumps (~10 % of the box)
    np.testing.assert_allclose(drawn[shown], vy[shown])
    assert "km s" in fig.axes[1].get_ylabel()
    assert ax.get_xlabel() == "x [pc]" and ax.get_ylabel() == "y [pc]"
    # the map holds all gas mass on it (column density conserves mass)
    assert vmap.attrs["mass_in"] > 0.999 * vmap.attrs["mass_total"]
    assert vmap.attrs["mass_total"] == pytest.approx(M_GAS_TOTAL)


def test_5_2_every_accreted_particle_coloured_by_its_time(run):
    acc = run.table("maps", "scatter_t0")
    # every gas particle of the run ends in a sink: mass accreted = sink masses
    assert acc["mass"].sum() == pytest.approx(sum(FINAL.values()))
    fig = ch5.fig_5_2(run.table("maps", "t0_xy"), acc)
    sc = fig.axes[0].collections[0]
    np.testing.assert_allclose(sc.get_offsets(), acc[["x", "y"]].to_numpy())
    np.testing.assert_allclose(sc.get_array(), acc["t_acc"])
    assert len(fig.axes[0].images) == 1                 # the grey column density
    assert fig.axes[1].get_ylabel() == "accretion time [Myr]"


def test_5_3_cities_grey_layer_holds_all_gas_mass(run):
    cities = run.table("maps", "scatter_t0/cities")
    acc = run.table("maps", "scatter_t0")
    fig = ch5.fig_5_3(cities, acc)
    ax = fig.axes[0]
    mesh, sc = ax.collections[0], ax.collections[1]
    assert np.nansum(mesh.get_array()) == pytest.approx(M_GAS_TOTAL)
    np.testing.assert_allclose(sc.get_offsets()[:, 1], acc["n"])
    assert ax.get_yscale() == "log" and "cm$^{-3}$" in ax.get_ylabel()


def test_5_4_bin_means_and_plateau_at_the_mean_final_mass(run):
    bins = run.table("presink", "bins_mass")
    fig = ch5.fig_5_4(bins)
    ax = fig.axes[0]
    cont = ax.containers
    assert len(cont) == 1                    # all 24 final masses in 300-1000 Msun
    line = cont[0].lines[0]
    np.testing.assert_allclose(line.get_ydata(), bins["mean"])
    # at 30 pc the whole reservoir is enclosed: the mean final sink mass
    assert line.get_ydata()[-1] == pytest.approx(np.mean(list(FINAL.values())))
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lab.startswith("300-1000") and "(24)" in lab for lab in labels)
    # r_in and r_out of the sinks (0.05, 0.1 pc) as vertical lines
    vlines = sorted(ln.get_xdata()[0] for ln in ax.lines if ln.get_linestyle() in ("--", ":"))
    assert vlines == pytest.approx([0.05, 0.1])
    assert ax.get_xlabel() == "distance from protosink [pc]"
    assert "M$_\\odot$" in ax.get_ylabel()


def test_5_5_binding_ratio_lines(run):
    bins = run.table("presink", "bins_binding")
    fig = ch5.fig_5_5(bins)
    ax = fig.axes[0]
    line = ax.containers[0].lines[0]
    ok = (bins["n"] > 0) & (bins["mean"] > 0)
    np.testing.assert_allclose(line.get_ydata(), bins.loc[ok, "mean"])
    assert any(np.allclose(ln.get_ydata(), 1.0) for ln in ax.lines)   # bound below 1
    assert "E_{\\rm grav}" in ax.get_ylabel()


def test_5_6_dots_per_reservoir_and_bin_means(run):
    res = run.table("reservoirs", "reservoirs")
    bins = run.table("reservoirs", "hmr_age_bins")
    fig = ch5.fig_5_6(res, bins)
    ax = fig.axes[0]
    small, big = ax.collections[0], ax.collections[1]
    ok = res["hmr_defined"] & (res["hmr"] > 0)
    assert len(small.get_offsets()) == ok.sum() > 0
    np.testing.assert_allclose(small.get_offsets()[:, 1], res.loc[ok, "hmr"])
    assert len(big.get_offsets()) == (bins["hmr_mean"] > 0).sum()
    assert ax.get_xlabel() == "sink age [Myr]"
    # ages before formation are negative
    assert small.get_offsets()[:, 0].min() < 0


def test_5_5_5_6_legends_off_the_data(run):
    fig = ch5.fig_5_5(run.table("presink", "bins_binding"))
    assert legend_off_axes(fig, fig.axes[0])
    fig = ch5.fig_5_6(run.table("reservoirs", "reservoirs"),
                      run.table("reservoirs", "hmr_age_bins"))
    assert legend_off_axes(fig, fig.axes[0])


def test_5_7_three_ratio_lines(run):
    bins = run.table("timescales", "timescale_bins")
    fig = ch5.fig_5_7(bins)
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.lines}
    for col, label, _ in ch5.TIMESCALES:
        assert col.startswith("median_")
        b = bins[(bins["count"] >= ch5.MIN_BIN_COUNT) & np.isfinite(bins[col])
                 & (bins[col] > 0)]
        np.testing.assert_allclose(lines[label].get_ydata(), b[col])
        np.testing.assert_allclose(lines[label].get_xdata(), b["n_mid"])
    assert "cm$^{-3}$" in ax.get_xlabel()


def test_5_7_medians_with_counts_and_sparse_bins_masked():
    rng = np.random.default_rng(7)
    counts = np.array([0, 3, ch5.MIN_BIN_COUNT - 1, ch5.MIN_BIN_COUNT, 40, 200])
    n_lo = np.geomspace(1.0, 1e6, len(counts) + 1)
    rows = []
    for c, lo, hi in zip(counts, n_lo[:-1], n_lo[1:]):
        # skewed ratios: the mean lies well above the median
        x = {k: rng.lognormal(0.0, 1.5, c) for k in ("clump", "core", "flow")}
        rows.append({"n_lo": lo, "n_hi": hi, "n_mid": np.sqrt(lo * hi), "count": int(c),
                     **{f"mean_{k}": v.mean() if c else np.nan for k, v in x.items()},
                     **{f"median_{k}": np.median(v) if c else np.nan
                        for k, v in x.items()}})
    bins = pd.DataFrame(rows)
    fig = ch5.fig_5_7(bins)
    ax = fig.axes[0]
    dense = bins[bins["count"] >= ch5.MIN_BIN_COUNT]
    for col, label, _ in ch5.TIMESCALES:
        ln = [x for x in ax.lines if x.get_label() == label][0]
        np.testing.assert_allclose(ln.get_xdata(), dense["n_mid"])       # sparse masked
        np.testing.assert_allclose(ln.get_ydata(), dense[col])           # the medians
        kind = col.split("_", 1)[1]
        assert not np.allclose(ln.get_ydata(), dense[f"mean_{kind}"])
    shown = sorted(int(t.get_text()) for t in ax.texts)
    assert shown == sorted(dense["count"].tolist())                      # count per bin
    assert "median" in ax.get_ylabel()
    assert legend_off_axes(fig, ax)


def test_5_8_histograms_hold_all_and_accreted_mass(run):
    dm = run.table("density_mass", "density_mass")
    t_cov = dm.attrs["t_covered"]
    assert 0.6 < t_cov < 0.8                             # the run lasts 0.7 Myr
    # no window longer than the run; 1, 2, 5 Myr merge into one ending with the run
    assert max(dm.attrs["times"]) <= t_cov * (1 + 1e-9)
    assert tuple(dm.attrs["times_dropped"]) == (1.0, 2.0, 5.0)
    assert dm.attrs["times"] == pytest.approx((0.5, t_cov))
    fig = ch5.fig_5_8(dm)
    steps = fig.axes[0].patches
    assert len(steps) == 1 + 2                           # all gas + two windows
    vals = [p.get_data().values for p in steps]
    assert vals[0].sum() == pytest.approx(M_GAS_TOTAL)
    # everything is accreted by the end of the run
    assert vals[2].sum() == pytest.approx(sum(FINAL.values()))
    assert vals[1].sum() < vals[2].sum()                 # within 0.5 Myr: less
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "end of the run" in labels[-1]
    assert "1, 2, 5 Myr omitted" in fig.axes[0].get_title()
    assert "cm$^{-3}$" in fig.axes[0].get_xlabel()
    assert legend_off_axes(fig, fig.axes[0])


def test_5_9_sfe_lines_equal_eq_5_5_column(run):
    dm = run.table("density_mass", "density_mass")
    fig = ch5.fig_5_9(dm)
    lines = [ln for ln in fig.axes[0].lines]
    windows = dm.attrs["times"]
    assert len(lines) == len(windows) == 2
    for ln, T in zip(lines, windows):
        s = dm[f"sfe_ff_{T:g}"]
        ok = np.isfinite(s) & (s > 0)
        np.testing.assert_allclose(ln.get_ydata(), s[ok])
        # eq. 5.5 by hand, each window normalised by the time it covers (<= the run)
        assert T <= dm.attrs["t_covered"] * (1 + 1e-9)
        np.testing.assert_allclose(ln.get_ydata(), (dm.loc[ok, f"m_acc_{T:g}"]
                                                    / dm.loc[ok, "m_all"])
                                   / (T / dm.loc[ok, "t_ff"]))
