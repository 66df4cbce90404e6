"""The analysis pipeline: named stages, each cached on disk by its inputs.

The stages, in order, with what each reads and which configuration keys key
its cache, are the stage table `workflows.registry.STAGES`; what each
computes is in `workflows.stages`; docs/pipeline.md has the table of
outputs.  In short: ``series`` (index of the snapshots), ``history`` (the
accretion history: exact event logs, else reconstructed, else none),
``clusters`` (the finder on every snapshot, one cached task each, in
parallel under dask), ``trace`` (events, tracks, merger tree), then the
chapter 4-7 tables.

A stage's key hashes its name and version, its configuration keys and the
keys of what it reads (for ``clusters``: each file's fingerprint; the history
key holds every file's fingerprint), so a rerun recomputes only what changed.
Results are written into a fresh folder and marked complete by a manifest
written last (`workflows.cache.Store`).  A stage whose inputs do not exist
(e.g. no gas in the series) completes with ``{"skipped": reason}`` in its
manifest and no tables; the figures that need it are skipped with that reason.

After a run, the result is `workflows.result.PipelineResult` (also
``PipelineResult.from_dir(OUT)``), and the tables are exported in open
formats under ``OUT/tables/`` (`workflows.export`).
"""
from __future__ import annotations

import functools
import json
import os
import time

import numpy as np
import pandas as pd

from clustertrace import open_series
from . import registry
from .cache import Store, load_table
from .config import Config, load_config
from .progress import Progress, ProgressSeries
from .result import MissingInput, PipelineResult, RUN_RECORD
from .tasks import on_snapshots, series_call_task

__all__ = ["Pipeline", "PipelineResult", "MissingInput", "Progress", "RUN_RECORD",
           "ALL_STAGES", "TABLE_STAGES"]

ALL_STAGES = registry.ALL_STAGES
TABLE_STAGES = registry.TABLE_STAGES


