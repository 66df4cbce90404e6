"""Benchmark of the potential cluster finder: time per snapshot against N, and scale.

Part 1, *series*: the fixed clustering pattern
(`clustertrace.synthetic.clumpy_population`: 60 % of the sinks in Plummer
clumps of 50, one clump per 125 pc^3, the rest a uniform field), N from 1e3
to 1e6, thesis parameters.  The naive baseline
(`clustertrace.finder.reference_walk`: all-pairs local potentials and an O(N)
enclosed potential per test) runs in the same process up to ``--naive-max``;
the implementation before issue #16 (``BEFORE_COMMIT``, loaded from git) up to
``--before-max``.

Part 2, *scale* (issue #16): one child process per case, which records the
CPU time of `find_clusters` and of its parts (eq. 4.1, the walk, the cuts of
step 9) and the peak resident memory (VmHWM of ``/proc/self/status``, reset
after the sinks are made: `ru_maxrss` is not used because Linux starts a
child's maxrss at its parent's resident set).  Populations, at 1e5 and 1e6:

* ``clumpy``: as part 1;
* ``dense``: 100 Plummer spheres of N/100 sinks (5000 Msun each, scale radius
  uniform in 0.3-0.5 pc, truncated at 5 a) on a 5 x 5 x 4 lattice 20 pc
  apart, so that each is one cluster; at 1e6, 4.8e9 pairs within R_pot_out;
* ``dense_field``: the same spheres with 60 % of the sinks (6,000 each at
  1e6, 1.8e9 pairs: the case of the issue) and 40 % a uniform field (1 Msun,
  sigma_v = 1 pc/Myr) over the lattice's 100 pc cube.

For N <= ``--before-max`` (and clumpy up to ``--before-clumpy-max``) the
child also runs the implementation before the change on the same sinks
(after a reset of the peak) and records its CPU time, peak and whether the
labels are identical.  (At 1e6 the dense cases do not fit it: `query_pairs`
holds 16 bytes per pair, 29 GB for dense_field and 77 GB for dense.)

Writes ``benchmarks/results/finder.json``.  CPU times are `time.process_time`
(the machine is shared); one thread (OMP/OPENBLAS threads 1).

Run:  PYTHONPATH=. python benchmarks/bench_finder.py [--max-n 1e6] [--naive-max 1e4]
      [--before-max 1e5] [--before-clumpy-max 1e6] [--scale-max 1e6] [--no-series]
"""
from __future__ import annotations

import argparse
import json
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
import platform
import subprocess
import sys
import time
import types

import numpy as np

_ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, _ROOT)

from clustertrace import synthetic as sy                     # noqa: E402
from clustertrace.finder import (FinderParameters, apply_cuts, find_clusters,  # noqa: E402
                                 reference_walk, _potential_walk)
from clustertrace.potentials import local_potential, local_potential_sorted, spatial_order  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_memory import reset_peak_rss                      # noqa: E402  (one VmHWM reset)

#: The commit before issue #16's scale work (query_pairs pair list, O(n)
#: enclosed potential per ratio test, pdist boundness energy).
BEFORE_COMMIT = "757e91e"


