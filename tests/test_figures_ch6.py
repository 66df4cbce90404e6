"""Chapter 4 and 6 figures from the stored tables of the known-answer cluster
series: 24 sinks in three clumps; clumps A and B (8 sinks each) merge into one
16-sink cluster (a major merger), clump C stays an 8-sink cluster."""
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from clusterseries import final_sink_masses
from figure_checks import legend_off_axes, overlapping_ticklabels
from figures import ch4, ch6
from tracerun import cluster_run
from workflows.figures_stage import Inputs

FINAL = final_sink_masses()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return cluster_run(tmp_path_factory)[1]


@pytest.fixture(scope="module")
def inp(run):
    return Inputs(run)


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def test_known_answers_of_the_run(run):
    final = run.table("cluster_table", "final")
    assert final["n_sinks"].tolist() == [16, 8]
    members = run.table("cluster_table", "members")
    for row in final.itertuples():
        ids = members.loc[members["cluster_id"] == row.cluster_id, "sink_id"]
        assert row.m_sinks == pytest.approx(sum(FINAL[i] for i in ids))
    ev = run.trace_table("events")
    mer = ev[ev["kind"] == "merger"]
    assert len(mer) == 1 and bool(mer["major"].iloc[0])


def test_4_2_schematic_has_the_six_events():
    fig = ch4.fig_4_2()
    titles = [ax.get_title() for ax in fig.axes]
    assert len(titles) == 6
    for word in ("merger", "split", "formation", "dissolution", "accretion", "ejection"):
        assert any(word in t for t in titles)


def test_6_1_lines_equal_totals(run):
    tot = run.table("totals", "totals")
    fig = ch6.fig_6_1(tot)
    ax, ax2 = fig.axes[:2]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), tot["m_sinks_total"])
    np.testing.assert_allclose(ax.lines[1].get_ydata(), tot["m_clustered"])
    assert tot["n_clusters"].tolist() == [len(run.clusters(i)) for i in range(len(tot))]
    assert ax.lines[0].get_ydata()[-1] == pytest.approx(sum(FINAL.values()))
    assert ax2.get_ylabel() == "number of clusters"


def test_6_2_sinks_and_cluster_circles(inp):
    last = inp.last_sinks()
    cl = inp.at_last_time(inp.table("cluster_table", "clusters"))
    fig = ch6.fig_6_2(inp.table("maps", "last_xz"), last, cl)
    ax = fig.axes[0]
    sinks, circles = ax.collections[0], ax.collections[1]
    assert len(sinks.get_offsets()) == 24
    np.testing.assert_allclose(sinks.get_offsets(), last[["x", "z"]].to_numpy())
    assert len(circles.get_offsets()) == 2
    assert ax.get_ylabel() == "z [pc]"
    assert "g cm$^{-2}$" in fig.axes[1].get_ylabel()
    # sinks stand out over the grey gas: large, coloured, edged markers
    assert (sinks.get_sizes() >= 15).all()
    assert (sinks.get_linewidths() > 0).all()
    face, edge = sinks.get_facecolors()[0], sinks.get_edgecolors()[0]
    assert np.abs(face[:3] - edge[:3]).sum() > 1.0            # edge contrasts with face
    assert np.ptp(face[:3]) > 0.3                             # not a grey
    assert legend_off_axes(fig, ax)


def test_6_3_colours_are_star_formation_ages(inp):
    last = inp.last_sinks()
    fig = ch6.fig_6_3(last)
    sc = fig.axes[0].collections[0]
    np.testing.assert_allclose(sc.get_array(), last["sf_age"])
    # the sink's star formation age is t minus its mean accretion time: positive
    assert (last["sf_age"] > 0).all()


def test_6_4_eight_maps_and_member_sinks(inp):
    panels = [tuple(inp.table("maps", f"zoom_{j}{p}") for p in ("", "/cluster", "/sinks"))
              for j in range(4)]
    fig = ch6.fig_6_4(panels)
    map_axes = [ax for ax in fig.axes if ax.images]
    assert len(map_axes) == 8
    # the cluster's gas map holds only gas still to be accreted: at the end none
    assert panels[-1][1]["sigma"].sum() == 0.0 and panels[0][1]["sigma"].sum() > 0
    # all 16 member sinks at the end, none at t = 0
    assert len(panels[0][2]) == 0 and len(panels[-1][2]) == 16
    assert len(map_axes[-1].collections[0].get_offsets()) == 16


