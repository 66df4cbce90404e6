"""``clustertrace simulate PROBLEM --resume`` (issue #22).

The resume point comes from what is in ``--out``: the one series of
``{prefix}_NNNNN.h5`` there (any prefix, not only the default ``snap``) and
the parameters stored in its last complete snapshot.  Every registered
problem is run small from the command line to an early time, resumed to a
later one, and compared with an uninterrupted run; one run is killed
(SIGKILL) in the middle of a step and resumed.

Comparison tolerance: the runs are bitwise reproducible.  Measured while
writing this file: two runs of every case below, with 2 OpenMP threads,
give identical positions, velocities and internal energies, and so do 1
and 2 threads (checked for evrard, sod and spiral), and a resumed run
equals the uninterrupted one bit for bit.  States
are therefore compared to 1e-10 of each array's largest value
(`assert_same_state`), which does not depend on the last bits but fails on
any real difference (a restart from the wrong snapshot, lost integrator
memory, other parameters).  The killed run is started with the thread
count of this process (``OMP_NUM_THREADS``).

Sizes: the smallest particle numbers the problems accept through the
command line (``--n``; sod's glass tube needs about 1630, spiral's density
cap about 6750 at its default mass) and a few outputs (``--set
output.dt_out``).  Measured: 18 s of CPU for the whole file (pytest start
included), 25 s of wall time on 2 cores shared with a load of about 7.
"""
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import refsolver
from conftest import SHARED_DATA
from clustertrace import open_snapshot
from refsolver import simulation as sim
from refsolver.problems import ALIASES, PROBLEMS, make_problem
from workflows.cli import main

#: Problem -> (particles, output.dt_out [Myr]): small and one or two steps per
#: output.  Aliases (``spiral-arm``) use their problem's case.
CASES = {
    "sod": (1700, 0.005),
    "sedov": (500, 0.005),
    "evrard": (100, 0.05),
    "freefall": (100, 0.05),
    "rotating": (100, 0.05),
    "spiral": (7000, 0.0025),
    "from_snapshot": (300, 0.005),
}
#: The file a ``from_snapshot`` run starts from (``--from``): the Phantom cluster dump.
FROM_FILE = os.path.join(SHARED_DATA, "phantom-cluster", "cluster_00000")
#: Output numbers of the early and the later end time.
K_EARLY, K_LATE = 1, 3
#: Relative tolerance of `assert_same_state` (of each array's scale).
RTOL = 1e-10


# ------------------------------------------------------------------ helpers
def canonical(problem):
    """The registered problem an alias stands for."""
    return ALIASES.get(problem, problem)


def case(problem):
    """``(n, dt_out)`` of ``problem``; fails for a problem without a case."""
    try:
        return CASES[canonical(problem)]
    except KeyError:
        pytest.fail(f"problem {problem!r} is registered but has no small case: add "
                    "(n, dt_out) to CASES in tests/test_simulate_resume.py")


def fresh_args(problem, out, k):
    """Command-line arguments of a fresh small run of ``problem`` to output ``k``."""
    n, dt = case(problem)
    return [*problem_args(problem), "--out", str(out), "--n", str(n), "--set",
            f"output.dt_out={dt}", "--t-end", repr(k * dt), "--quiet"]


def problem_args(problem):
    """How the command line names ``problem``: its name, or ``--from FILE``."""
    if canonical(problem) != "from_snapshot":
        return [problem]
    if not os.path.exists(FROM_FILE):
        pytest.skip(f"{FROM_FILE} is absent")
    return ["--from", FROM_FILE]


def simulate(*args):
    """``clustertrace simulate ARGS``; asserts success."""
    assert main(["simulate", *map(str, args)]) == 0


def series(out):
    """``(prefix, [(k, path), ...])`` of the one snapshot series in ``out``."""
    runs = sim.find_runs(out)
    assert len(runs) == 1, f"{out}: expected one series, found {sorted(runs)}"
    return next(iter(runs.items()))


def final_state(out):
    """The state of the last snapshot in ``out``."""
    return sim.load_state(series(out)[1][-1][1])[0]


