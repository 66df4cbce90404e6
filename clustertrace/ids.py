"""Looking up particles and sinks by id.

Two small vector tools used across the analysis: the rows of a snapshot whose
ids are in a set (`rows_of`, blockwise so that memory stays that of one
block) and per-row labels from an id -> label mapping (`label_array`).
"""
from __future__ import annotations

import numpy as np

__all__ = ["rows_of", "label_array"]


def rows_of(ids, wanted, block=1 << 20):
    """Rows of ``ids`` whose value is in ``wanted``, in row order.

    Parameters
    ----------
    ids : (N,) array_like
        Particle ids of a snapshot's rows.
    wanted : array_like
        Ids to find (any order, duplicates allowed).
    block : int
        Rows of ``ids`` handled at once.

    Returns
    -------
    (K,) int64 ndarray
        Increasing row indices.

    Notes
    -----

    In blocks of ``ids``, so that the temporaries are those of one block (np.isin
    on the whole makes several arrays the size of ``ids``, or sorts them): a
    look-up table over the range of ``wanted`` when it is not much larger
    than ``ids``, else a binary search in the sorted ``wanted``.
    """
    ids = np.asarray(ids)
    w = np.sort(np.asarray(wanted).ravel())     # (np.unique: slow hash path in numpy 2.4)
    if not len(ids) or not len(w):
        return np.zeros(0, np.int64)
    table = (ids.dtype.kind in "iu" and w.dtype.kind in "iu"
             and int(w[-1]) - int(w[0]) <= 2 * len(ids) + (1 << 20))
    out = []
    for a in range(0, len(ids), block):
        b = ids[a:a + block]
        if table:
            hit = np.isin(b, w, kind="table")
        else:
            j = np.searchsorted(w, b)
            np.minimum(j, len(w) - 1, out=j)
            hit = w[j] == b
        out.append(a + np.flatnonzero(hit))
    return np.concatenate(out)


def label_array(mapping, sink_ids):
    """Per-row labels from a ``{sink id: label}`` mapping.

    Parameters
    ----------
    mapping : dict
        Sink id -> label (e.g. a cluster id).
    sink_ids : (N,) int array_like
        The ids of the rows.

    Returns
    -------
    (N,) int64 ndarray
        ``mapping[id]``, or -1 where the id is not in the mapping.
    """
    sink_ids = np.asarray(sink_ids, dtype=np.int64)
    out = np.full(len(sink_ids), -1, dtype=np.int64)
    if mapping:
        keys = np.fromiter(mapping.keys(), dtype=np.int64, count=len(mapping))
        vals = np.fromiter(mapping.values(), dtype=np.int64, count=len(mapping))
        o = np.argsort(keys)
        keys, vals = keys[o], vals[o]
        j = np.clip(np.searchsorted(keys, sink_ids), 0, len(keys) - 1)
        hit = keys[j] == sink_ids
        out[hit] = vals[j[hit]]
    return out
