"""Accuracy of the accretion-history reconstruction on our solver's own runs (issue #6).

For each run (N particles, seed), the reference solver runs the cold turbulent sphere of
`tests/sinkseries.py` (50 Msun in 0.3 pc, alpha_vir = 1, isothermal
c_s = 0.1 pc/Myr, sinks with r_out = 0.03 pc, rho_crit = 30 rho0) to
``t_end`` t_ff with ``n_out`` snapshots, each holding the exact event log of
its interval.  Then, at every ``every``-th snapshot, the logs and sink ids
are hidden and `clustertrace.reconstruct_validation.validate_reconstruction` scores
the reconstruction against the logs: the fraction of accreted mass
(creation members included) assigned to the right sink, and the sink
creations found with the right formation time (within one kept snapshot
interval) and protosink; once with the sinks' formation times visible (as
in Phantom dumps) and once hidden (``drop_sink_columns=("id", "t_form")``).
Writes ``benchmarks/results/reconstruction.json``.  Not run by the tests
(tests/test_reconstruct_solver.py makes the N = 2500, seed 1 measurement;
seeds 2 and 3 are other realisations of the turbulence at the same size).

Run:  PYTHONPATH=. python benchmarks/bench_reconstruction.py
          [--runs 2500:1,2500:2,2500:3,10000:1] [--t-end T] [--n-out 64]
          [--every 1,2,4,8] [--folder DIR] [--keep] [--reuse]

**Cadence and memory on the shared Phantom run** (issue #16, "sparse cadence"):

      PYTHONPATH=. python benchmarks/bench_reconstruction.py --phantom [--before REF]

reconstructs the history of the 49-sink Phantom run (``shared/data/phantom-cluster``,
without its ``.sink`` time series) at two cadences: all 25 dumps (0.048 Myr apart
from dump 34 on) and every fifth of dumps 34-80 (5 dumps, 0.24 Myr apart).  Each
cadence runs in a fresh child process (one thread, ``MALLOC_MMAP_THRESHOLD_`` =
128 kB so that the resident set follows the live arrays): the files are read once
(warm page cache), then per method the peak resident set is reset
(`bench_memory.reset_peak_rss`) and the reconstruction timed, its peak (VmHWM)
taken above the resident set at the reset.  Methods: ``streamed`` (today's
`reconstruct`), ``before`` (`clustertrace/reconstruct.py` of git revision ``REF``,
loaded from ``git show``, default the commit before the streamed assignment) and,
with ``--dense``, today's code with the dense slot assignment
(`_slot_assignment_dense`).  The accretion tables of the methods are compared
(sink ids identical, floats to 1e-12).  Ratios are to one snapshot's columns the
reconstruction reads (id, pos, vel, mass, rho: 72 bytes, accreted flag 1 byte per
gas particle).  Writes ``benchmarks/results/reconstruction_phantom.json``.
"""
from __future__ import annotations

import argparse
import json
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
import platform
import shutil
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))  # the fixture

import clustertrace as ct                                             # noqa: E402
from clustertrace.reconstruct_validation import validate_reconstruction          # noqa: E402
from sinkseries import write_sink_series                              # noqa: E402


def measure(series, every, t_ff, **kw):
    """One validation: the numbers of the results table (CPU seconds)."""
    c0 = time.process_time()
    v = validate_reconstruction(series, every=every, **kw)
    cpu = time.process_time() - c0
    c = v["creations"]
    return {"every": every, "n_snapshots": v["n_snapshots"], "dt_myr": v["dt"],
            "dt_over_tff": v["dt"] / t_ff,
            "mass_fraction_right": v["mass_fraction_correct"],
            "n_true": v["n_true"], "n_right": v["n_correct"], "n_wrong": v["n_wrong"],
            "n_unassigned": v["n_unassigned"], "n_missed": v["n_missed"],
            "n_spurious": v["n_spurious"],
            "creations": {k: c[k] for k in ("n_true", "n_found", "n_time_right",
                                             "n_protosink_right", "fraction_right")},
            "cpu_s": cpu}


# ------------------------------------------------------- Phantom run, cadence
PHANTOM = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data",
                       "phantom-cluster")
