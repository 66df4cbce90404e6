"""Markdown tables of the tree-gravity and derivative benchmarks, from their
result files (so that docs/benchmarks.md quotes exactly what was measured).

Run:  python benchmarks/report.py [tree|derivatives]   (default: both)
Reads benchmarks/results/tree_gravity.json and derivatives.json; prints.
"""
from __future__ import annotations

import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def _load(name):
    with open(os.path.join(HERE, "results", name)) as fh:
        return json.load(fh)


def _machine(m):
    load = ", ".join(f"{x:.2f}" for x in m.get("loadavg_1_5_15", []))
    return (f"Machine: {m.get('cpu')}, {m.get('ncpu')} cores, {m.get('platform')}, "
            f"Python {m.get('python')}, numpy {m.get('numpy')}; run {m.get('time_utc')}; "
            f"load average at the end (1, 5, 15 min): {load}.")


def tree():
    d = _load("tree_gravity.json")
    out = [_machine(d["machine"]), "", "Setup: " + d["setup"] + ".", "",
           "| N | threads | pytreegrav theta, quadrupole, outputs | pytreegrav [s] (p99) "
           "| speed-up, same theta | speed-up at equal-or-better p99 (refsolver theta) |",
           "|---|---|---|---|---|---|"]
    for r in d["summary"]:
        out.append(f"| {r['n']:.0e} | {r['threads']} | {r['pytreegrav_theta']}, "
                   f"{'quad' if r['pytreegrav_quadrupole'] else 'mono'}, "
                   f"{r['pytreegrav_outputs']} | {r['pytreegrav_s']:.3g} "
                   f"({r['pytreegrav_p99']:.2e}) | {r['speedup_same_theta']:.2f} | "
                   f"**{r['speedup_equal_or_better_accuracy']:.2f}** "
                   f"({r['refsolver_theta_at_equal_accuracy']}) |")
    sp = [r["speedup_equal_or_better_accuracy"] or 0.0 for r in d["summary"]]
    out += ["", f"At equal or better p99: speed-up >= 3 in {sum(x >= 3 for x in sp)} of "
                f"{len(sp)} comparisons; smallest {min(sp):.2f}, largest {max(sp):.2f}."]
    out += ["", "| code | N | threads | theta | quad | outputs | time [s] | us/particle "
            "| median err | p99 err |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in d["runs"]:
        out.append(f"| {r['code']} | {r['n']:.0e} | {r['threads']} | {r['theta']} | "
                   f"{r['quadrupole']} | {r['outputs']} | {r['time_s']:.3f} | "
                   f"{r['us_per_particle']:.2f} | {r['err_median']:.2e} | "
                   f"{r['err_p99']:.2e} |")
    return "\n".join(out)


def derivatives():
    d = _load("derivatives.json")
    out = [_machine(d["machine"]), "",
           "| N | threads | wall us/particle | CPU us/particle | tree | density | forces "
           "| gravity | load (1 min) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in d["results"]:
        p = r["warm_parts_us_per_particle"]
        out.append(f"| {r['n']:.0e} | {r['threads']} | {r['warm_us_per_particle']:.2f} | "
                   f"{r['warm_cpu_us_per_particle']:.2f} | {p['tree']:.2f} | "
                   f"{p['density']:.2f} | {p['forces']:.2f} | {p['gravity']:.2f} | "
                   f"{r['loadavg_1_5_15'][0]:.2f} |")
    return "\n".join(out)


if __name__ == "__main__":
    which = sys.argv[1:] or ["tree", "derivatives"]
    for w in which:
        print({"tree": tree, "derivatives": derivatives}[w]())
        print()
