"""The analysis pipeline: named stages, each cached on disk by its inputs.

Stages (in order; docs/pipeline.md has the table of outputs):

``series``
    Index of the snapshot series: time and fingerprint of each file.
``history``
    The accretion history: the exact event logs when every file has them,
    else reconstructed from particle identity (`clustertrace.reconstruct`,
    with Phantom ``.sink`` tracks when present), else none (no gas).
``clusters``
    The cluster finder on every snapshot, one task per snapshot (run in
    parallel by dask when a scheduler is configured); each snapshot's result
    is cached on its own, so a run killed halfway keeps every finished
    snapshot.  Sinks carry the history's persistent ids.
``trace``
    Tracing of the per-snapshot clusters into events, tracks and the merger
    tree (one task).
``potential_change``, ``totals``, ``sink_table``, ``cluster_table``,
``cluster_reservoirs``, ``reservoirs``, ``presink``, ``timescales``,
``density_mass``, ``figure_data``, ``maps``
    The chapter 4-6 tables (HDF5) the figures are drawn from; ``maps`` is one
    cached task per map.

A stage's key hashes its name and version, its parameters and the keys of
what it reads (for ``clusters``: each file's fingerprint; the history key
holds every file's fingerprint), so a rerun recomputes only what changed.
Results are written into a fresh folder and marked complete by a manifest
written last (`workflows.cache.Store`).  A stage whose inputs do not exist
(e.g. no gas in the series) completes with ``{"skipped": reason}`` in its
manifest and no tables; the figures that need it are skipped with that reason.
"""
from __future__ import annotations

import functools
import glob
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np
import pandas as pd

from clustertrace import open_series
from .cache import (Store, atomic_write_json, fingerprint_file, load_table, make_key,
                    save_table)
from .config import load_config

# Bump a stage's version when its output changes for the same inputs.
STAGE_VERSIONS = {"series": 1, "history": 1, "clusters": 2, "trace": 2,
                  "potential_change": 1, "totals": 1, "sink_table": 1,
                  "cluster_table": 1, "cluster_reservoirs": 1, "reservoirs": 1,
                  "presink": 1, "timescales": 1, "density_mass": 1, "figure_data": 1,
                  "maps": 1, "map": 1, "associations": 2}

#: The chapter 4-7 table stages, in the order they run.
TABLE_STAGES = ("potential_change", "totals", "sink_table", "cluster_table",
                "cluster_reservoirs", "reservoirs", "presink", "timescales",
                "density_mass", "figure_data", "maps", "associations")

#: Every stage, in order.
ALL_STAGES = ("series", "history", "clusters", "trace") + TABLE_STAGES

#: Name of the run record written into the output folder.
RUN_RECORD = "run.json"


class Progress:
    """A one-line text progress bar on stderr (silent when ``enabled`` is False)."""

    def __init__(self, label, total, enabled=True, stream=None):
        self.label, self.total, self.enabled = label, max(int(total), 1), enabled
        self.stream = stream or sys.stderr
        self.done = 0
        self.t0 = time.perf_counter()
        self._draw()

    def update(self, n=1, note=""):
        """Advance by ``n`` items."""
        self.done += n
        self._draw(note)

    def finish(self, note=""):
        """Mark every item done."""
        if self.done < self.total:
            self.update(self.total - self.done, note)

    def _draw(self, note=""):
        if not self.enabled:
            return
        frac = min(self.done / self.total, 1.0)
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        el = time.perf_counter() - self.t0
        self.stream.write(f"\r{self.label:<18} [{bar}] {self.done}/{self.total} "
                          f"{el:6.1f}s {note:<30}")
        if self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


class ProgressSeries(Sequence):
    """A series that advances a progress bar each time a snapshot is opened.

    The library's table functions stream a series with ``series[k]``; wrapping
    it draws their progress without touching them.
    """

    def __init__(self, series, bar):
        self.series, self.bar = series, bar
        self.times = series.times

    def __len__(self):
        return len(self.series)

    def __getitem__(self, k):
        snap = self.series[k]
        self.bar.update(1, f"t={snap.time:.3g} Myr")
        return snap


class _Subseries(Sequence):
    """Snapshots ``indices`` of a series, as a series (a chunk task's input)."""

    def __init__(self, series, indices):
        self.series, self.indices = series, [int(k) for k in indices]
        self.times = np.asarray(series.times, dtype=float)[self.indices]

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, k):
        return self.series[self.indices[k]]


def _on_snapshots(view, *args, func, indices):
    """``func(series, *args)`` over the snapshots ``indices`` of ``view`` (one
    chunk of `Pipeline._map_series`)."""
    return func(_Subseries(view, indices), *args)


def series_call_task(source, fmt, sink_id_table, func, *args, **kwargs):
    """Dask task: ``func(view, *args, **kwargs)`` on the pipeline's view of the
    series, opened where the task runs (`workflows.series_view.SeriesView`
    with the reconstruction's sink ids), so that only paths, indices and
    arguments travel."""
    from .series_view import SeriesView
    view = SeriesView(open_series(source, format=fmt or None), sink_id_table)
    return func(view, *args, **kwargs)


def clusters_task(path, fmt, finder_cfg, folder, sink_ids=None):
    """Find clusters in one snapshot and store the result in ``folder``.

    Top-level (picklable) so that dask workers can run it.

    Parameters
    ----------
    path : str
        Snapshot file.
    fmt : str
        Format name ("" = detect).
    finder_cfg : dict
        The ``[finder]`` configuration.
    folder : str
        Where ``sinks.h5`` and ``clusters.h5`` go.
    sink_ids : sequence of int, optional
        Persistent sink ids (history stage) overriding the file's; default the
        file's ids, or 1..n when it has none.

    Returns
    -------
    dict
        A small summary (``time, n_sinks, n_clusters``); the tables are on disk.
    """
    from clustertrace import open_snapshot
    from clustertrace.finder import find_clusters
    snap = open_snapshot(path, format=fmt or None)
    sinks = snap.sinks
    n = len(sinks)
    cfg = dict(finder_cfg)
    method = cfg.pop("method")
    if method != "potential":
        cfg = {k: cfg[k] for k in ("min_members", "epsilon", "check_bound")}
    if n:
        if sink_ids is not None:
            ids = np.asarray(sink_ids, np.int64)
        else:
            ids = sinks["id"] if "id" in sinks else np.arange(1, n + 1)
        vel = sinks["vel"] if "vel" in sinks else None
        res = find_clusters(sinks["pos"], sinks["mass"], vel, method=method, **cfg)
        labels, table = res.labels, res.table
        phi = (res.local_potential_cgs if res.local_potential is not None
               else np.full(n, np.nan))
        pos, mass = sinks["pos"], sinks["mass"]
    else:
        ids = np.zeros(0, np.int64)
        labels = np.zeros(0, np.int64)
        phi = mass = np.zeros(0)
        pos = np.zeros((0, 3))
        table = pd.DataFrame({c: pd.Series(dtype=float) for c in
                              ("cluster", "mass", "n_members", "x", "y", "z")})
    per_sink = pd.DataFrame({"sink_id": np.asarray(ids, np.int64),
                             "label": np.asarray(labels, np.int64),
                             "mass": mass, "x": pos[:, 0], "y": pos[:, 1],
                             "z": pos[:, 2], "phi_local": phi})
    per_sink.attrs["units"] = {"mass": "Msun", "x": "pc", "y": "pc", "z": "pc",
                               "phi_local": "cm2 / s2"}
    per_sink.attrs["time"] = snap.time
    save_table(per_sink, os.path.join(folder, "sinks.h5"))
    save_table(table, os.path.join(folder, "clusters.h5"))
    return {"time": snap.time, "n_sinks": n, "n_clusters": int(len(table))}


