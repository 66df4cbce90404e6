"""The run driver: integrate a problem and write a snapshot series.

``run(problem, params, out_dir)`` writes ``{prefix}_{k:05d}.h5`` at
t = k * ``output.dt_out`` for k = 0 .. t_end/dt_out in clustertrace's own
format (`clustertrace.io.ctformat`, docs/format.md), each with the event log
of its interval, the full parameters and the physical state: what the
analysis reads (88 bytes per gas particle).  The integrator memory, which a
bitwise-exact continuation needs as well (272 bytes per particle with rkf2),
goes into the rolling restart file ``restart/{prefix}_restart.h5`` of the
output folder, rewritten (atomically) at every output, into the first
snapshot of a run and into every ``output.restart_every``-th snapshot if
that is set.  A run continues
bitwise as the uninterrupted run from the last complete snapshot
(``resume=True``) or from any snapshot with an exact state
(``restart=path``; `restart_state` says which those are).  Code units: pc,
Msun, Myr.  See docs/solver.md, "Time integration and the run driver".
"""
from __future__ import annotations

import glob
import os
import re
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from clustertrace.core.errors import ClustertraceError, SnapshotError
from clustertrace.core.snapshot import Snapshot
from clustertrace.io.ctformat import read_snapshot, write_snapshot

from .events import EventRecorder
from .integrator import Integrator
from .params import ParameterError, SimParams
from .state import State

__all__ = ["NoRestartState", "RestartState", "ResumePoint", "RunError", "RunResult",
           "SimProgress", "check_problem", "find_resume_point", "find_runs", "run_origin",
           "check_origin",
           "find_snapshots", "has_memory", "load_run", "load_state", "restart_paths",
           "restart_state", "run", "run_physics", "snapshot_name", "state_snapshot"]

CODE_NAME = "refsolver"
#: Prefix of the snapshot columns holding the integrator memory.
MEMORY_COLUMN_PREFIX = "rs_"
#: Integrator counters every snapshot carries in ``meta["counters"]`` (restart
#: files also hold them with the rest of the memory in ``meta["integrator"]``).
RUN_COUNTERS = ("n_eval", "n_updates")
#: Subfolder of a run's output folder that holds its rolling restart files
#: (a subfolder, so that `clustertrace.open_series` of the output folder,
#: which reads the files of the folder itself, never takes them for
#: snapshots of the series).
RESTART_DIR = "restart"
#: Relative tolerance for "t_end is a multiple of dt_out" and "t is an output time".
GRID_TOL = 1e-9


class RunError(ClustertraceError, RuntimeError):
    """A run cannot start or continue (bad input, existing output, ...).

    Parameters
    ----------
    message : str
        The message for a Python caller; it names `run`'s keywords
        (``resume=True``, ``overwrite=True``, ...).
    cli_message : str, optional
        The same advice for a command-line user, naming the options of
        ``clustertrace simulate`` (``--resume``, ``--overwrite``, ...)
        instead; default ``message``.  `workflows.simulate_cmd` shows it.
    """

    def __init__(self, message, cli_message=None):
        super().__init__(message)
        self.cli_message = message if cli_message is None else cli_message


class NoRestartState(RunError):
    """A complete snapshot has no exact state to continue from.

    It holds no integrator memory (an ordinary, lean snapshot) and no
    restart file in its folder matches it (`restart_state` lists why each
    one does not).  The message names the snapshots that do hold the full
    state, if any.
    """


#: How a message names an option: to a Python caller of `run`, and on the
#: command line (``clustertrace simulate``).
OPTION_NAMES = {
    "python": {"resume": "resume=True", "overwrite": "overwrite=True",
               "restart": "restart=PATH", "prefix": "params.output.prefix",
               "restart_every": "params.output.restart_every",
               "from_": "make_problem('from_snapshot', snapshot=PATH)"},
    "cli": {"resume": "--resume", "overwrite": "--overwrite",
            "restart": "--restart SNAP", "prefix": "--set output.prefix=NAME",
            "restart_every": "--set output.restart_every=K",
            "from_": "clustertrace simulate --from SNAP"},
}


def _run_error(template, **values) -> RunError:
    """A `RunError` from ``template``, its options named both ways.

    ``template`` is a `str.format` string whose fields are the keys of
    `OPTION_NAMES` (``{resume}``, ...) and of ``values`` (paths, counts: put
    there, not into the template, so braces in a folder name are harmless).
    """
    python, cli = (template.format(**OPTION_NAMES[style], **values)
                   for style in ("python", "cli"))
    return RunError(python, cli)


