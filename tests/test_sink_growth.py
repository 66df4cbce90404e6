"""Sinks and sink mass against time (`clustertrace.sink_growth`) and the
run comparison (`clustertrace compare`, issue #21), on the shared Phantom
run: its dumps and its own ``.sink`` time series must tell the same story."""
from __future__ import annotations

import glob
import os

import numpy as np
import pandas as pd
import pytest
import astropy.units as u

from conftest import SHARED_DATA
from clustertrace.io import open_series
from clustertrace.io.phantom_sinkfile import read_phantom_sinkfile
from clustertrace.sink_growth import (first_sink, growth_at, growth_from_series,
                                      growth_from_tracks, mass_function)
from figures.style import read_provenance
from workflows.cli import main
from workflows.export import read_ecsv

PHANTOM = os.path.join(SHARED_DATA, "phantom-cluster")
needs_phantom = pytest.mark.skipif(not os.path.isdir(PHANTOM),
                                   reason=f"the shared Phantom run ({PHANTOM}) is absent")


@pytest.fixture(scope="module")
def phantom():
    series = open_series(PHANTOM)
    growth = growth_from_series(series)
    tracks = read_phantom_sinkfile(sorted(glob.glob(os.path.join(PHANTOM, "*.sink"))),
                                   dump=series.paths[0])
    return series, growth, growth_from_tracks(tracks, growth.attrs["m_total"])


@needs_phantom
def test_dumps_and_sinkfile_agree_at_the_dump_times(phantom):
    """The count and mass of sinks in every dump equal the .sink series at
    that time; the run ends with 49 sinks holding half of its 1000 Msun
    (its README), and the first sink lies between the dumps that bracket it."""
    series, g, fine = phantom
    assert g.attrs["m_total"] == pytest.approx(1000.0, rel=1e-3)
    at = growth_at(fine, g["time"].to_numpy())
    with_sinks = g["n_sinks"].to_numpy() > 0
    assert np.array_equal(at["n_sinks"].to_numpy()[with_sinks], g["n_sinks"][with_sinks])
    assert np.allclose(at["m_sinks"].to_numpy()[with_sinks], g["m_sinks"][with_sinks],
                       rtol=1e-5)
    assert g["n_sinks"].iloc[-1] == 49 and g["f_sinks"].iloc[-1] == pytest.approx(0.5, abs=0.01)
    assert np.all(np.diff(g["m_sinks"]) >= 0)        # no sink mergers, no mass lost
    t_before, t_after = first_sink(g)
    assert t_before < first_sink(fine)[1] <= t_after
    assert first_sink(fine)[1] / 0.962 == pytest.approx(0.88, abs=0.01)   # 0.85-0.9 t_ff


def test_growth_at_is_a_step_function_inside_the_run_only():
    g = growth_from_tracks(pd.DataFrame({"sink_id": [1, 1, 2, 1, 2], "time": [1., 2., 2., 3., 3.],
                                         "mass": [1., 2., 1., 3., 2.]}), m_total=10.0)
    assert list(g["n_sinks"]) == [1, 2, 2] and list(g["m_sinks"]) == [1, 3, 5]
    at = growth_at(g, [0.5, 1.0, 2.5, 3.0, 3.5])
    assert np.isnan(at["n_sinks"][0]) and np.isnan(at["n_sinks"][4])
    assert list(at["m_sinks"][1:4]) == [1, 3, 5] and list(at["t_row"][1:4]) == [1, 2, 3]
    assert at["f_sinks"][3] == pytest.approx(0.5)
    assert growth_at(g, 2.5 * u.Myr)["n_sinks"][0] == 2
    assert growth_at(g, (2.5 * u.Myr).to(u.yr))["n_sinks"][0] == 2
    t_before, t_first = first_sink(g)
    assert np.isnan(t_before) and t_first == 1.0


def test_mass_function_counts_and_edges():
    m = np.array([0.05, 0.5, 0.6, 5.0, 50.0, 500.0])
    edges = np.array([0.01, 0.1, 1.0, 10.0, 100.0])
    assert list(mass_function(m, edges)) == [1, 2, 1, 1]
    assert list(mass_function(m * u.Msun, edges * u.Msun)) == [1, 2, 1, 1]
    with pytest.raises(ValueError, match="increasing"):
        mass_function(m, edges[::-1])


