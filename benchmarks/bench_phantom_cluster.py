"""The shared Phantom run, rerun by the reference solver: wall and CPU time.

Runs ``clustertrace simulate --from cluster_00000`` to 2 free-fall times with
the Phantom run's sink parameters (docs/validation-phantom.md, issue #21) and
records the wall time, the CPU time of the run, the solver's steps,
derivative evaluations and particle updates, and the machine, in
``benchmarks/results/phantom_cluster_<label>.json``.  Phantom's own run of
the same problem took about 17 minutes on 2 threads on this machine kind
(the issue); that is the reference the docs compare with.

Run:   python benchmarks/bench_phantom_cluster.py --out DIR [--label r0]
       [--perturb EPS --seed S] [--threads N]
Record a run made by the same command under ``/usr/bin/time -v``:
       python benchmarks/bench_phantom_cluster.py --out DIR --label r1 \\
           --time-log LOG
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from bench_open_series import machine_info  # noqa: E402

SOURCE = os.path.join(ROOT, "..", "shared", "data", "phantom-cluster", "cluster_00000")
#: The Phantom run's parameters (its README): 1e-18 g cm^-3, 7000 au, 0.8 of it.
RHO_CRIT_CGS = 1.0e-18
R_ACC_AU = 7000.0
F_ACC = 0.8
#: 2 t_ff = 80 dump intervals of the file (dt_out = its dtmax, 0.025 t_ff).
N_OUT = 80


def command(out, *, perturb=0.0, seed=1):
    """The ``clustertrace simulate`` command line of the comparison run."""
    import astropy.units as u
    from clustertrace.core import units as cu
    from refsolver.from_snapshot import from_snapshot

    r_acc = float((R_ACC_AU * u.au).to(u.pc).value)
    dt_out = from_snapshot(SOURCE, n=10).params.output.dt_out
    cmd = [os.path.join(os.path.dirname(sys.executable), "clustertrace"), "simulate",
           "--from", SOURCE, "--out", out, "--t-end", repr(N_OUT * dt_out), "--quiet",
           "--set", "sinks.enabled=true",
           "--set", f"sinks.rho_crit={RHO_CRIT_CGS / cu.DENSITY_CGS!r}",
           "--set", f"sinks.r_out={r_acc!r}", "--set", f"sinks.r_in={F_ACC * r_acc!r}",
           "--set", f"sinks.r_crit={r_acc!r}",
           "--set", 'sinks.creation_frame="candidate"']
    if perturb:
        cmd += ["--perturb", repr(perturb), "--set", f"output.seed={seed}"]
    return cmd


def _time_log(path):
    """Wall and CPU seconds and peak RSS from a ``/usr/bin/time -v`` log."""
    text = open(path).read()

    def grab(pattern):
        m = re.search(pattern, text)
        return m.group(1) if m else None

    wall = grab(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([0-9:.]+)")
    parts = [float(x) for x in wall.split(":")]
    wall_s = sum(p * 60 ** k for k, p in enumerate(reversed(parts)))
    return {"wall_s": wall_s, "user_s": float(grab(r"User time \(seconds\): ([0-9.]+)")),
            "sys_s": float(grab(r"System time \(seconds\): ([0-9.]+)")),
            "peak_rss_kb": int(grab(r"Maximum resident set size \(kbytes\): ([0-9]+)")),
            "command_timed": grab(r'Command being timed: "(.*)"'),
            "source": f"/usr/bin/time -v log {os.path.abspath(path)}"}


def _run_facts(out):
    """Steps, evaluations and particle updates of the run's last snapshot."""
    import h5py
    snaps = sorted(f for f in os.listdir(out) if re.match(r"snap_\d+\.h5$", f))
    with h5py.File(os.path.join(out, snaps[-1]), "r") as fh:
        meta = json.loads(fh.attrs["meta_json"])
        t = float(fh.attrs["time"])
    integ = meta.get("counters") or meta.get("integrator", {})
    return {"snapshots": len(snaps), "t_end_myr": t, "steps": meta.get("step"),
            "n_eval": integ.get("n_eval"), "n_updates": integ.get("n_updates")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the run's output folder")
    ap.add_argument("--label", default="r0")
    ap.add_argument("--perturb", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=None, help="OMP_NUM_THREADS")
    ap.add_argument("--time-log", default=None,
                    help="record a finished run from its /usr/bin/time -v log instead")
    args = ap.parse_args(argv)
    cmd = command(args.out, perturb=args.perturb, seed=args.seed)
    if args.time_log:
        timing = _time_log(args.time_log)
    else:
        env = dict(os.environ)
        if args.threads:
            env["OMP_NUM_THREADS"] = str(args.threads)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, env=env)
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        timing = {"wall_s": time.perf_counter() - t0, "user_s": ru.ru_utime,
                  "sys_s": ru.ru_stime, "peak_rss_kb": ru.ru_maxrss, "source": "this script"}
    facts = _run_facts(args.out)
    n_gas = 50000
    rec = {"label": args.label, "command": cmd, "threads": args.threads or
           os.environ.get("OMP_NUM_THREADS"), **timing, **facts,
           "cpu_s": timing["user_s"] + timing["sys_s"],
           "cpu_us_per_particle_update": (1e6 * (timing["user_s"] + timing["sys_s"]) /
                                          facts["n_updates"] if facts.get("n_updates")
                                          else None),
           "peak_rss_bytes_per_particle": timing["peak_rss_kb"] * 1024 / n_gas,
           "phantom_wall_s_2_threads": 17 * 60, "machine": machine_info()}
    path = os.path.join(HERE, "results", f"phantom_cluster_{args.label}.json")
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(rec, fh, indent=2)
    os.replace(tmp, path)
    print(json.dumps({k: v for k, v in rec.items() if k not in ("command", "machine")},
                     indent=1))


if __name__ == "__main__":
    main()
