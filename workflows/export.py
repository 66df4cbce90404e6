"""The pipeline's tables in open formats, under ``OUT/tables/``.

Every table of every stage (except the map pixels of the ``maps`` stage,
which the figures show) is written as ECSV (Enhanced Character Separated
Values, https://github.com/astropy/astropy-APEs/blob/main/APE6.rst): a CSV
file, comma-separated, whose ``#`` header gives each column's type and unit
and the table's metadata (``attrs``: epochs, radii, ...).  Both of these
read it without this package::

    astropy.table.QTable.read("OUT/tables/trace/events.ecsv")   # columns with units
    pandas.read_csv("OUT/tables/trace/events.ecsv", comment="#")

Layout: ``OUT/tables/<stage>/<table>.ecsv`` (the names of
`workflows.result.PipelineResult.table`), ``clusters/sinks.ecsv`` and
``clusters/clusters.ecsv`` (the finder's per-snapshot results, one table
with ``snapshot`` and ``time`` [Myr] columns), the merger tree as
``trace/tree.graphml`` (GraphML) and ``trace/tree.json`` (node-link JSON),
and ``index.json`` (every file: stage, table, rows, the unit of each
column; and the stage keys it was exported from).

The folder is written whole into a temporary folder beside it and then put
in place by renames, so ``OUT/tables`` is always one run's complete export;
a rerun whose stage keys are unchanged keeps it as it is.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings

import numpy as np
import pandas as pd

from clustertrace.core.atomic import atomic_path

from .cache import atomic_write_json, load_table, plain

__all__ = ["export_tables", "write_ecsv", "read_ecsv", "to_astropy", "unit_of",
           "TABLES_DIR", "INDEX"]

#: Folder of the exported tables, in the output folder.
TABLES_DIR = "tables"
#: Index of the exported files, in `TABLES_DIR`.
INDEX = "index.json"
#: Stages whose tables are not exported (map pixels: drawn by the figures).
NOT_EXPORTED = ("maps",)


def unit_of(text):
    """The astropy unit of a table's ``attrs["units"]`` entry.

    Parameters
    ----------
    text : str
        E.g. ``"Msun"``, ``"cm2 / s2"``, ``"dimensionless"``; "" = no unit.

    Returns
    -------
    astropy.units.UnitBase or None
        None for "", an `astropy.units.UnrecognizedUnit` (kept as text in
        the file) for what astropy does not parse (e.g. a unit name of another package).
    """
    import astropy.units as u
    if not text:
        return None
    if text == "dimensionless":
        return u.dimensionless_unscaled
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", u.UnitsWarning)
        return u.Unit(text, parse_strict="silent")


def to_astropy(df: pd.DataFrame):
    """A DataFrame as an `astropy.table.Table`: units from ``attrs["units"]``,
    the other ``attrs`` as ``meta``.

    Parameters
    ----------
    df : DataFrame
        Columns of numbers, booleans or text.

    Returns
    -------
    astropy.table.Table
    """
    from astropy.table import Column, Table
    units = dict(df.attrs.get("units", {}) or {})
    t = Table()
    for c in df.columns:
        col = df[c]
        unit = unit_of(units.get(c, ""))
        if not len(col) and unit is not None:
            data = np.zeros(0)     # an empty column with a unit is a number (the cache
            # keeps empty columns of unknown type as text)
        elif col.dtype == object or pd.api.types.is_string_dtype(col.dtype):
            data = col.astype(str).to_numpy().astype(str)
        else:
            data = col.to_numpy()
        t[str(c)] = Column(data, unit=unit)
    t.meta.update(plain({k: v for k, v in df.attrs.items() if k != "units"}))
    return t


def write_ecsv(df: pd.DataFrame, path):
    """Write a DataFrame as comma-separated ECSV with its units, atomically.

    Parameters
    ----------
    df : DataFrame
        The table (units in ``attrs["units"]``).
    path : str
        The file; written under a temporary name and renamed.
    """
    with atomic_path(path, suffix=".ecsv") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")   # unrecognised units are kept as text
        to_astropy(df).write(tmp, format="ascii.ecsv", delimiter=",", overwrite=True)


def read_ecsv(path) -> pd.DataFrame:
    """Read an exported table back as a DataFrame with ``attrs["units"]``.

    (Without this package: ``astropy.table.Table.read(path).to_pandas()`` or
    ``pandas.read_csv(path, comment="#")``.)
    """
    from astropy.table import Table
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = Table.read(path, format="ascii.ecsv")
    df = pd.DataFrame({c: np.asarray(t[c]) for c in t.colnames}, columns=t.colnames)
    df.attrs.update(dict(t.meta))
    df.attrs["units"] = {c: t[c].unit.to_string() for c in t.colnames
                         if t[c].unit is not None}
    return df


def _stage_tables(folder):
    """The ``.h5`` tables of a stage folder (name -> path), sorted."""
    return {f[:-3]: os.path.join(folder, f) for f in sorted(os.listdir(folder))
            if f.endswith(".h5") and not f.startswith(".")}


def _per_snapshot(result, name):
    """The per-snapshot finder tables ``name`` of the clusters stage as one table."""
    parts = []
    for i, folder in enumerate(result.cluster_folders):
        df = load_table(os.path.join(folder, f"{name}.h5"))
        units = dict(df.attrs.get("units", {}))
        time = float(df.attrs["time"]) if "time" in df.attrs else \
            float(result.series["time"].iloc[i])
        df = df.copy()
        df.insert(0, "time", time)
        df.insert(0, "snapshot", i)
        df.attrs = {"units": {**units, "time": "Myr"}}
        parts.append(df)
    if not parts:
        return None
    out = pd.concat(parts, ignore_index=True)
    out.attrs = {"units": {k: v for p in parts for k, v in p.attrs["units"].items()}}
    return out


def _entry(df, stage, table):
    units = df.attrs.get("units", {}) or {}
    return {"stage": stage, "table": table, "rows": int(len(df)),
            "units": {str(c): units.get(c, "") for c in df.columns}}


def export_tables(result, *, force=False) -> str:
    """Export a run's tables under ``OUT/tables`` (see the module docstring).

    Parameters
    ----------
    result : workflows.result.PipelineResult
        The run (``PipelineResult.from_dir(OUT)`` or `Pipeline.run`'s).
    force : bool
        Rewrite even when the export of the same stage keys exists.

    Returns
    -------
    str
        The tables folder.
    """
    out = os.path.join(result.out, TABLES_DIR)
    keys = {st: os.path.basename(f) for st, f in sorted(result.folders.items())
            if f is not None}
    keys["clusters"] = [os.path.basename(f) for f in result.cluster_folders]
    index_path = os.path.join(out, INDEX)
    if not force and os.path.exists(index_path):
        with open(index_path) as fh:
            if json.load(fh).get("stage_keys") == keys:
                return out
    os.makedirs(result.out, exist_ok=True)
    tmp = tempfile.mkdtemp(dir=result.out, prefix=".tables-")
    try:
        files = {}

        def put(df, stage, table):
            rel = f"{stage}/{table}.ecsv"
            write_ecsv(df, os.path.join(tmp, rel))
            files[rel] = _entry(df, stage, table)
        for name in ("sinks", "clusters"):
            df = _per_snapshot(result, name)
            if df is not None:
                put(df, "clusters", name)
        for stage, folder in sorted(result.folders.items()):
            if folder is None or stage in NOT_EXPORTED or not os.path.isdir(folder):
                continue
            for table, path in _stage_tables(folder).items():
                put(load_table(path), stage, table)
            if stage == "trace":
                for tree in ("tree.graphml", "tree.json"):
                    src = os.path.join(folder, tree)
                    if os.path.exists(src):
                        shutil.copyfile(src, os.path.join(tmp, "trace", tree))
                        files[f"trace/{tree}"] = {"stage": "trace", "table": "merger tree"}
        atomic_write_json(os.path.join(tmp, INDEX),
                          {"format": "ECSV (comma-separated); merger tree GraphML and "
                                     "node-link JSON", "files": files, "stage_keys": keys})
        os.chmod(tmp, 0o755)
        old = None
        if os.path.exists(out):
            old = tempfile.mkdtemp(dir=result.out, prefix=".tables-old-")
            os.replace(out, os.path.join(old, TABLES_DIR))
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