@needs_phantom
def test_compare_a_run_with_its_own_half_cadence(tmp_path, capsys):
    """`clustertrace compare` on the Phantom run and on every second of its
    dumps (the same run): the same first-sink bracket within one dump,
    the same sinks at 1.5 and 2 t_ff (the .sink files are read for both),
    the same final sinks and clusters (two subclusters that merge into one of
    37 sinks, as the tracer's own test finds); tables and figure written."""
    half = tmp_path / "half"
    half.mkdir()
    dumps = sorted(glob.glob(os.path.join(PHANTOM, "cluster_0*")))
    for p in dumps[::2]:
        os.symlink(p, half / os.path.basename(p))
    for p in glob.glob(os.path.join(PHANTOM, "*.sink")) + glob.glob(os.path.join(PHANTOM, "*.ev")):
        os.symlink(p, half / os.path.basename(p))
    out = tmp_path / "cmp"
    assert main(["compare", PHANTOM, str(half), "--label", "every", "--label", "half",
                 "--t-ff", "0.962", "--out", str(out), "--reference", "every", "--quiet"]) == 0
    assert "comparison.png" in capsys.readouterr().out
    s = read_ecsv(out / "summary.ecsv").set_index("run")
    a, b = s.loc["every"], s.loc["half"]
    for key in ("n_sinks@1.5", "n_sinks@2", "f_sinks@2", "n_sinks_end", "m_sink_max",
                "clusters_end", "largest_cluster_sinks", "t_first_sinkfile"):
        assert a[key] == pytest.approx(b[key], rel=1e-9), key
    assert a["n_sinks_end"] == 49 and a["largest_cluster_sinks"] == 37
    assert a["major_mergers"] == b["major_mergers"] == 1 and a["clusters_traced"] == 2
    # both traced at the coarser cadence (the same snapshots): the same events
    assert (a["trace_step"], b["trace_step"]) == (2, 1)
    for key in ("clusters_traced", "mergers", "first_merger"):
        assert a[key] == b[key], key
    assert b["t_first_before"] <= a["t_first_before"] < a["t_first_after"] <= b["t_first_after"]
    mf = read_ecsv(out / "mass_function.ecsv")
    assert mf["every"].sum() == mf["half"].sum() == 49
    assert len(read_ecsv(out / "growth_every_sinkfile.ecsv")) > 300
    prov = read_provenance(str(out / "comparison.png"))
    assert prov["t_ff_myr"] == 0.962 and set(prov["runs"]) == {"every", "half"}
    assert main(["compare", PHANTOM, "--out", str(out)]) == 2
    assert "at least two runs" in capsys.readouterr().err


def test_trace_steps_give_one_cadence():
    from workflows.compare_cmd import trace_steps
    t = np.arange(0, 2.0001, 0.025)
    assert trace_steps([t, t[::2], t[::4]]) == [4, 2, 1]
    assert trace_steps([t, t]) == [1, 1]
    # a first dump far from the rest (Phantom's dump 0 before 34..80) does
    # not set the cadence: the median spacing does
    assert trace_steps([np.r_[0.0, t[34::2]], t]) == [1, 2]
    assert trace_steps([np.array([1.0]), t]) == [1, 1]


def test_time_to_fraction_interpolates_the_crossing():
    from clustertrace.sink_growth import time_to_fraction
    g = pd.DataFrame({"time": [0.0, 1.0, 2.0, 3.0], "n_sinks": [0, 1, 3, 4],
                      "m_sinks": [0.0, 10.0, 30.0, 40.0], "f_sinks": [0.0, 0.1, 0.3, 0.4]})
    assert time_to_fraction(g, 0.2) == pytest.approx(1.5)
    assert time_to_fraction(g, 0.1) == pytest.approx(1.0)
    assert time_to_fraction(g, 0.4) == pytest.approx(3.0)
    assert np.isnan(time_to_fraction(g, 0.5))
    with pytest.raises(ValueError, match="fraction"):
        time_to_fraction(g, 0.0)