# ---------------------------------------------------------------- progress
class SimProgress:
    """One-line progress on stderr: simulated time, steps, particles/second.

    Mirrors `workflows.pipeline.Progress` (same bar), with the simulated
    time as the measure of progress.

    Parameters
    ----------
    t0, t_end : float
        Start and end time [Myr].
    enabled : bool
        False: silent.
    stream : file, optional
        Default ``sys.stderr``.
    interval : float
        Minimum wall time between redraws [s].
    """

    def __init__(self, t0, t_end, enabled=True, stream=None, interval=0.25):
        self.t0, self.t_end, self.enabled = float(t0), float(t_end), enabled
        self.stream = stream or sys.stderr
        self.interval = interval
        self.wall0 = time.perf_counter()
        self._last = -np.inf
        self.steps = 0
        self.updates0 = None

    def update(self, t, steps, updates, note="", force=False):
        """Redraw (at most every ``interval`` s unless ``force``)."""
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < self.interval:
            return
        self._last = now
        if self.updates0 is None:
            self.updates0 = updates
        span = max(self.t_end - self.t0, 1e-300)
        frac = min(max((t - self.t0) / span, 0.0), 1.0)
        el = now - self.wall0
        rate = (updates - self.updates0) / el if el > 0 else 0.0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        self.stream.write(f"\rsimulate   [{bar}] t={t:.4g}/{self.t_end:.4g} Myr "
                          f"steps {steps} {rate:8.3g} part/s {el:6.1f}s {note:<20}")
        self.stream.flush()

    def close(self, t, steps, updates):
        """Final redraw and newline."""
        if self.enabled:
            self.update(t, steps, updates, "done", force=True)
            self.stream.write("\n")
            self.stream.flush()


# ---------------------------------------------------------------- snapshots
def snapshot_name(prefix, k) -> str:
    """File name of output ``k``: ``{prefix}_{k:05d}.h5``."""
    return f"{prefix}_{int(k):05d}.h5"


def find_snapshots(out_dir, prefix="snap") -> list[tuple[int, str]]:
    """The ``(k, path)`` of every ``{prefix}_NNNNN.h5`` in ``out_dir``, by k."""
    pat = re.compile(re.escape(prefix) + r"_(\d{5})\.h5$")
    found = []
    for path in glob.glob(os.path.join(glob.escape(os.fspath(out_dir)), f"{prefix}_*.h5")):
        m = pat.match(os.path.basename(path))
        if m:
            found.append((int(m.group(1)), path))
    return sorted(found)


#: A snapshot file name ``{prefix}_{k:05d}.h5``; hidden files (the temporary
#: files of a write in progress, `clustertrace.io.ctformat.write_snapshot`)
#: never match.
SNAPSHOT_NAME = re.compile(r"(?P<prefix>[^.].*)_(?P<k>\d{5})\.h5")


def find_runs(out_dir) -> dict[str, list[tuple[int, str]]]:
    """The snapshot series in ``out_dir``, by prefix.

    Parameters
    ----------
    out_dir : str or os.PathLike
        A run's output folder; a missing folder (or a file) holds no series.

    Returns
    -------
    dict
        ``{prefix: [(k, path), ...]}`` of every file ``{prefix}_NNNNN.h5``,
        prefixes in alphabetical order, each list by k (as `find_snapshots`
        gives it for that prefix).  The files are not opened.
    """
    out_dir = os.fspath(out_dir)
    try:
        names = os.listdir(out_dir)
    except (FileNotFoundError, NotADirectoryError):
        return {}
    runs: dict[str, list[tuple[int, str]]] = {}
    for name in names:
        m = SNAPSHOT_NAME.fullmatch(name)
        path = os.path.join(out_dir, name)
        if m and os.path.isfile(path):
            runs.setdefault(m["prefix"], []).append((int(m["k"]), path))
    return {prefix: sorted(runs[prefix]) for prefix in sorted(runs)}


def restart_paths(out_dir, prefix="snap") -> tuple[str, str]:
    """The rolling restart files of the run ``prefix`` in ``out_dir``.

    Parameters
    ----------
    out_dir : str or os.PathLike
        The run's output folder.
    prefix : str
        The run's ``output.prefix``.

    Returns
    -------
    latest, previous : str
        ``{out_dir}/restart/{prefix}_restart.h5``, the full state (physical
        state and integrator memory) of the last output written, and
        ``{prefix}_restart_prev.h5``, that of the output before (kept while
        the next output is written, so that whatever point a run is killed
        at, one of the two holds the state of the last complete snapshot;
        docs/solver.md, "Snapshots and restart files").  Neither name is
        that of a snapshot (`SNAPSHOT_NAME`).
    """
    folder = os.path.join(os.fspath(out_dir), RESTART_DIR)
    return (os.path.join(folder, f"{prefix}_restart.h5"),
            os.path.join(folder, f"{prefix}_restart_prev.h5"))


@dataclass
class ResumePoint:
    """The snapshot a resumed run continues from (`find_resume_point`).

    Attributes
    ----------
    path : str
        The snapshot file.
    index : int
        Its output number k.
    state : State
        Its state, with the integrator memory (`restart_state`).
    params : SimParams
        The run's parameters, as stored in the snapshot.
    meta : dict
        Its metadata (``problem``, ``step``, ...).
    skipped : list of str
        Later files of the series that are not complete refsolver snapshots.
    state_from : str or None
        The file the integrator memory was read from: ``path`` itself (a
        snapshot with the full state) or one of the run's restart files
        (`restart_paths`).
    """

    path: str
    index: int
    state: State
    params: SimParams
    meta: dict
    skipped: list = field(default_factory=list)
    state_from: str | None = None


