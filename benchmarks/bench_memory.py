"""Peak memory of the pipeline stages on a series of large snapshots (issue 9).

Builds (seeded, vectorised) a series of ``--snapshots`` snapshots in our
format with ``--n`` gas particles (default 1e7) and ``--sinks`` sinks in
``--clusters`` clusters, with exact event logs: sinks form (20 creation
members each) in the first three logs and accrete ``--acc-frac`` of the gas
per interval, so the history, the clusters, the trace and every chapter 5-6
table have work to do.  Then it runs the stages a user runs
(`workflows.pipeline.Pipeline`: history, clusters, trace, the table stages,
the maps), **each in a fresh child process** on the same cache folder (the
stages before it are cached, so a child computes exactly one stage), and
records per stage:

- the child's peak resident set and its baseline, the resident set after the
  imports just before the stage runs.  The child resets its peak there
  (`reset_peak_rss`), so that the transient peak of the imports does not
  hide the stage's, and reports its peak as VmHWM of ``/proc/self/status``:
  ``resource.getrusage(...).ru_maxrss`` (also recorded, as is ``os.wait4``'s)
  never drops below the resident set the process was forked with, i.e. its
  parent's (Linux copies that into the child's ``maxrss`` at exec), so
  under a large parent (pytest, or a parent that wrote the series) it
  measures the parent; VmHWM is the child's own address space;
- the wall time of the stage;
- the bytes of *one snapshot's needed columns*: the gas columns the stage
  reads (id 8 B, pos 24 B, vel 24 B, mass, h, u, rho 8 B each per particle)
  times the largest gas count among the snapshots it reads.

With ``--whole`` it also runs every stage in one process on a fresh cache
(what ``clustertrace trace`` does), to show that nothing accumulates across
stages.  Results go to ``benchmarks/results/memory.json`` (one entry per N,
merged with earlier runs) and a table is printed.  Big files go under
``--folder`` (default /tmp/mem1e7) and are deleted unless ``--keep``.

    OMP_NUM_THREADS=1 python benchmarks/bench_memory.py --n 1e6 --whole
    OMP_NUM_THREADS=1 python benchmarks/bench_memory.py --whole    # N = 1e7

(the figures of docs/benchmarks.md, "Memory").  The series is written by a
child process too, so that this one stays small.

`tests/test_memory.py` uses `write_memory_series` and `run_child` at a small N.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

#: Bytes per particle of each gas column (code units, float64 / int64).
COLUMN_BYTES = {"id": 8, "pos": 24, "vel": 24, "mass": 8, "h": 8, "u": 8, "rho": 8}

#: Per stage: (which snapshots it reads gas from, the gas columns it reads).
#: "first" / "last" / "all" / "formation" (the snapshots before a sink forms).
#: Stages that read no gas (sinks or cached tables only) have no columns.
STAGE_READS = {
    "history": ("first", ("id", "mass")),
    "clusters": ("all", ()),
    "trace": ("all", ()),
    "potential_change": ("all", ()),
    "totals": ("all", ()),
    "sink_table": ("first", ("id", "rho")),
    "cluster_table": ("all", ("id", "pos", "mass")),
    "cluster_reservoirs": ("all", ("id", "pos", "mass")),
    "reservoirs": ("all", ("id", "pos", "vel", "mass")),
    "presink": ("formation", ("id", "pos", "vel", "mass", "u", "h")),
    "timescales": ("first", ("id", "pos", "vel", "mass", "rho")),
    "density_mass": ("first", ("id", "rho", "mass")),
    "figure_data": ("last", ("id", "pos", "vel")),
    "maps": ("all", ("id", "pos", "vel", "mass", "h", "rho")),
}

#: The stages measured, in the order they run.
STAGES = tuple(STAGE_READS)

#: The history and chapter 5-6 table stages (what tests/test_memory.py bounds).
TABLE_STAGES = ("history", "sink_table", "cluster_table", "cluster_reservoirs",
                "reservoirs", "presink", "timescales", "density_mass", "figure_data")


# --------------------------------------------------------------------- series
def write_memory_series(folder, n_gas=10**7, *, n_snapshots=4, n_sinks=300,
                        n_clusters=6, acc_frac=0.02, n_members=20, dt=0.1,
                        m_total=1e5, seed=1):
    """Write a large seeded series with exact event logs into ``folder``.

    Not physics: a fixture whose sizes are those of a real run.  Gas: half in
    Gaussian clouds (sigma 3 pc) around ``n_clusters`` cluster centres, half
    uniform in a 30 pc box; ballistic motion; smoothing lengths lognormal
    around 0.05 pc (1e6/N)^(1/3), rho = m (1.2/h)^3.  Sinks sit within
    0.15 pc of their cluster's centre and move with it; a third form in each
    of the first three logs from ``n_members`` gas particles each; between
    consecutive snapshots ``acc_frac`` of the initial gas is accreted by the
    sinks that exist, each from a reservoir of 0.3 pc around it.  Accreted
    and creation gas vanishes from the following snapshots (our format).

    Returns
    -------
    dict
        ``paths``, ``n_gas`` (gas particles of each snapshot), ``n_sinks``
        (of each snapshot), ``n_accreted`` (rows of all accretion logs),
        ``formation_snapshots`` (snapshots before a formation), ``seconds``.
    """
    from clustertrace.io.ctformat import write_snapshot
    from clustertrace.core.snapshot import ACCRETION_COLUMNS, EventLog, Snapshot
    import pandas as pd

    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    os.makedirs(folder, exist_ok=True)
    N = int(n_gas)
    m_gas = m_total / N
    times = dt * np.arange(n_snapshots)
    n_birth = max(1, min(3, n_snapshots - 1))

    centres = rng.uniform(-10.0, 10.0, (n_clusters, 3))
    cvel = rng.normal(0.0, 1.0, (n_clusters, 3))
    s_cl = rng.integers(0, n_clusters, n_sinks)
    s_off = rng.normal(0.0, 0.15, (n_sinks, 3))
    s_vjit = rng.normal(0.0, 0.3, (n_sinks, 3))
    birth = np.sort(rng.integers(0, n_birth, n_sinks))   # sink ids in birth order
    u_form = rng.random(n_sinks)
    t_form = np.where(birth == 0, -(0.05 + 0.45 * u_form) * dt,
                      times[np.maximum(birth - 1, 0)] + dt * (1.0 - u_form))

    # fates of the reserved gas: creation members, then accretion per log
    r_sink = [np.repeat(np.arange(n_sinks), n_members)]
    r_log = [birth[r_sink[0]]]
    r_time = [t_form[r_sink[0]]]
    r_member = [np.ones(n_sinks * n_members, bool)]
    n_acc = int(round(acc_frac * N))
    for L in range(1, n_snapshots):
        exist = np.flatnonzero(birth <= L - 1)
        s = exist[rng.integers(0, len(exist), n_acc)]
        r_sink.append(s)
        r_log.append(np.full(n_acc, L))
        r_time.append(times[L - 1] + dt * (1.0 - rng.random(n_acc)))
        r_member.append(np.zeros(n_acc, bool))
    r_sink, r_log, r_time, r_member = (np.concatenate(x) for x in
                                       (r_sink, r_log, r_time, r_member))
    if len(r_sink) > N:
        raise ValueError(f"n_gas={N} is too small for {len(r_sink)} accreted particles")
    rows = rng.choice(N, len(r_sink), replace=False)

    # gas at t = 0 (positions move as pos0 + vel t)
    ids = np.arange(1, N + 1, dtype=np.int64)
    pos0 = np.empty((N, 3))
    vel = rng.normal(0.0, 1.0, (N, 3))
    half = N // 2
    g = rng.integers(0, n_clusters, half)
    pos0[:half] = centres[g] + rng.normal(0.0, 3.0, (half, 3))
    vel[:half] += cvel[g]
    del g
    pos0[half:] = rng.uniform(-15.0, 15.0, (N - half, 3))
    h = 0.05 * (1e6 / N) ** (1 / 3) * np.exp(0.5 * rng.standard_normal(N))
    # the reserved gas: in a reservoir around its sink, moving with its cluster
    gc = s_cl[r_sink]
    spread = np.where(r_member, 0.02, 0.3)[:, None]
    pos0[rows] = centres[gc] + s_off[r_sink] + spread * rng.normal(0.0, 1.0, (len(rows), 3))
    vel[rows] = cvel[gc] + 0.2 * rng.normal(0.0, 1.0, (len(rows), 3))
    h[rows] *= 0.3
    np.clip(h, 1e-3, 1.0, out=h)
    rho = m_gas * (1.2 / h) ** 3
    u = 0.04 * (1.0 + 0.1 * rng.random(N))
    mass = np.full(N, m_gas)
    gone = np.full(N, n_snapshots + 1, np.int64)     # first snapshot without the particle
    gone[rows] = r_log
    proto_row = rows[np.arange(n_sinks) * n_members]

    paths, n_gas_k, n_sinks_k = [], [], []
    for k, t in enumerate(times):
        acc = np.flatnonzero((r_log == k) & ~r_member)
        ri = rows[acc]
        p_acc = pos0[ri] + vel[ri] * r_time[acc][:, None]
        v_acc = vel[ri]
        accretion = pd.DataFrame({
            "gas_id": ids[ri], "sink_id": r_sink[acc] + 1, "time": r_time[acc],
            "x": p_acc[:, 0], "y": p_acc[:, 1], "z": p_acc[:, 2],
            "vx": v_acc[:, 0], "vy": v_acc[:, 1], "vz": v_acc[:, 2],
            "mass": mass[ri]})[ACCRETION_COLUMNS]
        new = np.flatnonzero(birth == k)
        creation = pd.DataFrame({"sink_id": new + 1, "protosink_id": ids[proto_row[new]],
                                 "time": t_form[new],
                                 "n_members": np.full(len(new), n_members, np.int64)})
        mem = np.flatnonzero(r_member & (r_log == k))
        members = pd.DataFrame({"sink_id": r_sink[mem] + 1, "gas_id": ids[rows[mem]]})
        ev = EventLog(accretion, creation, members,
                      t_start=-np.inf if k == 0 else float(times[k - 1]), t_end=float(t))
        present = np.flatnonzero(gone > k)
        gas = {"id": ids[present], "pos": pos0[present] + vel[present] * t,
               "vel": vel[present], "mass": mass[present], "h": h[present],
               "u": u[present], "rho": rho[present]}
        si = np.flatnonzero(birth <= k)
        held = r_log <= k
        smass = np.bincount(r_sink[held], minlength=n_sinks)[si] * m_gas
        sinks = {"id": si + 1, "pos": centres[s_cl[si]] + s_off[si] + cvel[s_cl[si]] * t,
                 "vel": cvel[s_cl[si]] + s_vjit[si], "mass": smass,
                 "t_form": t_form[si], "r_acc": np.full(len(si), 0.02),
                 "r_in": np.full(len(si), 0.01), "spin": np.zeros((len(si), 3))}
        path = os.path.join(folder, f"mem_{k:04d}.h5")
        write_snapshot(path, Snapshot(float(t), gas=gas, sinks=sinks,
                                      meta={"code": "bench_memory", "seed": seed}),
                       events=ev)
        del gas
        paths.append(path)
        n_gas_k.append(len(present))
        n_sinks_k.append(len(si))
    formation = sorted({int(b) - 1 for b in birth if b >= 1})
    return {"paths": paths, "n_gas": n_gas_k, "n_sinks": n_sinks_k,
            "n_accreted": int((~r_member).sum()), "n_members": int(r_member.sum()),
            "formation_snapshots": formation, "seconds": time.perf_counter() - t_start}


def needed_bytes(stage, info):
    """Bytes of one snapshot's needed gas columns for ``stage`` (0 if none)."""
    which, cols = STAGE_READS[stage]
    per = sum(COLUMN_BYTES[c] for c in cols)
    n = info["n_gas"]
    ks = {"first": [0], "last": [len(n) - 1], "all": list(range(len(n))),
          "formation": info["formation_snapshots"] or [0]}[which]
    return per * max(n[k] for k in ks)


