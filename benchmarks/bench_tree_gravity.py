"""Benchmark: `refsolver.tree_gravity` against pytreegrav (PyPI).

Same points (uniform sphere, equal masses, uniform softening), same opening
angles, 1 thread and all threads; the achieved accuracy of both codes is
measured against exact direct summation (`refsolver.direct_gravity`) at 2000
random particles.  Softening: refsolver's h is the cubic-spline smoothing
length (support 2h); pytreegrav's ``softening`` is the support radius, so it
gets 2h (same kernel, checked: the direct sums agree).

pytreegrav computes the acceleration and the potential in two calls
(``Accel``, ``Potential``), refsolver in one; both are timed, so the table has
pytreegrav rows for the acceleration alone (``outputs = "acc"``, the harder
comparison for us) and for both outputs (``"acc+phi"``, the same work as one
refsolver call).

Speed-ups are reported two ways: at the same theta, and at equal or better
accuracy (for each pytreegrav run, the fastest refsolver run whose 99th
percentile relative force error is not larger).

Run:  PYTHONPATH=. python benchmarks/bench_tree_gravity.py [--quick] [--sizes 1e5 1e6]
Writes benchmarks/results/tree_gravity.json.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

import refsolver

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_direct_gravity import machine_info  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results", "tree_gravity.json")


def uniform_sphere(n, rng):
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1)[:, None]
    return x * rng.random(n)[:, None] ** (1 / 3)


def errors(acc, ref):
    e = np.linalg.norm(acc - ref, axis=1) / np.linalg.norm(ref, axis=1)
    return float(np.median(e)), float(np.percentile(e, 99))


def timed(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", nargs="*", type=float, default=[1e5, 1e6])
    ap.add_argument("--quick", action="store_true", help="N = 2e4 only, fewer runs")
    args = ap.parse_args(argv)
    import numba
    import pytreegrav

    sizes = [20000] if args.quick else [int(s) for s in args.sizes]
    threads = sorted({1, refsolver.max_threads()})
    ours_theta = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2]
    ptg_cfg = [(0.5, False), (0.7, False), (0.5, True), (0.7, True)]
    rng = np.random.default_rng(42)
    # warm up numba (compile) outside the timings
    xw = uniform_sphere(2000, rng)
    for par in (False, True):
        for quad in (False, True):
            pytreegrav.Accel(xw, np.ones(2000), np.full(2000, 0.1), parallel=par,
                             quadrupole=quad)
            pytreegrav.Potential(xw, np.ones(2000), np.full(2000, 0.1), parallel=par,
                                 quadrupole=quad)
    runs = []
    for n in sizes:
        x = uniform_sphere(n, rng)
        m = np.full(n, 1.0 / n)
        h = np.full(n, 0.5 * (4 / 3 * np.pi / n) ** (1 / 3))  # ~ half the spacing
        idx = rng.choice(n, 2000, replace=False)
        _, ref = refsolver.direct_gravity(x, m, h, targets=x[idx], target_softening=h[idx],
                                          self_index=idx)
        rep = 3 if n <= 200000 else 1
        for nt in threads:
            refsolver.set_threads(nt)
            numba.set_num_threads(nt)
            for th in ours_theta:
                t, (_, acc) = timed(lambda: refsolver.tree_gravity(x, m, h, theta=th), rep)
                med, p99 = errors(acc[idx], ref)
                runs.append({"code": "refsolver", "n": n, "threads": nt, "theta": th,
                             "quadrupole": True, "outputs": "acc+phi", "time_s": t, "us_per_particle": 1e6 * t / n,
                             "err_median": med, "err_p99": p99})
                print(f"refsolver  N={n:8d} thr={nt} theta={th:.2f} {t:8.3f} s "
                      f"{1e6 * t / n:7.2f} us/p  med {med:.2e} p99 {p99:.2e}", flush=True)
            for th, quad in ptg_cfg:
                for outputs in ("acc", "acc+phi"):
                    def call():
                        a = pytreegrav.Accel(x, m, 2 * h, theta=th, parallel=nt > 1,
                                             quadrupole=quad)
                        if outputs == "acc+phi":
                            pytreegrav.Potential(x, m, 2 * h, theta=th, parallel=nt > 1,
                                                 quadrupole=quad)
                        return a
                    t, acc = timed(call, rep)
                    med, p99 = errors(acc[idx], ref)
                    runs.append({"code": "pytreegrav", "n": n, "threads": nt, "theta": th,
                                 "quadrupole": quad, "outputs": outputs, "time_s": t,
                                 "us_per_particle": 1e6 * t / n,
                                 "err_median": med, "err_p99": p99})
                    print(f"pytreegrav N={n:8d} thr={nt} theta={th:.2f} quad={quad!s:5} "
                          f"{outputs:7s} {t:8.3f} s {1e6 * t / n:7.2f} us/p  med {med:.2e} "
                          f"p99 {p99:.2e}", flush=True)
    summary = []
    for r in runs:
        if r["code"] != "pytreegrav":
            continue
        mine = [o for o in runs if o["code"] == "refsolver" and o["n"] == r["n"]
                and o["threads"] == r["threads"]]
        same = [o for o in mine if o["theta"] == r["theta"]]
        ok = [o for o in mine if o["err_p99"] <= r["err_p99"]]
        best = min(ok, key=lambda o: o["time_s"]) if ok else None
        summary.append({
            "n": r["n"], "threads": r["threads"], "pytreegrav_theta": r["theta"],
            "pytreegrav_quadrupole": r["quadrupole"], "pytreegrav_outputs": r["outputs"],
            "pytreegrav_s": r["time_s"],
            "pytreegrav_p99": r["err_p99"],
            "speedup_same_theta": same[0]["time_s"] and r["time_s"] / same[0]["time_s"],
            "refsolver_p99_same_theta": same[0]["err_p99"],
            "speedup_equal_or_better_accuracy": best and r["time_s"] / best["time_s"],
            "refsolver_theta_at_equal_accuracy": best and best["theta"],
            "refsolver_p99_at_equal_accuracy": best and best["err_p99"]})
    for s in summary:
        print(f"N={s['n']:8d} thr={s['threads']} ptg(theta={s['pytreegrav_theta']}, "
              f"quad={s['pytreegrav_quadrupole']}, {s['pytreegrav_outputs']}) p99 {s['pytreegrav_p99']:.2e}: "
              f"x{s['speedup_same_theta']:.2f} same theta, x"
              f"{(s['speedup_equal_or_better_accuracy'] or 0):.2f} at equal accuracy "
              f"(refsolver theta {s['refsolver_theta_at_equal_accuracy']})")
    refsolver.set_threads(max(threads))
    res = {"benchmark": "tree_gravity", "machine": machine_info(),
           "pytreegrav": pytreegrav.__version__ if hasattr(pytreegrav, "__version__")
           else "installed", "numba": numba.__version__,
           "setup": "uniform sphere R=1, equal masses 1/N, h = 0.5 (4 pi/3N)^(1/3), G=1; "
                    "errors = |a - a_direct|/|a_direct| at 2000 random particles; wall "
                    "clock including tree build, best of 3 (1 run at N >= 1e6); "
                    "numba compile excluded",
           "runs": runs, "summary": summary}
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    tmp = OUT + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(res, fh, indent=2)
    os.replace(tmp, OUT)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
