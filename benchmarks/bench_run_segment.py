"""A segment of a real run, continued exactly from its restart file by two
builds of the solver in turn (issue 19: the step loop, the refresh).

Each round runs, for every build given, a fresh process with that build
first on ``PYTHONPATH`` that continues the snapshot ``--snapshot`` (which
needs its restart file next to it, in ``restart/``) for ``--span`` Myr into
a scratch folder, and records its wall and CPU time, steps, derivative
evaluations, particle updates and the sinks at the end.  Builds alternate
(ABAB...), so a change of the machine's load hits both.  The reference is
the first build.  Results and the machine go to
``benchmarks/results/run_segment_<label>.json``.

Run:   python benchmarks/bench_run_segment.py --snapshot SNAP --span 0.1 \\
           --build old=/path/to/old/checkout --build new=/path/to/new/checkout \\
           [--threads 2] [--rounds 2] [--label NAME] [--set integrator.refresh=full]
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_open_series import machine_info  # noqa: E402

CHILD = r"""
import json, os, sys, time
from refsolver import simulation as sim
snap, span, sets = sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3])
st, params, meta = sim.load_run(snap)
st = sim.restart_state(snap).state      # the exact state: its step and counters
params.output.t_end = round(st.t + span, 9)
for key, value in sets.items():
    sec, name = key.split(".")
    setattr(getattr(params, sec), name, value)
t0, c0 = time.perf_counter(), time.process_time()
res = sim.run(params=params, out_dir=os.path.dirname(snap), restart=snap, progress=False)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
mem = res.state.integrator
import refsolver
print("RESULT " + json.dumps({
    "refsolver": os.path.dirname(refsolver.__file__), "t0": st.t, "t1": res.state.t,
    "wall": wall, "cpu": cpu, "steps": int(res.state.step) - int(st.step),
    "evaluations": int(mem["n_eval"]) - int(st.integrator["n_eval"]),
    "updates": int(mem["n_updates"]) - int(st.integrator["n_updates"]),
    "sinks": int(res.state.n_sinks), "sink_mass": float(res.state.sink_mass.sum()),
    "gas": int(res.state.n_gas)}))
"""


def one(build, snapshot, span, threads, sets):
    """Run the segment with ``build`` in a fresh process; return its record."""
    tmp = tempfile.mkdtemp(prefix="segment_")
    try:
        shutil.copy(snapshot, tmp)
        os.makedirs(os.path.join(tmp, "restart"))
        for f in glob.glob(os.path.join(os.path.dirname(snapshot), "restart", "*.h5")):
            shutil.copy(f, os.path.join(tmp, "restart"))
        env = dict(os.environ, PYTHONPATH=build, OMP_NUM_THREADS=str(threads))
        out = subprocess.run([sys.executable, "-c", CHILD,
                              os.path.join(tmp, os.path.basename(snapshot)), repr(span),
                              json.dumps(sets)], env=env, capture_output=True, text=True,
                             cwd=tmp, check=False)
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
        if out.returncode or not line:
            raise RuntimeError(f"segment with {build} failed:\n{out.stderr[-3000:]}")
        rec = json.loads(line[-1][7:])
        rec["cpu_per_update_us"] = 1e6 * rec["cpu"] / max(rec["updates"], 1)
        rec["wall_per_update_us"] = 1e6 * rec["wall"] / max(rec["updates"], 1)
        return rec
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--snapshot", required=True)
    ap.add_argument("--span", type=float, default=0.1, help="Myr")
    ap.add_argument("--build", action="append", required=True, metavar="NAME=DIR")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--label", default="segment")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=JSON",
                    help="a parameter for every build, e.g. integrator.refresh=\"full\"")
    a = ap.parse_args(argv)
    builds = [b.split("=", 1) for b in a.build]
    sets = {k: json.loads(v) for k, v in (s.split("=", 1) for s in a.set)}
    runs = []
    for r in range(a.rounds):
        for name, path in builds:
            rec = one(os.path.abspath(path), a.snapshot, a.span, a.threads, sets)
            rec.update(build=name, round=r)
            runs.append(rec)
            print(json.dumps({k: rec[k] for k in ("build", "round", "wall", "cpu", "steps",
                                                   "updates", "sinks", "sink_mass")}),
                  flush=True)
    ref = builds[0][0]
    summary = {}
    for name, _ in builds:
        mine = [x for x in runs if x["build"] == name]
        base = [x for x in runs if x["build"] == ref]
        summary[name] = {
            "wall_ratio_to_" + ref: [b["wall"] / m["wall"] for b, m in zip(base, mine)],
            "cpu_ratio_to_" + ref: [b["cpu"] / m["cpu"] for b, m in zip(base, mine)],
            "wall_per_update_us": [m["wall_per_update_us"] for m in mine]}
    out = {"snapshot": os.path.abspath(a.snapshot), "span": a.span, "threads": a.threads,
           "sets": sets, "builds": dict(builds), "runs": runs, "summary": summary,
           "machine": machine_info()}
    path = os.path.join(HERE, "results", f"run_segment_{a.label}.json")
    with open(path + ".tmp", "w") as fh:
        json.dump(out, fh, indent=1)
    os.replace(path + ".tmp", path)
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