def test_6_5_gas_coloured_by_final_cluster_mass(inp):
    acc = inp.table("maps", "scatter_t0")
    final, _ = inp.final()
    cg = acc[acc["cluster_id"] >= 0]
    fig = ch6.fig_6_5(inp.table("maps", "t0_xy"), cg)
    sc = fig.axes[0].collections[0]
    assert len(sc.get_offsets()) == len(cg) == len(acc)      # all sinks end clustered
    assert sorted(np.unique(sc.get_array())) == pytest.approx(sorted(final["m_conserved"]))


def test_6_6_paths_and_formation_sites_of_both_clusters(inp):
    sites = inp.table("figure_data", "accretion_6_6")
    paths = inp.table("figure_data", "paths_6_6")
    form = inp.table("figure_data", "formation_6_6")
    fig = ch6.fig_6_6(sites, paths, form)
    ax = fig.axes[0]
    lines, pts, dots = ax.collections[0], ax.collections[1], ax.collections[2]
    assert len(lines.get_segments()) == 24 and len(dots.get_offsets()) == 24
    assert len(pts.get_offsets()) == np.isfinite(sites["dx"]).sum() > 0
    np.testing.assert_allclose(pts.get_array(), sites.loc[np.isfinite(sites["dx"]), "t_acc"])


def test_6_7_two_epochs(inp):
    s = inp.table("figure_data", "sinks_6_7")
    fig = ch6.fig_6_7(s[np.isfinite(s["n_proto0"])])
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert titles == ["t = 0.6 Myr", "t = 0.7 Myr"]
    assert "M$_\\odot$ pc$^{-3}$" in fig.axes[0].get_ylabel()


def test_6_7_tick_labels_do_not_overlap():
    rng = np.random.default_rng(11)
    n = 40
    s = pd.DataFrame({"time": np.repeat([1.3, 1.5], n),
                      "n_proto0": 10 ** rng.uniform(np.log10(700), np.log10(4500), 2 * n),
                      "rho_local": 10 ** rng.uniform(-0.7, 1.0, 2 * n),
                      "cluster_id": np.where(rng.random(2 * n) < 0.4, 1, -1),
                      "m_cluster": 2000.0})
    s.loc[s["cluster_id"] < 0, "m_cluster"] = np.nan
    fig = ch6.fig_6_7(s)
    for ax in fig.axes[:2]:
        assert overlapping_ticklabels(fig, ax.xaxis) == []
        assert overlapping_ticklabels(fig, ax.yaxis) == []


def test_6_8_profiles_and_slopes(inp):
    prof = inp.table("figure_data", "profiles_6_8")
    slopes = inp.table("figure_data", "slopes_6_8")
    fig = ch6.fig_6_8(prof, slopes)
    ax = fig.axes[0]
    coloured = ax.collections[1:]
    assert len(coloured) == 2 and all(len(c.get_offsets()) == 24 for c in coloured)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(f"{slopes['slope'].iloc[0]:.2f}" in lab for lab in labels)


def test_6_10_one_line_per_final_cluster(inp):
    res = inp.table("cluster_reservoirs", "cluster_reservoirs")
    fig = ch6.fig_6_10(res)
    lines = fig.axes[0].lines
    assert len(lines) == 2
    # conserved mass is constant along each track
    for _, g in res.groupby("cluster_id"):
        assert np.ptp(g["m_conserved"]) < 1e-9 * g["m_conserved"].max()
    got = sorted(ln.get_ydata()[-1] for ln in lines)
    want = sorted(res[res["time"] == res["time"].max()]["hmr_conserved"])
    assert got == pytest.approx(want)


