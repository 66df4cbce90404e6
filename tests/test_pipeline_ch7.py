"""The chapter 7 stage of the pipeline (associations) end to end on the
known-answer scenario of tests/association_scenario.py: the loose subcluster
L torn apart by two passing massive clusters.

Written to disk in our format (sinks only, no gas: the accretion history is
"none") and run through `clustertrace trace`: the stage must flag L (at
least 95 % of its sinks L's, maximum compactness at 1.6-2.1 Myr: the spread
over realisations of this chaotic scenario, tests/test_associations.py),
pick the two massive clusters as its comparisons, store the same evidence as
the library called directly, and the gallery must show Figs. 7.1-7.12 with L
named in their captions.  The verdict is checked on two realisations
(`association_scenario.REALISATIONS`: as built and perturbed by 1e-12).
"""
import contextlib
import io
import shutil

import numpy as np
import pandas as pd
import pytest

from clustertrace.associations import detect_associations
from clustertrace.diagnostics import system_diagnostics, traced_systems
from clustertrace.io.ctformat import write_snapshot
from clustertrace.tracing import trace
from figures.style import read_provenance
from workflows.cli import main
from workflows.pipeline import Pipeline, PipelineResult

import association_scenario as sc


def _pipeline_run(tmp_path_factory, perturb, *, command=True):
    """The scenario through `clustertrace trace` (tables and figures), or,
    with ``command=False``, through `Pipeline.run` (the tables only)."""
    root = tmp_path_factory.mktemp("ch7")
    al, snaps = sc.run(4.5, perturb=perturb)
    folder = root / "series"
    folder.mkdir()
    for k, snap in enumerate(snaps):
        write_snapshot(str(folder / f"snap_{k:05d}.h5"), snap)
    out = root / "out"
    if not command:
        return dict(sinks=al, snaps=snaps, out=out, text=None,
                    result=Pipeline(folder, out, progress=False).run())
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["trace", str(folder), "--out", str(out), "--quiet"]) == 0
    return dict(sinks=al, snaps=snaps, out=out, text=buf.getvalue(),
                result=PipelineResult.from_dir(str(out)))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The scenario as built."""
    return _pipeline_run(tmp_path_factory, sc.REALISATIONS[0])


@pytest.fixture(scope="module")
def run_perturbed(tmp_path_factory):
    """The second realisation of the verdict guard (its tables: the figures
    are checked on the first)."""
    return _pipeline_run(tmp_path_factory, sc.REALISATIONS[1], command=False)


@pytest.mark.parametrize("which", ["run", "run_perturbed"])
def test_stage_flags_the_torn_subcluster(which, request):
    run = request.getfixturevalue(which)
    res = run["result"]
    choice = res.table("associations", "choice").iloc[0]
    assert bool(choice["flagged"]) and choice["n_candidates"] == 1
    assert 1.6 <= choice["t_min"] <= 2.1
    members = res.table("associations", "systems")
    assert set(members["system"]) >= {int(choice["system"])}
    # ground truth: every member of the shown system belongs to L (tag 0), and
    # its two comparisons are A and B (tags 1 and 2)
    tags = run["sinks"].tag
    lab = res.trace_table("labels")
    ids = np.unique(lab.loc[lab["cluster"] == choice["system"], "sink_id"])
    assert np.mean(tags[ids] == 0) >= 0.95           # measured 0.984-1
    comps = [int(c) for c in choice["comparisons"].split()]
    assert len(comps) == 2
    for c in comps:
        cid = np.unique(lab.loc[lab["cluster"] == c, "sink_id"])
        t = np.bincount(tags[cid]).argmax()
        assert t in (1, 2)
    if run["text"] is not None:
        assert "associations flagged: 1" in run["text"]


def test_stage_equals_the_library(run):
    res = run["result"]
    tr = trace(run["snaps"])
    diag = system_diagnostics(run["snaps"], traced_systems(tr))
    det = detect_associations(diag, tr)
    ev = res.table("associations", "evidence")
    assert list(ev["system"]) == list(det.evidence["system"].astype(int))
    for col in ("t_min", "hmr_min", "collapse_factor", "expansion_factor", "t_tidal_q",
                "score"):
        np.testing.assert_allclose(ev[col].to_numpy(float),
                                   det.evidence[col].to_numpy(float), rtol=1e-12,
                                   equal_nan=True)
    stored = res.table("associations", "systems")
    np.testing.assert_allclose(stored["q_tid_sph"].to_numpy(float),
                               diag.systems["q_tid_sph"].to_numpy(float), rtol=1e-12,
                               equal_nan=True)


def test_gallery_shows_chapter_7(run):
    res = run["result"]
    system = int(res.table("associations", "choice")["system"].iloc[0])
    fig_dir = run["out"] / "figures"
    html = (fig_dir / "index.html").read_text()
    for n in range(1, 13):
        path = fig_dir / f"fig_7_{n}.png"
        assert path.stat().st_size > 5000, path
        assert f'id="fig-7.{n}"' in html
    assert f"traced cluster {system} (flagged as an association)" in html
    prov = read_provenance(fig_dir / "fig_7_10.png")
    assert prov["figure"] == "7.10" and "associations/systems" in prov["inputs"]


def test_user_named_system(run, tmp_path):
    """--set associations.system=N shows that traced cluster, not flagged; on a
    copy of the run's cache only the associations stage is recomputed."""
    res = run["result"]
    choice = res.table("associations", "choice").iloc[0]
    other = int(choice["comparisons"].split()[0])
    out = tmp_path / "named"
    shutil.copytree(run["out"], out)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["trace", res.source, "--out", str(out), "--quiet",
                     "--set", f"associations.system={other}"]) == 0
    named = PipelineResult.from_dir(str(out))
    row = named.table("associations", "choice").iloc[0]
    assert int(row["system"]) == other and not bool(row["flagged"])
    assert "tides dominate only 0 Myr" in row["reason"]
    assert {s for s, n in named.computed.items() if n and s != "seconds"} == \
        {"associations"}
    assert f"chapter 7 shows traced cluster {other}" in buf.getvalue()