def _one_prefix(out_dir, runs) -> str | None:
    """The prefix of the only series in ``out_dir``; None if there is none."""
    if len(runs) > 1:
        listing = ", ".join(f"{p}_*.h5 ({len(v)} file(s))" for p, v in runs.items())
        raise _run_error("{out} holds snapshots of {n} runs: {listing}; choose one with "
                         "{prefix} (or continue from a file with {restart})",
                         out=out_dir, n=len(runs), listing=listing)
    return next(iter(runs), None)


def _check_name(path, k, prefix, params, meta):
    """The file name must be the one the snapshot's own run gave it."""
    own = snapshot_name(params.output.prefix, meta.get("output_index", k))
    if own != snapshot_name(prefix, k):
        raise _run_error("{path}: its run wrote it as {own} (stored output.prefix = "
                         "{stored!r}, output {index}); rename it back to {own}, or continue "
                         "from it with {restart}", path=path, own=own,
                         stored=params.output.prefix, index=meta.get("output_index", k))


def find_resume_point(out_dir, prefix=None) -> ResumePoint | None:
    """The last complete snapshot of the run in ``out_dir``: where to resume.

    Parameters
    ----------
    out_dir : str or os.PathLike
        The run's output folder.
    prefix : str, optional
        The run's ``output.prefix``.  Default: the folder decides, i.e. the
        prefix of the one series of ``{prefix}_NNNNN.h5`` files it holds.

    Returns
    -------
    ResumePoint or None
        The highest-numbered file of the series that reads as a refsolver
        snapshot, with its parameters and its exact state (`restart_state`:
        from the snapshot itself when it holds the integrator memory, else
        from the run's restart file that matches it).  Files that do not
        read (truncated, not refsolver's) are skipped; a killed write leaves
        only a hidden temporary file, which is never considered.  None if
        the folder holds no snapshot of the series or none of them is
        complete.

    Raises
    ------
    NoRestartState
        The last complete snapshot has no exact state: no integrator memory
        and no restart file that matches it (deleted, damaged, or the
        snapshot is newer than both).  An earlier snapshot is not taken
        instead, because continuing from it would rewrite the complete
        snapshots after it; the message lists the snapshots with the full
        state that ``restart=`` / ``--restart`` can continue from.
    RunError
        ``prefix`` is None and the folder holds series of several prefixes
        (the message names them), or the resume point's stored prefix or
        output index disagrees with its file name (a renamed file).
    """
    out_dir = os.fspath(out_dir)
    runs = find_runs(out_dir)
    if prefix is None:
        prefix = _one_prefix(out_dir, runs)
    skipped = []
    for k, path in reversed(runs.get(prefix, [])):
        try:
            loaded = load_run(path)
        except (ClustertraceError, OSError, KeyError, ValueError):
            skipped.append(path)  # incomplete or foreign: an older complete one is used
            continue
        _check_name(path, k, prefix, loaded[1], loaded[2])
        exact = restart_state(path, loaded=loaded)
        return ResumePoint(path, k, exact.state, exact.params, exact.meta, skipped,
                           exact.source)
    return None


def check_problem(meta, problem, path):
    """Check that a snapshot belongs to a run of ``problem``.

    Parameters
    ----------
    meta : dict
        The snapshot's metadata (`load_run`); its ``problem`` may be None
        (a run of a bare `State`), which matches any problem.
    problem : str
        A problem name; aliases (`refsolver.problems.ALIASES`, e.g.
        ``spiral-arm``) name the problem they stand for.
    path : str
        The snapshot, for the message.

    Raises
    ------
    RunError
        The snapshot is of another problem.
    """
    stored = meta.get("problem")
    if stored is None or _canonical(stored) == _canonical(problem):
        return
    raise RunError(f"{path} is a snapshot of problem {stored!r}, not {problem!r}")


def _canonical(name):
    try:
        from .problems import ALIASES  # lazy: optional module
    except ImportError:
        return name
    return ALIASES.get(name, name)


