"""Benchmark: `refsolver.direct_gravity` (C, OpenMP) against a plain numpy
direct sum (vectorised over sources, chunked over targets) with the same
cubic-spline softening.

Run:  PYTHONPATH=. python benchmarks/bench_direct_gravity.py [--quick]
Writes benchmarks/results/direct_gravity.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import refsolver

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results", "direct_gravity.json")


def machine_info():
    """Machine description stored with every benchmark result."""
    cpu = platform.processor()
    flags = set()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name") and cpu == platform.processor():
                    cpu = line.split(":", 1)[1].strip()
                if line.startswith("flags") and not flags:
                    flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    simd = sorted(f for f in flags if f.startswith(("sse", "ssse", "avx", "fma")))
    # which clone of the library's hot loops GCC's resolver picks (x86-64-v4:
    # AVX-512 F/BW/CD/DQ/VL; v3: AVX2, FMA, BMI1/2, F16C, LZCNT, MOVBE)
    v4 = {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"}
    v3 = {"avx2", "fma", "bmi1", "bmi2", "f16c", "abm", "movbe"}
    level = ("x86-64-v4" if v4 <= flags else "x86-64-v3" if v3 <= flags
             else "baseline") if flags else None
    return {"cpu": cpu, "ncpu": os.cpu_count(), "cpu_simd_flags": simd,
            "clone_level": level, "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "refsolver_openmp": refsolver.built_with_openmp(),
            "loadavg_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def numpy_direct(pos, mass, h, G=1.0, chunk=256):
    """Direct sum in numpy: all sources at once, targets in chunks.

    Uniform softening ``h`` (cubic spline, support 2h; Price & Monaghan 2007
    closed forms), self term skipped.  Returns (phi, acc).
    """
    n = len(pos)
    phi = np.empty(n)
    acc = np.empty((n, 3))
    for s in range(0, n, chunk):
        e = min(n, s + chunk)
        dx = pos[s:e, None, :] - pos[None, :, :]          # (c, n, 3)
        r2 = np.einsum("ijk,ijk->ij", dx, dx)
        r = np.sqrt(r2)
        q = r / h
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / r
            q2 = q * q
            p_in = (q2 * (2 / 3 - q2 * (0.3 - 0.1 * q)) - 1.4) / h
            p_mid = (q2 * (4 / 3 - q + q2 * (0.3 - q / 30)) - 1.6 + 1 / (15 * q)) / h
            f_in = (4 / 3 - q2 * (1.2 - 0.5 * q)) / h**3
            f_mid = (q * (8 / 3 - 3 * q + q2 * (1.2 - q / 6)) - 1 / (15 * q2)) / (q * h**3)
            pk = np.where(q < 1, p_in, np.where(q < 2, p_mid, -inv))
            fr = np.where(q < 1, f_in, np.where(q < 2, f_mid, inv**3))
        idx = np.arange(s, e)
        pk[idx - s, idx] = 0.0
        fr[idx - s, idx] = 0.0
        phi[s:e] = G * (pk @ mass)
        acc[s:e] = -G * np.einsum("ij,ijk->ik", fr * mass, dx)
    return phi, acc


def best_of(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="only N = 2000, 5000")
    args = ap.parse_args(argv)
    sizes = [2000, 5000] if args.quick else [2000, 5000, 10000, 20000]
    rng = np.random.default_rng(1)
    threads = sorted({1, refsolver.max_threads()})
    rows = []
    for n in sizes:
        pos = rng.normal(size=(n, 3))
        mass = np.full(n, 1.0 / n)
        h = 0.05
        t_np = best_of(lambda: numpy_direct(pos, mass, h), 1 if n > 5000 else 2)
        phi_np, acc_np = numpy_direct(pos, mass, h)
        row = {"n": n, "numpy_s": t_np, "refsolver_s": {}, "speedup_vs_numpy": {}}
        for nt in threads:
            refsolver.set_threads(nt)
            t = best_of(lambda: refsolver.direct_gravity(pos, mass, h), 3)
            row["refsolver_s"][str(nt)] = t
            row["speedup_vs_numpy"][str(nt)] = t_np / t
        phi, acc = refsolver.direct_gravity(pos, mass, h)
        row["max_rel_acc_diff"] = float(np.max(np.linalg.norm(acc - acc_np, axis=1)
                                               / np.linalg.norm(acc_np, axis=1)))
        row["max_rel_phi_diff"] = float(np.max(np.abs(phi - phi_np) / np.abs(phi_np)))
        rows.append(row)
        print(f"N={n:6d} numpy {t_np:8.3f} s  " + "  ".join(
            f"C {k} thr {v:7.4f} s (x{row['speedup_vs_numpy'][k]:.1f})"
            for k, v in row["refsolver_s"].items())
            + f"  max rel diff acc {row['max_rel_acc_diff']:.1e}")
    refsolver.set_threads(max(threads))
    res = {"benchmark": "direct_gravity", "machine": machine_info(),
           "setup": "Gaussian blob, equal masses 1/N, uniform softening h=0.05, "
                    "G=1; numpy: chunks of 256 targets x all sources; best of "
                    "repeats (wall clock)", "results": rows}
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as fh:
        json.dump(res, fh, indent=2)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
