"""The command line: ``clustertrace info`` (the demo: tests/test_demo.py)."""
from workflows.cli import main
from toyseries import write_toy_series


def test_info_on_series_and_file(tmp_path, capsys):
    paths = write_toy_series(tmp_path / "run", n_gas=500, n_snapshots=4)
    assert main(["info", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "4 snapshots" in out and "event logs: in every snapshot" in out
    assert "0.3" in out  # last time [Myr]
    assert main(["info", paths[-1]]) == 0
    out = capsys.readouterr().out
    assert "time:    0.3 Myr" in out and "sinks:   4" in out


def test_info_error_names_the_file(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing.h5")]) == 2
    err = capsys.readouterr().err
    assert "missing.h5" in err and "does not exist" in err


def test_toy_series_logs_explain_sink_mass(tmp_path):
    import clustertrace as ct
    write_toy_series(tmp_path, n_gas=800, n_snapshots=5)
    series = ct.open_series(tmp_path)
    ev = series.events()
    last = series[-1]
    # each sink's mass = mass of its creation members + mass it accreted (exact)
    gas0 = series[0].gas
    m_of = dict(zip(gas0["id"], gas0["mass"]))
    for sid, m in zip(last.sinks["id"], last.sinks["mass"]):
        members = ev.creation_members.query("sink_id == @sid")["gas_id"]
        m_expect = sum(m_of[g] for g in members) + ev.accretion.query(
            "sink_id == @sid")["mass"].sum()
        assert abs(m - m_expect) < 1e-12


def test_info_on_shared_phantom_run(capsys):
    import os
    from conftest import SHARED_DATA
    run = os.path.join(SHARED_DATA, "phantom-cluster")
    if not os.path.isdir(run):
        import pytest
        pytest.skip("shared/data/phantom-cluster is absent")
    assert main(["info", run]) == 0
    out = capsys.readouterr().out
    assert "25 snapshots" in out and "format:  phantom" in out
    assert "1.9244 Myr" in out  # 2 free-fall times of 0.962 Myr


def test_info_history_reports_the_assigned_fraction(tmp_path, capsys):
    """``info --history``: exact with event logs; reconstructed from dumps without
    logs, with the fraction of the sinks' mass growth assigned, and a warning
    below 95 % (sinks that grew by more than the gas their paths could take)."""
    import numpy as np
    from clustertrace import Snapshot
    from clustertrace.io.ctformat import write_snapshot
    from clustertrace.reconstruct import ASSIGNED_WARNING
    from test_reconstruct import make_series
    write_toy_series(tmp_path / "logs", n_gas=500, n_snapshots=3)
    assert main(["info", str(tmp_path / "logs"), "--history"]) == 0
    assert "accretion history: exact (event logs" in capsys.readouterr().out
    snaps = make_series(seed=1, nsnap=3, n=400)[0]
    for name, extra in (("fine", 0.0), ("short", 0.4)):
        for k, s in enumerate(snaps):
            sinks = {c: np.array(s.sinks[c]) for c in s.sinks.columns}
            sinks["mass"] = sinks["mass"] * (1 + extra * k)    # growth no gas explains
            write_snapshot(tmp_path / name / f"d_{k:03d}.h5",
                           Snapshot(s.time, {c: s.gas[c] for c in s.gas.columns}, sinks))
        assert main(["info", str(tmp_path / name), "--history"]) == 0
        out = capsys.readouterr().out
        assert "accretion history: reconstructed from 3 snapshots" in out
        line = [ln for ln in out.splitlines() if "mass growth assigned to gas" in ln][0]
        frac = float(line.split(":")[1].split("%")[0]) / 100
        if name == "fine":
            assert frac > 0.99 and "warning" not in out
        else:
            assert frac < ASSIGNED_WARNING
            assert f"warning: only {100 * frac:.1f} % of the sinks' mass growth" in out


def test_assigned_warning_is_the_pipeline_summary_threshold():
    from clustertrace.reconstruct import ASSIGNED_WARNING
    from workflows.figures_stage import ASSIGNED_WARNING as summary
    assert ASSIGNED_WARNING == summary


def _absent(out):
    """{label: [columns]} of the "... columns absent, ...: a, b" lines of info."""
    lines = [ln for ln in out.splitlines() if " columns absent, " in ln]
    return {ln.split(":")[0]: ln.split(": ", 1)[1].split(", ") for ln in lines}


def test_info_lists_the_absent_optional_columns(tmp_path, capsys):
    """Issue 17: ``info`` names, per particle kind, the columns of the format
    that the file lacks.  On the real files of tests/data and shared/data,
    and on a copy with one optional dataset removed, which then appears in
    the list (and a removed required one is an error naming the dataset)."""
    import os
    import shutil
    import h5py
    import pytest
    from conftest import SHARED_DATA, TEST_DATA
    dust = os.path.join(TEST_DATA, "phantom-hdf5", "dustmixture_00000.h5")
    assert main(["info", dust]) == 0
    got = _absent(capsys.readouterr().out)
    assert got == {"gas columns absent, optional": ["id", "u", "poten", "alpha",
                                                    "temperature"],
                   "sinks columns absent, optional": ["t_form"]}
    copy = tmp_path / "dust_00000.h5"
    shutil.copy(dust, copy)
    with h5py.File(copy, "r+") as f:
        del f["particles/divv"]
    assert main(["info", str(copy)]) == 0
    got = _absent(capsys.readouterr().out)
    assert got["gas columns absent, optional"] == ["id", "u", "poten", "divv", "alpha",
                                                   "temperature"]
    with h5py.File(copy, "r+") as f:
        del f["particles/h"]
    assert main(["info", str(copy)]) == 2
    err = capsys.readouterr().err
    assert str(copy) in err and "/particles/h" in err and "missing h" in err
    # a GIZMO file with every optional sink column: nothing listed
    assert main(["info", os.path.join(TEST_DATA, "gizmo", "snapshot_200_stars.hdf5")]) == 0
    assert _absent(capsys.readouterr().out) == {}
    # our format: the toy series lacks no gas column; a series reports its
    # first snapshot's
    write_toy_series(tmp_path / "run", n_gas=300, n_snapshots=2)
    assert main(["info", str(tmp_path / "run")]) == 0
    assert _absent(capsys.readouterr().out) == {}
    blast = os.path.join(SHARED_DATA, "phantom-native", "blast_00010")
    if not os.path.exists(blast):
        pytest.skip("shared/data/phantom-native is absent")
    assert main(["info", blast]) == 0
    assert _absent(capsys.readouterr().out) == {"gas columns absent, optional": ["poten",
                                                                                 "dt"]}
    run = os.path.join(SHARED_DATA, "phantom-cluster")
    assert main(["info", run]) == 0
    assert _absent(capsys.readouterr().out) == {
        "gas columns absent, optional (first snapshot)": ["u"]}


def test_info_names_what_our_format_needs(tmp_path, capsys):
    """A snapshot of ours without ``pos`` for its sinks opens (columns are
    checked where they are used); info says the analysis needs it."""
    import numpy as np
    import clustertrace as ct
    p = tmp_path / "s.h5"
    ct.write_snapshot(p, ct.Snapshot(0.5, sinks={"id": np.arange(3), "mass": np.ones(3)}))
    assert main(["info", str(p)]) == 0
    assert _absent(capsys.readouterr().out) == {
        "sinks columns absent, needed by the analysis": ["pos"],
        "sinks columns absent, optional": ["vel", "t_form", "r_acc", "r_in", "spin"]}