def _py(v):
    """A JSON-exact Python scalar (floats keep every bit through repr)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return v


#: The State fields an ordinary snapshot holds (with ``t`` and ``step``):
#: a restart file matches a snapshot when these are equal bit for bit.
PHYSICAL_FIELDS = ("id", "pos", "vel", "mass", "h", "u", "rho", "sink_id", "sink_pos",
                   "sink_vel", "sink_mass", "sink_spin", "sink_t_form")


def state_snapshot(state: State, params: SimParams, *, index, problem=None,
                   energies=None, memory=True, origin=None) -> Snapshot:
    """A `Snapshot` of ``state`` with the parameters (and integrator memory).

    Parameters
    ----------
    state : State
        Synchronised state (as at an output time).
    params : SimParams
        Stored in full (``meta["params"]``).
    index : int
        Output number k.
    problem : str, optional
        Problem name for the metadata.
    energies : dict, optional
        ``Physics.energies`` at this time [Msun pc^2/Myr^2].
    memory : bool
        Include the integrator memory (a restart file, or a snapshot of
        ``output.restart_every``); False: an ordinary snapshot, the physical
        state only.
    origin : dict, optional
        Where the run's initial conditions came from (`run_origin`: the
        snapshot of ``simulate --from`` and its options), as
        ``meta["origin"]``.

    Returns
    -------
    Snapshot
        Gas columns id, pos, vel, mass, h, u, rho (88 bytes per particle);
        ``meta["counters"]``: the run's derivative evaluations and particle
        updates so far (`RUN_COUNTERS`, for cost per update);
        sink columns id, pos, vel, mass, t_form, r_acc, r_in, spin.  With
        ``memory``, plus one ``rs_<key>`` column per integrator memory array
        (docs/solver.md) and the memory's scalars in ``meta["integrator"]``
        (`has_memory`).
    """
    gas = {"id": state.id, "pos": state.pos, "vel": state.vel, "mass": state.mass,
           "h": state.h, "u": state.u, "rho": state.rho}
    m = state.n_sinks
    sinks = {"id": state.sink_id, "pos": state.sink_pos, "vel": state.sink_vel,
             "mass": state.sink_mass, "t_form": state.sink_t_form,
             "r_acc": np.full(m, params.sinks.r_out), "r_in": np.full(m, params.sinks.r_in),
             "spin": state.sink_spin}
    meta = {"code": CODE_NAME, "problem": problem, "output_index": int(index),
            "step": int(state.step), "params": params.to_dict(),
            "counters": {k: int(state.integrator.get(k, 0)) for k in RUN_COUNTERS}}
    if origin:
        meta["origin"] = dict(origin)
    if memory:
        scalars, columns = {}, {}
        for key, val in state.integrator.items():
            if key.startswith("_"):
                continue  # transient
            if key.startswith(("g_", "s_")):
                arr = np.asarray(val)
                group = gas if key.startswith("g_") else sinks
                group[MEMORY_COLUMN_PREFIX + key] = arr
                columns[key] = {"group": "gas" if key.startswith("g_") else "sinks",
                                "dtype": arr.dtype.str}
            else:
                scalars[key] = _py(val)
        meta.update(integrator=scalars, integrator_columns=columns)
    meta["energies"] = {k: _py(v) for k, v in (energies or {}).items()}
    return Snapshot(state.t, gas, sinks, meta=meta)


def has_memory(meta) -> bool:
    """True if a snapshot with metadata ``meta`` holds the integrator memory.

    Restart files, snapshots of ``output.restart_every`` and every snapshot
    written before restart files existed (issue 19) do; ordinary snapshots
    do not.
    """
    return "integrator" in meta


def load_state(path) -> tuple[State, SimParams]:
    """State and parameters of a refsolver snapshot (`load_run`).

    Parameters
    ----------
    path : str or os.PathLike
        A snapshot written by `run`, or a restart file.

    Returns
    -------
    state : State
        The physical state; ``state.integrator`` holds the memory stored in
        the file, which is none (``{}``) for an ordinary snapshot: its exact
        state, where there is one, is `restart_state`'s.
    params : SimParams

    Raises
    ------
    SnapshotError
        If the file is not a refsolver snapshot or lacks a column.
    """
    state, params, _ = load_run(path)
    return state, params


def load_run(path) -> tuple[State, SimParams, dict]:
    """Like `load_state`, also returning the snapshot's metadata dict."""
    path = os.fspath(path)
    snap = read_snapshot(path)
    meta = snap.meta
    if meta.get("code") != CODE_NAME or "params" not in meta:
        raise SnapshotError(path, "/.attrs['meta_json']",
                            f"refsolver run metadata (code={CODE_NAME!r} and params); "
                            f"found code={meta.get('code')!r}")
    params = SimParams.from_dict(meta["params"], source=path)
    g, s = snap.gas, snap.sinks
    state = State(t=snap.time, pos=g["pos"], vel=g["vel"], mass=g["mass"], u=g["u"],
                  h=g["h"], id=g["id"], rho=g["rho"],
                  sink_pos=s["pos"].reshape(-1, 3), sink_vel=s["vel"].reshape(-1, 3),
                  sink_mass=s["mass"], sink_spin=s["spin"].reshape(-1, 3),
                  sink_id=s["id"], sink_t_form=s["t_form"], step=int(meta.get("step", 0)))
    mem = dict(meta.get("integrator", {}))
    for key, info in meta.get("integrator_columns", {}).items():
        group = g if info["group"] == "gas" else s
        arr = np.asarray(group[MEMORY_COLUMN_PREFIX + key]).astype(info["dtype"], copy=True)
        mem[key] = arr
    state.integrator = mem
    return state, params, meta


@dataclass
class RestartState:
    """The exact state of a snapshot (`restart_state`).

    Attributes
    ----------
    path : str
        The snapshot.
    state : State
        Its state with the integrator memory.
    params : SimParams
        The parameters stored in the snapshot.
    meta : dict
        The snapshot's metadata.
    source : str
        The file the memory was read from: ``path`` itself, or the restart
        file that matches it.
    """

    path: str
    state: State
    params: SimParams
    meta: dict
    source: str


def _same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _mismatch(state, meta, other, other_meta) -> str | None:
    """Why ``other`` (a restart file's state) is not the exact state of the
    snapshot ``state``; None if it is."""
    if not has_memory(other_meta):
        return "it holds no integrator memory"
    if (other_meta.get("output_index") != meta.get("output_index") or other.t != state.t
            or other.step != state.step):
        return (f"it holds output {other_meta.get('output_index')} (t = {other.t!r} Myr, "
                f"step {other.step}), the snapshot output {meta.get('output_index')} "
                f"(t = {state.t!r} Myr, step {state.step})")
    if other_meta.get("params") != meta.get("params"):
        return "it was written with other parameters"
    for name in PHYSICAL_FIELDS:
        if not _same_bits(getattr(other, name), getattr(state, name)):
            return f"its {name} differs from the snapshot's"
    return None


