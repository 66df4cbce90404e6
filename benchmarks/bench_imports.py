"""Start-up cost of the entry points (issue 20: ``import clustertrace`` and
``clustertrace --help`` under 1 s).

Each case runs in a fresh interpreter (``python -c CODE``), ``--repeat``
times interleaved with the reference, the bare interpreter (``python -c
pass``); reported are min/median/max wall seconds and the median minus the
bare interpreter's median (the cost of our imports).  Results:
``benchmarks/results/imports.json`` with the machine.

    python benchmarks/bench_imports.py [--repeat 7]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_direct_gravity import machine_info  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
OUT = os.path.join(HERE, "results", "imports.json")

CASES = {
    "python (reference)": "pass",
    "import clustertrace": "import clustertrace",
    "import refsolver": "import refsolver",
    "import clustertrace.io": "import clustertrace.io",
    "clustertrace --help": ("import sys; sys.argv = ['clustertrace', '--help']\n"
                            "from workflows.cli import main\n"
                            "try:\n    main()\nexcept SystemExit:\n    pass"),
    "clustertrace.open_series (first use)": "import clustertrace; clustertrace.open_series",
    "clustertrace.trace (first use)": "import clustertrace; clustertrace.trace",
}


def run(code):
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    for code in CASES.values():          # warm the page cache and .pyc files
        run(code)
    times = {name: [] for name in CASES}
    for _ in range(args.repeat):
        for name, code in CASES.items():
            times[name].append(run(code))
    base = statistics.median(times["python (reference)"])
    rows = []
    for name, ts in times.items():
        med = statistics.median(ts)
        rows.append({"case": name, "min_s": min(ts), "median_s": med, "max_s": max(ts),
                     "median_minus_python_s": med - base})
        print(f"{name:40s} {min(ts):6.3f} {med:6.3f} {max(ts):6.3f}  (+{med - base:.3f} s)")
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as fh:
        json.dump({"machine": machine_info(), "repeat": args.repeat, "rows": rows}, fh,
                  indent=1)


if __name__ == "__main__":
    main()
