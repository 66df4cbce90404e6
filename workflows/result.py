"""The result of a pipeline run: where each stage's tables are, and what they say.

`PipelineResult.from_dir` is the one loader of a finished run: it reads the
run record ``OUT/run.json`` that `workflows.pipeline.Pipeline.run` writes, and
its `table` method opens any stage table.  The same tables are exported in
open formats under ``OUT/tables/`` (`workflows.export`), readable without
this package.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import pandas as pd

from .cache import atomic_write_json, load_table

__all__ = ["PipelineResult", "MissingInput", "RUN_RECORD"]

#: Name of the run record written into the output folder.
RUN_RECORD = "run.json"


class MissingInput(LookupError):
    """A stage output a figure needs does not exist (the reason says why)."""


@dataclass
class PipelineResult:
    """Where each stage's results are, and what they say.

    ``folders`` maps stage name -> result folder; for ``maps`` the folder
    holds ``index.json`` (map name -> folder of that map).  ``skipped``
    lists the snapshots left out as unreadable (``run.skip_damaged``), as
    ``{"file": path, "reason": text}``.
    """

    out: str
    series: pd.DataFrame
    cluster_folders: list
    trace_folder: str | None = None
    computed: dict = field(default_factory=dict)
    folders: dict = field(default_factory=dict)
    source: str = ""
    config: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)

    def sink_labels(self, i) -> pd.DataFrame:
        """Per-sink cluster labels of snapshot ``i`` (a table)."""
        return load_table(os.path.join(self.cluster_folders[i], "sinks.h5"))

    def clusters(self, i) -> pd.DataFrame:
        """The cluster table of snapshot ``i``."""
        return load_table(os.path.join(self.cluster_folders[i], "clusters.h5"))

    def trace_table(self, name) -> pd.DataFrame:
        """A table of the trace stage: ``events``, ``tracks``, ``lifetimes``, ``labels``,
        ``budget`` or ``bridges`` (`clustertrace.tracing.TraceResult`); `MissingInput`
        when the trace stage did not run."""
        if self.trace_folder is None:
            raise MissingInput("the trace stage did not run")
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
               "computed": self.computed, "skipped": self.skipped,
               "series": self.series.to_dict("list")}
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
                   rec.get("source", ""), rec.get("config", {}), rec.get("skipped", []))
