"""Opening a series of many small snapshots (issue 16, "Scale").

Writes ``--n`` (default 1,000) small snapshots of each kind into a temporary
folder:

- ``ours``: our format (`clustertrace.io.ctformat.write_snapshot`), 100 gas
  particles and 20 sinks each, every column present;
- ``gizmo``: copies of ``shared/data/gizmo/snapshot_200_stars.hdf5`` (a
  STARFORGE snapshot: 18 sinks in PartType5, no gas datasets, 63 KB) with
  the header ``Time`` changed per copy (h5py, in place),

then times, per kind:

- ``open_series(folder)`` plus reading ``series.times`` (best of ``--repeat``);
- ``clustertrace info folder`` as a subprocess: the first call right after
  the files were written ("cold-ish": the page cache holds them, no Python
  process has opened them) and the best of ``--repeat`` further calls;
- the floor, in this process: a plain h5py loop that opens each file and
  reads its time attribute (``/.attrs['time']`` or ``/Header.attrs['Time']``),
  best of ``--repeat``.

Wall times (``time.perf_counter``); CPU seconds are recorded as well because
the machine may be shared.  Results: ``benchmarks/results/open_series.json``
(with the machine: platform, CPU model and its AVX flags, Python, numpy,
h5py).  ``tests/test_open_many.py`` uses `write_ours` and `write_gizmo`.

    python benchmarks/bench_open_series.py            # 1,000 files of each kind
    python benchmarks/bench_open_series.py --n 300 --kinds gizmo --no-save
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

GIZMO_SOURCE = os.path.join(os.path.dirname(ROOT), "shared", "data", "gizmo",
                            "snapshot_200_stars.hdf5")
if not os.path.exists(GIZMO_SOURCE):   # the same file, kept with the tests
    GIZMO_SOURCE = os.path.join(ROOT, "tests", "data", "gizmo", "snapshot_200_stars.hdf5")
RESULTS = os.path.join(HERE, "results", "open_series.json")


# ------------------------------------------------------------------ inputs
def write_ours(folder, n, *, n_gas=100, n_sinks=20, dt=1e-3, seed=0):
    """``n`` small snapshots of our format in ``folder``; returns (paths, times).

    File ``k`` is ``snap_<k:05d>.h5`` at time ``(k + 1) * dt`` Myr with
    ``n_sinks + k % 3`` sinks (so that counts differ from file to file).
    """
    import clustertrace as ct
    from clustertrace.io.ctformat import write_snapshot
    os.makedirs(folder, exist_ok=True)
    rng = np.random.default_rng(seed)
    paths, times = [], []
    for k in range(n):
        ns = n_sinks + k % 3
        gas = {"id": np.arange(1, n_gas + 1, dtype=np.int64),
               "pos": rng.normal(size=(n_gas, 3)), "vel": rng.normal(size=(n_gas, 3)),
               "mass": np.full(n_gas, 0.01), "h": np.full(n_gas, 0.05),
               "u": np.ones(n_gas), "rho": np.full(n_gas, 10.0)}
        sinks = {"id": np.arange(10**6, 10**6 + ns, dtype=np.int64),
                 "pos": rng.normal(size=(ns, 3)), "vel": rng.normal(size=(ns, 3)),
                 "mass": np.ones(ns), "t_form": np.zeros(ns), "r_acc": np.full(ns, 0.01),
                 "r_in": np.full(ns, 0.008), "spin": np.zeros((ns, 3))}
        t = (k + 1) * dt
        p = os.path.join(folder, f"snap_{k:05d}.h5")
        write_snapshot(p, ct.Snapshot(t, gas=gas, sinks=sinks, meta={"k": k}))
        paths.append(p)
        times.append(t)
    return paths, times


def write_gizmo(folder, n, *, source=GIZMO_SOURCE, dt=1e-5):
    """``n`` copies of the STARFORGE snapshot with header Time changed per copy.

    Copy ``k`` is ``snapshot_<k:04d>.hdf5`` with ``Time = Time0 + k * dt``
    (code units: pc / (m/s), i.e. ~0.978 Myr per unit).  Returns (paths, raw
    header times).
    """
    import h5py
    os.makedirs(folder, exist_ok=True)
    with h5py.File(source, "r") as f:
        t0 = float(f["Header"].attrs["Time"])
    paths, times = [], []
    for k in range(n):
        p = os.path.join(folder, f"snapshot_{k:04d}.hdf5")
        shutil.copyfile(source, p)
        with h5py.File(p, "r+") as f:
            f["Header"].attrs["Time"] = t0 + k * dt
        paths.append(p)
        times.append(t0 + k * dt)
    return paths, times


# ------------------------------------------------------------------ timings
def _clock(fn, repeat):
    best, best_cpu = float("inf"), float("inf")
    out = None
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        t1, c1 = time.perf_counter(), time.process_time()
        best, best_cpu = min(best, t1 - t0), min(best_cpu, c1 - c0)
    return best, best_cpu, out


def h5py_floor(folder, kind):
    """Open every file with h5py and read its time attribute (no library code)."""
    import h5py
    out = []
    for name in sorted(os.listdir(folder)):
        with h5py.File(os.path.join(folder, name), "r") as f:
            out.append(float(f.attrs["time"]) if kind == "ours"
                       else float(f["Header"].attrs["Time"]))
    return out


def open_and_times(folder):
    import clustertrace as ct
    series = ct.open_series(folder)
    return len(series), [float(t) for t in series.times]


def run_info(folder):
    """``clustertrace info folder`` in a fresh interpreter: (wall s, child CPU s)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "workflows.cli", "info", folder],
                       cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise RuntimeError(f"clustertrace info failed: {r.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, r.stdout


def import_time():
    """(wall, CPU) seconds of a child that only imports what `info` imports:
    the fixed cost of every `info` call; best of 3."""
    code = ("import clustertrace, clustertrace.io, clustertrace.summary, "
            "workflows.cli; clustertrace.io.formats()")
    best, best_cpu = float("inf"), float("inf")
    for _ in range(3):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)
        best = min(best, time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        best_cpu = min(best_cpu, (after.ru_utime - before.ru_utime)
                       + (after.ru_stime - before.ru_stime))
    return best, best_cpu


def cpu_info():
    """The CPU model and its AVX flags (Linux /proc/cpuinfo)."""
    model, flags = platform.processor(), []
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and model in ("", platform.processor()):
                    model = line.split(":", 1)[1].strip()
                if line.startswith("flags"):
                    flags = sorted(x for x in line.split(":", 1)[1].split()
                                   if x.startswith("avx"))
                    break
    except OSError:
        pass
    return model, flags


def machine_info():
    import h5py
    model, flags = cpu_info()
    return {"platform": platform.platform(), "cpu": model, "avx_flags": flags,
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "h5py": h5py.__version__,
            "hdf5": h5py.version.hdf5_version,
            "loadavg": list(os.getloadavg())}


def bench_kind(kind, n, repeat, tmp):
    folder = os.path.join(tmp, kind)
    t0 = time.perf_counter()
    if kind == "ours":
        paths, times = write_ours(folder, n)
    else:
        paths, times = write_gizmo(folder, n)
    t_write = time.perf_counter() - t0
    info_first, info_first_cpu, out = run_info(folder)
    assert f"{n} snapshots" in out, out[:500]
    row = {"kind": kind, "n_files": n, "write_s": t_write,
           "bytes_per_file": os.path.getsize(paths[0]),
           "info_first_s": info_first, "info_first_cpu_s": info_first_cpu}
    walls, cpus = [], []
    for _ in range(repeat):
        w, c, _ = run_info(folder)
        walls.append(w)
        cpus.append(c)
    row["info_s"], row["info_cpu_s"] = min(walls), min(cpus)
    row["open_series_s"], row["open_series_cpu_s"], (count, got) = _clock(
        lambda: open_and_times(folder), repeat)
    assert count == n and np.all(np.diff(got) > 0)
    row["h5py_floor_s"], row["h5py_floor_cpu_s"], floor_times = _clock(
        lambda: h5py_floor(folder, kind), repeat)
    assert len(floor_times) == n
    row["open_series_over_floor"] = row["open_series_s"] / row["h5py_floor_s"]
    row["info_over_floor"] = row["info_s"] / row["h5py_floor_s"]
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1000, help="files of each kind")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many")
    ap.add_argument("--kinds", default="ours,gizmo", help="comma-separated: ours,gizmo")
    ap.add_argument("--label", default="after", help="name of this run in the JSON")
    ap.add_argument("--no-save", action="store_true", help="print only")
    args = ap.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    if "gizmo" in kinds and not os.path.exists(GIZMO_SOURCE):
        print(f"skipping gizmo: {GIZMO_SOURCE} is absent")
        kinds.remove("gizmo")
    rows = []
    tmp = tempfile.mkdtemp(prefix="bench_open_series_")
    try:
        for kind in kinds:
            row = bench_kind(kind, args.n, args.repeat, tmp)
            rows.append(row)
            print(f"{kind:6s} n={row['n_files']}: open_series {row['open_series_s']:.3f} s"
                  f" (cpu {row['open_series_cpu_s']:.3f}), info first "
                  f"{row['info_first_s']:.2f} s, info {row['info_s']:.2f} s, h5py floor "
                  f"{row['h5py_floor_s']:.3f} s; open_series/floor "
                  f"{row['open_series_over_floor']:.1f}, info/floor "
                  f"{row['info_over_floor']:.1f}", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    t_import, cpu_import = import_time()
    print(f"imports of `info` alone (fixed cost of each call): {t_import:.2f} s "
          f"(cpu {cpu_import:.2f})")
    run = {"label": args.label, "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "machine": machine_info(), "import_only_s": t_import,
           "import_only_cpu_s": cpu_import, "repeat": args.repeat, "rows": rows}
    if args.no_save:
        return run
    data = {"benchmark": "open_series / clustertrace info on many small snapshots",
            "runs": []}
    if os.path.exists(RESULTS):
        with open(RESULTS) as fh:
            data = json.load(fh)
    data["runs"] = [r for r in data.get("runs", []) if r.get("label") != args.label]
    data["runs"].append(run)
    os.makedirs(os.path.dirname(RESULTS), exist_ok=True)
    with open(RESULTS, "w") as fh:
        json.dump(data, fh, indent=1)
    print(f"wrote {RESULTS}")
    return run


if __name__ == "__main__":
    main()