class MissingInput(LookupError):
    """A stage output a figure needs does not exist (the reason says why)."""


@dataclass
class PipelineResult:
    """Where each stage's results are, and what they say.

    ``folders`` maps stage name -> result folder; for ``maps`` the folder
    holds ``index.json`` (map name -> folder of that map).
    """

    out: str
    series: pd.DataFrame
    cluster_folders: list
    trace_folder: str | None = None
    computed: dict = field(default_factory=dict)
    folders: dict = field(default_factory=dict)
    source: str = ""
    config: dict = field(default_factory=dict)

    def sink_labels(self, i) -> pd.DataFrame:
        """Per-sink cluster labels of snapshot ``i`` (a table)."""
        return load_table(os.path.join(self.cluster_folders[i], "sinks.h5"))

    def clusters(self, i) -> pd.DataFrame:
        """The cluster table of snapshot ``i``."""
        return load_table(os.path.join(self.cluster_folders[i], "clusters.h5"))

    def trace_table(self, name) -> pd.DataFrame:
        """A table of the trace stage: ``events``, ``tracks``, ``lifetimes``, ``labels``,
        ``budget`` or ``bridges`` (`clustertrace.tracing.TraceResult`)."""
        return load_table(os.path.join(self.trace_folder, f"{name}.h5"))

    def manifest(self, stage) -> dict:
        """The ``done.json`` manifest of a stage (empty if the stage did not run)."""
        folder = self.folders.get(stage)
        if folder is None or not os.path.exists(os.path.join(folder, "done.json")):
            return {}
        with open(os.path.join(folder, "done.json")) as fh:
            return json.load(fh)

    def _path(self, stage, name):
        folder = self.folders.get(stage)
        if folder is None:
            raise MissingInput(f"the {stage} stage did not run")
        if stage == "maps":
            # "zoom_0" is the map's main table, "zoom_0/cluster" another of its tables
            mapname, _, part = name.partition("/")
            with open(os.path.join(folder, "index.json")) as fh:
                index = json.load(fh)
            if mapname not in index["maps"]:
                sk = index["skipped"]
                raise MissingInput(sk.get(mapname) or sk.get("*") or
                                   f"no map {mapname!r} (its inputs are missing: "
                                   "no accretion history or no final cluster)")
            return os.path.join(folder, index["maps"][mapname], f"{part or 'map'}.h5")
        path = os.path.join(folder, f"{name}.h5")
        if not os.path.exists(path):
            man = self.manifest(stage)
            reason = (man.get("skipped") or man.get("missing", {}).get(name)
                      or f"the {stage} stage wrote no {name!r} table")
            raise MissingInput(reason)
        return path

    def table(self, stage, name) -> pd.DataFrame:
        """Table ``name`` of ``stage``; `MissingInput` (with the reason) if absent.

        For ``maps``, ``name`` is a map (its ``map`` table) or ``map/table``.
        """
        return load_table(self._path(stage, name))

    def has(self, stage, name) -> bool:
        """True when the table exists."""
        try:
            self._path(stage, name)
            return True
        except (MissingInput, OSError):
            return False

    def save(self):
        """Write the run record ``out/run.json`` (read back by `from_dir`); folders
        are stored relative to ``out``, so the output folder can be moved."""
        def rel(p):
            return None if p is None else os.path.relpath(p, self.out)
        rec = {"source": self.source, "config": self.config,
               "folders": {k: rel(v) for k, v in self.folders.items()},
               "cluster_folders": [rel(f) for f in self.cluster_folders],
               "trace_folder": rel(self.trace_folder),
               "computed": self.computed, "series": self.series.to_dict("list")}
        atomic_write_json(os.path.join(self.out, RUN_RECORD), rec)

    @classmethod
    def from_dir(cls, out):
        """The result of the last run into ``out``, from its run record."""
        path = os.path.join(os.fspath(out), RUN_RECORD)
        if not os.path.exists(path):
            from clustertrace.core.errors import ClustertraceError
            raise ClustertraceError(f"{path}: no run record; run `clustertrace trace "
                                    f"SNAPSHOTS --out {out}` first")
        with open(path) as fh:
            rec = json.load(fh)
        out = os.fspath(out)

        def ab(p):
            return None if p is None else os.path.normpath(os.path.join(out, p))
        return cls(out, pd.DataFrame(rec["series"]), [ab(f) for f in rec["cluster_folders"]],
                   ab(rec["trace_folder"]), rec.get("computed", {}),
                   {k: ab(v) for k, v in rec["folders"].items()},
                   rec.get("source", ""), rec.get("config", {}))