# --------------------------------------------------------------------------
# populations
# --------------------------------------------------------------------------
def dense_clusters(n, *, n_clusters=100, cluster_fraction=1.0, cluster_mass=5000.0,
                   a=(0.3, 0.5), spacing=20.0, field_mass=1.0, seed=1):
    """Dense Plummer spheres on a lattice, optionally with a uniform field.

    Parameters
    ----------
    n : int
        Total number of sinks.
    n_clusters : int
        Spheres, on a cubic lattice of side ceil(n_clusters^(1/3)) filled in
        x, then y, then z order.
    cluster_fraction : float
        Fraction of the sinks in the spheres (``int(cluster_fraction * n) //
        n_clusters`` each); the rest is a uniform field over the lattice's
        cube.
    cluster_mass : float
        Mass of each sphere [Msun], shared by its sinks.
    a : (float, float)
        Range of the Plummer scale radii [pc] (uniform; truncation at 5 a).
    spacing : float
        Lattice spacing [pc].
    field_mass : float
        Mass of a field sink [Msun].
    seed : int
        Seed of `numpy.random.default_rng`.

    Returns
    -------
    clustertrace.synthetic.SinkSet
        Positions [pc], velocities [pc/Myr] (virial in the spheres, sigma = 1
        pc/Myr in the field), masses [Msun]; ``tag`` the sphere, -1 field.
    """
    rng = np.random.default_rng(seed)
    per = int(cluster_fraction * n) // n_clusters
    side = int(np.ceil(n_clusters ** (1.0 / 3.0) - 1e-9))
    sets = []
    for c in range(n_clusters):
        ijk = np.array([c % side, (c // side) % side, c // side ** 2], float)
        sets.append(sy.plummer_sphere(per, cluster_mass, rng.uniform(*a), centre=ijk * spacing,
                                      tag=c, seed=int(rng.integers(2 ** 31))))
    nf = n - per * n_clusters
    if nf:
        sets.append(sy.uniform_field(nf, side * spacing, mass=field_mass, sigma_v=1.0,
                                     origin=(-0.5 * spacing,) * 3,
                                     seed=int(rng.integers(2 ** 31))))
    return sy.concat(*sets)


POPULATIONS = {
    "clumpy": lambda n: sy.clumpy_population(n, seed=1),
    "dense": lambda n: dense_clusters(n),
    "dense_field": lambda n: dense_clusters(n, cluster_fraction=0.6),
}


# --------------------------------------------------------------------------
# the implementation before the change, from git
# --------------------------------------------------------------------------
def load_before(commit=BEFORE_COMMIT):
    """`clustertrace.finder` as of ``commit`` (with its potentials), or None.

    The two files are read with ``git show`` and executed as modules of the
    installed package (``clustertrace._before_potentials``/``_before_finder``),
    so that they use today's units and snapshot modules.
    """
    mods = {}
    try:
        for name in ("potentials", "finder"):
            src = subprocess.run(["git", "-C", _ROOT, "show", f"{commit}:clustertrace/{name}.py"],
                                 capture_output=True, text=True, check=True).stdout
            src = src.replace("from .potentials import", "from ._before_potentials import")
            modname = f"clustertrace._before_{name}"
            mod = types.ModuleType(modname)
            mod.__package__ = "clustertrace"
            mod.__file__ = f"{commit}:clustertrace/{name}.py"
            sys.modules[modname] = mod
            exec(compile(src, mod.__file__, "exec"), mod.__dict__)
            mods[name] = mod
    except (OSError, subprocess.CalledProcessError):
        return None
    return mods["finder"]


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------
def best_of(fn, repeat):
    """Best CPU time (process_time: robust when the machine is shared) and
    the wall time of that repeat."""
    best = None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        if best is None or cpu < best[0]:
            best = (cpu, wall)
    return best, out


def machine_speed():
    """CPU ns per element of the two operations that bound the pair sums.

    ``np.sqrt`` of 2^18 doubles and ``cdist(..., "sqeuclidean")`` of a
    128 x 2048 block, best of 20: on this shared VM they vary by +-25 %
    between runs, and the finder's times with them.
    """
    from scipy.spatial.distance import cdist
    rng = np.random.default_rng(0)
    a = rng.uniform(1.0, 2.0, 1 << 18)
    x, y = rng.normal(size=(128, 3)), rng.normal(size=(2048, 3))
    d = np.empty((128, 2048))
    out = {}
    for name, fn, n in (("sqrt_ns", lambda: np.sqrt(a, out=a), a.size),
                        ("cdist_sqeuclidean_ns", lambda: cdist(x, y, "sqeuclidean", out=d), d.size)):
        best = np.inf
        for _ in range(20):
            c = time.process_time()
            fn()
            best = min(best, time.process_time() - c)
        out[name] = best / n * 1e9
    return out


def _status_mb(field):
    """A ``/proc/self/status`` field (VmRSS, VmHWM) in MiB."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    raise KeyError(field)


# --------------------------------------------------------------------------
# part 2: one scale case in a child process
# --------------------------------------------------------------------------
def run_case(pop, n, before):
    """The measurements of one scale case (in this process); a dict."""
    speed = machine_speed()
    p = POPULATIONS[pop](n)
    prm = FinderParameters()
    find_clusters(p.pos[:2000], p.mass[:2000], p.vel[:2000])      # warm-up (imports, caches)
    reset = reset_peak_rss()
    base = _status_mb("VmRSS" if reset else "VmHWM")
    c0, w0 = time.process_time(), time.perf_counter()
    res = find_clusters(p.pos, p.mass, p.vel)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    peak = _status_mb("VmHWM")
    row = {"population": pop, "n": n, "cpu_s": cpu, "wall_s": wall,
           "baseline_mb": base, "peak_mb": peak, "increase_mb": peak - base,
           "n_clusters": int(res.n_clusters), "n_clustered": int((res.labels >= 0).sum()),
           "machine_speed": speed, "load_average": list(os.getloadavg())}
    # the parts, once more, step by step as in finder._potential_clusters
    from scipy.spatial import cKDTree
    c = time.process_time()
    perm = spatial_order(p.pos)
    spos, smass = p.pos[perm], p.mass[perm]
    tree = cKDTree(spos)
    row["order_tree_s"] = time.process_time() - c
    st = {}
    c = time.process_time()
    sphi = local_potential_sorted(spos, smass, prm.r_pot_out, prm.epsilon, stats=st)
    row["local_potential_s"] = time.process_time() - c
    c = time.process_time()
    raw_s = _potential_walk(spos, smass, sphi, prm, tree, tiebreak=perm)
    row["walk_s"] = time.process_time() - c
    raw = np.empty(n, np.int64)
    raw[perm] = raw_s
    c = time.process_time()
    apply_cuts(raw, p.pos, p.mass, p.vel, min_members=prm.min_members, epsilon=prm.epsilon)
    row["cuts_s"] = time.process_time() - c
    row["dense_pairs_evaluated"] = int(st["dense_pairs_evaluated"])
    row["n_sparse_sinks"] = int(st["n_sparse_sinks"])
    row["pairs_within_r_pot_out"] = None
    if st["dense_pairs_evaluated"] <= 2e8:    # count_neighbors costs ~18 ns per pair
        row["pairs_within_r_pot_out"] = int((tree.count_neighbors(tree, prm.r_pot_out) - n) // 2)
    del spos, smass, tree, sphi, raw_s, raw
    row.update(before_s=None, before_peak_mb=None, before_same_labels=None,
               before_phi_max_rel=None, before_virial_max_rel=None)
    if before:
        old = load_before()
        if old is not None:
            reset_peak_rss()
            base_o = _status_mb("VmRSS")
            c = time.process_time()
            ro = old.find_clusters(p.pos, p.mass, p.vel)
            row["before_s"] = time.process_time() - c
            row["before_peak_mb"] = _status_mb("VmHWM")
            row["before_increase_mb"] = row["before_peak_mb"] - base_o
            row["before_same_labels"] = bool(np.array_equal(ro.labels, res.labels))
            ref = ro.local_potential
            nz = ref != 0
            row["before_phi_max_rel"] = float(np.max(np.abs(res.local_potential[nz] - ref[nz])
                                                     / np.abs(ref[nz]))) if nz.any() else 0.0
            if row["before_same_labels"] and res.n_clusters:
                v0 = ro.table["virial_ratio"].to_numpy()
                v1 = res.table["virial_ratio"].to_numpy()
                row["before_virial_max_rel"] = float(np.max(np.abs(v1 - v0) / v0))
    return row


def scale_cases(args):
    rows = []
    for n in (100000, 1000000):
        if n > args.scale_max:
            continue
        for pop in POPULATIONS:
            before = n <= args.before_max or (pop == "clumpy" and n <= args.before_clumpy_max)
            cmd = [sys.executable, os.path.abspath(__file__), "--child", pop, str(n)]
            if before:
                cmd.append("--child-before")
            out = subprocess.run(cmd, capture_output=True, text=True)
            line = [ln for ln in out.stdout.splitlines() if ln.startswith("BENCH_FINDER ")]
            if out.returncode != 0 or not line:
                row = {"population": pop, "n": n, "error": out.stderr[-2000:]}
            else:
                row = json.loads(line[-1][len("BENCH_FINDER "):])
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


# --------------------------------------------------------------------------
# part 1: the series
# --------------------------------------------------------------------------
def series(args):
    ns = [n for n in (1000, 3000, 10000, 30000, 100000, 300000, 1000000) if n <= args.max_n]
    old = load_before() if args.before_max > 0 else None
    rows = []
    for n in ns:
        pop = sy.clumpy_population(n, seed=1)
        repeat = 3 if n <= 100000 else 1
        (t_fast, w_fast), res = best_of(lambda: find_clusters(pop.pos, pop.mass, pop.vel),
                                        repeat)
        (t_phi, _), phi = best_of(lambda: local_potential(pop.pos, pop.mass), repeat)
        row = {"n": n, "fast_s": t_fast, "fast_wall_s": w_fast, "local_potential_s": t_phi,
               "n_clusters": int(res.n_clusters),
               "n_below_phi_bg": int(np.sum(phi <= FinderParameters().phi_bg_code)),
               "naive_s": None, "naive_same_labels": None,
               "before_s": None, "before_local_potential_s": None, "before_same_labels": None}
        if n <= args.naive_max:
            (t_naive, _), (raw, _) = best_of(lambda: reference_walk(pop.pos, pop.mass), 1)
            lab, _ = apply_cuts(raw, pop.pos, pop.mass, pop.vel)
            row["naive_s"] = t_naive
            row["naive_same_labels"] = bool(np.array_equal(lab, res.labels))
        if old is not None and n <= args.before_max:
            (t_old, _), ro = best_of(lambda: old.find_clusters(pop.pos, pop.mass, pop.vel), repeat)
            from clustertrace._before_potentials import local_potential as old_phi
            (t_old_phi, _), _ = best_of(lambda: old_phi(pop.pos, pop.mass), repeat)
            row["before_s"] = t_old
            row["before_local_potential_s"] = t_old_phi
            row["before_same_labels"] = bool(np.array_equal(ro.labels, res.labels))
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--max-n", type=float, default=1e6)
    ap.add_argument("--naive-max", type=float, default=1e4)
    ap.add_argument("--before-max", type=float, default=1e5)
    ap.add_argument("--before-clumpy-max", type=float, default=1e6,
                    help="scale cases: run the implementation before also for clumpy up to this")
    ap.add_argument("--scale-max", type=float, default=1e6)
    ap.add_argument("--no-series", action="store_true", help="only the scale cases (part 2)")
    ap.add_argument("--child", nargs=2, metavar=("POPULATION", "N"), help=argparse.SUPPRESS)
    ap.add_argument("--child-before", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results",
                                                   "finder.json"))
    args = ap.parse_args(argv)
    if args.child:
        row = run_case(args.child[0], int(float(args.child[1])), args.child_before)
        print("BENCH_FINDER " + json.dumps(row), flush=True)
        return
    kept = {}
    if args.no_series and os.path.exists(args.out):
        with open(args.out) as f:
            kept = json.load(f)                   # keep the series of the last full run
    speed = machine_speed()
    rows = kept.get("rows", []) if args.no_series else series(args)
    big = [r for r in rows if r["n"] >= 10000]
    fit = np.polyfit(np.log([r["n"] for r in big]), np.log([r["fast_s"] for r in big]), 1) \
        if len(big) >= 2 else [np.nan]
    nv = [r for r in rows if r["naive_s"] is not None]
    fit_naive = np.polyfit(np.log([r["n"] for r in nv]), np.log([r["naive_s"] for r in nv]), 1) \
        if len(nv) >= 2 else [np.nan]
    scale = scale_cases(args)
    out = {"benchmark": "potential cluster finder, time per snapshot",
           "pattern": "clumpy_population(n, clump_size=50, clump_fraction=0.6, a=0.05 pc, "
                      "spacing=5 pc, sink_mass=10, field_mass=1), seed 1",
           "parameters": "thesis defaults (FinderParameters())",
           "before_commit": BEFORE_COMMIT,
           "rows": rows,
           "exponent_fast_n_ge_1e4": float(fit[0]),
           "exponent_naive": float(fit_naive[0]),
           "scale": {"populations": {
                         "clumpy": "as the series",
                         "dense": "dense_clusters(n): 100 Plummer spheres of n/100 sinks, "
                                  "5000 Msun, a uniform 0.3-0.5 pc, lattice 20 pc",
                         "dense_field": "dense_clusters(n, cluster_fraction=0.6): the spheres "
                                        "with 60 % of the sinks, 40 % uniform field"},
                     "rows": scale,
                     "note": "one child process per case; peak_mb = VmHWM after a reset once "
                             "the sinks are made (baseline_mb = VmRSS then); cpu_s = "
                             "find_clusters; the parts are timed in a second, step-by-step "
                             "run; before_* = the implementation at before_commit, same "
                             "process, peak reset before it"},
           "machine": {"platform": platform.platform(), "processor": platform.processor(),
                       "python": platform.python_version(), "cpu_count": os.cpu_count(),
                       "numpy": np.__version__,
                       "load_average_end": list(os.getloadavg()),
                       "speed_at_start": speed, "speed_at_end": machine_speed()},
           "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "note": "single process, one thread (OMP/OPENBLAS threads 1); *_s are CPU "
                   "seconds (time.process_time), best of 3 (1 for n > 1e5); fast_wall_s "
                   "is the wall time of that run (the machine was shared)"}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=1)
    os.replace(tmp, args.out)
    print("exponent (n >= 1e4):", out["exponent_fast_n_ge_1e4"], " naive:", out["exponent_naive"])


if __name__ == "__main__":
    main()
