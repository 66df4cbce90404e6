"""``clustertrace trace`` and ``clustertrace figures`` (registered by `workflows.cli`).

``clustertrace trace SNAPSHOTS --out DIR [--config FILE] [--set section.key=value ...]
[--format NAME] [--scheduler serial|local|ADDRESS] [--workers N] [--quiet]``
    Runs every pipeline stage on any readable series (a folder, a glob or
    files; ours or another code's), then draws the figures into
    ``DIR/figures`` with an ``index.html`` gallery, and prints a summary.

``clustertrace figures DIR``
    Redraws the figures from the stage outputs stored in ``DIR`` (by a
    previous ``trace``), recomputing nothing.
"""
from __future__ import annotations

import os
import resource
import time


def add_parsers(sub):
    """Add the ``trace`` and ``figures`` sub-commands to an argparse sub-parser set."""
    pt = sub.add_parser("trace", help="run the pipeline on a snapshot series and draw "
                                      "the figures")
    pt.add_argument("snapshots", nargs="+",
                    help="a folder, a glob pattern or snapshot files")
    pt.add_argument("--out", required=True, help="output folder (cache, tables, figures)")
    pt.add_argument("--config", default=None, help="TOML configuration file")
    pt.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="SECTION.KEY=VALUE", help="override one configuration key "
                                                      "(repeatable)")
    pt.add_argument("--format", default=None, help="snapshot format (default: detect)")
    pt.add_argument("--scheduler", default=None,
                    help="serial, local (dask LocalCluster) or a dask scheduler address")
    pt.add_argument("--workers", type=int, default=None,
                    help="local dask workers (0 = one per core)")
    pt.add_argument("--quiet", action="store_true", help="no progress bars")
    pt.add_argument("--skip-damaged", action="store_true",
                    help="leave unreadable snapshots out of the series (listed in the "
                         "summary and run.json) instead of stopping (= --set "
                         "run.skip_damaged=true)")
    pt.set_defaults(func=cmd_trace)
    pf = sub.add_parser("figures", help="redraw the figures from a trace output folder")
    pf.add_argument("out", help="the --out folder of a previous `clustertrace trace`")
    pf.add_argument("--quiet", action="store_true", help="no progress bar")
    pf.set_defaults(func=cmd_figures)


def _config(args):
    from .config import load_config
    overrides = list(args.overrides)
    if args.format is not None:
        overrides.append(f'run.format="{args.format}"')
    if args.scheduler is not None:
        overrides.append(f'run.scheduler="{args.scheduler}"')
    if args.workers is not None:
        overrides.append(f"run.workers={args.workers}")
    if getattr(args, "skip_damaged", False):
        overrides.append("run.skip_damaged=true")
    return load_config(args.config, overrides)


def _source(snapshots):
    return snapshots[0] if len(snapshots) == 1 else list(snapshots)


def peak_memory_mb():
    """Peak resident memory of this process and its finished children [MB] (Linux)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, kids) / 1024.0


def summary_lines(result, figs, seconds):
    """The end-of-run summary (list of lines)."""
    k = figs["key_numbers"]
    comp = {s: n for s, n in result.computed.items() if s != "seconds"}
    recomputed = sum(int(v) for v in comp.values())
    lines = [f"[trace] {k['snapshots']} snapshots, t = {k['time span [Myr]']} Myr; "
             f"accretion history: {k.get('accretion history', '-')}",
             f"[trace] sinks at the end: {k['sinks at the end']} "
             f"({k['sink mass at the end [Msun]']} Msun)",
             f"[trace] clusters found: {k['traced clusters']} traced, "
             f"{k.get('clusters at the end', 0)} at the end; "
             f"mergers (major / minor): {k['mergers (major / minor)']}; "
             f"gaps bridged: {k.get('cluster gaps bridged', 0)}; "
             f"sink transfers: {k.get('sink transfers between clusters', 0)}"]
    lines += [f"[trace] {name}: {text}" for name, text in k.items()
              if name.startswith("warning")]
    if result.skipped:
        lines.append(f"[trace] warning: {len(result.skipped)} damaged snapshot(s) left "
                     "out of the series (run.skip_damaged):")
        lines += [f"    {os.path.basename(e['file'])}: {e['reason']}" for e in result.skipped]
    if "most massive final cluster: sink mass [Msun]" in k:
        lines.append(f"[trace] most massive final cluster: "
                     f"{k['most massive final cluster: sink mass [Msun]']} Msun in "
                     f"{k['most massive final cluster: members']} sinks")
    if "associations flagged" in k:
        shown = next((v for n, v in k.items() if "chapter 7" in n), "-")
        lines.append(f"[trace] associations flagged: {k['associations flagged']}; "
                     f"chapter 7 shows {shown}")
    lines.append(f"[trace] stages computed: {comp} ({recomputed} recomputed)")
    lines.append(f"[trace] figures: {len(figs['figures'])} drawn, "
                 f"{len(figs['skipped'])} skipped")
    for e in figs["skipped"]:
        lines.append(f"    Fig. {e['number']} skipped: {e['reason']}")
    lines.append(f"[trace] gallery: {os.path.abspath(figs['gallery'])}")
    lines.append(f"[trace] {seconds:.1f} s, peak memory {peak_memory_mb():.0f} MB")
    return lines


def cmd_trace(args):
    """Run the pipeline and the figures; print the summary.  Returns 0."""
    from .figures_stage import draw_figures
    from .pipeline import Pipeline
    t0 = time.perf_counter()
    cfg = _config(args)
    res = Pipeline(_source(args.snapshots), args.out, cfg,
                   progress=not args.quiet).run()
    figs = draw_figures(res, progress=not args.quiet)
    for line in summary_lines(res, figs, time.perf_counter() - t0):
        print(line)
    return 0


def cmd_figures(args):
    """Redraw the figures of a previous run from its stored tables.  Returns 0."""
    from .figures_stage import draw_figures
    from .pipeline import PipelineResult
    t0 = time.perf_counter()
    res = PipelineResult.from_dir(args.out)
    figs = draw_figures(res, progress=not args.quiet)
    print(f"[figures] {len(figs['figures'])} drawn, {len(figs['skipped'])} skipped "
          f"from the stored tables of {os.path.abspath(args.out)}")
    for e in figs["skipped"]:
        print(f"    Fig. {e['number']} skipped: {e['reason']}")
    print(f"[figures] gallery: {os.path.abspath(figs['gallery'])} "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0