def digests(paths):
    """SHA-256 of each file, to see that a resumed run left them alone."""
    return [hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths]


def assert_close(name, a, b):
    """``a`` equals ``b`` to `RTOL` of the largest ``|b|`` (exact zeros allowed)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape, f"{name}: shapes {a.shape} != {b.shape}"
    scale = float(np.max(np.abs(b))) if b.size else 0.0
    np.testing.assert_allclose(a, b, rtol=0, atol=RTOL * scale, err_msg=name)


def assert_same_state(a, b):
    """Same time, step, particles and sinks, to `RTOL` of each array's scale."""
    assert a.t == pytest.approx(b.t, rel=1e-12) and a.step == b.step
    np.testing.assert_array_equal(a.id, b.id)
    np.testing.assert_array_equal(a.sink_id, b.sink_id)
    for name in ("pos", "vel", "u", "h", "mass", "sink_pos", "sink_vel", "sink_mass"):
        assert_close(name, getattr(a, name), getattr(b, name))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """``reference(problem)``: folder of an uninterrupted run to `K_LATE` (cached)."""
    made = {}

    def get(problem):
        name = canonical(problem)
        if name not in made:
            out = tmp_path_factory.mktemp(f"ref_{name}")
            simulate(*fresh_args(name, out, K_LATE))
            made[name] = out
        return made[name]
    return get


# -------------------------------------------------------------------- tests
def test_every_registered_problem_has_a_case():
    """Each registered problem (aliases through their problem) has a small case."""
    assert {canonical(p) for p in PROBLEMS} == set(CASES)


@pytest.mark.parametrize("problem", sorted(PROBLEMS))
def test_resume_continues_the_run(problem, tmp_path, reference, capsys):
    """``--resume --t-end later`` continues a run of any problem from its last snapshot.

    The resumed run finds the series whatever its prefix (``spiral_*`` for
    the spiral problem), writes only outputs K_EARLY+1 .. K_LATE at t = k
    dt_out (dt_out from the stored parameters: the rerun does not repeat
    ``--set``), leaves the earlier files untouched, and ends in the state of
    an uninterrupted run to the later time.
    """
    _, dt = case(problem)
    out = tmp_path / "run"
    simulate(*fresh_args(problem, out, K_EARLY))
    prefix, early = series(out)
    assert prefix == ("spiral" if canonical(problem) == "spiral" else "snap")
    assert [k for k, _ in early] == list(range(K_EARLY + 1))
    before = digests(p for _, p in early)
    capsys.readouterr()

    simulate(*problem_args(problem), "--out", out, "--resume", "--t-end", repr(K_LATE * dt),
             "--quiet")
    assert f"{K_LATE - K_EARLY} snapshot(s) written" in capsys.readouterr().out
    prefix_after, after = series(out)
    assert prefix_after == prefix
    assert [k for k, _ in after] == list(range(K_LATE + 1))
    assert digests(p for _, p in after[:K_EARLY + 1]) == before
    times = [open_snapshot(p).time for _, p in after]
    np.testing.assert_allclose(times, dt * np.arange(K_LATE + 1), rtol=1e-12, atol=1e-15)
    assert_same_state(final_state(out), final_state(reference(problem)))


def _start_killable_run(out, log):
    """The spiral run to K_LATE as a separate ``clustertrace`` process."""
    env = dict(os.environ, OMP_NUM_THREADS=str(refsolver.max_threads()))
    cmd = [sys.executable, "-m", "workflows.cli", "simulate",
           *fresh_args("spiral", out, K_LATE)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=log)


