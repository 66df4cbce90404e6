"""``clustertrace trace`` / ``clustertrace figures``: end to end on the
known-answer cluster series and on (part of) the shared Phantom run, cached
reruns that recompute nothing, resumption after a kill, skipped figures."""
import glob
import os
import re

import numpy as np
import pandas as pd
import pytest

import clustertrace as ct
from clusterseries import write_cluster_series
from conftest import SHARED_DATA
from figures.style import read_provenance
from workflows import figures_stage as fs
from workflows import pipeline as pl
from workflows.cli import main
from workflows.config import ConfigError, load_config

PHANTOM = os.path.join(SHARED_DATA, "phantom-cluster")


def _done_manifests(out):
    return {p: os.stat(p).st_mtime_ns
            for p in glob.glob(os.path.join(out, "cache", "*", "*", "done.json"))}


@pytest.fixture(scope="module")
def traced(tmp_path_factory):
    """`clustertrace trace` on the cluster series: (series, out, stdout)."""
    root = tmp_path_factory.mktemp("trace")
    series = root / "series"
    write_cluster_series(str(series))
    out = root / "out"
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["trace", str(series), "--out", str(out), "--quiet"])
    assert rc == 0
    return series, out, buf.getvalue()


def test_trace_summary_and_gallery(traced):
    series, out, text = traced
    assert "accretion history: exact" in text
    assert "sinks at the end: 24" in text
    assert "clusters found: 3 traced, 2 at the end; mergers (major / minor): 1 / 0" in text
    assert "figures: 42 drawn, 0 skipped" in text
    # chapter 7: three bound clumps, none torn apart, so nothing is flagged and
    # the best-scoring traced cluster is shown
    assert "associations flagged: 0; chapter 7 shows traced cluster" in text
    # the shown (best-scoring) system still gets its comparison clusters
    choice = pl.PipelineResult.from_dir(out).table("associations", "choice").iloc[0]
    assert not choice["flagged"] and len(choice["comparisons"].split()) >= 1
    assert str(int(choice["system"])) not in choice["comparisons"].split()
    assert f"gallery: {out / 'figures' / 'index.html'}" in text
    assert re.search(r"peak memory \d+ MB", text)
    html = (out / "figures" / "index.html").read_text()
    for spec in fs.FIGURES:
        assert f'id="fig-{spec.number}"' in html
    assert "mergers (major / minor)</th><td>1 / 0" in html
    prov = read_provenance(out / "figures" / "fig_5_4.png")
    assert prov["figure"] == "5.4" and prov["inputs"] == ["presink/bins_mass"]
    assert prov["source"] == str(series) and prov["config"]["tables"]["mass_bins"] == \
        [100.0, 300.0, 1000.0]