class Pipeline:
    """Run the stages on one snapshot series.

    Parameters
    ----------
    source : str or sequence of str
        What `clustertrace.open_series` accepts (folder, glob, list).
    out : str
        Output folder; stage results go into ``out/cache``, the exported
        tables into ``out/tables``.
    config : workflows.config.Config or dict, optional
        From `workflows.config.load_config` (defaults if omitted); a dict
        ``{section: {key: value}}`` is read with `Config.from_dict`.
    progress : bool
        Draw progress bars on stderr.

    Notes
    -----
    The stage functions (`workflows.stages`) use the public methods below
    (`view`, `history`, `labels`, ...) and attributes: ``config``,
    ``store``, ``keys`` (stage -> key), ``folders`` (stage -> folder),
    ``computed`` (stage -> number computed), ``memo`` (objects shared within
    a run), ``index`` (the series index), ``cluster_folders``.
    """

    def __init__(self, source, out, config=None, *, progress=True):
        self.source = source
        self.out = os.fspath(out)
        if config is None:
            config = load_config()
        elif not isinstance(config, Config):
            config = Config.from_dict(config)
        self.config = config
        self.store = Store(os.path.join(self.out, "cache"))
        self.progress = progress
        self.keys, self.folders, self.computed = {}, {}, {}
        self.memo = {}
        self.index = None
        self.cluster_folders = []
        self._dask = None

    # -- dask --------------------------------------------------------------
    def client(self):
        """The dask client of this run (created on first use; None for serial)."""
        if self._dask is None:
            self._dask = self._new_client()
        return self._dask

    def _new_client(self):
        sched = self.config.run.scheduler
        if sched == "serial":
            return None
        from dask.distributed import Client, LocalCluster
        if sched == "local":
            n = self.config.run.workers or os.cpu_count() or 1
            cluster = LocalCluster(n_workers=n, threads_per_worker=1,
                                   processes=True, dashboard_address=None)
            return Client(cluster)
        return Client(sched)

    def map_series(self, label, func, *args):
        """``func(series, *args)`` over the view: one call in this process
        (serial), or dask tasks over chunks of snapshots, their tables
        concatenated in snapshot order (identical rows).  Only for functions
        whose rows of a snapshot depend on that snapshot alone (and ``args``),
        such as `reservoir_table`.

        Parameters
        ----------
        label : str
            Progress bar label.
        func : callable
            ``func(series, *args) -> DataFrame``.
        *args
            Passed on (scattered once to the workers).

        Returns
        -------
        DataFrame
        """
        view = self.view()
        n = len(view)
        client = self.client() if n > 1 else None
        if client is None:
            return func(ProgressSeries(view, self.bar(label, n)), *args)
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        chunks = [c for c in np.array_split(np.arange(n), min(n, 4 * workers)) if len(c)]
        calls = [({"indices": c.tolist()}, f"snapshots {c[0]}-{c[-1]}") for c in chunks]
        parts = self.call_each(label, functools.partial(on_snapshots, func=func), args,
                               calls)
        out = pd.concat(parts, ignore_index=True)
        out.attrs = dict(parts[0].attrs)
        return out

    def call_each(self, label, func, shared, calls):
        """``[func(view, *shared, **kw) for kw, note in calls]``: in this process
        (serial) or one dask task per call, results in the order of ``calls``.

        Parameters
        ----------
        label : str
            Progress bar label (``note`` labels each step).
        func : callable
            Called on the series view.
        shared : tuple
            Positional arguments of every call (scattered once to the workers).
        calls : list of (dict, str)
            Keyword arguments and progress note of each call.

        Returns
        -------
        list
            The results, in the order of ``calls``.
        """
        view = self.view()
        bar = self.bar(label, max(len(calls), 1))
        client = self.client() if len(calls) > 1 else None
        out = [None] * len(calls)
        if client is None:
            for j, (kw, note) in enumerate(calls):
                out[j] = func(view, *shared, **kw)
                bar.update(1, note)
        else:
            from dask.distributed import as_completed
            sh = [client.scatter(a, broadcast=True) for a in shared]
            ids = self.sink_id_table()
            futs = {client.submit(series_call_task, self.series_source(),
                                  self.config.run.format,
                                  ids, func, *sh, pure=False, **kw): j
                    for j, (kw, _) in enumerate(calls)}
            for fut in as_completed(futs):
                j = futs[fut]
                out[j] = fut.result()
                bar.update(1, calls[j][1])
        bar.finish()
        return out

    # -- what the stages read ---------------------------------------------
    def series(self):
        """The `clustertrace.SnapshotSeries` (opened once)."""
        if "series" not in self.memo:
            s = open_series(self.source, format=self.config.run.format or None,
                            skip_damaged=self.config.run.skip_damaged)
            self.memo["series"] = s
        return self.memo["series"]

    def series_source(self):
        """What workers open: the source, or the readable files of the series
        when damaged ones were skipped (so that the workers skip them too)."""
        s = self.series()
        return list(s.paths) if s.skipped else self.source

    def bar(self, label, total):
        """A `Progress` bar (silent unless ``progress``)."""
        return Progress(label, total, self.progress)

    def manifest(self, stage) -> dict:
        """The ``done.json`` manifest of a stage that ran."""
        with open(os.path.join(self.folders[stage], "done.json")) as fh:
            return json.load(fh)

    def load(self, stage, name) -> pd.DataFrame:
        """Table ``name`` of a stage that ran."""
        return load_table(os.path.join(self.folders[stage], f"{name}.h5"))

    def history(self):
        """The `AccretionHistory` of the history stage (loaded once)."""
        if "history" not in self.memo:
            from clustertrace import AccretionHistory
            table = self.load("history", "accretion")
            sk = self.load("history", "sinks")
            creation = pd.DataFrame({"sink_id": sk["sink_id"].astype(np.int64),
                                     "protosink_id": sk["protosink_id"].astype(np.int64),
                                     "time": sk["t_form"].astype(float)})
            self.memo["history"] = AccretionHistory(table, creation)
        return self.memo["history"]

    def has_history(self) -> bool:
        """True when the run has an accretion history with accreted gas."""
        return self.manifest("history")["mode"] != "none" and len(self.history()) > 0

    def no_history_reason(self) -> str:
        """Why there is no accretion history (for skipped stages and figures)."""
        man = self.manifest("history")
        if man["mode"] == "none":
            return f"no accretion history: {man['reason']}"
        return "no accretion history: no gas was accreted in the series"

    def sink_id_table(self):
        """The reconstruction's persistent sink ids (snapshot, row, sink_id), or None."""
        path = os.path.join(self.folders["history"], "sink_ids.h5")
        return load_table(path) if os.path.exists(path) else None

    def view(self):
        """The series as the table functions need it (`workflows.series_view`)."""
        if "view" not in self.memo:
            from .series_view import SeriesView
            self.memo["view"] = SeriesView(self.series(), self.sink_id_table())
        return self.memo["view"]

    def n_gas(self, k) -> int:
        """Number of gas particles of snapshot ``k``."""
        return len(self.series()[k].gas)

    def labels(self) -> pd.DataFrame:
        """The trace stage's labels as the library's label table (`tables.labels_table`)."""
        from .tables import labels_table
        if "labels" not in self.memo:
            self.memo["labels"] = labels_table(self.load("trace", "labels"))
        return self.memo["labels"]

    def final_clusters(self):
        """``(final, members)`` tables of the cluster table stage."""
        return self.load("cluster_table", "final"), self.load("cluster_table", "members")

    def trace_result(self):
        """The `TraceResult` of the cached per-snapshot clusters (computed once
        per run; when the trace stage itself is cached, traced again, which is
        deterministic and takes well under a second, rather than rebuilt from
        its stored tables)."""
        if "trace_result" not in self.memo:
            from clustertrace.tracing import trace_labels
            steps = [load_table(os.path.join(f, "sinks.h5")) for f in self.cluster_folders]
            self.memo["trace_result"] = trace_labels(steps, **self.config.tracing.keywords())
        return self.memo["trace_result"]

    # -- running -----------------------------------------------------------
    def stage_key(self, name, extra=()) -> str:
        """The cache key of stage ``name`` now (`workflows.registry.stage_key`)."""
        return registry.stage_key(registry.stage(name), self.config, self.keys, extra)

    def run_stage(self, entry):
        """Run one `workflows.registry.Stage` unless a complete result exists."""
        if entry.run is not None:
            entry.run(self)
            return
        extra = entry.extra(self) if entry.extra is not None else ()
        key = registry.stage_key(entry, self.config, self.keys, extra)
        self.keys[entry.name] = key
        if self.store.is_done(entry.name, key):
            self.folders[entry.name] = self.store.folder(entry.name, key)
            self.computed[entry.name] = 0
            return
        folder = self.store.begin(entry.name, key)
        manifest = entry.compute(self, folder) or {}
        self.store.finish(entry.name, key, manifest)
        self.folders[entry.name] = folder
        self.computed[entry.name] = 1

    def run(self, stages=ALL_STAGES, *, export=True):
        """Run the named stages in order and return a `PipelineResult`.

        Parameters
        ----------
        stages : sequence of str
            Stages to run; the stages they need run too (e.g.
            ``("figure_data",)`` also runs the history, clusters, trace, sink
            and cluster tables).  Default every stage.
        export : bool
            Write the tables in open formats under ``out/tables``
            (`workflows.export.export_tables`).

        Returns
        -------
        PipelineResult
            Also written as the run record ``out/run.json``; the findings
            report ``out/findings.md`` (`workflows.findings_report`) is
            written from its tables.
        """
        try:
            return self._run(stages, export)
        finally:
            if self._dask is not None:
                self._dask.close()
                self._dask = None

    def _run(self, stages, export):
        t0 = time.perf_counter()
        want = registry.with_dependencies(stages)
        if "clusters" not in want:
            self.computed["clusters"] = 0
        for entry in registry.STAGES:
            if entry.name == "series" or entry.name in want:
                self.run_stage(entry)
        self.computed["seconds"] = time.perf_counter() - t0
        result = PipelineResult(self.out, self.index, list(self.cluster_folders),
                                self.folders.get("trace"), dict(self.computed),
                                dict(self.folders), source=_source_text(self.source),
                                config=self.config.to_dict(),
                                skipped=[{"file": f, "reason": r}
                                         for f, r in self.series().skipped])
        result.save()
        if export:
            from .export import export_tables
            export_tables(result)
        from .findings_report import write_findings
        write_findings(result)
        return result


def _source_text(source):
    if isinstance(source, (str, os.PathLike)):
        return os.path.abspath(os.fspath(source))
    return json.dumps([os.path.abspath(os.fspath(s)) for s in source])