def _full_state_snapshots(folder, prefix) -> list[str]:
    """The snapshots of the run ``prefix`` in ``folder`` that hold the full state."""
    found = []
    for _, path in find_snapshots(folder, prefix):
        try:
            meta = read_snapshot(path).meta
        except (ClustertraceError, OSError):
            continue
        if meta.get("code") == CODE_NAME and has_memory(meta):
            found.append(os.path.basename(path))
    return found


def restart_state(path, *, loaded=None) -> RestartState:
    """The exact state of snapshot ``path``, to continue its run bitwise.

    Parameters
    ----------
    path : str or os.PathLike
        A snapshot written by `run` (or a restart file).
    loaded : tuple, optional
        ``load_run(path)``, when the caller has it already.

    Returns
    -------
    RestartState
        From the file itself when it holds the integrator memory (a restart
        file, a snapshot of ``output.restart_every``, a snapshot written
        before restart files existed); otherwise from the run's restart file
        in the snapshot's folder (`restart_paths`, by the snapshot's stored
        prefix) whose output index, time, step, parameters and physical
        state (`PHYSICAL_FIELDS`, bit for bit) are the snapshot's.

    Raises
    ------
    NoRestartState
        Neither: the message says why each restart file does not serve
        (missing, unreadable, another output), lists the run's snapshots
        with the full state, and names ``--from`` for a new run (not the
        same bits) from the snapshot's particles.
    SnapshotError
        ``path`` is not a readable refsolver snapshot.
    """
    path = os.fspath(path)
    state, params, meta = loaded if loaded is not None else load_run(path)
    if has_memory(meta):
        return RestartState(path, state, params, meta, path)
    folder = os.path.dirname(path)
    prefix = params.output.prefix
    reasons = []
    for cand in restart_paths(folder, prefix):
        if not os.path.exists(cand):
            reasons.append(f"{cand}: missing")
            continue
        try:
            other, _, other_meta = load_run(cand)
        except (ClustertraceError, OSError, KeyError, ValueError) as exc:
            reasons.append(f"{cand}: unreadable ({exc})")
            continue
        why = _mismatch(state, meta, other, other_meta)
        if why is None:
            return RestartState(path, other, params, meta, cand)
        reasons.append(f"{cand}: {why}")
    full = _full_state_snapshots(folder or ".", prefix)
    where = ("the snapshots of this run with the full state are {full} (continue from "
             "one with {restart}; the outputs after it are rewritten)" if full else
             "none of this run's snapshots holds the full state")
    err = _run_error("{path} holds no integrator memory (an ordinary snapshot) and no "
                     "restart file matches it: {reasons}. An exact continuation needs the "
                     "state of that output; " + where + ", and {restart_every} makes every "
                     "K-th snapshot one that does. A new run from its particles (not "
                     "bitwise the uninterrupted run: the timestep bins and start-of-step "
                     "derivatives are recomputed): {from_}",
                     path=path, reasons="; ".join(reasons), full=", ".join(full))
    raise NoRestartState(str(err), err.cli_message)


class _Outputs:
    """Writes the outputs of a run: at each, the restart file, then the snapshot.

    That order, and keeping the restart file of the output before as
    ``{prefix}_restart_prev.h5`` while the new one is written, make one of
    the two restart files hold the state of the last complete snapshot
    whenever the process is killed (docs/solver.md, "Snapshots and restart
    files").  ``state_from`` is the file the run's starting memory came
    from: if it is the run's own latest restart file, that file is kept as
    the previous one at the first output.
    """

    def __init__(self, out_dir, params, *, problem, physics, energies, state_from=None,
                 origin=None):
        self.out_dir, self.params, self.origin = out_dir, params, origin
        self.problem, self.physics, self.energies = problem, physics, energies
        self.latest, self.previous = restart_paths(out_dir, params.output.prefix)
        # True while the latest restart file holds the last snapshot's state
        self.latest_is_last = state_from is not None and _same_file(state_from,
                                                                    self.latest)

    def write(self, state, k, events, *, first=False) -> str:
        """Write output ``k`` of ``state`` with event log ``events``; its path.

        ``first``: the first output of a fresh run, whose snapshot holds the
        full state itself and is written before the restart file (so that a
        run killed in between still resumes from it).
        """
        en = None
        if self.energies and hasattr(self.physics, "energies"):
            en = self.physics.energies(state.copy())  # a copy: no side effects on the run
        every = self.params.output.restart_every
        kw = dict(index=k, problem=self.problem, energies=en, origin=self.origin)
        path = os.path.join(self.out_dir, snapshot_name(self.params.output.prefix, k))
        full = first or (every > 0 and k % every == 0)
        if first:
            write_snapshot(path, state_snapshot(state, self.params, memory=True, **kw),
                           events=events)
        if self.latest_is_last and os.path.exists(self.latest):
            os.replace(self.latest, self.previous)
        self.latest_is_last = False
        write_snapshot(self.latest, state_snapshot(state, self.params, memory=True, **kw))
        if not first:
            write_snapshot(path, state_snapshot(state, self.params, memory=full, **kw),
                           events=events)
        self.latest_is_last = True
        return path