def test_rerun_recomputes_nothing(traced, capsys, monkeypatch):
    series, out, _ = traced
    before = _done_manifests(out)
    monkeypatch.setattr(fs, "FIGURES", fs.FIGURES[:2])
    assert main(["trace", str(series), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    comp = eval(re.search(r"stages computed: (\{.*\}) \(", text).group(1))
    assert set(comp) >= {"history", "clusters", "trace", "sink_table", "cluster_table",
                         "presink", "figure_data", "maps"}
    assert all(v == 0 for v in comp.values()) and "(0 recomputed)" in text
    assert _done_manifests(out) == before              # no stage result rewritten


def test_figures_command_redraws_from_stored_tables(traced, capsys, monkeypatch):
    _, out, _ = traced
    before = _done_manifests(out)
    png = out / "figures" / "fig_6_1.png"
    png.unlink()
    monkeypatch.setattr(fs, "FIGURES", [f for f in fs.FIGURES if f.number in ("6.1", "6.9")])
    assert main(["figures", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "2 drawn, 0 skipped" in text and png.stat().st_size > 5000
    assert _done_manifests(out) == before
    assert main(["figures", str(out / "nowhere")]) == 2
    assert "no run record" in capsys.readouterr().err


def test_resume_after_a_kill_in_a_table_stage(tmp_path, monkeypatch):
    series = tmp_path / "series"
    write_cluster_series(str(series))
    import clustertrace.reservoirs as res_mod
    real = res_mod.presink_profiles
    calls = {"n": 0}

    def dies_on_second(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt("killed")
        return real(*a, **k)

    monkeypatch.setattr(res_mod, "presink_profiles", dies_on_second)
    with pytest.raises(KeyboardInterrupt):
        pl.Pipeline(series, tmp_path / "out", progress=False).run()
    monkeypatch.setattr(res_mod, "presink_profiles", real)
    r = pl.Pipeline(series, tmp_path / "out", progress=False).run()
    done_before = ("history", "trace", "potential_change", "totals", "sink_table",
                   "cluster_table", "cluster_reservoirs", "reservoirs")
    assert all(r.computed[s] == 0 for s in done_before) and r.computed["clusters"] == 0
    assert all(r.computed[s] == 1 for s in ("presink", "timescales", "density_mass",
                                            "figure_data", "maps"))
    fresh = pl.Pipeline(series, tmp_path / "fresh", progress=False).run()
    for stage, name in (("presink", "profiles"), ("presink", "bins_binding"),
                        ("reservoirs", "reservoirs"), ("cluster_table", "clusters")):
        pd.testing.assert_frame_equal(r.table(stage, name), fresh.table(stage, name))


def test_resume_inside_the_maps_stage(tmp_path, monkeypatch):
    series = tmp_path / "series"
    write_cluster_series(str(series), n_snapshots=6)
    from workflows import tables
    real = tables.zoom_maps
    calls = {"n": 0}

    def dies_on_second(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt("killed")
        return real(*a, **k)

    monkeypatch.setattr(tables, "zoom_maps", dies_on_second)
    with pytest.raises(KeyboardInterrupt):
        pl.Pipeline(series, tmp_path / "out", progress=False).run()
    monkeypatch.setattr(tables, "zoom_maps", real)
    r = pl.Pipeline(series, tmp_path / "out", progress=False).run()
    # t0_xy, last_xz, scatter_t0 and zoom_0 were finished before the kill
    assert r.computed["maps"] == 1 and r.computed["map"] == 3
    assert r.computed["figure_data"] == 0
    fresh = pl.Pipeline(series, tmp_path / "fresh", progress=False).run()
    for j in range(4):
        pd.testing.assert_frame_equal(r.table("maps", f"zoom_{j}/cluster"),
                                      fresh.table("maps", f"zoom_{j}/cluster"))


def test_series_without_gas_skips_with_reasons(tmp_path):
    rng = np.random.default_rng(4)
    for k in range(3):
        pos = np.concatenate([rng.normal(scale=0.05, size=(30, 3)) + c for c in
                              ((0, 0, 0), (3, 0, 0))])
        ct.write_snapshot(str(tmp_path / f"s_{k}.h5"), ct.Snapshot(
            0.1 * k, sinks={"id": np.arange(1, 61), "pos": pos, "vel": np.zeros((60, 3)),
                            "mass": np.full(60, 30.0)}))
    res = pl.Pipeline(str(tmp_path / "s_*.h5"), tmp_path / "out", progress=False).run()
    assert res.manifest("history")["mode"] == "none"
    figs = fs.draw_figures(res, numbers=["5.1", "5.4", "6.1", "6.18"])
    assert [e["number"] for e in figs["figures"]] == ["6.1"]
    why = {e["number"]: e["reason"] for e in figs["skipped"]}
    assert why["5.1"] == "the series has no gas"
    assert why["5.4"] == "no accretion history: the series has no gas"
    assert "no accretion history" in why["6.18"]
    html = open(figs["gallery"]).read()
    assert 'id="skipped-5.1"' in html and "the series has no gas" in html


def test_list_settings_and_errors():
    cfg = load_config(overrides=["tables.mass_bins=[5, 10, 20]"])
    assert cfg["tables"]["mass_bins"] == [5.0, 10.0, 20.0]
    with pytest.raises(ConfigError, match="expected a list of numbers"):
        load_config(overrides=["tables.mass_bins=5"])
    with pytest.raises(ConfigError, match="tables.softening"):
        load_config(overrides=["tables.softening=soft"])


def test_trace_on_the_shared_phantom_run(tmp_path, capsys):
    if not os.path.exists(os.path.join(PHANTOM, "cluster_00080")):
        pytest.skip(f"the shared Phantom run is absent ({PHANTOM})")
    # the last six dumps (t = 1.68-1.92 Myr), with the run's .sink tracks
    files = sorted(glob.glob(os.path.join(PHANTOM, "cluster_000[78]*")))
    assert len(files) == 6
    out = tmp_path / "pc"
    assert main(["trace", *files, "--out", str(out), "--quiet", "--set", "maps.npix=128",
                 "--set", "maps.zoom_npix=64"]) == 0
    text = capsys.readouterr().out
    assert "accretion history: reconstructed (100.00 % of sink mass growth assigned)" in text
    assert "sinks at the end: 49" in text and "6 snapshots" in text
    r = pl.PipelineResult.from_dir(out)
    hman = r.manifest("history")
    assert hman["sink_track_files"] == ["cluster02.sink", "cluster03.sink"]
    assert hman["n_unassigned"] == 0
    # sinks carry the reconstruction's persistent ids everywhere
    ids = r.table("sink_table", "sinks")
    assert sorted(ids[ids["time"] == ids["time"].max()]["sink_id"]) == list(range(1, 50))
    # isothermal dump: u = 3/2 c_s^2 from the header (10 K: c_s ~ 0.18 km/s)
    prof = r.table("presink", "profiles")
    assert (prof["e_th"] > 0).any()
    html = (out / "figures" / "index.html").read_text()
    assert 'id="fig-5.4"' in html and 'id="fig-6.14"' in html
    assert "figures: 42 drawn, 0 skipped" in text


@pytest.mark.slow
def test_sparse_cadence_warns_that_the_history_is_incomplete(tmp_path, capsys):
    """Five dumps 0.24 Myr apart (every fifth of the shared run's), without
    the sink time series: the reconstruction assigns only part of the sinks'
    mass growth (82 % measured by the issue's author), and the summary says
    so with a warning below 95 %.  Slow: the whole pipeline, about 30 s (the
    reconstruction took 2 min and 1.3 GB of it before the streamed assignment,
    now 4-7 s CPU and +8 MiB; docs/benchmarks.md)."""
    if not os.path.exists(os.path.join(PHANTOM, "cluster_00080")):
        pytest.skip(f"the shared Phantom run is absent ({PHANTOM})")
    files = sorted(glob.glob(os.path.join(PHANTOM, "cluster_000[3-8]*")))[::5]
    assert len(files) == 5
    out = tmp_path / "sparse"
    # without the .sink time series (with it the paths between dumps are known
    # and 99.995 % is assigned)
    assert main(["trace", *files, "--out", str(out), "--quiet", "--set", "maps.npix=64",
                 "--set", "maps.zoom_npix=32", "--set", 'history.sink_tracks=""']) == 0
    text = capsys.readouterr().out
    r = pl.PipelineResult.from_dir(out)
    explained = r.manifest("history")["explained"]
    assert explained < 0.95
    assert f"only {100 * explained:.1f} % of the sinks' mass growth is assigned" in text
