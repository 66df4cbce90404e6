"""Disk per snapshot and solver memory per particle (issue 19, disk and memory).

Two measurements, written with the machine to
``benchmarks/results/snapshot_bytes.json`` and printed as tables
(docs/benchmarks.md, "Snapshot bytes and solver memory"):

1. **Disk.**  The demo problem (`workflows.demo.demo_problem`, the spiral
   arm at 56,000 particles) run for its first outputs (``--t-demo``,
   default 0.2 Myr: outputs 0 to 4 at dt_out = 0.05 Myr) into a temporary
   folder.  Recorded: the size of every file written (snapshots, the two
   restart files), and, for the state of the last output, the size of the
   file the previous code wrote at every output (the full state: the
   reference, written in this process from the same state and event log)
   against the ordinary (lean) snapshot, with the time of each write.  The
   bytes per gas particle are the exact slopes: the same state tiled to 1e5
   and 2e5 particles, written both ways (the fixed part, headers, metadata,
   sinks and the event log, does not grow with N).  From those, the demo's
   disk per run before and after (35 outputs; the gas count of each from
   the sink mass of the measured demo run, docs/default-problem.md).
2. **Memory.**  The solver's peak resident set in a run of the demo problem
   at two sizes (``--memory-n``, default 1e4 and 1e5), each in a fresh
   child process: the problem is built, the peak reset (`bench_memory`'s
   ``reset_peak_rss``), then `refsolver.simulation.run` takes the run to
   its first output (``--memory-t``, 0.002 Myr: the first evaluation of all
   particles, a step or two and the writes).  The slope between the two
   sizes is the memory per particle, the intercept the fixed cost (the
   interpreter, numpy, h5py, the library).  Reference: the bytes of the
   state itself (88 of the physical state and the integrator memory's
   arrays per particle).

    OMP_NUM_THREADS=1 python benchmarks/bench_snapshot_bytes.py
    python benchmarks/bench_snapshot_bytes.py --skip-memory      # disk only
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
OUT = os.path.join(HERE, "results", "snapshot_bytes.json")

#: Sink mass [1e4 Msun] at t [Myr] of the measured demo run (seed 1,
#: docs/default-problem.md, "Measured"), the region gas mass 1.12e5 Msun:
#: the gas particles left at each output are N (1 - M_sink / M_gas).
DEMO_SINK_MASS = ((0.0, 0.0), (0.4, 0.05), (0.6, 0.41), (0.8, 0.96), (1.0, 1.68),
                  (1.2, 2.48), (1.4, 3.38), (1.6, 4.40), (1.7, 4.94))
DEMO_GAS_MASS = 1.12e5


def machine_info():
    sys.path.insert(0, HERE)
    from bench_memory import machine_info as mi
    return mi()


# ---------------------------------------------------------------------- disk
def tiled_state(state, n):
    """``state`` with its gas repeated cyclically to ``n`` particles (new ids),
    the integrator memory arrays likewise: the run's real columns, dtypes and
    memory layout at a size where the file's fixed part is negligible (also
    used by tests/test_restart_files.py)."""
    rows = np.arange(n) % state.n_gas
    big = state.copy()
    for name in ("pos", "vel", "mass", "u", "h", "rho"):
        setattr(big, name, getattr(state, name)[rows])
    big.id = np.arange(1, n + 1, dtype=np.int64)
    big.integrator = {k: (np.asarray(v)[rows] if k.startswith("g_") else v)
                      for k, v in state.integrator.items()}
    return big


def _write(folder, name, state, params, meta, events, memory):
    """Write ``state`` one way; (bytes, seconds)."""
    from clustertrace import write_snapshot
    from refsolver import simulation as sim
    snap = sim.state_snapshot(state, params, index=meta["output_index"],
                              problem=meta["problem"], energies=meta["energies"],
                              memory=memory)
    t0 = time.perf_counter()
    path = write_snapshot(os.path.join(folder, name), snap, events=events)
    sec = time.perf_counter() - t0
    size = os.path.getsize(path)
    os.unlink(path)
    return size, sec


def demo_gas_counts(n0, t_end=1.7, dt_out=0.05):
    """Gas particles at each output of the demo run (from `DEMO_SINK_MASS`)."""
    t = np.arange(int(round(t_end / dt_out)) + 1) * dt_out
    tt, mm = np.array(DEMO_SINK_MASS).T
    sink = np.interp(t, tt, mm * 1e4)
    return t, np.rint(n0 * (1.0 - sink / DEMO_GAS_MASS)).astype(int)


def disk(t_demo, folder, repeat=3):
    import clustertrace as ct
    from refsolver import simulation as sim
    from workflows.demo import demo_problem
    problem = demo_problem()
    params = problem.params.updated({"output.t_end": t_demo})
    n0 = problem.state.n_gas
    run_dir = os.path.join(folder, "run")
    w0 = time.perf_counter()
    res = sim.run(problem, params, run_dir, progress=False)
    wall = time.perf_counter() - w0
    files = {}
    for _, path in sim.find_snapshots(run_dir, params.output.prefix):
        meta = ct.open_snapshot(path).meta
        files[os.path.basename(path)] = {
            "bytes": os.path.getsize(path), "n_gas": len(ct.open_snapshot(path).gas),
            "full_state": sim.has_memory(meta)}
    for path in sim.restart_paths(run_dir, params.output.prefix):
        files[os.path.relpath(path, run_dir)] = {
            "bytes": os.path.getsize(path), "n_gas": sim.load_run(path)[0].n_gas,
            "full_state": True}
    last = res.paths[-1]
    exact = sim.restart_state(last)
    state, p, meta = exact.state, exact.params, exact.meta
    events = ct.open_snapshot(last).events
    mem_keys = {k: np.asarray(v) for k, v in state.integrator.items() if k.startswith("g_")}
    mem_bytes = sum(a.nbytes for a in mem_keys.values()) / state.n_gas
    # the last output written both ways (the previous code: full state), timed
    rows = {}
    for label, memory in (("lean", False), ("full", True)):
        runs = [_write(folder, f"{label}.h5", state, p, meta, events, memory)
                for _ in range(repeat)]
        rows[label] = {"bytes": runs[0][0], "write_s": float(np.median([r[1] for r in runs]))}
    # exact bytes per particle: the slope between two tiled sizes
    slopes, fixed = {}, {}
    sizes = {}
    for n in (100_000, 200_000):
        big = tiled_state(state, n)
        for label, memory in (("lean", False), ("full", True)):
            sizes[label, n] = _write(folder, f"t{label}.h5", big, p, meta, events, memory)[0]
    for label in ("lean", "full"):
        slopes[label] = (sizes[label, 200_000] - sizes[label, 100_000]) / 100_000
        fixed[label] = sizes[label, 100_000] - slopes[label] * 100_000
    # the demo's disk per run (35 outputs), before and after
    t, counts = demo_gas_counts(n0)
    before = float(np.sum(slopes["full"] * counts + fixed["full"]))
    after = float(np.sum(slopes["lean"] * counts + fixed["lean"])
                  + (slopes["full"] - slopes["lean"]) * counts[0]     # output 0: full
                  + 2 * (slopes["full"] * counts[-1] + fixed["full"]))  # restart files
    upper_before = float(len(t) * (slopes["full"] * n0 + fixed["full"]))
    upper_after = float(len(t) * (slopes["lean"] * n0 + fixed["lean"])
                        + (slopes["full"] - slopes["lean"]) * n0
                        + 2 * (slopes["full"] * n0 + fixed["full"]))
    return {"problem": "spiral (demo defaults)", "n_gas_0": n0, "t_demo_myr": t_demo,
            "outputs": len(res.paths), "run_wall_s": wall, "steps": int(res.state.step),
            "files": files, "last_output": {"n_gas": state.n_gas, "n_sinks": state.n_sinks,
                                            **{k: v for k, v in rows.items()}},
            "memory_arrays": {k: a.dtype.str + str(list(a.shape[1:])) for k, a in
                              mem_keys.items()},
            "bytes_per_particle": {"lean": slopes["lean"], "full": slopes["full"],
                                   "memory": mem_bytes},
            "fixed_bytes": fixed,
            "demo_projection": {"outputs": len(t), "gas_counts": counts.tolist(),
                                "before_bytes": before, "after_bytes": after,
                                "ratio": before / after,
                                "no_accretion_before_bytes": upper_before,
                                "no_accretion_after_bytes": upper_after}}


# -------------------------------------------------------------------- memory
def memory_child(n, t_run, folder):
    """In a fresh process: the demo problem at ``n`` particles run to ``t_run``."""
    sys.path.insert(0, HERE)
    from bench_memory import _proc_status_kb, reset_peak_rss
    from refsolver import simulation as sim
    from refsolver.spiral import make_spiral
    base = _proc_status_kb("VmRSS")
    t0 = time.perf_counter()
    problem = make_spiral(n=int(n), t_end=t_run, dt_out=t_run)
    setup_s = time.perf_counter() - t0
    setup_peak = _proc_status_kb("VmHWM")
    reset = reset_peak_rss()
    after_setup = _proc_status_kb("VmRSS")
    t0 = time.perf_counter()
    res = sim.run(problem, problem.params, folder, progress=False)
    run_s = time.perf_counter() - t0
    st = res.state
    state_bytes = sum(getattr(st, f).nbytes for f in sim.PHYSICAL_FIELDS) + sum(
        np.asarray(v).nbytes for v in st.integrator.values() if isinstance(v, np.ndarray))
    print("BENCH_SNAPSHOT_MEMORY " + json.dumps({
        "n": int(n), "baseline_kb": base, "setup_peak_kb": setup_peak,
        "after_setup_kb": after_setup, "run_peak_kb": _proc_status_kb("VmHWM"),
        "hwm_reset": reset, "setup_s": setup_s, "run_s": run_s, "steps": int(st.step),
        "evaluations": int(st.integrator["n_eval"]), "state_bytes": int(state_bytes),
        "n_gas_end": st.n_gas}), flush=True)


def memory(ns, t_run, folder):
    rows = []
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for n in ns:
        sub = os.path.join(folder, f"mem_{int(n)}")
        cmd = [sys.executable, os.path.abspath(__file__), "--memory-child", str(int(n)),
               str(t_run), sub]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
        line = next(x for x in out.splitlines() if x.startswith("BENCH_SNAPSHOT_MEMORY "))
        rows.append(json.loads(line.split(" ", 1)[1]))
        shutil.rmtree(sub, ignore_errors=True)
    a, b = rows[0], rows[-1]
    slope = (b["run_peak_kb"] - a["run_peak_kb"]) * 1024 / (b["n"] - a["n"])
    state_slope = (b["state_bytes"] - a["state_bytes"]) / (b["n"] - a["n"])
    return {"runs": rows, "peak_bytes_per_particle": slope,
            "fixed_bytes": a["run_peak_kb"] * 1024 - slope * a["n"],
            "state_bytes_per_particle": state_slope,
            "ratio_peak_to_state": slope / state_slope}


# ---------------------------------------------------------------------- main
def report(res):
    d = res.get("disk")
    out = []
    if d:
        bpp = d["bytes_per_particle"]
        lo = d["last_output"]
        out += [f"Disk: demo problem, N = {d['n_gas_0']}, {d['outputs']} outputs to "
                f"{d['t_demo_myr']} Myr ({d['run_wall_s']:.1f} s wall)", "",
                "| file | bytes | gas particles | bytes / particle | full state |",
                "|---|---|---|---|---|"]
        for name, f in d["files"].items():
            out.append(f"| {name} | {f['bytes']:,} | {f['n_gas']:,} | "
                       f"{f['bytes'] / max(f['n_gas'], 1):.1f} | {f['full_state']} |")
        out += ["", f"Per particle (slope 1e5 -> 2e5): lean {bpp['lean']:.2f} B, full state "
                f"{bpp['full']:.2f} B (memory arrays {bpp['memory']:.0f} B); ratio "
                f"{bpp['full'] / bpp['lean']:.2f}",
                f"Last output written both ways: previous layout {lo['full']['bytes']:,} B in "
                f"{lo['full']['write_s'] * 1e3:.1f} ms, lean {lo['lean']['bytes']:,} B in "
                f"{lo['lean']['write_s'] * 1e3:.1f} ms (ratio "
                f"{lo['full']['bytes'] / lo['lean']['bytes']:.2f}); written per output: "
                f"before {lo['full']['write_s'] * 1e3:.1f} ms, after (restart file + "
                f"snapshot) {(lo['full']['write_s'] + lo['lean']['write_s']) * 1e3:.1f} ms"]
        pr = d["demo_projection"]
        out.append(f"Demo run ({pr['outputs']} outputs): before {pr['before_bytes'] / 1e6:.0f} "
                   f"MB, after {pr['after_bytes'] / 1e6:.0f} MB ({pr['ratio']:.2f}x); with "
                   f"no gas accreted {pr['no_accretion_before_bytes'] / 1e6:.0f} / "
                   f"{pr['no_accretion_after_bytes'] / 1e6:.0f} MB")
    m = res.get("memory")
    if m:
        out += ["", "| N | peak RSS in the run [MiB] | after setup [MiB] | setup peak [MiB] | "
                "state [MiB] | steps | run [s] |", "|---|---|---|---|---|---|---|"]
        for r in m["runs"]:
            out.append(f"| {r['n']:.0e} | {r['run_peak_kb'] / 1024:.1f} | "
                       f"{r['after_setup_kb'] / 1024:.1f} | {r['setup_peak_kb'] / 1024:.1f} | "
                       f"{r['state_bytes'] / 2**20:.1f} | {r['steps']} | {r['run_s']:.1f} |")
        out.append(f"\nPeak RSS slope {m['peak_bytes_per_particle']:.0f} B/particle "
                   f"(state {m['state_bytes_per_particle']:.0f} B/particle, ratio "
                   f"{m['ratio_peak_to_state']:.2f}); fixed {m['fixed_bytes'] / 2**20:.0f} MiB")
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--t-demo", type=float, default=0.2,
                   help="demo problem run to this time [Myr] for the disk part")
    p.add_argument("--memory-n", type=float, nargs="+", default=[1e4, 1e5])
    p.add_argument("--memory-t", type=float, default=0.002,
                   help="run time of the memory runs [Myr] (one output)")
    p.add_argument("--skip-disk", action="store_true")
    p.add_argument("--skip-memory", action="store_true")
    p.add_argument("--memory-child", nargs=3, metavar=("N", "T", "FOLDER"),
                   help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.memory_child:
        memory_child(float(a.memory_child[0]), float(a.memory_child[1]), a.memory_child[2])
        return 0
    folder = tempfile.mkdtemp(prefix="bench_snapshot_bytes_")
    res = {"benchmark": "snapshot_bytes", "machine": None}
    try:
        if not a.skip_disk:
            res["disk"] = disk(a.t_demo, folder)
            res["disk"]["machine"] = machine_info()
        if not a.skip_memory:
            res["memory"] = memory(sorted(a.memory_n), a.memory_t, folder)
            res["memory"]["machine"] = machine_info()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    res["machine"] = machine_info()
    old = {}
    if os.path.exists(OUT):
        with open(OUT) as fh:
            old = json.load(fh)
    for key in ("disk", "memory"):        # a partial run keeps the other part
        if key not in res and key in old:
            res[key] = old[key]
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    sys.path.insert(0, ROOT)
    from clustertrace.core.atomic import atomic_path
    with atomic_path(OUT) as tmp, open(tmp, "w") as fh:
        json.dump(res, fh, indent=2)
    print(report(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