#: The commit before the streamed assignment (its reconstruct.py is "before").
BEFORE_REF = "144deed"
#: Bytes per gas particle of the columns the reconstruction reads.
COLUMN_BYTES = {"id": 8, "pos": 24, "vel": 24, "mass": 8, "rho": 8, "accreted": 1}


def phantom_cadences(folder):
    """The two cadences of issue #16: every dump, and 5 dumps 0.24 Myr apart."""
    import glob
    files = sorted(glob.glob(os.path.join(folder, "cluster_000[0-9][0-9]")))
    sparse = [f for f in files if "cluster_000" in f and f[-2:] >= "34"][::5]
    return {"dense_0.05Myr": files, "sparse_0.24Myr": sparse}


def _load_module(ref):
    """clustertrace/reconstruct.py of git revision ``ref`` as a module."""
    import importlib.util
    import subprocess
    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    text = subprocess.run(["git", "-C", root, "show", f"{ref}:clustertrace/reconstruct.py"],
                          check=True, capture_output=True, text=True).stdout
    path = os.path.join(tempfile.mkdtemp(prefix="reconstruct_before_"), "reconstruct.py")
    with open(path, "w") as fh:
        fh.write(text)
    name = "clustertrace._reconstruct_before"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _phantom_child(argv):
    """In a fresh process: time and peak RSS of each method on one cadence."""
    import gc
    import pickle
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_memory import _proc_status_kb, reset_peak_rss
    import clustertrace.reconstruct as rc
    from clustertrace.assignment import slot_assignment_dense
    files, methods, before, out = json.loads(argv[0]), argv[1].split(","), argv[2], argv[3]
    mods = {"streamed": rc}
    if "before" in methods:
        mods["before"] = _load_module(before)
    series = ct.open_series(files)
    for k in range(len(series)):                     # warm the page cache
        g = series[k].gas
        for c in COLUMN_BYTES:
            g[c]
    n_gas = max(len(series[k].gas) for k in range(len(series)))
    all_cols = sum(series[-1].gas[c].nbytes for c in series[-1].gas.columns)
    rows = {}
    for m in methods:
        mod = mods.get(m, rc)
        saved = rc.capacitated_assignment
        if m == "dense":
            rc.capacitated_assignment = slot_assignment_dense
        try:
            gc.collect()
            reset = reset_peak_rss()
            base = _proc_status_kb("VmRSS")
            w0, c0 = time.perf_counter(), time.process_time()
            rec = mod.reconstruct(ct.open_series(files))
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            peak = _proc_status_kb("VmHWM")
        finally:
            rc.capacitated_assignment = saved
        b = rec.budget
        dm = float(b.loc[b["dm"] > 0, "dm"].sum())
        a = rec.accretion
        rows[m] = {"wall_s": wall, "cpu_s": cpu, "baseline_kb": base, "peak_kb": peak,
                   "hwm_reset": reset, "increase_bytes": (peak - base) * 1024,
                   "n_accreted": int(len(a)), "n_unassigned": int((a["sink_id"] < 0).sum()),
                   "assigned_fraction": float(b["m_assigned"].sum()) / dm if dm > 0 else None,
                   "max_accreted_per_interval": int(a.groupby("t_end").size().max())}
        with open(os.path.join(out, f"{m}.pkl"), "wb") as fh:
            pickle.dump({c: a[c].to_numpy() for c in a.columns}, fh)
        del rec, a, b
    print("BENCH_RECON " + json.dumps({"rows": rows, "n_gas": n_gas, "n_snapshots": len(files),
                                        "dt_myr": float(np.median(np.diff(series.times))),
                                        "all_gas_column_bytes": int(all_cols)}), flush=True)


def _same_tables(folder, methods):
    """Per method against the first: sink ids identical, floats within 1e-12."""
    import pickle
    tabs = {}
    for m in methods:
        with open(os.path.join(folder, f"{m}.pkl"), "rb") as fh:
            tabs[m] = pickle.load(fh)
    ref = tabs[methods[0]]
    out = {}
    for m in methods[1:]:
        t = tabs[m]
        ids = all(np.array_equal(ref[c], t[c]) for c in ("gas_id", "sink_id", "n_candidates"))
        fl = all(np.allclose(ref[c], t[c], rtol=1e-12, atol=0, equal_nan=True)
                 for c in ("d_over_racc", "confidence", "mass", "x", "y", "z"))
        bit = all(np.array_equal(ref[c], t[c], equal_nan=True) for c in ref)
        out[m] = {"sink_ids_identical": bool(ids), "floats_within_1e-12": bool(fl),
                  "bitwise_identical": bool(bit)}
    return out