def gas_bytes_all_columns(info):
    """Bytes of every gas column of the largest snapshot."""
    return sum(COLUMN_BYTES.values()) * max(info["n_gas"])


# ---------------------------------------------------------------- child runs
def _child_main(argv):
    """In a fresh process: import, reset the peak RSS, run the stages, report JSON."""
    p = argparse.ArgumentParser()
    p.add_argument("--series", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--stages", required=True)
    p.add_argument("--warmup", default="")
    p.add_argument("--per-stage", action="store_true")
    p.add_argument("--set", action="append", default=[])
    a = p.parse_args(argv)
    import gc
    import resource
    # everything the stages import lazily, so that the baseline holds it
    import scipy.optimize  # noqa: F401
    import scipy.spatial  # noqa: F401
    import clustertrace.finder  # noqa: F401
    import clustertrace.maps  # noqa: F401
    import clustertrace.potentials  # noqa: F401
    import clustertrace.properties  # noqa: F401
    import clustertrace.reconstruct  # noqa: F401
    import clustertrace.reservoirs  # noqa: F401
    import clustertrace.timescales  # noqa: F401
    import clustertrace.tracing  # noqa: F401
    import workflows.series_view  # noqa: F401
    import workflows.tables  # noqa: F401
    from workflows.config import load_config
    from workflows.pipeline import Pipeline
    cfg = load_config(overrides=a.set)
    stages = tuple(a.stages.split(","))
    if a.warmup:
        # a tiny run first: every lazy import and cache is in the baseline
        Pipeline(os.path.join(a.warmup, "series"), os.path.join(a.warmup, "out"), cfg,
                 progress=False).run(stages, export=False)
    gc.collect()
    reset = reset_peak_rss()
    base = _proc_status_kb("VmRSS") if reset else _proc_status_kb("VmHWM")
    t0 = time.perf_counter()
    pipe = Pipeline(a.series, a.out, cfg, progress=False)
    per_stage = {}
    if a.per_stage and reset:
        # one stage after the other in this process, the peak reset before each:
        # what each stage adds to what the earlier ones left (the loaded history)
        for st in stages:
            reset_peak_rss()
            b, t1 = _proc_status_kb("VmRSS"), time.perf_counter()
            # the stages only: the open-format export of the tables
            # (workflows.export, after the last stage) is not a stage
            res = pipe.run((st,), export=False)
            per_stage[st] = {"baseline_kb": b, "peak_kb": _proc_status_kb("VmHWM"),
                             "seconds": time.perf_counter() - t1,
                             "computed": res.computed.get(st, 0)}
        peak = max(v["peak_kb"] for v in per_stage.values())
    else:
        res = pipe.run(stages, export=False)
        peak = _proc_status_kb("VmHWM")
    sec = time.perf_counter() - t0
    maxrss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print("BENCH_MEMORY " + json.dumps({"baseline_kb": base, "peak_kb": peak,
                                        "ru_maxrss_kb": maxrss, "seconds": sec,
                                        "hwm_reset": reset, "computed": res.computed,
                                        "per_stage": per_stage}),
          flush=True)


def _proc_status_kb(field):
    """A ``/proc/self/status`` memory field (VmRSS, VmHWM) in kB."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise KeyError(field)


def reset_peak_rss():
    """Reset this process's peak RSS (Linux >= 4.0: ``/proc/self/clear_refs`` = 5).

    Afterwards VmHWM (and ``ru_maxrss``, unless the process inherited a larger
    one, see `run_child`) restarts from the current resident set, so the
    baseline is what the interpreter holds now, not the transient peak of the
    imports.  Returns False where the reset is unavailable (the baseline is then
    the peak so far, and increases over it are lower bounds).
    """
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def run_child(series, out, stages, *, overrides=(), warmup=None, per_stage=False,
              timeout=None, env=None):
    """Run ``stages`` in a fresh single-threaded child process.

    Returns
    -------
    dict
        ``baseline_kb`` (child's resident set after the imports and any warm-up,
        when its peak was reset: `reset_peak_rss`; ``hwm_reset`` says whether),
        ``peak_kb`` (its VmHWM at the end), ``ru_maxrss_kb`` and
        ``wait4_maxrss_kb`` (``getrusage`` in the child, ``os.wait4`` in the
        parent: bounded below by the parent's resident set at the fork),
        ``seconds`` (wall time of the stages), ``computed``; with
        ``per_stage``, ``per_stage``: for each stage, run one after the other
        in the child with its peak reset before each, ``baseline_kb`` (resident
        set when the stage starts), ``peak_kb``, ``seconds``.  ``warmup``: a
        folder with a tiny ``series`` the child runs the stages on first, so
        that lazy imports and first-call caches are in the baseline.  ``env``
        adds environment variables of the child (e.g. ``MALLOC_MMAP_THRESHOLD_``).
    """
    cmd = [sys.executable, os.path.abspath(__file__), "--child", "--series", str(series),
           "--out", str(out), "--stages", ",".join(stages)]
    if warmup:
        cmd += ["--warmup", str(warmup)]
    if per_stage:
        cmd += ["--per-stage"]
    for o in overrides:
        cmd += ["--set", o]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               MKL_NUM_THREADS="1", PYTHONPATH=ROOT + os.pathsep +
               os.environ.get("PYTHONPATH", ""), **(env or {}))
    import tempfile
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, env=env, text=True)
        t0 = time.monotonic()
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if timeout is not None and time.monotonic() - t0 > timeout:
                proc.kill()
                os.wait4(proc.pid, 0)
                raise TimeoutError(f"stages {stages}: no result after {timeout} s")
            time.sleep(0.05)
        proc.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        stdout, stderr = fo.read(), fe.read()
    if proc.returncode != 0:
        raise RuntimeError(f"stages {stages} failed (exit {proc.returncode}):\n{stderr}")
    line = [ln for ln in stdout.splitlines() if ln.startswith("BENCH_MEMORY ")][-1]
    rec = json.loads(line.split(" ", 1)[1])
    rec["wait4_maxrss_kb"] = usage.ru_maxrss
    rec["elapsed_child"] = time.monotonic() - t0
    return rec


# ----------------------------------------------------------------------- main
def machine_info():
    sys.path.insert(0, HERE)
    from bench_direct_gravity import machine_info as mi
    info = mi()
    try:
        with open("/proc/meminfo") as fh:
            info["mem_total_gb"] = round(int(fh.readline().split()[1]) / 2**20, 1)
    except OSError:
        pass
    return info


def _row(stage, rec, need):
    peak, base = rec["peak_kb"] * 1024, rec["baseline_kb"] * 1024
    return {"stage": stage, "needed_bytes": need, "peak_rss_bytes": peak,
            "baseline_rss_bytes": base, "increase_bytes": peak - base,
            "ratio_peak": peak / need if need else None,
            "ratio_increase": (peak - base) / need if need else None,
            "seconds": rec["seconds"], "hwm_reset": rec["hwm_reset"],
            "ru_maxrss_bytes": rec["ru_maxrss_kb"] * 1024,
            "wait4_maxrss_bytes": rec["wait4_maxrss_kb"] * 1024}


def write_series_child(folder, n, **kwargs):
    """`write_memory_series` in a child process (keeps this process small)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--write-series", str(folder),
           str(int(n)), json.dumps(kwargs)]
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=float, default=1e7, help="gas particles (default 1e7)")
    p.add_argument("--snapshots", type=int, default=4)
    p.add_argument("--sinks", type=int, default=300)
    p.add_argument("--clusters", type=int, default=6)
    p.add_argument("--acc-frac", type=float, default=0.02,
                   help="fraction of the gas accreted per interval")
    p.add_argument("--folder", default="/tmp/mem1e7", help="where the big files go")
    p.add_argument("--stages", default=",".join(STAGES))
    p.add_argument("--whole", action="store_true",
                   help="also run every stage in one process on a fresh cache")
    p.add_argument("--keep", action="store_true", help="keep the series and caches")
    p.add_argument("--set", action="append", default=[],
                   help="pipeline configuration override, as `clustertrace trace --set`")
    p.add_argument("--out", default=os.path.join(HERE, "results", "memory.json"))
    a = p.parse_args(argv)
    n = int(a.n)
    work = os.path.join(a.folder, f"n{n}")
    if os.path.exists(work):
        shutil.rmtree(work)
    series = os.path.join(work, "series")
    print(f"writing {a.snapshots} snapshots of {n:,} gas particles into {series} ...",
          flush=True)
    rows, whole = [], None
    try:
        info = write_series_child(series, n, n_snapshots=a.snapshots, n_sinks=a.sinks,
                                  n_clusters=a.clusters, acc_frac=a.acc_frac)
        disk = sum(os.path.getsize(x) for x in info["paths"])
        print(f"  {info['seconds']:.1f} s, {disk / 1e9:.2f} GB on disk; gas per snapshot "
              f"{info['n_gas']}; sinks {info['n_sinks']}; {info['n_accreted']:,} accreted",
              flush=True)
        out = os.path.join(work, "out")
        for st in a.stages.split(","):
            rec = run_child(series, out, (st,), overrides=a.set)
            if not rec["computed"].get(st):
                raise RuntimeError(f"stage {st} did not compute in its child")
            row = _row(st, rec, needed_bytes(st, info))
            row["reads"] = list(STAGE_READS[st][1])
            rows.append(row)
            print(f"  {st:<20} peak {row['peak_rss_bytes'] / 2**20:8.0f} MiB "
                  f"(+{row['increase_bytes'] / 2**20:6.0f})  {rec['seconds']:7.1f} s",
                  flush=True)
        if a.whole:
            rec = run_child(series, os.path.join(work, "out_whole"), STAGES, overrides=a.set)
            whole = _row("all (one process)", rec,
                         max(needed_bytes(s, info) for s in STAGES))
            print(f"  {'all (one process)':<20} peak {whole['peak_rss_bytes'] / 2**20:8.0f}"
                  f" MiB (+{whole['increase_bytes'] / 2**20:6.0f})  {rec['seconds']:7.1f} s",
                  flush=True)
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)
    entry = {"n_gas": n, "n_snapshots": a.snapshots, "n_sinks": a.sinks,
             "n_clusters": a.clusters, "acc_frac": a.acc_frac,
             "series": {k: v for k, v in info.items() if k != "paths"},
             "disk_bytes": disk, "all_gas_columns_bytes": gas_bytes_all_columns(info),
             "overrides": a.set, "stages": rows, "whole": whole, "machine": machine_info()}
    res = {"benchmark": "memory", "runs": {}}
    if os.path.exists(a.out):
        with open(a.out) as fh:
            res = json.load(fh)
    res["runs"][str(n)] = entry
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=2)
    print_table(entry)
    print(f"wrote {a.out}")


