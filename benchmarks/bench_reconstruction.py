"""Accuracy of the accretion-history reconstruction on our solver's own runs (issue #6).

For each run (N particles, seed), the reference solver runs the cold turbulent sphere of
`tests/sinkseries.py` (50 Msun in 0.3 pc, alpha_vir = 1, isothermal
c_s = 0.1 pc/Myr, sinks with r_out = 0.03 pc, rho_crit = 30 rho0) to
``t_end`` t_ff with ``n_out`` snapshots, each holding the exact event log of
its interval.  Then, at every ``every``-th snapshot, the logs and sink ids
are hidden and `clustertrace.reconstruct.validate_reconstruction` scores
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
from clustertrace.reconstruct import validate_reconstruction          # noqa: E402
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


def main(argv=None):
    ap = argparse.ArgumentParser()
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