def phantom_main(args):
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_memory import machine_info
    methods = ["streamed"] + (["before"] if args.before != "none" else []) + (
        ["dense"] if args.dense else [])
    per_particle = sum(COLUMN_BYTES.values())
    results = {}
    for name, files in phantom_cadences(args.phantom_folder).items():
        tmp = tempfile.mkdtemp(prefix="bench_recon_phantom_")
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
                   MKL_NUM_THREADS="1", MALLOC_MMAP_THRESHOLD_="131072",
                   PYTHONPATH=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
                   + os.pathsep + os.environ.get("PYTHONPATH", ""))
        import subprocess
        res = subprocess.run([sys.executable, os.path.abspath(__file__), "--child-phantom",
                              json.dumps(files), ",".join(methods), args.before, tmp],
                             capture_output=True, text=True, env=env)
        if res.returncode:
            raise RuntimeError(res.stderr)
        rec = json.loads([ln for ln in res.stdout.splitlines()
                          if ln.startswith("BENCH_RECON ")][-1].split(" ", 1)[1])
        need = per_particle * rec["n_gas"]
        for m, r in rec["rows"].items():
            r["ratio_increase_to_columns"] = r["increase_bytes"] / need
            r["ratio_increase_to_all_columns"] = r["increase_bytes"] / rec["all_gas_column_bytes"]
        rec.update(needed_column_bytes=need, identical=_same_tables(tmp, methods))
        shutil.rmtree(tmp, ignore_errors=True)
        results[name] = rec
        for m, r in rec["rows"].items():
            print(f"{name:16s} {m:9s} wall {r['wall_s']:7.2f} s  +{r['increase_bytes'] / 2**20:8.1f}"
                  f" MiB = {r['ratio_increase_to_columns']:7.2f} x columns  assigned "
                  f"{100 * r['assigned_fraction']:.2f} %", flush=True)
        print("   ", json.dumps(rec["identical"]), flush=True)
    out = {"benchmark": "accretion-history reconstruction of the shared Phantom run at two "
                        "cadences (issue #16, sparse cadence)",
           "data": "shared/data/phantom-cluster: 50,000 gas particles, 49 sinks at the end; "
                   "no .sink time series",
           "measure": "per cadence one child process (1 thread, MALLOC_MMAP_THRESHOLD_=128 kB),"
                      " files read once before; per method peak RSS reset, VmHWM - VmRSS at "
                      "the reset = increase; needed columns = 73 bytes x gas particles (id, "
                      "pos, vel, mass, rho, accreted)",
           "before_ref": args.before, "methods": methods, "cadences": results,
           "machine": machine_info()}
    os.makedirs(os.path.dirname(args.phantom_out), exist_ok=True)
    tmp = args.phantom_out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=1)
    os.replace(tmp, args.phantom_out)
    print("wrote", args.phantom_out)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child-phantom":
        return _phantom_child(argv[1:])
    ap = argparse.ArgumentParser()
    ap.add_argument("--phantom", action="store_true", help="the cadence/memory benchmark "
                    "on the shared Phantom run instead of the solver runs")
    ap.add_argument("--phantom-folder", default=PHANTOM)
    ap.add_argument("--before", default=BEFORE_REF, help="git revision whose "
                    "reconstruct.py is measured as 'before' ('none': skip)")
    ap.add_argument("--dense", action="store_true", help="also today's code with the "
                    "dense slot assignment")
    ap.add_argument("--phantom-out", default=os.path.join(os.path.dirname(__file__),
                                                          "results",
                                                          "reconstruction_phantom.json"))
    ap.add_argument("--runs", default="2500:1,2500:2,2500:3,10000:1",
                    help="comma-separated N:seed of the runs")
    ap.add_argument("--t-end", type=float, default=None,
                    help="end time [t_ff]; default 1.3 for n <= 2500 (the test's run), else 1.4")
    ap.add_argument("--n-out", type=int, default=64)
    ap.add_argument("--every", default="1,2,4,8")
    ap.add_argument("--folder", default=None, help="where to write the runs (default: a "
                    "temporary folder, deleted unless --keep)")
    ap.add_argument("--keep", action="store_true")
    ap.add_argument("--reuse", action="store_true", help="measure the runs already in "
                    "--folder (written with run_info.json by an earlier call)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results",
                                                   "reconstruction.json"))
    args = ap.parse_args(argv)
    if args.phantom:
        return phantom_main(args)
    plan = [(int(float(r.split(":")[0])), int(r.split(":")[1]) if ":" in r else 1)
            for r in args.runs.split(",")]
    cadences = [int(x) for x in args.every.split(",")]
    base = args.folder or tempfile.mkdtemp(prefix="bench_reconstruction_")
    runs = []
    try:
        for n, seed in plan:
            t_end = args.t_end if args.t_end is not None else (1.3 if n <= 2500 else 1.4)
            folder = os.path.join(base, f"n{n}_s{seed}")
            info_path = os.path.join(folder, "run_info.json")
            if args.reuse and os.path.exists(info_path):
                with open(info_path) as f:
                    info = json.load(f)
            else:
                w0 = time.perf_counter()
                res, info = write_sink_series(folder, n=n, seed=seed, t_end=t_end,
                                              n_out=args.n_out)
                info.update(run_wall_s=time.perf_counter() - w0, steps=int(res.state.step),
                            n_sinks=int(res.state.n_sinks))
                with open(info_path, "w") as f:
                    json.dump(info, f, indent=1)
            series = ct.open_series(folder)
            ev = series.events()
            run = {"n": n, "seed": seed, "t_end_tff": t_end, "n_out": args.n_out,
                   "t_ff_myr": info["t_ff"], "dt_out_myr": info["dt_out"],
                   "alpha_th": info["alpha_th"], "alpha_vir": info["alpha_vir"],
                   "sinks": {k: info["params"][k] for k in ("rho_crit", "r_in", "r_out",
                                                             "r_crit")},
                   "n_sinks": info["n_sinks"],
                   "n_accreted": int(len(ev.accretion)),
                   "n_creation_members": int(len(ev.creation_members)),
                   "steps": info["steps"], "run_cpu_s": info["cpu_s"],
                   "run_wall_s": info["run_wall_s"], "cadences": [],
                   "cadences_no_t_form": []}
            print(json.dumps({k: v for k, v in run.items() if not k.startswith("cad")}),
                  flush=True)
            for e in cadences:
                row = measure(series, e, info["t_ff"])
                run["cadences"].append(row)
                print(json.dumps(row), flush=True)
                row = measure(series, e, info["t_ff"], drop_sink_columns=("id", "t_form"))
                run["cadences_no_t_form"].append(row)
                print("  without t_form:", json.dumps(row), flush=True)
            runs.append(run)
    finally:
        if args.folder is None and not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    out = {"benchmark": "accretion-history reconstruction on refsolver runs with exact logs",
           "problem": "tests/sinkseries.py write_sink_series: cold turbulent isothermal "
                      "sphere, 50 Msun, R = 0.3 pc, |v_k|^2 ~ k^-4 (k = 1..8), alpha_vir = 1, "
                      "c_s = 0.1 pc/Myr; sinks r_out = r_crit = 0.03 pc, r_in = 0.012 pc, "
                      "rho_crit = 30 rho0; snapshots every t_end / n_out",
           "measure": "validate_reconstruction(series, every): logs and sink ids hidden; "
                      "mass_fraction_right = accreted mass (creation members included) "
                      "assigned to the right sink; creations: found, formation time within "
                      "one kept interval, protosink right; cadences_no_t_form also hides "
                      "the sinks' formation times",
           "defaults": "reconstruct(): vanished_path='sinks', tol=0.05, tol_new=0.5, "
                       "w_bind=0.1, w_rule=1, nsamp=33",
           "runs": runs,
           "machine": {"platform": platform.platform(), "processor": platform.processor(),
                       "python": platform.python_version(), "cpu_count": os.cpu_count(),
                       "numpy": np.__version__,
                       "loadavg_1_5_15": list(os.getloadavg())},
           "note": "one thread (OMP/OPENBLAS 1); *_cpu_s are CPU seconds "
                   "(time.process_time), run_wall_s wall time (the machine was shared)"}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=1)
    os.replace(tmp, args.out)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