def test_6_11_mass_vs_twice_hmr(inp):
    cl = inp.clusters()
    ref = inp.table("figure_data", "mass_radius_reference")
    fig = ch6.fig_6_11(cl, ref)
    ax = fig.axes[0]
    pts = ax.collections[0].get_offsets()
    ok = cl["hmr_sinks"] > 0
    np.testing.assert_allclose(pts[:, 0], 2 * cl.loc[ok, "hmr_sinks"])
    np.testing.assert_allclose(pts[:, 1], cl.loc[ok, "m_sinks"])
    # three iso-density, two iso-potential lines and the clump relation
    assert len(ax.lines) == 6
    assert legend_off_axes(fig, ax)            # the legend hides no line (rho = 1 ...)
    iso = ref[(ref["kind"] == "density") & (ref["value"] == 100.0)]
    np.testing.assert_allclose(iso["M"], 4 / 3 * np.pi * 100.0 * iso["R"] ** 3)
    # clumps: log10 M = 3.42 + 1.67 log10(R / 2); at R = 2 pc, 10^3.42 Msun
    clumps = ref[ref["kind"] == "clumps"]
    slope = np.polyfit(np.log10(clumps["R"]), np.log10(clumps["M"]), 1)[0]
    assert slope == pytest.approx(1.67, abs=1e-12)
    np.testing.assert_allclose(np.interp(np.log10(2.0), np.log10(clumps["R"]),
                                         np.log10(clumps["M"])), 3.42, atol=1e-12)
    drawn = [ln for ln in ax.lines if ln.get_color() == "magenta"]
    assert len(drawn) == 1 and "Urquhart" in drawn[0].get_label()


def test_6_12_6_18_6_19_all_clusters_all_times(inp):
    cl = inp.clusters()
    for fn, col in ((ch6.fig_6_12, "j_spec"), (ch6.fig_6_18, "sf_age_mean"),
                    (ch6.fig_6_19, "sf_age_dispersion")):
        fig = fn(cl)
        sc = fig.axes[0].collections[0]
        ok = np.isfinite(cl[col]) & (cl[col] > 0 if col == "j_spec" else True)
        np.testing.assert_allclose(sc.get_offsets()[:, 1], cl.loc[ok, col])
        np.testing.assert_allclose(sc.get_array(), cl.loc[ok, "time"])
        assert fig.axes[1].get_ylabel() == "time [Myr]"
        plt.close(fig)


def test_6_13_one_arrow_per_cluster(inp):
    last = inp.at_last_time(inp.clusters())
    fig = ch6.fig_6_13(inp.last_sinks(), last)
    q = [c for c in fig.axes[0].collections if c.__class__.__name__ == "Quiver"][0]
    assert q.N == 2
    np.testing.assert_allclose(q.get_array(), np.linalg.norm(
        last[["Lx", "Ly", "Lz"]].to_numpy(), axis=1))


def test_6_13_projection_holds_the_largest_component():
    rng = np.random.default_rng(5)
    sinks = pd.DataFrame(rng.normal(size=(30, 3)), columns=["x", "y", "z"])
    L = np.column_stack([rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3), [5.0, -4.0, 6.0]])
    L[:, [1, 2]] = L[:, [2, 1]]                        # the largest component is L_y
    clusters = pd.DataFrame({"x": [0.0, 1.0, -1.0], "y": [0.5, 0.0, -0.5],
                             "z": [0.2, -0.2, 0.0], "Lx": L[:, 0], "Ly": L[:, 1],
                             "Lz": L[:, 2]})
    assert ch6.projection_of_largest_component(L) in ((0, 1), (1, 2))
    fig = ch6.fig_6_13(sinks, clusters)
    ax = fig.axes[0]
    q = [c for c in ax.collections if c.__class__.__name__ == "Quiver"][0]
    i, j = ch6.projection_of_largest_component(L)
    mag = np.linalg.norm(L, axis=1)
    np.testing.assert_allclose(q.U, L[:, i] / mag)
    np.testing.assert_allclose(q.V, L[:, j] / mag)
    # the arrows show most of each vector (x-z would show almost nothing)
    assert (np.hypot(q.U, q.V) > 0.9).all()
    labels = ax.get_xlabel() + ax.get_ylabel()
    assert "y [pc]" in labels and "largest component $L_y$" in labels
    assert legend_off_axes(fig, ax)


