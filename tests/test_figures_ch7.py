"""Chapter 7 figures: the data drawn are the table values, series counts, units.

Tables from a short run of the association scenario (ground-truth systems,
no tracer) and from the small gas series (protosinks, Fig. 7.4 maps).
"""
import os

import numpy as np
import pytest
from matplotlib.quiver import Quiver

from clustertrace.associations import detect_associations
from clustertrace.diagnostics import system_diagnostics, system_map_table
from clustertrace.tidal import tidal_forces
from figures import ch7
from figures.style import read_provenance

import association_scenario as sc


@pytest.fixture(scope="module")
def tables():
    al, snaps = sc.run(t_end=3.0, dt_out=0.2)
    systems = {"L": np.flatnonzero(al.tag == 0), "A": np.flatnonzero(al.tag == 1),
               "B": np.flatnonzero(al.tag == 2)}
    diag = system_diagnostics(snaps, systems, pair_form=False)
    return diag, detect_associations(diag)


@pytest.fixture(scope="module")
def forming():
    snaps, history, _ = sc.forming_series()
    diag = system_diagnostics(snaps, {"S": sc.SINK_IDS[:3], "T": sc.SINK_IDS[3:]},
                              history=history)
    maps = system_map_table(snaps, {"S": sc.SINK_IDS[:3], "T": sc.SINK_IDS[3:]}, [0, 2, 3],
                            history=history)
    return diag, maps


def _xy(line):
    return np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)


def test_fig_7_5_half_mass_radii(tables):
    diag, _ = tables
    r = diag.of("L")
    ax = ch7.fig_7_5(diag.systems, "L").axes[0]
    assert len(ax.lines) == 2
    for line, col, colour in zip(ax.lines, ("hmr_conserved", "hmr_sinks"), ("b", "r")):
        x, y = _xy(line)
        np.testing.assert_array_equal(x, r["time"])
        np.testing.assert_array_equal(y, r[col])
        assert line.get_color() == colour
    assert ax.get_xlabel() == "time [Myr]" and "[pc]" in ax.get_ylabel()
    assert ax.get_yscale() == "log"


def test_fig_7_6_member_densities(tables):
    diag, _ = tables
    ax = ch7.fig_7_6(diag.systems, diag.members, "L").axes[0]
    mem = diag.members[(diag.members["system"] == "L") & diag.members["formed"]]
    ids = np.unique(mem["sink_id"])
    assert len(ax.lines) == len(ids) + 1 == 81
    first = mem[mem["sink_id"] == ids[0]].sort_values("time")
    np.testing.assert_array_equal(_xy(ax.lines[0])[1], first["rho_local"])
    np.testing.assert_array_equal(_xy(ax.lines[-1])[1], diag.of("L")["rho_local_median"])
    assert r"M$_\odot$ pc$^{-3}$" in ax.get_ylabel()


@pytest.mark.parametrize("fig, column, unity", [
    (ch7.fig_7_7, "rho_hmr_sinks", False), (ch7.fig_7_8, "rho_hmr_conserved", False),
    (ch7.fig_7_10, "median_tidal_ratio", True), (ch7.fig_7_11, "q_kin_sph", True),
    (ch7.fig_7_12, "q_tid_sph", True)])
def test_per_system_time_series(tables, fig, column, unity):
    diag, _ = tables
    ax = fig(diag.systems, "L", ["A", "B"]).axes[0]
    assert len(ax.lines) == 3 + unity
    for line, s, colour in zip(ax.lines, ("L", "A", "B"), ("red", "blue", "green")):
        x, y = _xy(line)
        np.testing.assert_array_equal(x, diag.of(s)["time"])
        np.testing.assert_array_equal(y, diag.of(s)[column])
        assert line.get_color() == colour
    if unity:
        assert _xy(ax.lines[-1])[1].tolist() == [1.0, 1.0]
    assert ax.get_xlabel() == "time [Myr]"
    if column.startswith("rho"):
        assert r"[M$_\odot$ pc$^{-3}$]" in ax.get_ylabel()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["association L", "cluster A", "cluster B"]