def print_table(entry):
    """Stage, needed columns, peak RSS, increase over baseline, ratios, wall time."""
    print(f"\nN = {entry['n_gas']:,} gas, {entry['n_snapshots']} snapshots, "
          f"{entry['n_sinks']} sinks; one snapshot's gas columns "
          f"{entry['all_gas_columns_bytes'] / 2**20:.0f} MiB")
    print(f"{'stage':<20} {'need MiB':>9} {'peak MiB':>8} {'+base':>8} "
          f"{'peak/need':>9} {'incr/need':>9} {'wall s':>7}")
    for r in entry["stages"] + ([entry["whole"]] if entry.get("whole") else []):
        f = (lambda x: f"{x:9.2f}" if x is not None else f"{'-':>9}")
        print(f"{r['stage']:<20} {r['needed_bytes'] / 2**20:9.0f} "
              f"{r['peak_rss_bytes'] / 2**20:8.0f} {r['increase_bytes'] / 2**20:8.0f} "
              f"{f(r['ratio_peak'])} {f(r['ratio_increase'])} {r['seconds']:7.1f}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        _child_main(sys.argv[2:])
    elif len(sys.argv) > 1 and sys.argv[1] == "--write-series":
        print(json.dumps(write_memory_series(sys.argv[2], int(sys.argv[3]),
                                             **json.loads(sys.argv[4]))))
    else:
        main()
