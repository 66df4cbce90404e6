"""The ``clustertrace`` command line.

Sub-commands:

``info PATH [--history]``
    What a snapshot file or a series (folder, glob) holds; with ``--history``
    also its accretion history (exact, or reconstructed with the fraction of
    the sinks' mass growth assigned).
``demo [--out DIR]``
    The main job, end to end on the embedded problem (see README).
``trace SNAPSHOTS --out DIR [...]``, ``figures DIR``
    The pipeline and figures on any series; redraw figures (`workflows.trace_cmd`).
``simulate PROBLEM --out DIR [--set key=value ...] [--restart SNAP | --resume]``
    Run the reference solver and write a snapshot series (`workflows.simulate_cmd`);
    ``simulate --from SNAPSHOT --out DIR`` starts from another code's snapshot.
``compare RUN RUN [...] --out DIR [--t-ff MYR]``
    Runs of one problem side by side: sinks and sink mass against time, the
    sink mass function, the traced clusters (`workflows.compare_cmd`).
"""
from __future__ import annotations

import argparse
import errno
import os
import sys
import time


def _cmd_info(args):
    from clustertrace import open_series, open_snapshot
    from clustertrace.core.snapshot import ParticleSet, Snapshot
    from clustertrace.summary import describe_series, describe_snapshot
    path = args.path
    if os.path.isfile(path):
        print(describe_snapshot(open_snapshot(path, format=args.format)))
        return 0
    series = open_series(path, format=args.format, skip_damaged=args.skip_damaged)

    class Rows:
        """The series as `describe_series` reads it.  The first snapshot is
        opened (its columns and units are shown); a row needs only time and
        counts, which open_series has read (``series.entries``), so a file is
        opened again only when they are unknown or it has event logs (whose
        counts the row shows)."""
        paths, times, skipped = series.paths, series.times, series.skipped

        def __len__(self):
            return len(series)

        def __getitem__(self, i):
            e = series.entries[i]
            if i == 0 or e.has_events is not False or e.n_gas is None or e.n_sinks is None:
                return series[i]
            return Snapshot(e.time, ParticleSet("gas", e.n_gas, source=e.path),
                            ParticleSet("sinks", e.n_sinks, source=e.path),
                            path=e.path, format=e.format)

    print(describe_series(Rows()))
    if args.history:
        print(_history_summary(series, args.sink_tracks))
    return 0


def _history_summary(series, sink_tracks="auto"):
    """Lines on the accretion history of a series (``info --history``): exact from
    the event logs, or reconstructed as ``clustertrace trace`` does (the
    configuration's [history] defaults, ``*.sink`` files next to the dumps),
    with the fraction of the sinks' mass growth assigned to gas particles and a
    warning of `clustertrace.reconstruct.assigned_warning`."""
    import glob
    from clustertrace.reconstruct import assigned_warning, reconstruct
    if len(series) and series.events() is not None:
        return "accretion history: exact (event logs in every snapshot)"
    first = series[0] if len(series) else None
    reason = ("a reconstructed history needs at least two snapshots" if len(series) < 2
              else "the series has no gas" if not len(first.gas)
              else "gas has no particle ids" if "id" not in first.gas else "")
    if reason:
        return f"accretion history: none ({reason})"
    from workflows.config import load_config
    hcfg = load_config(None, [])["history"]
    files = []
    if sink_tracks == "auto":
        files = sorted(glob.glob(os.path.join(os.path.dirname(series.paths[0]), "*.sink")))
    elif sink_tracks:
        files = sorted(glob.glob(sink_tracks))
    tracks, note = None, "none"
    if files:
        from clustertrace.core.errors import ClustertraceError
        from clustertrace.io.phantom_sinkfile import read_phantom_sinkfile
        try:
            tracks = read_phantom_sinkfile(files)
            note = ", ".join(os.path.basename(f) for f in files)
        except ClustertraceError as exc:
            note = f"not used: {exc}"
    t0 = time.perf_counter()
    rec = reconstruct(series, tol=hcfg["tol"], pos_tol=hcfg["pos_tol"],
                      nsamp=int(hcfg["nsamp"]), sink_tracks=tracks,
                      vanished_path=hcfg["vanished_path"])
    a = rec.accretion
    frac = rec.assigned_fraction()
    lines = [f"accretion history: reconstructed from {len(series)} snapshots in "
             f"{time.perf_counter() - t0:.1f} s (sink time series: {note})",
             f"  accreted gas particles: {len(a)} ({int((a['sink_id'] < 0).sum())} "
             f"unassigned), {len(rec.formation)} sinks, {len(rec.mergers)} sink mergers",
             "  sinks' mass growth assigned to gas particles: "
             + ("- (no sink grew)" if frac is None else f"{100 * frac:.2f} %")]
    warning = assigned_warning(frac)
    if warning:
        lines.append(f"warning: {warning}")
    return "\n".join(lines)


