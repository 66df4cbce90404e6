"""The gas's tree gravity on the sinks of a real run, by sinks per walk
(issue 19: refsolver.physics.SINK_GROUP).

Reads the exact state of ``--snapshot`` from its restart file, builds the gas
tree softened by max(h, sink_softening) as ``Physics._sink_gravity`` does, and
times ``Tree.gravity`` at the sinks (unsoftened targets) for each group size,
the best of ``--repeat``, with the acceleration error against direct
summation (`rs_direct_gravity`, the reference in the same process).
Results and the machine go to ``benchmarks/results/sink_gravity_<label>.json``.

Run:   python benchmarks/bench_sink_gravity.py --snapshot SNAP [--repeat 5]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_open_series import machine_info  # noqa: E402


def main(argv=None):
    from refsolver import simulation as sim
    from refsolver.gravity import direct_gravity
    from refsolver.tree import Tree

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--snapshot", required=True, help="a snapshot with restart/ beside it")
    ap.add_argument("--groups", default="64,16,8,4,2,1")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--label", default="default_run")
    a = ap.parse_args(argv)
    st = sim.restart_state(a.snapshot).state
    gr = sim.load_run(a.snapshot)[1].gravity
    hs = np.maximum(st.h, gr.sink_softening)
    tree = Tree(st.pos, st.mass, hs)
    t0 = time.perf_counter()
    _, ref = direct_gravity(st.pos, st.mass, hs, targets=st.sink_pos, target_softening=0.0,
                            G=gr.G)
    t_direct = time.perf_counter() - t0
    rows = []
    for gs in (int(g) for g in a.groups.split(",")):
        times = []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            _, acc = tree.gravity(st.sink_pos, 0.0, theta=gr.theta, G=gr.G, group_size=gs)
            times.append(time.perf_counter() - t0)
        err = np.linalg.norm(acc - ref, axis=1) / np.linalg.norm(ref, axis=1)
        rows.append({"group_size": gs, "best_s": min(times), "median_s": float(np.median(times)),
                     "direct_over_tree": t_direct / min(times),
                     "err_median": float(np.median(err)), "err_max": float(err.max())})
        print(json.dumps(rows[-1]), flush=True)
    out = {"snapshot": os.path.abspath(a.snapshot), "n_gas": int(st.n_gas),
           "n_sinks": int(st.n_sinks), "theta": gr.theta, "direct_s": t_direct,
           "threads": os.environ.get("OMP_NUM_THREADS"), "rows": rows,
           "machine": machine_info()}
    path = os.path.join(HERE, "results", f"sink_gravity_{a.label}.json")
    with open(path + ".tmp", "w") as fh:
        json.dump(out, fh, indent=1)
    os.replace(path + ".tmp", path)


if __name__ == "__main__":
    main()
