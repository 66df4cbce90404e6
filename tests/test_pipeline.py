"""The pipeline: cached stages, resumption after a kill, dask = serial."""
import os

import numpy as np
import pandas as pd
import pytest

import clustertrace as ct
from clustertrace.synthetic import clumpy_population
from workflows import pipeline as pl
from workflows.config import ConfigError, load_config


def write_clumpy_series(folder, n_snap=4, n=600, seed=3):
    base = clumpy_population(n, clump_size=40, clump_fraction=0.6, seed=seed)
    rng = np.random.default_rng(seed)
    for k in range(n_snap):
        # the same clumps each time, members jittered by 1 % of the clump scale
        pos = base.pos + 5e-4 * rng.normal(size=base.pos.shape)
        snap = ct.Snapshot(0.05 * k, sinks={"id": np.arange(n), "pos": pos,
                                           "vel": base.vel, "mass": base.mass})
        ct.write_snapshot(os.path.join(folder, f"s_{k:03d}.h5"), snap)


def test_rerun_uses_cache_and_matches(tmp_path):
    write_clumpy_series(tmp_path / "run")
    p = pl.Pipeline(tmp_path / "run", tmp_path / "out", progress=False)
    r1 = p.run()
    assert r1.computed["clusters"] == 4
    n_clusters = [len(r1.clusters(i)) for i in range(4)]
    assert min(n_clusters) >= 5  # the clumps are found
    r2 = pl.Pipeline(tmp_path / "run", tmp_path / "out", progress=False).run()
    assert r2.computed["clusters"] == 0
    for i in range(4):
        pd.testing.assert_frame_equal(r1.sink_labels(i), r2.sink_labels(i))
    # a changed parameter recomputes everything
    cfg = load_config(overrides=["finder.min_members=8"])
    r3 = pl.Pipeline(tmp_path / "run", tmp_path / "out", cfg, progress=False).run()
    assert r3.computed["clusters"] == 4


def test_resume_after_kill(tmp_path, monkeypatch):
    write_clumpy_series(tmp_path / "run")
    import workflows.stages as stages
    real = stages.clusters_task
    calls = {"n": 0}

    def dies_on_third(*args):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt("killed")
        return real(*args)

    monkeypatch.setattr(stages, "clusters_task", dies_on_third)
    with pytest.raises(KeyboardInterrupt):
        pl.Pipeline(tmp_path / "run", tmp_path / "out", progress=False).run()
    monkeypatch.setattr(stages, "clusters_task", real)
    r = pl.Pipeline(tmp_path / "run", tmp_path / "out", progress=False).run()
    assert r.computed["clusters"] == 2  # the two finished snapshots were kept
    ref = pl.Pipeline(tmp_path / "run", tmp_path / "fresh", progress=False).run()
    for i in range(4):
        pd.testing.assert_frame_equal(r.sink_labels(i), ref.sink_labels(i))


def test_dask_local_cluster_matches_serial(tmp_path):
    write_clumpy_series(tmp_path / "run", n_snap=3)
    serial = pl.Pipeline(tmp_path / "run", tmp_path / "a", progress=False).run()
    cfg = load_config(overrides=["run.scheduler=local", "run.workers=2"])
    par = pl.Pipeline(tmp_path / "run", tmp_path / "b", cfg, progress=False).run()
    assert par.computed["clusters"] == 3
    for i in range(3):
        pd.testing.assert_frame_equal(serial.sink_labels(i), par.sink_labels(i))
        pd.testing.assert_frame_equal(serial.clusters(i), par.clusters(i))
    # a series with gas: the reservoirs stage as dask tasks over chunks of
    # snapshots gives the serial table...
    from clusterseries import write_cluster_series
    write_cluster_series(str(tmp_path / "gas"))
    serial = pl.Pipeline(tmp_path / "gas", tmp_path / "c", progress=False).run(
        stages=("reservoirs", "presink"))
    par = pl.Pipeline(tmp_path / "gas", tmp_path / "d", cfg, progress=False).run(
        stages=("reservoirs", "presink"))
    # ... and the pre-sink profiles as one task per formation snapshot
    for stage, name in (("reservoirs", "reservoirs"), ("presink", "profiles")):
        a, b = serial.table(stage, name), par.table(stage, name)
        assert len(a) > 0 and par.computed[stage] == 1
        pd.testing.assert_frame_equal(a, b)
        assert a.attrs == b.attrs


def test_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown section"):
        load_config(overrides=["nope.x=1"])
    with pytest.raises(ConfigError, match="has no key 'rati'"):
        load_config(overrides=["finder.rati=1"])
    with pytest.raises(ConfigError, match="expected a float"):
        load_config(overrides=["finder.ratio=big"])
    f = tmp_path / "c.toml"
    f.write_text("[finder]\nratio = 3\n[tracing]\nwindow = 4\n")
    cfg = load_config(f, ["finder.epsilon=0.1"])
    assert cfg["finder"]["ratio"] == 3.0 and cfg["tracing"]["window"] == 4
    assert cfg["finder"]["epsilon"] == 0.1 and cfg["finder"]["phi_bg"] == -1e11


def test_trace_stage_matches_direct_trace(tmp_path):
    write_clumpy_series(tmp_path / "run", n_snap=4)
    r = pl.Pipeline(tmp_path / "run", tmp_path / "out", progress=False).run()
    direct = ct.trace(ct.open_series(tmp_path / "run"))
    tracks = r.trace_table("tracks")
    assert len(tracks) == len(direct.tracks) > 0
    np.testing.assert_allclose(tracks["mass"], direct.tracks["mass"])
    assert (tracks["cluster"].to_numpy() == direct.tracks["cluster"].to_numpy()).all()
    assert len(r.trace_table("events")) == len(direct.events)
