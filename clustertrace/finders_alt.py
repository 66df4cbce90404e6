"""Comparison cluster finders behind `clustertrace.find_clusters`.

``method="fof"``: friends-of-friends (two sinks closer than the linking
length are in the same group; groups are the connected components of that
graph: `scipy.spatial.cKDTree.query_pairs` and
`scipy.sparse.csgraph.connected_components`).

``method="hdbscan"``: `sklearn.cluster.HDBSCAN` on the positions.

Both return raw labels only; `clustertrace.finder.find_clusters` then applies
the same minimum-size and boundness cuts (`clustertrace.finder.apply_cuts`)
as it does for the potential finder, so that the methods are compared under
the same cuts.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .core import units as cu

__all__ = ["fof_labels", "hdbscan_labels", "default_linking_length"]


@cu.code_units(pos=cu.LENGTH)
def default_linking_length(pos, b=0.2):
    """b times the mean separation, (V / N)^(1/3), with V the bounding box [pc]."""
    pos = np.asarray(pos, float)
    if len(pos) < 2:
        return 1.0
    side = np.ptp(pos, axis=0)
    side = np.where(side > 0, side, side.max() if side.max() > 0 else 1.0)
    return float(b * (np.prod(side) / len(pos)) ** (1.0 / 3.0))


@cu.code_units(pos=cu.LENGTH, linking_length=cu.LENGTH)
def fof_labels(pos, *, linking_length=None, min_members=6):
    """Friends-of-friends groups.

    Parameters
    ----------
    pos : ndarray, shape (N, 3)
        Positions [pc].
    linking_length : float or Quantity, optional
        Linking length [pc]; default `default_linking_length` (0.2 times the
        mean separation in the bounding box).
    min_members : int
        Groups smaller than this get -1 here already (the cut is applied
        again, with the boundness cut, by the caller).

    Returns
    -------
    labels : ndarray of int
        Group of each sink, numbered by decreasing size, -1 for groups below
        ``min_members``.
    used : dict
        The parameters used (``linking_length`` in pc).
    """
    pos = np.asarray(pos, float)
    n = len(pos)
    ll = (default_linking_length(pos) if linking_length is None
          else float(cu.to_code(linking_length, cu.LENGTH, name="linking_length")))
    if not ll > 0:
        raise ValueError(f"linking_length: expected a positive length, got {ll}")
    if n == 0:
        return np.zeros(0, np.int64), {"linking_length": ll}
    pairs = cKDTree(pos).query_pairs(ll, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    counts = np.bincount(comp)
    # renumber by decreasing size (ties by first member), deterministic
    first = np.full(len(counts), n)
    np.minimum.at(first, comp, np.arange(n))
    rank = np.lexsort((first, -counts))
    new = np.empty(len(counts), np.int64)
    new[rank] = np.arange(len(counts))
    labels = new[comp]
    labels[counts[comp] < min_members] = -1
    return labels, {"linking_length": ll}


@cu.code_units(pos=cu.LENGTH)
def hdbscan_labels(pos, *, min_cluster_size=None, min_samples=None, min_members=6, **kwargs):
    """HDBSCAN groups (scikit-learn).

    Parameters
    ----------
    pos : ndarray, shape (N, 3)
        Positions [pc].
    min_cluster_size : int, optional
        Default ``min_members``.
    min_samples : int, optional
        Default ``min_cluster_size`` (scikit-learn's default).
    min_members : int
        Minimum cluster size of the later cut.
    **kwargs
        Passed to `sklearn.cluster.HDBSCAN` (e.g. ``cluster_selection_epsilon``
        in pc, ``cluster_selection_method``).

    Returns
    -------
    labels : ndarray of int
        HDBSCAN's labels (-1 noise).
    used : dict
        The parameters used.
    """
    from sklearn.cluster import HDBSCAN
    pos = np.asarray(pos, float)
    mcs = int(min_members if min_cluster_size is None else min_cluster_size)
    if mcs < 2:
        raise ValueError(f"min_cluster_size: expected an integer >= 2, got {mcs}")
    used = {"min_cluster_size": mcs, "min_samples": min_samples, **kwargs}
    if len(pos) < max(mcs, 2):
        return np.full(len(pos), -1, np.int64), used
    kwargs.setdefault("copy", True)
    model = HDBSCAN(min_cluster_size=mcs, min_samples=min_samples, **kwargs)
    labels = model.fit_predict(pos).astype(np.int64)
    return labels, used
