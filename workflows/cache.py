"""On-disk, content-keyed storage of stage outputs.

Every stage result lives under ``<root>/<stage>/<key>/``, where ``key`` is a
hash of everything the result depends on: the stage's name and version, its
parameters, the keys of its inputs and (for stages that read snapshots) the
fingerprints of the files.  A result is complete only when its ``done.json``
manifest exists; the manifest is written last, by rename, so a run killed
halfway leaves either a complete result or one that is recomputed.

Tables are stored as HDF5 files with one dataset per column (no pandas HDF
backend needed) and the units of each column as attributes.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil

import h5py
import numpy as np
import pandas as pd

from clustertrace.core.atomic import atomic_hdf5, atomic_path


def fingerprint_file(path) -> dict:
    """What identifies a file's content cheaply: absolute path, size, mtime."""
    st = os.stat(path)
    return {"path": os.path.abspath(path), "size": st.st_size,
            "mtime_ns": st.st_mtime_ns}


def make_key(*parts) -> str:
    """A short stable hash of JSON-serialisable parts (dict keys sorted)."""
    text = json.dumps(parts, sort_keys=True, default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _json_default(obj):
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if hasattr(obj, "__dict__"):
        return obj.__dict__
    return str(obj)


def plain(obj):
    """``obj`` with numpy scalars and arrays as Python numbers and lists (the
    JSON form `make_key` and `atomic_write_json` use)."""
    return json.loads(json.dumps(obj, default=_json_default))


def atomic_write_json(path, obj):
    """Write JSON to ``path`` through a temporary file and a rename
    (`clustertrace.core.atomic.atomic_path`)."""
    with atomic_path(path, suffix=".json") as tmp, open(tmp, "w") as fh:
        json.dump(obj, fh, indent=1, sort_keys=True, default=_json_default)


def save_table(df: pd.DataFrame, path):
    """Store a DataFrame in HDF5, one dataset per column, atomically.

    ``df.attrs`` (e.g. ``{"units": {"mass": "Msun"}}``) is kept as JSON.
    """
    with atomic_hdf5(path, suffix=".h5") as f:
        f.attrs["columns"] = json.dumps([str(c) for c in df.columns])
        f.attrs["attrs_json"] = json.dumps(df.attrs, default=_json_default)
        for c in df.columns:
            col = df[c]
            if col.dtype == object or pd.api.types.is_string_dtype(col.dtype):
                f.create_dataset(str(c), data=col.astype(str).to_numpy().astype("S"))
                f[str(c)].attrs["kind"] = "str"
            elif pd.api.types.is_bool_dtype(col.dtype):
                f.create_dataset(str(c), data=col.to_numpy(dtype=np.int8))
                f[str(c)].attrs["kind"] = "bool"
            else:
                f.create_dataset(str(c), data=col.to_numpy())


def load_table(path) -> pd.DataFrame:
    """Read a table written by `save_table`."""
    with h5py.File(path, "r") as f:
        cols = json.loads(f.attrs["columns"])
        data = {}
        for c in cols:
            ds = f[c]
            kind = ds.attrs.get("kind", "")
            arr = ds[...]
            if kind == "str":
                arr = arr.astype(str)
            elif kind == "bool":
                arr = arr.astype(bool)
            data[c] = arr
        df = pd.DataFrame(data, columns=cols)
        df.attrs.update(json.loads(f.attrs.get("attrs_json", "{}")))
    return df


class Store:
    """The folder of cached stage results.

    Parameters
    ----------
    root : str
        Folder; created when needed.
    """

    def __init__(self, root):
        self.root = os.fspath(root)

    def folder(self, stage, key):
        """Where the result of ``stage`` with ``key`` lives."""
        return os.path.join(self.root, stage, key)

    def is_done(self, stage, key) -> bool:
        """True when a complete result exists."""
        return os.path.exists(os.path.join(self.folder(stage, key), "done.json"))

    def begin(self, stage, key) -> str:
        """Start (or restart) writing a result: a fresh, empty folder."""
        folder = self.folder(stage, key)
        if os.path.exists(folder):
            shutil.rmtree(folder)
        os.makedirs(folder)
        return folder

    def finish(self, stage, key, manifest: dict):
        """Mark a result complete by writing its manifest last."""
        atomic_write_json(os.path.join(self.folder(stage, key), "done.json"), manifest)

    def manifest(self, stage, key) -> dict:
        """The manifest of a complete result."""
        with open(os.path.join(self.folder(stage, key), "done.json")) as fh:
            return json.load(fh)
