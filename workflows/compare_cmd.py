"""``clustertrace compare``: two or more runs of one problem, side by side.

``clustertrace compare RUN RUN [RUN ...] --out DIR [--label NAME ...]
[--t-ff MYR] [--at T,T,...] [--phi-bg CGS] [--reference LABEL] [--quiet]``

Each RUN is any readable series (a folder, a glob; ours or another code's).
For every run it measures what a comparison of chaotic star-forming runs can
rest on (docs/validation-phantom.md): the number of sinks and the mass in
them against time (`clustertrace.sink_growth`; from Phantom's ``.sink``
files next to the dumps as well, at their higher cadence), the first sink's
time, the final sink mass function, and the clusters the tracer finds
(`clustertrace.tracing.trace`, one Φ_bg for all runs, and one cadence: each
run is traced at the coarsest run's snapshot spacing, `trace_steps`).  It writes, each
atomically:

* ``DIR/summary.ecsv``: one row per run (the numbers of the closing notes);
* ``DIR/growth_<label>.ecsv`` (and ``growth_<label>_sinkfile.ecsv``);
* ``DIR/mass_function.ecsv``: final sink masses per bin, every run;
* ``DIR/clusters_<label>.ecsv``: the traced clusters' tracks;
* ``DIR/comparison.png``: the figure (`figures.validation.run_comparison`).

Times are given in free-fall times when ``--t-ff`` is given.
"""
from __future__ import annotations

import glob
import os
import re

#: Mass fractions in sinks whose times ``summary.ecsv`` gives (``t_f0.1``, ...)
FRACTIONS = (0.1, 0.25, 0.4)
#: Mass-function bin edges [Msun]: 0.01 to 100 Msun, five bins per dex.
MF_EDGES = tuple(10.0 ** (k / 5.0 - 2.0) for k in range(21))


def add_parser(sub):
    """Add the ``compare`` sub-command to an argparse sub-parser set."""
    p = sub.add_parser("compare", help="compare runs of one problem (sinks against time, "
                                       "mass function, clusters)")
    p.add_argument("runs", nargs="+", help="two or more series (folders or globs)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--label", action="append", default=[],
                   help="a name per run, in order (default: the folder names)")
    p.add_argument("--t-ff", type=float, default=None, dest="t_ff", metavar="MYR",
                   help="free-fall time [Myr]: times are reported in units of it")
    p.add_argument("--at", default="1.5,2", metavar="T,T",
                   help="times at which sinks and sink mass are tabulated, in t_ff with "
                        "--t-ff, else in Myr (default 1.5,2)")
    p.add_argument("--phi-bg", type=float, default=-3e10, dest="phi_bg", metavar="CGS",
                   help="the finder's background potential [cm^2 s^-2] for every run "
                        "(default -3e10, the value used for the shared Phantom run)")
    p.add_argument("--reference", default=None, metavar="LABEL",
                   help="the run drawn in black in the figure (e.g. the established code's)")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=run)
    return p


def _labels(args):
    if args.label and len(args.label) != len(args.runs):
        from clustertrace.core.errors import ClustertraceError
        raise ClustertraceError(f"--label: give one per run ({len(args.runs)}), "
                                f"got {len(args.label)}")
    if args.label:
        return list(args.label)
    names = [os.path.basename(os.path.normpath(r)) or r for r in args.runs]
    return [re.sub(r"[^A-Za-z0-9_.-]+", "_", n) for n in names]


def _sinkfiles(run):
    folder = run if os.path.isdir(run) else os.path.dirname(run)
    return sorted(glob.glob(os.path.join(folder, "*.sink")))


def trace_steps(series_times):
    """Every how many snapshots each run is traced, for one common cadence.

    The tracer counts a cluster's absence in snapshots (``gap``), so runs
    written at different cadences are traced at the coarsest one: run k
    every ``round(dt_max / dt_k)``-th snapshot, counted back from its last
    (dt: the median spacing of its snapshot times).

    Parameters
    ----------
    series_times : sequence of array_like
        Each run's snapshot times [Myr].

    Returns
    -------
    list of int
    """
    import numpy as np
    dts = [float(np.median(np.diff(t))) if len(t) > 1 else 0.0 for t in series_times]
    coarse = max(dts)
    return [max(1, int(round(coarse / dt))) if dt > 0 else 1 for dt in dts]