def test_fig_7_1_protosinks_and_sinks(forming):
    diag, _ = forming
    ax = ch7.fig_7_1(diag.members, "S").axes[0]
    m = diag.members[diag.members["system"] == "S"]
    pre, post = m[~m["formed"]], m[m["formed"]]
    # sinks 100-102 form at 0.5, 0.5, 1.5 Myr; snapshots at 0, 1, 2, 3 Myr
    assert len(pre) == 3 + 1 and len(post) == 2 + 3 + 3
    np.testing.assert_array_equal(ax.collections[0].get_offsets(), pre[["x", "z"]])
    np.testing.assert_array_equal(ax.collections[1].get_offsets(), post[["x", "z"]])
    np.testing.assert_array_equal(ax.collections[1].get_array(), post["time"])
    assert ax.get_xlabel() == "x [pc]" and ax.get_ylabel() == "z [pc]"


def test_fig_7_2_four_times(tables):
    diag, res = tables
    ev = res.evidence.set_index("system").loc["L"]
    times = ch7.compactness_times(diag.systems, "L", ev["t_min"], offset=0.4)
    assert times[1] == pytest.approx(ev["t_min"]) and times[-1] == pytest.approx(3.0)
    assert times[0] == pytest.approx(ev["t_min"] - 0.4)
    assert times[2] == pytest.approx(ev["t_min"] + 0.4)
    fig = ch7.fig_7_2(diag.members, "L", times)
    assert len(fig.axes) == 4
    mem = diag.members[diag.members["system"] == "L"]
    for ax, t in zip(fig.axes, times):
        now = mem[np.isclose(mem["time"], t)]
        np.testing.assert_array_equal(ax.collections[1].get_offsets(), now[["x", "z"]])
        assert f"{t:.2f} Myr" in ax.get_title()


def test_fig_7_2_one_panel_per_distinct_epoch(tables):
    diag, _ = tables
    t = np.unique(diag.members.loc[diag.members["system"] == "L", "time"])
    # maximum compactness at the end: after = end = maximum compactness
    times = [float(t[-4]), float(t[-1]), float(t[-1]), float(t[-1])]
    fig = ch7.fig_7_2(diag.members, "L", times)
    assert len(fig.axes) == len(set(times)) == 2
    titles = [ax.get_title().replace("\n", " ") for ax in fig.axes]
    assert titles[0].startswith("before maximum compactness")
    assert ("maximum compactness = after maximum compactness = end" in titles[1]
            and f"{t[-1]:.2f} Myr" in titles[1])
    assert ch7.distinct_epochs([1.0, 1.0, 2.0, 2.0]) == [
        (1.0, "before maximum compactness = maximum compactness"),
        (2.0, "after maximum compactness = end")]


def test_fig_7_3_velocities_relative_to_the_association(tables):
    diag, _ = tables
    ax = ch7.fig_7_3(diag.final_sinks, diag.members, diag.systems, "L").axes[0]
    qs = [c for c in ax.collections if isinstance(c, Quiver)]
    assert len(qs) == 2
    last = diag.of("L").iloc[-1]
    fs = diag.final_sinks.set_index("sink_id")
    mine = fs.loc[diag.member_sets["L"]]
    np.testing.assert_allclose(qs[1].U, mine["vx"] - last["vx"], rtol=1e-12)
    np.testing.assert_allclose(qs[1].V, mine["vz"] - last["vz"], rtol=1e-12)
    assert len(qs[0].U) == len(fs) - len(mine)
    assert ax.get_xlabel() == "x [pc]" and "[pc/Myr]" in ax.get_title()


