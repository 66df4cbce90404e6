"""The pipeline's task functions: top-level (picklable) so that dask workers run them.

Each task opens what it reads itself (a snapshot file, the series) and
writes its tables itself or returns a table, so that only paths, indices and
small arguments travel through the scheduler.
"""
from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import pandas as pd

from clustertrace import open_series
from .cache import save_table

__all__ = ["Subseries", "on_snapshots", "series_call_task", "clusters_task"]


class Subseries(Sequence):
    """Snapshots ``indices`` of a series, as a series (a chunk task's input).

    Parameters
    ----------
    series : sequence of Snapshot
        With ``times``.
    indices : sequence of int
        The snapshots taken, in order.
    """

    def __init__(self, series, indices):
        self.series, self.indices = series, [int(k) for k in indices]
        self.times = np.asarray(series.times, dtype=float)[self.indices]

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, k):
        return self.series[self.indices[k]]


def on_snapshots(view, *args, func, indices):
    """``func(series, *args)`` over the snapshots ``indices`` of ``view`` (one
    chunk of `workflows.pipeline.Pipeline.map_series`).

    Parameters
    ----------
    view : sequence of Snapshot
        The series.
    *args
        Passed on to ``func``.
    func : callable
        A table function whose rows of a snapshot depend on that snapshot alone.
    indices : sequence of int
        The chunk.

    Returns
    -------
    object
        What ``func`` returns (a table).
    """
    return func(Subseries(view, indices), *args)


def series_call_task(source, fmt, sink_id_table, func, *args, **kwargs):
    """Dask task: ``func(view, *args, **kwargs)`` on the pipeline's view of the
    series, opened where the task runs.

    Parameters
    ----------
    source : str or list of str
        What `clustertrace.open_series` accepts.
    fmt : str
        Format name ("" = detect).
    sink_id_table : DataFrame or None
        The reconstruction's persistent sink ids (`workflows.series_view.SeriesView`).
    func : callable
        Called on the view.
    *args, **kwargs
        Passed on to ``func``.

    Returns
    -------
    object
        What ``func`` returns.
    """
    from .series_view import SeriesView
    view = SeriesView(open_series(source, format=fmt or None), sink_id_table)
    return func(view, *args, **kwargs)


def clusters_task(path, fmt, finder_cfg, folder, sink_ids=None):
    """Find clusters in one snapshot and store the result in ``folder``.

    Parameters
    ----------
    path : str
        Snapshot file.
    fmt : str
        Format name ("" = detect).
    finder_cfg : workflows.config.FinderConfig or dict
        The ``[finder]`` configuration; the keys its method takes are
        `clustertrace.finder.FinderParameters.METHOD_KEYS`.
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
    from .config import FinderConfig
    if not isinstance(finder_cfg, FinderConfig):
        finder_cfg = FinderConfig(**dict(finder_cfg))
    snap = open_snapshot(path, format=fmt or None)
    sinks = snap.sinks
    n = len(sinks)
    if n:
        if sink_ids is not None:
            ids = np.asarray(sink_ids, np.int64)
        else:
            ids = sinks["id"] if "id" in sinks else np.arange(1, n + 1)
        vel = sinks["vel"] if "vel" in sinks else None
        res = find_clusters(sinks["pos"], sinks["mass"], vel, **finder_cfg.find_kwargs())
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