class Pipeline:
    """Run the stages on one snapshot series.

    Parameters
    ----------
    source : str or sequence of str
        What `clustertrace.open_series` accepts (folder, glob, list).
    out : str
        Output folder; stage results go into ``out/cache``.
    config : dict, optional
        From `workflows.config.load_config` (defaults if omitted).
    progress : bool
        Draw progress bars on stderr.
    """

    def __init__(self, source, out, config=None, *, progress=True):
        self.source = source
        self.out = os.fspath(out)
        self.config = config if config is not None else load_config()
        self.store = Store(os.path.join(self.out, "cache"))
        self.progress = progress
        self.keys, self.folders, self.computed = {}, {}, {}
        self._memo = {}
        self._dask = None

    # -- helpers ---------------------------------------------------------
    def _client(self):
        """The dask client of this run (created on first use; None for serial)."""
        if self._dask is None:
            self._dask = self._new_client()
        return self._dask

    def _new_client(self):
        sched = self.config["run"]["scheduler"]
        if sched == "serial":
            return None
        from dask.distributed import Client, LocalCluster
        if sched == "local":
            n = self.config["run"]["workers"] or os.cpu_count() or 1
            cluster = LocalCluster(n_workers=n, threads_per_worker=1,
                                   processes=True, dashboard_address=None)
            return Client(cluster)
        return Client(sched)

    def _fmt(self):
        return self.config["run"]["format"] or None

    def _open_series(self):
        if "series" not in self._memo:
            self._memo["series"] = open_series(self.source, format=self._fmt())
        return self._memo["series"]

    def _cached(self, stage, parts, compute):
        """Run ``compute(folder) -> manifest`` unless a complete result exists."""
        key = make_key(stage, STAGE_VERSIONS[stage], *parts)
        self.keys[stage] = key
        if self.store.is_done(stage, key):
            self.folders[stage] = self.store.folder(stage, key)
            self.computed[stage] = 0
            return self.folders[stage]
        folder = self.store.begin(stage, key)
        manifest = compute(folder) or {}
        self.store.finish(stage, key, manifest)
        self.folders[stage] = folder
        self.computed[stage] = 1
        return folder

    def _manifest(self, stage):
        with open(os.path.join(self.folders[stage], "done.json")) as fh:
            return json.load(fh)

    def _load(self, stage, name):
        return load_table(os.path.join(self.folders[stage], f"{name}.h5"))

    def _bar(self, label, total):
        return Progress(label, total, self.progress)

    def _map_series(self, label, func, *args):
        """``func(series, *args)`` over the view: one call in this process
        (serial), or dask tasks over chunks of snapshots, their tables
        concatenated in snapshot order (identical rows).  Only for functions
        whose rows of a snapshot depend on that snapshot alone (and ``args``),
        such as `reservoir_table`."""
        view = self.view()
        n = len(view)
        client = self._client() if n > 1 else None
        if client is None:
            return func(ProgressSeries(view, self._bar(label, n)), *args)
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        chunks = [c for c in np.array_split(np.arange(n), min(n, 4 * workers)) if len(c)]
        calls = [({"indices": c.tolist()}, f"snapshots {c[0]}-{c[-1]}") for c in chunks]
        parts = self._call_each(label, functools.partial(_on_snapshots, func=func), args,
                                calls)
        out = pd.concat(parts, ignore_index=True)
        out.attrs = dict(parts[0].attrs)
        return out

    def _call_each(self, label, func, shared, calls):
        """``[func(view, *shared, **kw) for kw, note in calls]``: in this process
        (serial) or one dask task per call, results in the order of ``calls``
        (``note`` labels the progress bar)."""
        view = self.view()
        bar = self._bar(label, max(len(calls), 1))
        client = self._client() if len(calls) > 1 else None
        out = [None] * len(calls)
        if client is None:
            for j, (kw, note) in enumerate(calls):
                out[j] = func(view, *shared, **kw)
                bar.update(1, note)
        else:
            from dask.distributed import as_completed
            sh = [client.scatter(a, broadcast=True) for a in shared]
            ids = self._sink_id_table()
            futs = {client.submit(series_call_task, self.source, self._fmt(), ids, func,
                                  *sh, pure=False, **kw): j
                    for j, (kw, _) in enumerate(calls)}
            for fut in as_completed(futs):
                j = futs[fut]
                out[j] = fut.result()
                bar.update(1, calls[j][1])
        bar.finish()
        return out

    # -- series ----------------------------------------------------------
    def stage_series(self):
        """Index the series (times, fingerprints)."""
        series = self._open_series()
        rows = []
        for i, path in enumerate(series.paths):
            fp = fingerprint_file(path)
            rows.append({"index": i, "path": fp["path"], "size": fp["size"],
                         "mtime_ns": fp["mtime_ns"], "time": float(series.times[i])})
        return pd.DataFrame(rows)

    # -- history ---------------------------------------------------------
    def _sink_track_files(self, index):
        spec = self.config["history"]["sink_tracks"]
        if not spec:
            return []
        if spec == "auto":
            folder = os.path.dirname(index["path"].iloc[0])
            return sorted(glob.glob(os.path.join(folder, "*.sink")))
        files = sorted(glob.glob(spec))
        if not files:
            from .config import ConfigError
            raise ConfigError(f"history.sink_tracks = {spec!r}: no file matches")
        return files

    def stage_history(self, index):
        """The accretion history (exact, reconstructed or none); returns its folder."""
        hcfg = self.config["history"]
        tracks = self._sink_track_files(index) if hcfg["mode"] in ("auto", "reconstruct") \
            else []
        fps = index[["path", "size", "mtime_ns"]].to_dict("records")
        parts = (hcfg, self.config["run"]["format"], fps,
                 [fingerprint_file(f) for f in tracks])
        return self._cached("history", parts, lambda f: self._compute_history(f, tracks))

    def _compute_history(self, folder, track_files):
        from clustertrace import AccretionHistory
        from clustertrace.core.errors import ClustertraceError
        hcfg = self.config["history"]
        series = self._open_series()
        mode, reason = hcfg["mode"], ""
        bar = self._bar("history", 1)
        events = None
        if mode in ("auto", "exact"):
            events = series.events()
            if events is None and mode == "exact":
                raise ClustertraceError(f"{series.paths[0]}: history.mode = 'exact' but "
                                        "the files have no event logs")
        if events is not None:
            hist = AccretionHistory.from_series(series, events=events)
            del events
            mode, manifest = "exact", {}
        elif mode in ("auto", "reconstruct"):
            first = series[0]
            if len(series) < 2:
                reason = "a reconstructed history needs at least two snapshots"
            elif not len(first.gas):
                reason = "the series has no gas"
            elif "id" not in first.gas:
                reason = f"{first.path}: gas has no particle ids"
            if reason and mode == "reconstruct":
                raise ClustertraceError(f"history.mode = 'reconstruct': {reason}")
            if reason:
                mode, hist, manifest = "none", None, {}
            else:
                hist, manifest = self._reconstruct(folder, series, track_files)
                mode = "reconstructed"
        else:
            mode, hist, manifest = "none", None, {}
            reason = "history.mode = 'none'"
        if hist is None:
            hist = AccretionHistory(pd.DataFrame({"gas_id": pd.Series(dtype="int64"),
                                                  "sink_id": pd.Series(dtype="int64"),
                                                  "time": pd.Series(dtype=float)}))
        save_table(hist.table, os.path.join(folder, "accretion.h5"))
        save_table(hist.sinks.reset_index(), os.path.join(folder, "sinks.h5"))
        bar.update(1, f"{mode}: {len(hist)} accreted, {len(hist.sinks)} sinks")
        manifest.update({"mode": mode, "reason": reason, "n_accreted": len(hist),
                         "n_sinks": int(len(hist.sinks))})
        return manifest

    def _reconstruct(self, folder, series, track_files):
        from clustertrace import AccretionHistory
        from clustertrace.reconstruct import reconstruct
        hcfg = self.config["history"]
        tracks, note = None, ""
        if track_files:
            from clustertrace.core.errors import ClustertraceError
            from clustertrace.io.phantom_sinkfile import read_phantom_sinkfile
            try:
                tracks = read_phantom_sinkfile(track_files)
            except ClustertraceError as exc:
                if hcfg["sink_tracks"] != "auto":
                    raise
                note = f"sink tracks not used: {exc}"
        bar = self._bar("reconstruct", len(series))
        rec = reconstruct(ProgressSeries(series, bar), tol=hcfg["tol"],
                          pos_tol=hcfg["pos_tol"], nsamp=int(hcfg["nsamp"]),
                          sink_tracks=tracks, vanished_path=hcfg["vanished_path"])
        hist = AccretionHistory.from_reconstruction(rec, time=hcfg["accretion_time"])
        save_table(rec.sinks, os.path.join(folder, "sink_ids.h5"))
        save_table(rec.budget, os.path.join(folder, "budget.h5"))
        save_table(rec.formation, os.path.join(folder, "formation.h5"))
        b = rec.budget
        dm = float(b.loc[b["dm"] > 0, "dm"].sum()) if len(b) else 0.0
        return hist, {"explained": float(b["m_assigned"].sum()) / dm if dm > 0 else None,
                      "n_unassigned": int((rec.accretion["sink_id"] < 0).sum()),
                      "sink_track_files": [os.path.basename(f) for f in track_files]
                      if tracks is not None else [], "note": note}

    def history(self):
        """The `AccretionHistory` of the history stage (loaded once)."""
        if "history" not in self._memo:
            from clustertrace import AccretionHistory
            table = self._load("history", "accretion")
            sk = self._load("history", "sinks")
            creation = pd.DataFrame({"sink_id": sk["sink_id"].astype(np.int64),
                                     "protosink_id": sk["protosink_id"].astype(np.int64),
                                     "time": sk["t_form"].astype(float)})
            self._memo["history"] = AccretionHistory(table, creation)
        return self._memo["history"]

    def _history_mode(self):
        return self._manifest("history")["mode"]

    def _sink_id_table(self):
        path = os.path.join(self.folders["history"], "sink_ids.h5")
        return load_table(path) if os.path.exists(path) else None

    def view(self):
        """The series as the table functions need it (`workflows.series_view`)."""
        if "view" not in self._memo:
            from .series_view import SeriesView
            self._memo["view"] = SeriesView(self._open_series(), self._sink_id_table())
        return self._memo["view"]

    # -- clusters --------------------------------------------------------
    def stage_clusters(self, index: pd.DataFrame):
        """Run the finder on every snapshot not yet done (one dask task per
        snapshot with a scheduler); return folders and count."""
        fcfg = self.config["finder"]
        fmt = self.config["run"]["format"]
        ids_table = self._sink_id_table() if "history" in self.folders else None
        ids_of = {}
        if ids_table is not None:
            for k, g in ids_table.sort_values(["snapshot", "row"]).groupby("snapshot"):
                ids_of[int(k)] = g["sink_id"].to_numpy(np.int64)
        todo, folders = [], []
        for row in index.itertuples():
            ids = ids_of.get(int(row.index))
            extra = () if ids is None else (ids.tolist(),)
            key = make_key("clusters", STAGE_VERSIONS["clusters"], fcfg, fmt,
                           {"path": row.path, "size": row.size, "mtime_ns": row.mtime_ns},
                           *extra)
            folders.append(self.store.folder("clusters", key))
            if not self.store.is_done("clusters", key):
                todo.append((row.path, key, ids))
        bar = Progress("clusters", len(index), self.progress)
        bar.update(len(index) - len(todo), "cached")
        if not todo:
            return folders, 0

        def finish(key, summary):
            self.store.finish("clusters", key, summary)
            bar.update(1, f"t={summary['time']:.3g} Myr {summary['n_clusters']} cl.")

        client = self._client()
        if client is None:
            for path, key, ids in todo:
                finish(key, clusters_task(path, fmt, fcfg,
                                          self.store.begin("clusters", key), ids))
        else:
            from dask.distributed import as_completed
            futs = {}
            for path, key, ids in todo:
                fut = client.submit(clusters_task, path, fmt, fcfg,
                                    self.store.begin("clusters", key), ids, pure=False)
                futs[fut] = key
            for fut in as_completed(futs):
                finish(futs[fut], fut.result())
        return folders, len(todo)

    # -- trace -----------------------------------------------------------
    def stage_trace(self, cluster_folders):
        """Trace the cached per-snapshot clusters; return (folder, computed?)."""
        tcfg = self.config["tracing"]
        keys = [os.path.basename(f) for f in cluster_folders]
        key = make_key("trace", STAGE_VERSIONS["trace"], tcfg, keys)
        self.keys["trace"] = key
        folder = self.store.folder("trace", key)
        self.folders["trace"] = folder
        if self.store.is_done("trace", key):
            return folder, False
        bar = Progress("trace", 1, self.progress)
        res = self._trace_result(cluster_folders)
        folder = self.store.begin("trace", key)
        save_table(res.events, os.path.join(folder, "events.h5"))
        save_table(res.tracks, os.path.join(folder, "tracks.h5"))
        save_table(res.lifetimes.reset_index(), os.path.join(folder, "lifetimes.h5"))
        save_table(res.budget, os.path.join(folder, "budget.h5"))
        save_table(res.bridges, os.path.join(folder, "bridges.h5"))
        labels = pd.concat([pd.DataFrame({"snapshot": i, "time": res.times[i],
                                          "sink_id": lab.index.to_numpy(),
                                          "cluster": lab.to_numpy()})
                            for i, lab in enumerate(res.labels)], ignore_index=True)
        save_table(labels, os.path.join(folder, "labels.h5"))
        res.to_graphml(os.path.join(folder, "tree.graphml"))
        res.to_json(os.path.join(folder, "tree.json"))
        counts = res.events["kind"].value_counts().to_dict()
        self.store.finish("trace", key, {"events": {k: int(v) for k, v in counts.items()},
                                         "bridges": int(len(res.bridges)),
                                         "n_clusters": int(res.tracks["cluster"].nunique())
                                         if len(res.tracks) else 0})
        bar.update(1, f"{len(res.events)} events")
        return folder, True

    # -- chapter 4-6 tables ------------------------------------------------
    def _labels(self):
        from .tables import labels_table
        if "labels" not in self._memo:
            self._memo["labels"] = labels_table(load_table(
                os.path.join(self.folders["trace"], "labels.h5")))
        return self._memo["labels"]

    def _has_history(self):
        return self._history_mode() != "none" and len(self.history()) > 0

    def _no_history_reason(self):
        man = self._manifest("history")
        if man["mode"] == "none":
            return f"no accretion history: {man['reason']}"
        return "no accretion history: no gas was accreted in the series"

    def _n_gas(self, k):
        snap = self._open_series()[k]
        return len(snap.gas)

    def stage_potential_change(self, cluster_folders):
        """Fig. 4.1 table from the cached local potentials."""
        from clustertrace.core import units as cu
        from clustertrace.potentials import potential_change_table

        def compute(folder):
            steps = [load_table(os.path.join(f, "sinks.h5")) for f in cluster_folders]
            t = potential_change_table((s.attrs["time"], s["sink_id"].to_numpy(),
                                        cu.potential_from_cgs(s["phi_local"].to_numpy()))
                                       for s in steps)
            save_table(t, os.path.join(folder, "potential_change.h5"))
            return {"rows": int(len(t))}
        keys = [os.path.basename(f) for f in cluster_folders]
        return self._cached("potential_change", (keys,), compute)

    def stage_totals(self, cluster_folders, index):
        """Fig. 6.1 totals from the finder run on every snapshot."""
        from .tables import finder_totals

        def compute(folder):
            sinks = [load_table(os.path.join(f, "sinks.h5")) for f in cluster_folders]
            cl = [load_table(os.path.join(f, "clusters.h5")) for f in cluster_folders]
            t = finder_totals(sinks, cl, index["time"].to_numpy(float))
            save_table(t, os.path.join(folder, "totals.h5"))
            return {"rows": int(len(t))}
        keys = [os.path.basename(f) for f in cluster_folders]
        return self._cached("totals", (keys,), compute)

    def stage_sink_table(self):
        """`clustertrace.property_tables.sink_table` over the series."""
        from clustertrace.property_tables import sink_table
        tc = self.config["tables"]

        def compute(folder):
            view = self.view()
            bar = self._bar("sink table", len(view))
            t = sink_table(ProgressSeries(view, bar), self.history(), self._labels(),
                           mu=tc["mu"])
            save_table(t, os.path.join(folder, "sinks.h5"))
            return {"rows": int(len(t))}
        return self._cached("sink_table", (tc["mu"], self.keys["history"],
                                           self.keys["trace"]), compute)

    def stage_cluster_table(self):
        """`cluster_table` over the series, plus the ranked final clusters."""
        from clustertrace.property_tables import cluster_table
        from .tables import final_clusters
        rng = self.config["tables"]["slope_mass_range"]

        def compute(folder):
            view = self.view()
            bar = self._bar("cluster table", len(view))
            t = cluster_table(ProgressSeries(view, bar), self.history(), self._labels(),
                              mass_range=tuple(rng))
            save_table(t, os.path.join(folder, "clusters.h5"))
            final, members = final_clusters(self._labels(), t)
            save_table(final, os.path.join(folder, "final.h5"))
            save_table(members, os.path.join(folder, "members.h5"))
            return {"rows": int(len(t)), "final_clusters": int(len(final))}
        return self._cached("cluster_table", (rng, self.keys["history"],
                                              self.keys["trace"]), compute)

    def _final(self):
        return (self._load("cluster_table", "final"), self._load("cluster_table", "members"))

    def stage_cluster_reservoirs(self):
        """`cluster_reservoir_table` of each final cluster's member set."""
        from clustertrace.property_tables import cluster_reservoir_table
        from .tables import member_sets
        rng = self.config["tables"]["slope_mass_range"]

        def compute(folder):
            final, members = self._final()
            if not len(final):
                return {"skipped": "no traced cluster at the last snapshot"}
            view = self.view()
            bar = self._bar("cluster reservoirs", len(view))
            t = cluster_reservoir_table(ProgressSeries(view, bar), self.history(),
                                        member_sets(members), mass_range=tuple(rng),
                                        labels=self._labels())
            save_table(t, os.path.join(folder, "cluster_reservoirs.h5"))
            return {"rows": int(len(t))}
        return self._cached("cluster_reservoirs", (rng, self.keys["cluster_table"]), compute)

    def stage_reservoirs(self):
        """`reservoir_table` (every sink, every snapshot) and `hmr_age_bins`."""
        from clustertrace.reservoirs import hmr_age_bins, reservoir_table
        bins = self.config["tables"]["mass_bins"]

        def compute(folder):
            if not self._has_history():
                return {"skipped": self._no_history_reason()}
            t = self._map_series("reservoirs", reservoir_table, self.history())
            save_table(t, os.path.join(folder, "reservoirs.h5"))
            save_table(hmr_age_bins(t, tuple(bins)), os.path.join(folder, "hmr_age_bins.h5"))
            return {"rows": int(len(t))}
        return self._cached("reservoirs", (bins, self.keys["history"]), compute)

    def stage_presink(self):
        """Pre-formation reservoir profiles and their final-mass-bin means (5.4, 5.5)."""
        from clustertrace.reservoirs import bin_profiles, default_r_grid, presink_profiles
        from .tables import sink_radii
        tc = self.config["tables"]
        params = {k: tc[k] for k in ("mass_bins", "r_min", "r_max", "n_r", "presink_lead",
                                     "softening", "gravity")}

        def compute(folder):
            if not self._has_history():
                return {"skipped": self._no_history_reason()}
            view, hist = self.view(), self.history()
            soft = _softening(tc["softening"])
            r_grid = default_r_grid(tc["r_min"], tc["r_max"], int(tc["n_r"]))
            lead = None if tc["presink_lead"] < 0 else tc["presink_lead"]
            # group sinks by the snapshot their profile is taken at: one call
            # (one dask task with a scheduler) per snapshot
            times = view.times
            tform = hist.formation_time(hist.sinks.index.to_numpy())
            kk = (np.searchsorted(times, tform, side="left") - 1 if lead is None else
                  np.searchsorted(times, tform - lead, side="right") - 1)
            ids = hist.sinks.index.to_numpy(np.int64)
            ok = (kk >= 0) & np.isfinite(tform)
            groups = np.unique(kk[ok])
            calls = []
            for k in groups:
                want = ids[ok & (kk == k)]
                calls.append(({"lead": lead, "softening": soft, "method": tc["gravity"],
                               "sink_ids": want}, f"{len(want)} sinks at t={times[k]:.3g}"))
            parts = self._call_each("presink profiles", presink_profiles, (hist, r_grid),
                                    calls)
            if not parts or not sum(len(p) for p in parts):
                return {"skipped": "no sink forms after the first snapshot, so no "
                                   "reservoir can be seen before formation"}
            prof = pd.concat(parts, ignore_index=True)
            prof.attrs = dict(parts[0].attrs)
            r_acc, r_in = sink_radii(view[-1])
            meta = {"r_acc": r_acc, "r_in": r_in, "mass_bins": list(tc["mass_bins"])}
            save_table(prof, os.path.join(folder, "profiles.h5"))
            for name, col in (("bins_mass", "m_enc"), ("bins_binding", "binding")):
                b = bin_profiles(prof, col, tuple(tc["mass_bins"]))
                b.attrs.update(meta)
                save_table(b, os.path.join(folder, f"{name}.h5"))
            return {"sinks": int(prof["sink_id"].nunique()), **meta}
        return self._cached("presink", (params, self.keys["history"]), compute)

    def _density_bins(self):
        from clustertrace.timescales import default_density_bins
        tc = self.config["tables"]
        return default_density_bins(tc["n_min"], tc["n_max"], int(tc["bins_per_decade"]))

    def _gas_history_reason(self):
        """Why the first-snapshot gas tables cannot be made (None if they can)."""
        if not self._has_history():
            return self._no_history_reason()
        if not self._n_gas(0):
            return "the first snapshot has no gas"
        return None

    def stage_timescales(self):
        """Timescales of the first snapshot's later-accreted gas and their binned ratios."""
        from clustertrace.timescales import binned_ratios, timescale_table
        tc = self.config["tables"]
        params = {k: tc[k] for k in ("mu", "n_min", "n_max", "bins_per_decade")}

        def compute(folder):
            reason = self._gas_history_reason()
            if reason:
                return {"skipped": reason}
            bar = self._bar("timescales", 1)
            t = timescale_table(self.view()[0], self.history(), mu=tc["mu"])
            save_table(t, os.path.join(folder, "timescales.h5"))
            save_table(binned_ratios(t, self._density_bins()),
                       os.path.join(folder, "timescale_bins.h5"))
            bar.update(1, f"{len(t)} particles")
            return {"rows": int(len(t))}
        return self._cached("timescales", (params, self.keys["history"]), compute)

    def stage_density_mass(self):
        """Mass per initial density bin, all and accreted within each window (5.8, 5.9)."""
        from clustertrace.timescales import density_mass_table
        tc = self.config["tables"]
        params = {k: tc[k] for k in ("mu", "n_min", "n_max", "bins_per_decade",
                                     "accretion_windows")}

        def compute(folder):
            reason = self._gas_history_reason()
            if reason:
                return {"skipped": reason}
            t = density_mass_table(self.view()[0], self.history(),
                                   times=tuple(tc["accretion_windows"]),
                                   bins=self._density_bins(), mu=tc["mu"])
            save_table(t, os.path.join(folder, "density_mass.h5"))
            return {"rows": int(len(t))}
        return self._cached("density_mass", (params, self.keys["history"]), compute)

    def stage_figure_data(self):
        """The systems and epochs of Figs. 6.6-6.8, 6.11, 6.14, 6.17 (`workflows.tables`)."""
        from . import tables as tb
        tc = self.config["tables"]
        params = {k: tc[k] for k in ("gas_radius", "iso_densities", "iso_potentials",
                                     "n_reference_clusters", "clump_relation")}
        inputs = (self.keys["sink_table"], self.keys["cluster_table"],
                  self.keys.get("cluster_reservoirs"))

        if len(tc["clump_relation"]) not in (0, 2):
            from .config import ConfigError
            raise ConfigError(f"tables.clump_relation = {tc['clump_relation']}: expected "
                              "[log10 M at 1 pc, slope] or [] (no line)")

        def compute(folder):
            sinks = self._load("sink_table", "sinks")
            clusters = self._load("cluster_table", "clusters")
            final, members = self._final()
            missing = {}
            bar = self._bar("figure data", 5)

            def save(name, df):
                save_table(df, os.path.join(folder, f"{name}.h5"))
            save("sinks_6_7", tb.sink_density_epochs(sinks, clusters))
            save("mass_radius_reference", tb.mass_radius_reference(
                clusters, tc["iso_densities"], tc["iso_potentials"],
                clumps=tc["clump_relation"] or None))
            bar.update(1, "6.7, 6.11")
            no_final = "no traced cluster at the last snapshot"
            if len(final):
                prof, slopes = tb.density_profiles(sinks, clusters, final, members)
                save("profiles_6_8", prof)
                save("slopes_6_8", slopes)
            else:
                missing["profiles_6_8"] = missing["slopes_6_8"] = no_final
            bar.update(1, "6.8")
            gas_last = self._n_gas(len(self._open_series()) - 1)
            if len(final) and gas_last:
                save("velocity_6_14", tb.velocity_profile_6_14(
                    self.view()[-1], final, members, tc["gas_radius"]))
            else:
                missing["velocity_6_14"] = no_final if not len(final) else \
                    "the last snapshot has no gas"
            bar.update(1, "6.14")
            hist_reason = None if self._has_history() else self._no_history_reason()
            if len(final) and not hist_reason:
                res = self._load("cluster_reservoirs", "cluster_reservoirs")
                hist = self.history()
                for suffix, tabs in (("6_6", tb.accretion_maps_6_6(
                        hist, sinks, res, final, members, tc["n_reference_clusters"])),
                        ("6_17", tb.accretion_distance_6_17(hist, sinks, res, final,
                                                            members))):
                    for name, df in zip(("accretion", "paths", "formation"), tabs):
                        save(f"{name}_{suffix}", df)
            else:
                for suffix in ("6_6", "6_17"):
                    for name in ("accretion", "paths", "formation"):
                        missing[f"{name}_{suffix}"] = hist_reason or no_final
            bar.finish("6.6, 6.17")
            return {"missing": missing}
        return self._cached("figure_data", (params, inputs), compute)

    # -- maps --------------------------------------------------------------
    def _map_specs(self):
        """(name, parts, compute) of every map the figures need."""
        from . import tables as tb
        mc = self.config["maps"]
        npix = int(mc["npix"])
        n = len(self._open_series())
        specs = []
        hkey = self.keys["history"]
        specs.append(("t0_xy", (npix, hkey),
                      lambda: {"map": tb.velocity_map_t0(self.view()[0], npix)}))
        specs.append(("last_xz", (npix, hkey),
                      lambda: {"map": tb.gas_map(self.view()[-1], (0, 2), npix)}))
        final, members = self._final()
        if self._has_history():
            specs.append(("scatter_t0", (mc["max_points"], self.config["tables"]["mu"],
                                         hkey, self.keys["cluster_table"]),
                          lambda: dict(zip(("map", "cities"), tb.scatter_t0(
                              self.view()[0], self.history(), final, members,
                              mu=self.config["tables"]["mu"],
                              max_points=int(mc["max_points"]))))))
        if len(final) and self._has_history():
            cid = int(final["cluster_id"].iloc[0])
            ids = tb.members_of(members, cid)
            picks = sorted(set(np.round(np.linspace(0, n - 1, 4)).astype(int).tolist()))
            geom = self._memo.setdefault("zoom_geometry", {})

            def geometry():
                if not geom:
                    cr = [tb.zoom_centre_and_radius(self.view()[k], self.history(), ids)
                          for k in picks]
                    r95 = max((r for _, r in cr if np.isfinite(r)), default=np.nan)
                    auto = 2.5 * r95 if np.isfinite(r95) and r95 > 0 else mc["zoom_width"]
                    geom.update(width=float(min(mc["zoom_width"], auto)),
                                centres=[c for c, _ in cr])
                return geom
            for j, k in enumerate(picks):
                def zoom(j=j, k=k):
                    g = geometry()
                    c = g["centres"][j]
                    if not np.all(np.isfinite(c)):
                        c = g["centres"][-1]
                    a, b, s = tb.zoom_maps(self.view()[k], self.history(), ids, c,
                                           g["width"], int(mc["zoom_npix"]))
                    return {"map": a, "cluster": b, "sinks": s}
                specs.append((f"zoom_{j}", (mc["zoom_npix"], mc["zoom_width"], k, picks,
                                            cid, hkey, self.keys["cluster_table"]), zoom))
        return specs

    def stage_maps(self):
        """One cached task per map; the stage folder indexes them."""
        def compute(folder):
            if not self._n_gas(0) and not self._n_gas(len(self._open_series()) - 1):
                return self._write_map_index(folder, {}, {"*": "the series has no gas"})
            specs = self._map_specs()
            bar = self._bar("maps", len(specs))
            done, n_new = {}, 0
            for name, parts, make in specs:
                key = make_key("map", STAGE_VERSIONS["map"], name, *parts)
                sub = self.store.folder("map", key)
                if not self.store.is_done("map", key):
                    sub = self.store.begin("map", key)
                    tabs = make()
                    for tname, df in tabs.items():
                        save_table(df, os.path.join(sub, f"{tname}.h5"))
                    self.store.finish("map", key, {"name": name, "tables": list(tabs)})
                    n_new += 1
                done[name] = sub
                bar.update(1, name)
            self.computed["map"] = n_new
            return self._write_map_index(folder, done, {})
        final_key = self.keys["cluster_table"]
        parts = (self.config["maps"], self.config["tables"]["mu"], self.keys["history"],
                 final_key)
        return self._cached("maps", parts, compute)

    @staticmethod
    def _write_map_index(folder, done, skipped):
        rel = {k: os.path.relpath(v, folder) for k, v in done.items()}
        atomic_write_json(os.path.join(folder, "index.json"),
                          {"maps": rel, "skipped": skipped})
        return {"maps": sorted(done), "skipped": skipped}

    # -- chapter 7 ---------------------------------------------------------
    def _trace_result(self, cluster_folders):
        """The `TraceResult` of the cached per-snapshot clusters (computed once
        per run; when the trace stage itself is cached, traced again, which is
        deterministic and takes well under a second, rather than rebuilt from
        its stored tables)."""
        if "trace_result" not in self._memo:
            from clustertrace.tracing import trace_labels
            tcfg = self.config["tracing"]
            steps = [load_table(os.path.join(f, "sinks.h5")) for f in cluster_folders]
            self._memo["trace_result"] = trace_labels(
                steps, direction=tcfg["direction"], smooth_window=tcfg["window"],
                major_fraction=tcfg["major_fraction"], gap=tcfg["gap"])
        return self._memo["trace_result"]

    def stage_associations(self, cluster_folders):
        """Chapter 7: diagnostics of every traced cluster, the association
        detector, and the system (with its comparisons) the figures show.

        Tables: ``systems``, ``members``, ``final_sinks`` (`system_diagnostics`),
        ``evidence``, ``comparisons`` (`detect_associations`), ``choice`` (one
        row: the system drawn, whether it is flagged, its time of maximum
        compactness and its comparisons) and ``maps`` (`system_map_table` at
        the first snapshot, maximum compactness and the last snapshot).
        """
        from clustertrace.associations import DetectorParameters, detect_associations
        from clustertrace.diagnostics import (system_diagnostics, system_map_table,
                                              traced_systems)
        from .tables import association_choice
        ac = self.config["associations"]
        det_keys = [f.name for f in fields(DetectorParameters)]

        def compute(folder):
            trace = self._trace_result(cluster_folders)
            systems = traced_systems(trace, membership=ac["membership"], min_members=3)
            if not systems:
                return {"skipped": "no traced cluster with three or more sinks"}
            user = int(ac["system"])
            if user >= 0 and user not in systems:
                from .config import ConfigError
                raise ConfigError(f"associations.system = {user}: not a traced cluster with "
                                  f"three or more sinks (traced: {sorted(systems)})")
            hist = self.history() if self._has_history() else None
            view = self.view()
            bar = self._bar("chapter 7 diagnostics", len(view))
            diag = system_diagnostics(ProgressSeries(view, bar), systems, history=hist,
                                      external_gas=bool(ac["external_gas"]) and
                                      hist is not None, method=ac["gravity"])
            params = DetectorParameters(**{k: ac[k] for k in det_keys})
            comps = [int(c) for c in ac["comparisons"]]
            det = detect_associations(
                diag, trace, parameters=params,
                systems=None if user < 0 else [user],
                comparisons={user: comps} if user >= 0 and comps else None)
            _compare_the_shown_system(det, diag, trace, params, user if user >= 0 else None)
            choice = association_choice(det, diag, user if user >= 0 else None)
            row = choice.iloc[0]
            chosen = [int(row["system"])] + [int(c) for c in str(row["comparisons"]).split()]
            n = len(view)
            k_min = int(row["snapshot_min"]) if row["snapshot_min"] >= 0 else n - 1
            maps = system_map_table(view, {c: diag.member_sets[c] for c in chosen
                                           if c in diag.member_sets},
                                    sorted({0, k_min, n - 1}), history=hist,
                                    background=int(ac["map_background"]))
            for name, df in (("systems", diag.systems), ("members", diag.members),
                             ("final_sinks", diag.final_sinks), ("evidence", det.evidence),
                             ("comparisons", det.comparisons), ("choice", choice),
                             ("maps", maps)):
                save_table(_int_ids(df), os.path.join(folder, f"{name}.h5"))
            return {"systems": len(systems), "candidates": int(len(det.candidates)),
                    "system": int(row["system"]), "flagged": bool(row["flagged"])}
        keys = [os.path.basename(f) for f in cluster_folders]
        return self._cached("associations", (ac, self.config["tracing"], keys,
                                             self.keys["history"]), compute)

    # -- run ---------------------------------------------------------------
    def run(self, stages=ALL_STAGES):
        """Run the named stages in order and return a `PipelineResult`.

        Stages before the last one named run too when a later stage needs them
        (e.g. ``("figure_data",)`` also runs the history, clusters, trace,
        sink and cluster tables); by default every stage runs.
        """
        try:
            return self._run(stages)
        finally:
            if self._dask is not None:
                self._dask.close()
                self._dask = None

    def _run(self, stages):
        t0 = time.perf_counter()
        want = _with_dependencies(stages)
        index = self.stage_series()
        if "history" in want:
            self.stage_history(index)
        folders, n = self.stage_clusters(index) if "clusters" in want else ([], 0)
        self.computed["clusters"] = n
        trace_folder = None
        if "trace" in want:
            trace_folder, did = self.stage_trace(folders)
            self.computed["trace"] = int(did)
        steps = {"potential_change": lambda: self.stage_potential_change(folders),
                 "totals": lambda: self.stage_totals(folders, index),
                 "sink_table": self.stage_sink_table,
                 "cluster_table": self.stage_cluster_table,
                 "cluster_reservoirs": self.stage_cluster_reservoirs,
                 "reservoirs": self.stage_reservoirs, "presink": self.stage_presink,
                 "timescales": self.stage_timescales,
                 "density_mass": self.stage_density_mass,
                 "figure_data": self.stage_figure_data, "maps": self.stage_maps,
                 "associations": lambda: self.stage_associations(folders)}
        for name in TABLE_STAGES:
            if name in want:
                steps[name]()
        self.computed["seconds"] = time.perf_counter() - t0
        result = PipelineResult(self.out, index, folders, trace_folder,
                                dict(self.computed), dict(self.folders),
                                source=_source_text(self.source), config=self.config)
        result.save()
        return result