def _kill_after_snapshot(proc, path, timeout=120.0):
    """SIGKILL ``proc`` as soon as ``path`` exists (it is written atomically)."""
    deadline = time.monotonic() + timeout
    while not os.path.exists(path):
        if proc.poll() is not None:
            pytest.fail(f"the run ended (status {proc.returncode}) before writing {path}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"{path} not written within {timeout} s")
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    return proc.wait()


def test_resume_after_a_killed_run(tmp_path, reference, capsys):
    """A run killed during a step resumes from its last complete snapshot.

    The spiral run (prefix ``spiral``, sinks, cooling, external potential)
    is a separate process, killed with SIGKILL right after output 1 is
    written, i.e. while it integrates towards output 2.  A plain rerun with
    ``--resume`` (no other option: everything comes from the stored run)
    writes the missing outputs and ends in the uninterrupted run's state.
    """
    out = tmp_path / "run"
    with open(tmp_path / "stderr.txt", "wb") as log:
        proc = _start_killable_run(out, log)
        status = _kill_after_snapshot(proc, out / sim.snapshot_name("spiral", 1))
    assert status == -signal.SIGKILL, (tmp_path / "stderr.txt").read_text()
    prefix, left = series(out)
    done = [k for k, _ in left]
    assert prefix == "spiral" and done == list(range(len(done)))
    assert 1 <= done[-1] < K_LATE, f"the kill came too late to test anything: {done}"
    capsys.readouterr()

    simulate("spiral", "--out", out, "--resume", "--quiet")
    assert f"{K_LATE - done[-1]} snapshot(s) written" in capsys.readouterr().out
    assert [k for k, _ in series(out)[1]] == list(range(K_LATE + 1))
    assert_same_state(final_state(out), final_state(reference("spiral")))


def test_resume_skips_an_incomplete_last_snapshot(tmp_path, reference, capsys):
    """A truncated last snapshot, or a killed write's temporary file, is not resumed from.

    `write_snapshot` writes to a hidden temporary name and renames, so a
    kill during a write leaves ``.snap_00003.h5.*.tmp``; a truncated
    ``snap_00003.h5`` can still come from a full disk or a copy.  Neither is
    taken: the run resumes from output 2 and rewrites output 3.
    """
    out = tmp_path / "run"
    shutil.copytree(reference("evrard"), out)
    last = out / sim.snapshot_name("snap", K_LATE)
    data = last.read_bytes()
    last.write_bytes(data[:len(data) // 2])
    (out / f".{last.name}.k1ll.tmp").write_bytes(data[:100])
    before = digests(out / sim.snapshot_name("snap", k) for k in range(K_LATE))
    capsys.readouterr()
    simulate("evrard", "--out", out, "--resume", "--quiet")
    assert f"{last} is not a complete refsolver snapshot" in capsys.readouterr().err
    assert digests(out / sim.snapshot_name("snap", k) for k in range(K_LATE)) == before
    assert_same_state(final_state(out), final_state(reference("evrard")))


def _python_run(out, prefix, k):
    """The evrard case run from Python (as in the issue), snapshot prefix ``prefix``."""
    n, dt = CASES["evrard"]
    prob = make_problem("evrard", n=n)
    params = prob.params.updated({"output.dt_out": dt, "output.t_end": k * dt,
                                  "output.prefix": prefix})
    return sim.run(prob, params, out, progress=False)


def test_cli_resumes_a_run_made_from_python(tmp_path, reference):
    """A run made with `refsolver.simulation.run` and its own prefix resumes from the CLI.

    The issue's case: the command looked for ``snap_*`` only.  Here the
    prefix is ``evr``; the resumed run keeps it.
    """
    out = tmp_path / "run"
    _python_run(out, "evr", K_EARLY)
    _, dt = CASES["evrard"]
    simulate("evrard", "--out", out, "--resume", "--t-end", repr(K_LATE * dt), "--quiet")
    prefix, found = series(out)
    assert prefix == "evr" and [k for k, _ in found] == list(range(K_LATE + 1))
    assert_same_state(final_state(out), final_state(reference("evrard")))


def test_python_resume_finds_the_folders_run(tmp_path):
    """``run(None, None, out, resume=True)`` resumes the folder's run, any prefix."""
    out = tmp_path / "run"
    _python_run(out, "evr", K_EARLY)
    res = sim.run(None, None, out, resume=True, progress=False)
    assert res.restarted_from == str(out / "evr_00001.h5") and res.paths == []
    assert sim.find_resume_point(out).index == K_EARLY
    assert sim.find_resume_point(out, "snap") is None
    assert sim.find_resume_point(tmp_path / "missing") is None


def _tiny_run(out, problem="evrard", *extra):
    """A run of ``problem`` that writes only its initial snapshot."""
    simulate(problem, "--out", out, "--n", CASES[problem][0], "--t-end", "0", "--quiet",
             *extra)


def test_cli_messages_name_the_options(tmp_path, capsys):
    """Command-line errors name ``--resume`` / ``--overwrite``, never ``resume=True``.

    Python callers of `run` still get the keywords.
    """
    out = tmp_path / "run"
    _tiny_run(out)
    capsys.readouterr()
    assert main(["simulate", "evrard", "--out", str(out), "--n", "100", "--t-end", "0",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--overwrite" in err and str(out) in err
    assert "=True" not in err
    with pytest.raises(sim.RunError, match=r"resume=True.*overwrite=True") as exc:
        sim.run(*sim.load_state(out / "snap_00000.h5"), out, progress=False)
    assert "--resume" in exc.value.cli_message

    # a folder whose snapshots are all unreadable: nothing to resume, --overwrite advised
    (out / "snap_00000.h5").write_bytes(b"not hdf5")
    assert main(["simulate", "evrard", "--out", str(out), "--n", "100", "--resume",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "none is a complete refsolver snapshot" in err and "--overwrite" in err
    assert "=True" not in err
    assert main(["simulate", "evrard", "--out", str(out), "--resume", "--restart",
                 str(out / "snap_00000.h5")]) == 2
    assert "either --restart SNAP or --resume" in capsys.readouterr().err


def test_cli_resume_refuses_a_folder_of_two_runs(tmp_path, capsys):
    """Two series in ``--out``: an error naming both; ``--set output.prefix`` chooses."""
    out = tmp_path / "run"
    _tiny_run(out, "evrard", "--set", "output.prefix=a")
    _tiny_run(out, "evrard", "--set", "output.prefix=b")
    capsys.readouterr()
    assert main(["simulate", "evrard", "--out", str(out), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "a_*.h5" in err and "b_*.h5" in err
    assert "--set output.prefix=NAME" in err
    simulate("evrard", "--out", out, "--resume", "--set", "output.prefix=b", "--quiet")
    assert "0 snapshot(s) written" in capsys.readouterr().out


def test_cli_resume_checks_the_problem(tmp_path, capsys):
    """The folder's run must be of the problem named (an alias names its problem)."""
    out = tmp_path / "run"
    _tiny_run(out, "evrard")
    capsys.readouterr()
    assert main(["simulate", "sedov", "--out", str(out), "--resume", "--quiet"]) == 2
    assert "is a snapshot of problem 'evrard', not 'sedov'" in capsys.readouterr().err


def test_resume_refuses_a_renamed_snapshot(tmp_path, capsys):
    """A file whose name is not the one its stored run gave it is not silently continued."""
    out = tmp_path / "run"
    _tiny_run(out, "evrard")
    os.rename(out / "snap_00000.h5", out / "copy_00000.h5")
    capsys.readouterr()
    assert main(["simulate", "evrard", "--out", str(out), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "copy_00000.h5" in err and "snap_00000.h5" in err and "--restart SNAP" in err


def test_demo_runs_afresh_over_a_folder_of_unreadable_snapshots(tmp_path, capsys):
    """The demo owns its folder: when no snapshot there is complete it says so
    and runs afresh, instead of a message naming ``overwrite=True`` (a
    keyword the demo's user cannot pass)."""
    from workflows.demo import simulate
    problem = make_problem("evrard", n=100)
    problem.params.output.dt_out = 0.05
    problem.params.output.t_end = 0.05
    prefix = problem.params.output.prefix
    (tmp_path / f"{prefix}_00000.h5").write_bytes(b"not a snapshot")
    summary = simulate(str(tmp_path), problem, progress=False)
    assert summary.replaced and summary.written == 2
    assert "no complete snapshot: running afresh" in capsys.readouterr().out
    assert open_snapshot(str(tmp_path / f"{prefix}_00001.h5")).time == pytest.approx(0.05)
