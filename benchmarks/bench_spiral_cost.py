"""Cost of the spiral-arm problem per simulated Myr, for planning runs (issues 18, 19).

Runs `refsolver.spiral.make_spiral` with the options of one configuration
(``CONFIGS``: the demo, the thesis-density ``arm`` region, the thesis
resolution) to ``--t-end`` in a fresh output folder (its snapshots replaced), and records in ``benchmarks/results/spiral_cost_<label>.json``:
wall and CPU time, steps, derivative evaluations, particle updates (active
particles per evaluation, summed), sinks and their mass at every snapshot
(with the wall time at which it was written), peak memory and the machine.

The projection to a larger run of the same configuration uses the
measured CPU time per particle update and the updates per particle per
simulated Myr, which at a fixed particle mass (the same resolution, so the
same timesteps) do not depend on N; the cost on C cores is then
CPU x (f + (1 - f) / C) (Amdahl; `project`), with the serial fraction f
measured by the thread-scaling benchmark (docs/benchmarks.md).

Run:   python benchmarks/bench_spiral_cost.py --config arm --out DIR
       [--n N] [--t-end T] [--threads 2] [--label NAME]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_open_series import machine_info  # noqa: E402

#: make_spiral options of each configuration (n and t_end may be overridden).
CONFIGS = {
    # the demo (refsolver.spiral.DEFAULTS)
    "demo": {},
    # the thesis mean density, 2 Msun particles, a 154 pc region (issue 18's probe)
    "arm": {"n": 200000, "mass": 4e5, "density": 1.0, "t_end": 4.5, "dt_out": 0.1},
    # the thesis configuration (THESIS_OPTIONS, 0.156 Msun particles); n sets
    # the region's mass at that particle mass
    "thesis": {"thesis": True, "n": 50000, "t_end": 0.5, "dt_out": 0.05},
}


def problem(config, n=None, t_end=None):
    """The `refsolver.problem_base.Problem` of a configuration."""
    from refsolver.presets import THESIS_PARTICLE_MASS
    from refsolver.spiral import THESIS_OPTIONS, make_spiral
    opts = dict(CONFIGS[config])
    thesis = opts.pop("thesis", False)
    if n is not None:
        opts["n"] = int(n)
    if t_end is not None:
        opts["t_end"] = float(t_end)
    if thesis:
        opts = {**THESIS_OPTIONS, "particle_mass": THESIS_PARTICLE_MASS, **opts}
        opts.pop("mass", None)
    return make_spiral(**opts), opts


def project(result, n_target, cores, serial_fraction):
    """Projected wall time [s] of the same configuration at ``n_target`` particles.

    Parameters
    ----------
    result : dict
        This benchmark's result (``cpu`` [s], ``updates``, ``n``, ``t_span`` [Myr]).
    n_target : float
        Particles of the projected run.
    cores : int
        Cores (threads) of the projected run.
    serial_fraction : float
        Amdahl serial fraction f of a step.

    Returns
    -------
    float
        CPU / (f + (1 - f) / cores) scaled by n_target / n [s] per the
        simulated span of ``result``.
    """
    cpu = result["cpu"] * n_target / result["n"]
    return cpu * (serial_fraction + (1.0 - serial_fraction) / cores)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", choices=sorted(CONFIGS), required=True)
    ap.add_argument("--out", required=True, help="snapshot folder")
    ap.add_argument("--n", type=float)
    ap.add_argument("--t-end", type=float)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--label")
    a = ap.parse_args(argv)
    os.environ["OMP_NUM_THREADS"] = str(a.threads)
    import h5py
    import numpy as np
    from refsolver import simulation as sim
    prob, opts = problem(a.config, a.n, a.t_end)
    n = prob.state.n_gas
    marks = []

    t0, c0 = time.perf_counter(), time.process_time()
    res = sim.run(prob, prob.params, a.out, progress=True, overwrite=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    for path in sorted(p for p in os.listdir(a.out) if p.endswith(".h5")):
        with h5py.File(os.path.join(a.out, path), "r") as f:
            s = f.get("sinks")
            m = np.asarray(s["mass"]) if s is not None and "mass" in s else np.zeros(0)
            marks.append({"file": path, "mtime": os.path.getmtime(os.path.join(a.out, path)),
                          "sinks": int(len(m)), "sink_mass": float(m.sum())})
    mem = res.state.integrator
    out = {"config": a.config, "options": opts, "n": int(n), "threads": a.threads,
           "t_start": float(prob.state.t), "t_end": float(res.state.t),
           "t_span": float(res.state.t - prob.state.t), "wall": wall, "cpu": cpu,
           "steps": int(res.state.step), "evaluations": int(mem.get("n_eval", 0)),
           "updates": int(mem.get("n_updates", 0)), "written": len(res.paths),
           "peak_rss_kB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
           "snapshots": marks, "machine": machine_info()}
    out["cpu_per_update_us"] = 1e6 * cpu / max(out["updates"], 1)
    out["updates_per_particle_per_myr"] = out["updates"] / n / max(out["t_span"], 1e-300)
    label = a.label or a.config
    path = os.path.join(HERE, "results", f"spiral_cost_{label}.json")
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(out, fh, indent=1)
    os.replace(tmp, path)
    print(json.dumps({k: out[k] for k in ("n", "t_span", "wall", "cpu", "updates",
                                          "cpu_per_update_us")}))


if __name__ == "__main__":
    main()