#: Which stages each stage needs.
_NEEDS = {"history": (), "clusters": ("history",), "trace": ("clusters",),
          "potential_change": ("clusters",), "totals": ("clusters",),
          "sink_table": ("history", "trace"), "cluster_table": ("history", "trace"),
          "cluster_reservoirs": ("cluster_table",), "reservoirs": ("history",),
          "presink": ("history",), "timescales": ("history",),
          "density_mass": ("history",),
          "figure_data": ("sink_table", "cluster_table", "cluster_reservoirs"),
          "maps": ("history", "cluster_table"),
          "associations": ("history", "trace")}


def _with_dependencies(stages):
    want = set()

    def add(s):
        if s in want or s == "series":
            return
        if s not in _NEEDS:
            raise ValueError(f"unknown stage {s!r}; stages: {', '.join(ALL_STAGES)}")
        want.add(s)
        for d in _NEEDS[s]:
            add(d)
    for s in stages:
        add(s)
    return want


def _compare_the_shown_system(det, diag, trace, params, user):
    """Give the system chapter 7 shows comparison clusters when the detector
    chose none for it (it chooses them for candidates and named systems only,
    so the best-scoring system of a run without a candidate has none)."""
    import math
    from clustertrace.associations import choose_comparisons, chosen_system
    name, _, ev = chosen_system(det.evidence, user)
    if len(det.comparisons) and (det.comparisons["system"] == name).any():
        return
    snap = ev["snapshot_min"] if ev is not None else math.nan
    if not math.isfinite(snap):
        snap = int(diag.of(name)["snapshot"].iloc[-1])
    extra = choose_comparisons(diag, name, int(snap), trace=trace, parameters=params)
    units = det.comparisons.attrs.get("units", {})
    det.comparisons = pd.concat([det.comparisons, extra], ignore_index=True) \
        if len(det.comparisons) else extra
    det.comparisons.attrs["units"] = dict(units)


def _int_ids(df, columns=("system", "comparison", "duplicate_of", "host_cluster")):
    """Traced-cluster id columns as int64 (None / NaN -> -1), so that they are
    stored as numbers, not as the text HDF5 gets for object columns."""
    out = df.copy()
    out.attrs = dict(df.attrs)
    for c in columns:
        if c in out.columns and out[c].dtype == object:
            out[c] = np.array([-1 if v is None or (isinstance(v, float) and not v == v)
                               else int(v) for v in out[c]], np.int64)
    return out


def _softening(text):
    """The ``tables.softening`` setting as `presink_profiles` takes it."""
    if text == "h":
        return "h"
    if text in ("none", ""):
        return None
    try:
        return float(text)
    except ValueError:
        from .config import ConfigError
        raise ConfigError(f"tables.softening = {text!r}: expected 'h', 'none' or a "
                          "length in pc such as '0.01'") from None


def _source_text(source):
    if isinstance(source, (str, os.PathLike)):
        return os.path.abspath(os.fspath(source))
    return json.dumps([os.path.abspath(os.fspath(s)) for s in source])
