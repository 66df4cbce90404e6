"""Benchmark of cluster tracing at the thesis's scale: time against snapshots.

About 2,500 sinks (30 Plummer clumps of 50 drifting through a field,
`clustertrace.synthetic.clumpy_population`) over 110 snapshots 0.05 Myr apart
(the thesis run's cadence), traced with the thesis parameters and the default
gap bridging; also the time per snapshot of the finder alone, the reference in
the same process (tracing adds the linking, smoothing and events on top).
Writes ``benchmarks/results/tracing.json`` with the machine.

Run:  PYTHONPATH=. python benchmarks/bench_tracing.py [--snapshots 110]
"""
from __future__ import annotations

import argparse
import json
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from clustertrace import synthetic as sy                     # noqa: E402
from clustertrace.finder import find_clusters                # noqa: E402
from clustertrace.core.snapshot import Snapshot                   # noqa: E402
from clustertrace.tracing import trace                       # noqa: E402


def cpu_flags():
    """The CPU model and its SIMD flags (Linux), for the results file."""
    model, flags = platform.processor(), []
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and not flags:
                    model = line.split(":", 1)[1].strip()
                if line.startswith("flags"):
                    flags = sorted(x for x in line.split(":", 1)[1].split()
                                   if x.startswith(("avx", "sse4", "fma")))
                    break
    except OSError:
        pass
    return model, flags


def series(n_snap, seed=2):
    pop = sy.clumpy_population(2500, clump_size=50, clump_fraction=0.6, a=0.05, spacing=5.0,
                               seed=seed)
    rng = np.random.default_rng(0)
    drift = rng.normal(0, 1.0, (pop.tag.max() + 2, 3))[pop.tag]
    jitter = rng.normal(0, 0.002, (n_snap, len(pop), 3))
    return [Snapshot(k * 0.05, sinks={"id": np.arange(len(pop)),
                                      "pos": pop.pos + drift * k * 0.05 + jitter[k],
                                      "vel": pop.vel + drift, "mass": pop.mass})
            for k in range(n_snap)]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--snapshots", type=int, default=110)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results",
                                                   "tracing.json"))
    args = ap.parse_args(argv)
    snaps = series(args.snapshots)
    c0 = time.process_time()
    for s in snaps:
        find_clusters(s.sinks["pos"], s.sinks["mass"], s.sinks["vel"])
    finder = time.process_time() - c0
    c0, w0 = time.process_time(), time.perf_counter()
    res = trace(snaps)
    traced, wall = time.process_time() - c0, time.perf_counter() - w0
    model, flags = cpu_flags()
    out = {"benchmark": "tracing ~2,500 sinks over N snapshots (thesis cadence 0.05 Myr)",
           "snapshots": args.snapshots, "sinks": len(snaps[0].sinks),
           "finder_only_s": finder, "trace_s": traced, "trace_wall_s": wall,
           "trace_over_finder": traced / finder,
           "traced_clusters": int(res.tracks["cluster"].nunique()),
           "events": int(len(res.events)), "bridges": int(len(res.bridges)),
           "machine": {"platform": platform.platform(), "cpu": model, "cpu_flags": flags,
                       "python": platform.python_version(), "cpu_count": os.cpu_count(),
                       "numpy": np.__version__},
           "note": "one thread; *_s are CPU seconds (time.process_time), one run each"}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=1)
    os.replace(tmp, args.out)
    print(json.dumps({k: v for k, v in out.items() if k != "machine"}, indent=1))


if __name__ == "__main__":
    main()