def _cmd_demo(args):
    from workflows.config import load_config
    from workflows.demo import run_demo
    cfg = load_config(args.config, args.set)
    return run_demo(args.out, quick=args.quick, t_end=args.t_end, config=cfg,
                    progress=not args.quiet,
                    phi_bg_from_run=not cfg.is_set("finder.phi_bg"), run=args.run)


def build_parser():
    p = argparse.ArgumentParser(prog="clustertrace",
                                description="Star-cluster formation analysis of "
                                            "SPH snapshot series.")
    sub = p.add_subparsers(dest="command", required=True)
    pi = sub.add_parser("info", help="describe a snapshot or a series")
    pi.add_argument("path", help="a snapshot file, a folder or a glob pattern")
    pi.add_argument("--format", default=None, help="format name (default: detect)")
    pi.add_argument("--skip-damaged", action="store_true",
                    help="list unreadable snapshots of the series instead of stopping")
    pi.add_argument("--history", action="store_true",
                    help="also the accretion history of a series: exact (event logs) or "
                         "reconstructed as `trace` does, with the fraction of the sinks' "
                         "mass growth assigned (a warning below 95 %%)")
    pi.add_argument("--sink-tracks", default="auto", metavar="GLOB",
                    help="with --history: sink time series (Phantom .sink files) for the "
                         "reconstruction: 'auto' (*.sink next to the dumps, default), '' "
                         "(none) or a glob")
    pi.set_defaults(func=_cmd_info)
    pd_ = sub.add_parser("demo", help="run the main job end to end")
    pd_.add_argument("--out", default="out", help="output folder (default: out)")
    pd_.add_argument("--quick", action="store_true", help="a smaller, faster run")
    pd_.add_argument("--run", choices=("full", "faded", "cloud", "quick"), default=None,
                     help="which run: full (default: the thesis region's mean density, "
                          "2e5 particles to 4.5 Myr, about 45 minutes on 2 cores), faded "
                          "(the same with faces that fade out, so that clusters form "
                          "inside; about 75 minutes), cloud (the earlier default, 56,000 "
                          "particles to 1.7 Myr, about 6 minutes) or quick (= --quick)")
    pd_.add_argument("--t-end", type=float, default=None,
                     help="solver end time in Myr (default 4.5; 1.7 for cloud, 1.5 with --quick); a "
                          "rerun with a later time resumes the run")
    pd_.add_argument("--config", default=None, help="pipeline configuration (TOML)")
    pd_.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                     help="override a pipeline setting (repeatable)")
    pd_.add_argument("--quiet", action="store_true", help="no progress bars")
    pd_.set_defaults(func=_cmd_demo)
    from workflows.trace_cmd import add_parsers as add_trace_parsers
    add_trace_parsers(sub)
    from workflows.compare_cmd import add_parser as add_compare_parser
    add_compare_parser(sub)
    from workflows import simulate_cmd
    ps = sub.add_parser("simulate", help="run the reference solver on a problem")
    simulate_cmd.add_arguments(ps).set_defaults(func=simulate_cmd.run)
    return p


#: errno values of a write that failed for lack of room (disk full, file
#: size limit, quota): reported in one line, like bad input
_NO_ROOM = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT}


def main(argv=None):
    """Entry point of the ``clustertrace`` console command.

    Bad input (`ClustertraceError`) and a write that finds no room (disk
    full, ``EFBIG``, quota) print one line and return 2; Ctrl-C prints one
    line and returns 130.  Results finished before either are kept (written
    atomically, docs/pipeline.md "Faults"): rerunning ``trace`` resumes.
    """
    from clustertrace.core.errors import ClustertraceError
    args = build_parser().parse_args(argv)
    out = getattr(args, "out", None)
    kept = ""
    if args.command == "trace":
        kept = (f"; the stages finished before it are kept in {out}/cache, and the "
                "same command resumes from them")
    elif args.command == "simulate":
        kept = (f"; the snapshots written before it are kept in {out} "
                "(--resume continues from the last)")
    try:
        return args.func(args)
    except ClustertraceError as exc:
        print(f"clustertrace: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        if exc.errno not in _NO_ROOM:
            raise
        print(f"clustertrace: error: cannot write: {exc}{kept}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"clustertrace: interrupted{kept}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
