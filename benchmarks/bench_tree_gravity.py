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

``--sph`` instead measures the solver's case (issue 19): self-gravity softened
by SPH smoothing lengths (hfact 1.2, about 58 neighbours in 2h, from
`refsolver.sph_density`), on the derivative benchmark's uniform sphere and on
a clumpy distribution (30 Gaussian clumps with 80 % of the mass in a uniform
sphere's volume), at theta 0.5 and 0.7, 1 and all threads: seconds per call
(median of ``--repeat`` calls, tree built once), the same tree with h = 0 in
the same process (plain gravity, the reference ratio), and median / 99th
percentile force errors against `refsolver.direct_gravity` at 2000 particles.
``--compare PATH`` runs the same timings alternately with the refsolver found
under PATH (e.g. a copy of an older build) in a subprocess, ``--rounds``
times, and reports PATH's time over this build's per round (min / median /
max).  Writes benchmarks/results/tree_gravity_sph.json.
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
OUT_SPH = os.path.join(HERE, "results", "tree_gravity_sph.json")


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


def clumpy(n, rng):
    """30 Gaussian clumps (Pareto masses, sizes 0.01-0.09) holding 80 % of the
    particles, the rest a uniform sphere of radius 1."""
    w = rng.pareto(1.5, 30) + 1
    cnt = rng.multinomial(int(0.8 * n), w / w.sum())
    parts = [uniform_sphere(n - cnt.sum(), rng)]
    for c in cnt:
        cen = uniform_sphere(1, rng)[0] * 0.9
        parts.append(cen + (0.01 + 0.08 * rng.random()) * rng.normal(size=(c, 3)))
    return np.concatenate(parts)


def sph_setup(kind, n):
    """Positions, masses (1000 Msun in all) and converged SPH h (hfact 1.2)."""
    rng = np.random.default_rng(5)
    x = uniform_sphere(n, rng) if kind == "sphere" else clumpy(n, rng)
    m = np.full(n, 1000.0 / n)
    h0 = np.full(n, 1.2 * (4 / 3 * np.pi / n) ** (1 / 3))
    h = refsolver.sph_density(x, m, h0)[1]
    return x, m, np.asarray(h, dtype=float)


def sph_times(n, threads, thetas, repeat, cache):
    """{(kind, threads, theta, softened): seconds per call}, median of repeat."""
    out = {}
    for kind in ("sphere", "clumpy"):
        f = os.path.join(cache, f"sph_{kind}_{n}.npz") if cache else None
        if f and os.path.exists(f):
            d = np.load(f)
            x, m, h = d["x"], d["m"], d["h"]
        else:
            x, m, h = sph_setup(kind, n)
            if f:
                np.savez(f, x=x, m=m, h=h)
        for nt in threads:
            refsolver.set_threads(nt)
            for soft in (True, False):
                tree = refsolver.Tree(x, m, h if soft else np.zeros(n))
                for th in thetas:
                    tree.gravity(theta=th)
                    ts = []
                    for _ in range(repeat):
                        t0 = time.perf_counter()
                        tree.gravity(theta=th)
                        ts.append(time.perf_counter() - t0)
                    out[f"{kind}|{nt}|{th}|{int(soft)}"] = float(np.median(ts))
    return out


def sph_main(args):
    import subprocess
    import tempfile
    sizes = [int(s) for s in args.sizes]
    threads = sorted({1, refsolver.max_threads()})
    thetas = [0.5, 0.7]
    cache = tempfile.mkdtemp(prefix="bench_tree_sph_")
    rows, errs = [], []
    for n in sizes:
        # accuracy of this build against direct summation
        for kind in ("sphere", "clumpy"):
            sph_times(n, [threads[-1]], thetas[:1], 1, cache)   # writes the cache
            d = np.load(os.path.join(cache, f"sph_{kind}_{n}.npz"))
            x, m, h = d["x"], d["m"], d["h"]
            idx = np.random.default_rng(1).choice(n, 2000, replace=False)
            _, ref = refsolver.direct_gravity(x, m, h, targets=x[idx],
                                              target_softening=h[idx], self_index=idx)
            tree = refsolver.Tree(x, m, h)
            for th in thetas:
                _, acc = tree.gravity(theta=th)
                med, p99 = errors(acc[idx], ref)
                errs.append({"n": n, "setup": kind, "theta": th, "err_median": med,
                             "err_p99": p99, "median_h": float(np.median(h))})
                print(f"N={n:8d} {kind:6s} theta={th:.2f} error med {med:.3e} p99 {p99:.3e}",
                      flush=True)
        new_r, old_r = [], []
        for r in range(max(1, args.rounds)):
            new_r.append(sph_times(n, threads, thetas, args.repeat, cache))
            if args.compare:
                code = ("import sys, json; sys.path.insert(0, %r); sys.path.insert(1, %r); "
                        "import bench_tree_gravity as b; "
                        "print(json.dumps(b.sph_times(%d, %r, %r, %d, %r)))"
                        % (args.compare, HERE, n, threads, thetas, args.repeat, cache))
                o = subprocess.run([sys.executable, "-c", code], capture_output=True,
                                   text=True, check=True, cwd=tempfile.gettempdir())
                old_r.append(json.loads(o.stdout.strip().splitlines()[-1]))
        for key in new_r[0]:
            kind, nt, th, soft = key.split("|")
            t = np.array([d[key] for d in new_r])
            row = {"n": n, "setup": kind, "threads": int(nt), "theta": float(th),
                   "softened": bool(int(soft)), "us_per_particle": 1e6 * float(np.median(t)) / n}
            plain = np.array([d[f"{kind}|{nt}|{th}|0"] for d in new_r])
            row["softened_over_plain"] = float(np.median(t / plain))
            if old_r:
                q = np.array([o[key] for o in old_r]) / t
                row["compare_us_per_particle"] = 1e6 * float(np.median([o[key] for o in old_r])) / n
                row["compare_over_this"] = [float(q.min()), float(np.median(q)), float(q.max())]
            rows.append(row)
            print(f"N={n:8d} {kind:6s} thr={nt} theta={th} {'soft ' if int(soft) else 'plain'} "
                  f"{row['us_per_particle']:6.2f} us/p  soft/plain {row['softened_over_plain']:.2f}"
                  + (f"  compare/this min {q.min():.2f} med {np.median(q):.2f} max {q.max():.2f}"
                     if old_r else ""), flush=True)
    res = {"benchmark": "tree_gravity_sph", "machine": machine_info(),
           "compare": args.compare, "rounds": args.rounds, "repeat": args.repeat,
           "setup": "uniform sphere R=1 (and clumpy), 1000 Msun, SPH h (hfact 1.2) as "
                    "softening, G=1; seconds per tree_gravity call on a built tree, "
                    "median of repeat, rounds interleaved with the compared build",
           "errors": errs, "runs": rows}
    import shutil
    shutil.rmtree(cache, ignore_errors=True)
    out = args.out or OUT_SPH
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out + ".tmp", "w") as fh:
        json.dump(res, fh, indent=2)
    os.replace(out + ".tmp", out)
    print("wrote", out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", nargs="*", type=float, default=[1e5, 1e6])
    ap.add_argument("--quick", action="store_true", help="N = 2e4 only, fewer runs")
    ap.add_argument("--sph", action="store_true", help="SPH-softened self-gravity (see above)")
    ap.add_argument("--compare", default=None, help="with --sph: path of another refsolver")
    ap.add_argument("--rounds", type=int, default=3, help="with --sph: interleaved rounds")
    ap.add_argument("--repeat", type=int, default=3, help="with --sph: calls per timing")
    ap.add_argument("--out", default=None, help="with --sph: output JSON (default "
                    "results/tree_gravity_sph.json)")
    args = ap.parse_args(argv)
    if args.sph:
        return sph_main(args)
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