def measure_run(path, *, phi_bg, label, t_ff=None, at=(1.5, 2.0), progress=None,
                trace_step=1, series=None):
    """Everything `compare` reports about one run.

    Parameters
    ----------
    path : str
        A series (folder or glob) that `clustertrace.io.open_series` reads.
    phi_bg : float
        The finder's background potential [cm^2 s^-2].
    label : str
        The run's name in the tables.
    t_ff : float, optional
        Free-fall time [Myr]; ``at`` is in units of it when given.
    at : sequence of float
        Times of the tabulated sinks and sink mass (t_ff or Myr).
    progress : callable, optional
        Called with a message at each step.
    trace_step : int
        Trace every ``trace_step``-th snapshot, counted back from the last
        (`trace_steps`); sinks against time use every snapshot.
    series : clustertrace.core.snapshot.SnapshotSeries, optional
        ``path`` already opened (default: opened here).

    Returns
    -------
    dict
        ``summary`` (one row, dict), ``growth`` (DataFrame), ``growth_sinkfile``
        (DataFrame or None), ``final_masses`` (ndarray [Msun]), ``trace``
        (`clustertrace.tracing.TraceResult`).
    """
    from clustertrace.io import open_series
    from clustertrace.io.phantom_sinkfile import read_phantom_sinkfile
    from clustertrace.sink_growth import first_sink, growth_at, growth_from_series, \
        growth_from_tracks, time_to_fraction
    from clustertrace.sink_identity import merged_mask
    from clustertrace.tracing import trace
    import numpy as np

    say = progress or (lambda msg: None)
    series = open_series(path) if series is None else series
    say(f"{label}: {len(series)} snapshots, sinks against time")
    growth = growth_from_series(series)
    files = _sinkfiles(path)
    fine = (growth_from_tracks(read_phantom_sinkfile(files, dump=series.paths[0]),
                               growth.attrs["m_total"]) if files else None)
    scale = t_ff if t_ff else 1.0
    best = fine if fine is not None else growth
    t_before, t_first = first_sink(growth)
    row = {"run": label, "n_snapshots": len(series), "t_end": float(series.times[-1]) / scale,
           "m_total": growth.attrs["m_total"],
           "t_first_before": t_before / scale, "t_first_after": t_first / scale,
           "t_first_sinkfile": first_sink(fine)[1] / scale if fine is not None else np.nan}
    at_rows = growth_at(best, np.asarray(at, float) * scale)
    for t, r in zip(at, at_rows.itertuples()):
        row[f"n_sinks@{t:g}"] = r.n_sinks
        row[f"f_sinks@{t:g}"] = r.f_sinks
    for f in FRACTIONS:
        row[f"t_f{f:g}"] = time_to_fraction(best, f) / scale
    last = series[len(series) - 1]
    s = last.sinks
    masses = (np.asarray(s["mass"], float)[~merged_mask(s)] if s.n else np.zeros(0))
    row.update({"n_sinks_end": int(len(masses)), "f_sinks_end": float(masses.sum()) /
                growth.attrs["m_total"],
                "m_sink_median": float(np.median(masses)) if len(masses) else np.nan,
                "m_sink_max": float(masses.max()) if len(masses) else np.nan})
    say(f"{label}: tracing the clusters (phi_bg = {phi_bg:g} cm^2 s^-2)")
    picked = list(range(len(series) - 1, -1, -trace_step))[::-1]
    row["trace_step"] = trace_step
    res = trace([series[k] for k in picked], phi_bg=phi_bg)
    final = res.labels[-1]
    members = final[final >= 0].value_counts()
    mergers = res.events_of("merger")
    row.update({"clusters_traced": int(res.tracks["cluster"].nunique()),
                "clusters_end": int(len(members)),
                "largest_cluster_sinks": int(members.max()) if len(members) else 0,
                "sinks_in_clusters_end": int(members.sum()),
                "mergers": int(len(mergers)),
                "major_mergers": int(mergers["major"].astype(bool).sum()) if len(mergers) else 0,
                "first_merger": (float(mergers["time"].min()) / scale if len(mergers)
                                 else np.nan)})
    return {"summary": row, "growth": growth, "growth_sinkfile": fine,
            "final_masses": masses, "trace": res}