def test_fig_7_4_maps(forming):
    diag, maps = forming
    fig = ch7.fig_7_4(maps, "S", ["T"])
    assert len(fig.axes) == 6
    ax = fig.axes[0]                                  # t = 0, x-y
    at = maps[maps["snapshot"] == 0]
    np.testing.assert_array_equal(ax.collections[0].get_offsets(),
                                  at[at["kind"] == "environment"][["x", "y"]])
    gas_s = at[(at["system"] == "S") & (at["kind"] == "gas")]
    np.testing.assert_array_equal(ax.collections[1].get_offsets(), gas_s[["x", "y"]])
    assert fig.axes[1].get_ylabel() == "z [pc]" and "0.00 Myr" in ax.get_title()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["association S: sinks", "association S: gas still to be accreted",
                      "cluster T: sinks", "cluster T: gas still to be accreted",
                      "other gas (sample)"]


def test_fig_7_4_three_epochs_when_maximum_compactness_is_at_an_end(forming):
    from workflows.stages import _map_epochs
    for k_min in (0, 9):
        ep = _map_epochs(10, k_min)
        assert sorted(ep) == [0, 4, 9] and ep[4] == "midway"
        assert "maximum compactness" in ep[k_min]
    assert _map_epochs(10, 6) == {0: "first snapshot", 6: "maximum compactness",
                                  9: "last snapshot"}
    _, maps = forming
    maps = maps.copy()
    maps.attrs["epochs"] = {"0": "first snapshot", "2": "midway",
                            "3": "last snapshot = maximum compactness"}
    fig = ch7.fig_7_4(maps, "S", ["T"])
    titles = [ax.get_title() for ax in fig.axes]
    assert len(titles) == 6
    assert titles[2].startswith("midway") and titles[4].startswith("last snapshot = max")


def test_fig_7_9_is_the_tidal_construction():
    fig = ch7.fig_7_9(n_members=12)
    a, b = fig.axes
    qa = [c for c in a.collections if isinstance(c, Quiver)]
    qb = [c for c in b.collections if isinstance(c, Quiver)]
    assert len(qa) == 2 and len(qb) == 3
    green, gold, red = qb
    np.testing.assert_allclose(red.U, green.U + gold.U, atol=1e-12)
    np.testing.assert_allclose(red.V, green.V + gold.V, atol=1e-12)
    # the green arrows are the tidal forces of the green source, up to the drawing scale
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(12)])
    tf = tidal_forces(ring, np.ones(12), [[4.0, 0.0, 0.0]], [1.0]).tidal
    k = green.U[0] / tf[0, 0]
    np.testing.assert_allclose(green.U, k * tf[:, 0], rtol=1e-9)
    # expansive on the axis towards the source (member 0 at +x), compressive at 90 degrees
    assert green.U[0] > 0 and green.V[3] < 0


def test_draw_chapter7_gallery_entries(tables, forming, tmp_path):
    diag, res = tables
    entries = ch7.draw_chapter7(diag, res, str(tmp_path), {"source": "test"},
                                comparisons=["A", "B"])
    numbers = [e["number"] for e in entries]
    assert numbers == ["7.1", "7.2", "7.3", "7.5", "7.6", "7.7", "7.8", "7.9", "7.10",
                       "7.11", "7.12"]               # 7.4 needs maps
    for e in entries:
        assert os.path.exists(e["path"]) and e["caption"]
    prov = read_provenance(entries[-1]["path"])
    assert prov["figure"] == "7.12" and prov["source"] == "test"
    assert prov["system"] == "L" and prov["comparisons"] == ["A", "B"]
    # tables as a mapping (as loaded by a pipeline), a named system and maps
    fdiag, maps = forming
    tabs = {"systems": fdiag.systems, "members": fdiag.members,
            "final_sinks": fdiag.final_sinks}
    out = ch7.draw_chapter7(tabs, None, str(tmp_path / "named"), {}, system="S",
                            comparisons=["T"], maps=maps)
    assert [e["number"] for e in out][:4] == ["7.1", "7.2", "7.3", "7.4"] and len(out) == 12
    assert "not flagged" in out[0]["caption"]
    with pytest.raises(ValueError, match="name the system"):
        ch7.draw_chapter7(tabs, None, str(tmp_path), {})