def _same_file(a, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


# ----------------------------------------------------------------------- run
@dataclass
class RunResult:
    """What `run` did.

    Attributes
    ----------
    state : State
        Final state (at ``params.output.t_end``).
    params : SimParams
        The parameters used.
    paths : list of str
        Snapshots written by this call, in order.
    restarted_from : str or None
        The snapshot the run continued from.
    state_from : str or None
        The file its integrator memory came from: ``restarted_from`` itself
        or a restart file (`restart_state`).
    wall_time : float
        Wall-clock time of the call [s].
    """

    state: State
    params: SimParams
    paths: list = field(default_factory=list)
    restarted_from: str | None = None
    state_from: str | None = None
    wall_time: float = 0.0


def _output_grid(params, t0):
    o = params.output
    if not o.dt_out > 0:
        raise ParameterError(f"output.dt_out must be > 0 [Myr], got {o.dt_out!r}")
    if not (isinstance(o.restart_every, int) and o.restart_every >= 0):
        raise ParameterError("output.restart_every must be a whole number of outputs >= 0 "
                             f"(0: no snapshot holds the full state), got {o.restart_every!r}")
    k_end = int(round(o.t_end / o.dt_out))
    if k_end < 0 or abs(k_end * o.dt_out - o.t_end) > GRID_TOL * max(o.t_end, o.dt_out):
        raise ParameterError(f"output.t_end = {o.t_end} Myr must be a non-negative multiple "
                             f"of output.dt_out = {o.dt_out} Myr (snapshots are written at "
                             "t = k dt_out)")
    k0 = int(round(t0 / o.dt_out))
    if abs(k0 * o.dt_out - t0) > GRID_TOL * max(abs(t0), o.dt_out):
        raise RunError(f"the start time t = {t0} Myr is not an output time k * dt_out "
                       f"(dt_out = {o.dt_out} Myr); keep output.dt_out of the run being "
                       "continued")
    return k0, k_end


def _requested_prefix(problem_or_state, params):
    """The prefix a resume looks for; None: whatever the folder holds."""
    if params is not None:
        return params.output.prefix
    if problem_or_state is None or isinstance(problem_or_state, str):
        return None  # a name: the folder's run, checked to be of that problem
    if isinstance(problem_or_state, State):
        return SimParams().output.prefix  # the prefix a fresh run would write
    own = getattr(problem_or_state, "params", None)
    return own.output.prefix if own is not None else None


def run_origin(problem):
    """Where a problem's initial conditions came from, for ``meta["origin"]``.

    Parameters
    ----------
    problem : Problem, State, str or None
        A problem of `refsolver.from_snapshot` carries ``info["source"]``
        (the snapshot) and ``info["options"]``.

    Returns
    -------
    dict or None
        ``{"source": absolute path, "n", "seed", "perturb"}``; None for any
        other problem.
    """
    info = getattr(problem, "info", None)
    if not isinstance(info, dict) or not info.get("source"):
        return None
    opts = info.get("options") or {}
    out = {"source": os.path.abspath(os.fspath(info["source"]))}
    out.update({k: _py(opts[k]) for k in ("n", "seed", "perturb") if k in opts})
    return out


def check_origin(meta, origin, path):
    """A continued run must be of the same initial file (and options, where given).

    Parameters
    ----------
    meta : dict
        The snapshot's metadata; its ``origin`` (`run_origin`) may be absent.
    origin : dict or None
        The origin of the run asked for: ``source`` and, where the caller
        asked for them, ``n`` and ``perturb``; a key that is None (not
        asked for; a resume need not repeat the options) or absent is not
        compared, nor is ``seed``.  None matches any run.
    path : str
        The snapshot, for the message.

    Raises
    ------
    RunError
        The file, or an option asked for, differs from the stored one.
    """
    stored = meta.get("origin")
    if origin is None or stored is None:
        return
    asked = {k: v for k, v in origin.items() if k in ("source", "n", "perturb")
             and v is not None and not (k == "perturb" and v == 0)}
    if all(stored.get(k) == v for k, v in asked.items()):
        return
    raise RunError(f"{path} continues a run started from {stored}; this run starts "
                   f"from {origin}: give another output folder, or overwrite=True",
                   f"{path} continues a run started from {stored}; this run starts "
                   f"from {origin}: give another --out, or --overwrite")


def _resolve_start(problem_or_state, params, out_dir, restart, resume):
    """(state, params, problem name, restarted_from, state_from, origin); the
    origin (`run_origin`) is the stored one when the run continues."""
    if restart is not None and resume:
        raise RunError("give either restart=PATH or resume=True, not both",
                       "give either --restart SNAP or --resume, not both")
    if resume:
        point = find_resume_point(out_dir, _requested_prefix(problem_or_state, params))
        if point is not None:
            if isinstance(problem_or_state, str):
                check_problem(point.meta, problem_or_state, point.path)
            origin = run_origin(problem_or_state)
            check_origin(point.meta, origin, point.path)
            return (point.state, params or point.params, point.meta.get("problem"),
                    point.path, point.state_from, point.meta.get("origin") or origin)
    elif restart is not None:
        exact = restart_state(restart)
        return (exact.state, params or exact.params, exact.meta.get("problem"), exact.path,
                exact.source, exact.meta.get("origin"))
    if problem_or_state is None:
        raise RunError("nothing to run: give a problem (name or Problem), a State, or "
                       "restart=PATH" + (f" (no snapshot to resume in {out_dir})"
                                         if resume else ""))
    if isinstance(problem_or_state, State):
        return problem_or_state.copy(), params or SimParams(), None, None, None, None
    if isinstance(problem_or_state, str):
        from .problems import make_problem  # lazy: optional module
        seed = params.output.seed if params is not None else SimParams().output.seed
        problem_or_state = make_problem(problem_or_state, seed=seed)
    if not hasattr(problem_or_state, "state"):
        raise RunError("problem_or_state must be a problem name, a Problem (with .state, "
                       f".params, .name) or a State, got {type(problem_or_state).__name__}")
    return (problem_or_state.state.copy(), params or problem_or_state.params,
            getattr(problem_or_state, "name", None), None, None, run_origin(problem_or_state))


def _make_physics(physics, params):
    if physics is None:
        from .physics import Physics  # lazy: written separately
        return Physics(params)
    return physics if hasattr(physics, "derivatives") else physics(params)


def _is_sink_hook(hook) -> bool:
    from .sinks import SinkModule
    return isinstance(hook, SinkModule)


def _is_sink_limiter(limiter) -> bool:
    from .sinks import sink_timestep_limit
    return (limiter is sink_timestep_limit
            or getattr(limiter, "func", None) is sink_timestep_limit)


def run_physics(params: SimParams, hooks=(), dt_limiters=()) -> tuple[list, list]:
    """The hooks and timestep limiters of a run: the caller's plus the sinks'.

    When ``params.sinks.enabled``, a `refsolver.sinks.SinkModule` (creation
    and accretion, thesis 2.7) is appended to the hooks unless one is among
    them already, and `refsolver.sinks.sink_timestep_limit` (with
    ``params``, so the sink-sink softening is ``gravity.sink_softening``) to
    the limiters unless it (or a ``functools.partial`` of it) is there.
    Cooling (``params.cooling``) is applied by the integrator and the
    external potential (``params.extpot``) by `refsolver.physics.Physics`,
    so neither needs a hook.

    Parameters
    ----------
    params : SimParams
        Run parameters; ``sinks``, ``gravity.G`` and ``hydro.eos`` are read.
    hooks : sequence of callables
        The caller's substep hooks (kept first, in order).
    dt_limiters : sequence of callables
        The caller's timestep limiters.

    Returns
    -------
    hooks, dt_limiters : list, list
        The SinkModule's creation energies use ``thermal="u"`` for the
        adiabatic equation of state and ``"pressure"`` (3/2 P/rho) for the
        isothermal one.
    """
    import functools

    hooks, dt_limiters = list(hooks), list(dt_limiters)
    if not params.sinks.enabled:
        return hooks, dt_limiters
    from .sinks import SinkModule, sink_timestep_limit
    if not any(_is_sink_hook(h) for h in hooks):
        thermal = "u" if params.hydro.eos == "adiabatic" else "pressure"
        hooks.append(SinkModule(params.sinks, params.gravity.G, thermal=thermal))
    if not any(_is_sink_limiter(f) for f in dt_limiters):
        dt_limiters.append(functools.partial(sink_timestep_limit, params=params,
                                             G=params.gravity.G))
    return hooks, dt_limiters


def _existing_output(out_dir, prefix, count, resumed, restarts=()) -> RunError:
    """The error of a fresh run into a folder that holds its snapshots (``count``)
    or restart files (``restarts``, paths)."""
    values = dict(out=out_dir, n=count, prefix_=prefix, files=", ".join(restarts))
    if not count:  # restart files only (the snapshots were removed)
        return _run_error("{out} holds no snapshot {prefix_}_*.h5 but the restart file(s) "
                          "{files} of a run; continue from one with {restart}, or pass "
                          "{overwrite} to replace them with a fresh run", **values)
    if resumed:  # asked to resume, but no file of the series could be read
        return _run_error("{out} holds {n} snapshot(s) {prefix_}_*.h5 but none is a "
                          "complete refsolver snapshot to continue from; pass {overwrite} "
                          "to replace them with a fresh run", **values)
    return _run_error("{out} already holds {n} snapshot(s) {prefix_}_*.h5; pass {resume} "
                      "to continue the run or {overwrite} to replace them", **values)


def run(problem_or_state=None, params: SimParams | None = None, out_dir=".", *,
        progress=True, restart=None, resume=False, hooks=(), physics=None,
        recorder: EventRecorder | None = None, overwrite=False, energies=True,
        stream=None, dt_limiters=(), sinks=True) -> RunResult:
    """Integrate a problem and write snapshots at t = k * dt_out.

    Parameters
    ----------
    problem_or_state : str, Problem or State, optional
        A problem name (`refsolver.problems.make_problem`, imported only
        then), a Problem (``.state``, ``.params``, ``.name``) or a State.
        Not needed with ``restart`` / ``resume``.
    params : SimParams, optional
        Default: the problem's parameters, the snapshot's on a restart, else
        `SimParams()`.  Must equal the original run's (``output.t_end``
        excepted) for a restart to be bitwise exact.
    out_dir : str or os.PathLike
        Folder for ``{prefix}_{k:05d}.h5`` (created).
    progress : bool
        Progress bar on stderr.
    restart : str, optional
        Continue from this snapshot (its output index k; writes k+1, ...),
        from its exact state (`restart_state`): the snapshot's own
        integrator memory (a restart file, a snapshot of
        ``output.restart_every``, or one written before restart files
        existed) or the restart file next to it that matches it; else
        `NoRestartState`.
    resume : bool
        Continue from the last complete snapshot in ``out_dir``
        (`find_resume_point`) of the series named by ``params.output.prefix``,
        else by the Problem's prefix; with only a problem name (checked
        against the snapshot's) or nothing, of the one series the folder
        holds.  Start fresh if there is none.
    hooks : sequence of callables
        ``hook(state, derivs, t)`` after every smallest-bin substep (sink
        creation/accretion).  A hook with an ``attach(recorder)`` method is
        given the run's `EventRecorder` first.
    physics : object or callable, optional
        The physics (``derivatives``/``wrap``/``energies``) or a factory
        ``physics(params)``; default `refsolver.physics.Physics(params)`.
    recorder : EventRecorder, optional
        Where hooks log events; default a new one.
    overwrite : bool
        Allow a fresh run to replace existing ``{prefix}_*.h5`` and restart
        files in ``out_dir`` (they are deleted first); otherwise that is an
        error.
    energies : bool
        Store ``physics.energies`` in each snapshot's metadata.
    stream : file, optional
        Progress stream (default stderr).
    dt_limiters : sequence of callables
        Extra timestep conditions passed to `refsolver.integrator.Integrator`.
    sinks : bool
        With ``params.sinks.enabled`` (and ``sinks`` true, the default), add
        a `refsolver.sinks.SinkModule` hook (attached to the recorder, so its
        creations and accretions go into the snapshot event logs) and
        `refsolver.sinks.sink_timestep_limit` unless ``hooks`` /
        ``dt_limiters`` hold them already (`run_physics`).  False: only the
        caller's hooks and limiters.

    Returns
    -------
    RunResult

    Notes
    -----
    At every output k the driver writes the restart file
    ``restart/{prefix}_restart.h5`` (the full state; the one of output k-1
    is kept as ``{prefix}_restart_prev.h5`` until then), then the snapshot,
    both atomically (`restart_paths`).

    Raises
    ------
    ParameterError
        Invalid parameters (e.g. t_end not a multiple of dt_out).
    NoRestartState
        The snapshot to continue from has no exact state (`restart_state`).
    RunError
        Nothing to run, or existing snapshots without ``overwrite``; its
        ``cli_message`` names the command-line options instead of keywords.
    """
    wall0 = time.perf_counter()
    out_dir = os.fspath(out_dir)
    state, params, name, restarted, state_from, origin = _resolve_start(
        problem_or_state, params, out_dir, restart, resume)
    k0, k_end = _output_grid(params, state.t)
    physics = _make_physics(physics, params)
    if sinks:
        hooks, dt_limiters = run_physics(params, hooks, dt_limiters)
    integ = Integrator(physics, params, dt_limiters=dt_limiters)
    recorder = recorder if recorder is not None else EventRecorder()
    hooks = list(hooks)
    for hook in hooks:
        if hasattr(hook, "attach"):
            hook.attach(recorder)
    os.makedirs(out_dir, exist_ok=True)
    result = RunResult(state, params, restarted_from=restarted, state_from=state_from)
    outputs = _Outputs(out_dir, params, problem=name, physics=physics, energies=energies,
                       state_from=state_from, origin=origin)
    if restarted is None:
        old = [path for _, path in find_snapshots(out_dir, params.output.prefix)]
        stale = [path for path in restart_paths(out_dir, params.output.prefix)
                 if os.path.exists(path)]
        if (old or stale) and not overwrite:
            raise _existing_output(out_dir, params.output.prefix, len(old), resume, stale)
        for path in old + stale:
            os.unlink(path)
        integ.initialize(state)
        recorder.reset(-np.inf)
        result.paths.append(outputs.write(state, k0, recorder.flush(state.t), first=True))
    else:
        integ.initialize(state)  # checks the memory against the parameters
        recorder.reset(state.t)
    bar = SimProgress(state.t, max(k_end, k0) * params.output.dt_out,
                      enabled=progress, stream=stream)
    cb = (lambda s, info: bar.update(s.t, s.step, s.integrator["n_updates"]))
    for k in range(k0 + 1, k_end + 1):
        integ.advance(state, k * params.output.dt_out, hooks=hooks, callback=cb)
        result.paths.append(outputs.write(state, k, recorder.flush(state.t)))
        bar.update(state.t, state.step, state.integrator["n_updates"],
                   note=f"wrote {k}", force=True)
    bar.close(state.t, state.step, state.integrator["n_updates"])
    result.state = state
    result.wall_time = time.perf_counter() - wall0
    return result