def run(args) -> int:
    """Run ``clustertrace compare``; returns the exit status."""
    import numpy as np
    import pandas as pd
    from clustertrace.core.errors import ClustertraceError
    from figures.style import save_figure
    from figures.validation import run_comparison

    from .export import write_ecsv

    if len(args.runs) < 2:
        raise ClustertraceError("compare: give at least two runs")
    labels = _labels(args)
    try:
        at = tuple(float(x) for x in args.at.split(",") if x.strip())
    except ValueError:
        raise ClustertraceError(f"--at: expected comma-separated times, got {args.at!r}") \
            from None
    say = (lambda msg: None) if args.quiet else (lambda msg: print(f"compare: {msg}",
                                                                    flush=True))
    os.makedirs(args.out, exist_ok=True)
    from clustertrace.io import open_series
    opened = [open_series(p) for p in args.runs]
    steps = trace_steps([s.times for s in opened])
    results = {}
    for path, series, label, step in zip(args.runs, opened, labels, steps):
        r = measure_run(path, phi_bg=args.phi_bg, label=label, t_ff=args.t_ff, at=at,
                        progress=say, trace_step=step, series=series)
        results[label] = r
        write_ecsv(r["growth"], os.path.join(args.out, f"growth_{label}.ecsv"))
        if r["growth_sinkfile"] is not None:
            write_ecsv(r["growth_sinkfile"],
                       os.path.join(args.out, f"growth_{label}_sinkfile.ecsv"))
        tracks = r["trace"].tracks.copy()
        tracks.attrs["units"] = {"time": "Myr", "mass": "solMass"}
        write_ecsv(tracks, os.path.join(args.out, f"clusters_{label}.ecsv"))
    summary = pd.DataFrame([r["summary"] for r in results.values()])
    summary.attrs["units"] = {}
    summary.attrs["time_unit"] = "t_ff" if args.t_ff else "Myr"
    summary.attrs["t_ff_myr"] = args.t_ff
    summary.attrs["phi_bg_cgs"] = args.phi_bg
    write_ecsv(summary, os.path.join(args.out, "summary.ecsv"))
    edges = np.asarray(MF_EDGES)
    mf = pd.DataFrame({"m_lo": edges[:-1], "m_hi": edges[1:]})
    from clustertrace.sink_growth import mass_function
    for label, r in results.items():
        mf[label] = mass_function(r["final_masses"], edges)
    mf.attrs["units"] = {"m_lo": "solMass", "m_hi": "solMass"}
    write_ecsv(mf, os.path.join(args.out, "mass_function.ecsv"))
    fig = run_comparison({k: {"growth": r["growth"], "growth_sinkfile": r["growth_sinkfile"],
                              "final_masses": r["final_masses"], "tracks": r["trace"].tracks,
                              "events": r["trace"].events}
                          for k, r in results.items()}, t_ff=args.t_ff,
                         reference=args.reference)
    save_figure(fig, os.path.join(args.out, "comparison.png"),
                {"figure": "run comparison", "runs": dict(zip(labels, args.runs)),
                 "t_ff_myr": args.t_ff, "phi_bg_cgs": args.phi_bg})
    with pd.option_context("display.width", 200, "display.max_columns", 40):
        print(summary.set_index("run").T.to_string(float_format=lambda v: f"{v:.4g}"))
    print(f"compare: tables and comparison.png in {args.out}")
    return 0
