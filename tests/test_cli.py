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