def test_6_14_member_sinks_of_the_second_cluster(inp):
    vd = inp.table("figure_data", "velocity_6_14")
    fig = ch6.fig_6_14(vd)
    gas, sinks = fig.axes[0].collections[0], fig.axes[0].collections[1]
    assert len(sinks.get_offsets()) == 8          # the 8-sink cluster (second by mass)
    assert (gas.get_offsets()[:, 0] <= 3.0).all()
    assert "km s$^{-1}$" in fig.axes[0].get_ylabel()


def test_6_15_two_tracks_with_arrows(inp):
    res = inp.table("cluster_reservoirs", "cluster_reservoirs")
    final, _ = inp.final()
    track = res[res["cluster_id"] == final["cluster_id"].iloc[1]]
    fig = ch6.fig_6_15(track)
    ax = fig.axes[0]
    n_cons = np.isfinite(track["sphericity_conserved"]).sum()
    n_sinks = (np.isfinite(track["sphericity_sinks"]) & np.isfinite(track["slope_sinks"])).sum()
    assert [len(c.get_offsets()) for c in ax.collections] == [n_cons, n_sinks]
    assert len(ax.texts) == (n_cons - 1) + (n_sinks - 1)     # one arrow per step


def test_6_16_two_highlighted_tracks(inp):
    cl = inp.clusters()
    final, _ = inp.final()
    tracks = [cl[cl["cluster_id"] == c] for c in final["cluster_id"].head(2)]
    fig = ch6.fig_6_16(cl, tracks)
    ax = fig.axes[0]
    assert [ln.get_color() for ln in ax.lines] == ["r", "b"]
    np.testing.assert_allclose(ax.lines[0].get_ydata(),
                               tracks[0].sort_values("time")["f_acc_clustered"])
    assert legend_off_axes(fig, ax)
    assert (cl["f_acc_clustered"].between(0, 1)).all()


def test_6_17_one_panel_per_final_cluster(inp):
    acc = inp.table("figure_data", "accretion_6_17")
    paths = inp.table("figure_data", "paths_6_17")
    form = inp.table("figure_data", "formation_6_17")
    fig = ch6.fig_6_17(acc, paths, form)
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert len(axes) == 2                        # only two final clusters
    assert len(axes[0].lines) == 16 and len(axes[1].lines) == 8   # one path per member
    np.testing.assert_allclose(axes[0].collections[0].get_offsets()[:, 1],
                               acc.loc[acc["rank"] == 0, "t_acc"])
    assert axes[0].get_ylabel() == "time [Myr]"
    assert legend_off_axes(fig, axes)


def test_6_17_no_path_for_a_one_sink_cluster():
    rng = np.random.default_rng(2)
    t = np.linspace(0.1, 1.0, 6)
    paths = pd.concat([pd.DataFrame({"rank": 0, "sink_id": k, "time": t,
                                     "r": rng.uniform(0.1, 2.0, len(t))}) for k in (1, 2, 3)]
                      + [pd.DataFrame({"rank": 1, "sink_id": 9, "time": t, "r": 0.0})])
    acc = pd.DataFrame({"rank": rng.integers(0, 2, 50), "r": rng.uniform(0, 2, 50),
                        "t_acc": rng.uniform(0, 1, 50)})
    form = pd.DataFrame({"rank": [0, 0, 0, 1], "r": [0.5, 0.7, 0.9, 0.0],
                         "t_form": [0.1, 0.2, 0.3, 0.1]})
    fig = ch6.fig_6_17(acc, paths, form)
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert len(axes) == 2
    assert len(axes[0].lines) == 3                    # one path per sink of rank 0
    assert len(axes[1].lines) == 0                    # one sink: no line from r = 0
    assert "one sink" in axes[1].get_title()

    # sink 1 alone in its cluster at first (r = 0): its path starts when sink 2 joins
    early = pd.DataFrame({"rank": 0, "sink_id": 1, "time": [0.0, 0.05], "r": 0.0})
    fig = ch6.fig_6_17(acc, pd.concat([early, paths]), form)
    ax = [ax for ax in fig.axes if ax.get_title()][0]
    assert len(ax.lines) == 3
    assert min(np.min(ln.get_ydata()) for ln in ax.lines) == pytest.approx(t[0])
    assert all((np.asarray(ln.get_xdata()) > 0).all() for ln in ax.lines)
