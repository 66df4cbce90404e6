"""Local and enclosed gravitational potentials of sinks (thesis 4.1.1, 4.1.4).

Eq. 4.1, the *local* potential of sink i from the other sinks within
``r_pot_out``, smoothed by ``epsilon``::

    Phi_i = -G sum_{j != i, R_ij < R_out} m_j / (R_ij + eps)

A sink with no neighbour within ``r_pot_out`` has Phi_i = 0.

Eq. 4.2, the *enclosed* potential of a candidate sink k relative to the centre
of mass of a cluster, from all sinks j within ``r_pot_out`` of that centre
(R_j is the distance of sink j from it, R_k that of the candidate).  Two
readings are offered (see ``docs/finder.md``):

``"spherical"`` (default; the potential of a spherical mass distribution)::

    Phi_enc(R_k) = -G [ sum_{R_j < R_k} m_j / (R_k + eps)
                        + sum_{R_k <= R_j < R_out} m_j / (R_j + eps) ]

``"literal"`` (eq. 4.2 as printed, 1/R_j inside and 1/R_k outside)::

    Phi_enc(R_k) = -G [ sum_{R_j < R_k} m_j / (R_j + eps)
                        + sum_{R_k <= R_j < R_out} m_j / (R_k + eps) ]

In both, the candidate itself is left out and, for R_k >= R_out, the value is
held at its value at R_out (the flat continuation: the interior sum over all
sinks within R_out and an empty exterior sum).  ``eps`` is added to every
distance, as in eq. 4.1, so that a sink at the centre of mass gives a finite
value (the printed equation has no smoothing).

Also here: `potential_change_data`, the data of thesis Fig. 4.1 (ratio of
the local potentials of each sink at successive snapshots against their
mean), and `potential_change_scatter`, its binned scatter, to choose the
background threshold Phi_bg of a run.

All potentials are in code units (pc/Myr)^2 unless a name ends in ``_cgs``
(cm^2 s^-2, the thesis unit).
"""
from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from .core import columns as cc
from .core import units as cu
from .sink_identity import merged_mask

__all__ = ["local_potential", "local_potential_sorted", "spatial_order", "local_potential_naive", "enclosed_potential",
           "potential_change_data", "potential_change_scatter", "ENCLOSED_FORMS",
           "BEYOND_FORMS"]

ENCLOSED_FORMS = ("spherical", "literal")
BEYOND_FORMS = ("flat", "none")

#: Default bound on the sink pairs held in memory at once by the local
#: potential (the distances of one dense block, or the pairs of one sparse
#: chunk): 4,194,304 pairs, 32 MiB per float64 array of them.
MAX_PAIRS = 1 << 22
# Pairs per dense block when max_pairs allows (speed only: a block (1 MiB)
# and its mask stay in the 2 MiB L2 cache of the benchmark machine; 2^16 to
# 2^20 measured 4.9-6.6 ns per pair, 2^17 the fastest).
_BLOCK = 1 << 17
# A cell is dense when (its sinks) x (sinks in the 5 x 5 x 5 cells around it)
# reaches this (only speed depends on it): a dense cell costs one Python
# iteration of ~15 numpy calls (~40 us) plus ~5 ns per pair evaluated, a
# sparse sink ~65-150 ns per pair (the tree query and the sums over the pair
# list).
_DENSE_MIN = 2048
# Rows per dense block at most: the h x h square of a block's own rows is
# evaluated in both orders, so h << the columns keeps that waste small.
_ROWS = 128


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, r_pot_out=cu.LENGTH, epsilon=cu.LENGTH)
def local_potential(pos, mass, r_pot_out=2.0, epsilon=0.05, *, max_pairs=None):
    """Local potential of every sink from its neighbours (thesis eq. 4.1).

    Parameters
    ----------
    pos : ndarray, shape (N, 3)
        Sink positions [pc].
    mass : ndarray, shape (N,)
        Sink masses [Msun].
    r_pot_out : float
        Outer radius [pc]: only sinks closer than this contribute.
    epsilon : float
        Smoothing length added to every distance [pc].
    max_pairs : int, optional
        Largest number of sink pairs held in memory at once (default
        `MAX_PAIRS`); see `local_potential_sorted`.

    Returns
    -------
    ndarray, shape (N,)
        Phi_i [(pc/Myr)^2], <= 0; exactly 0 for a sink with no neighbour
        within ``r_pot_out``.

    Notes
    -----
    Exact pair sums (each pair's own distance) over cells of side
    ``r_pot_out / 2``, in memory O(N + max_pairs) and time O(N log N + P)
    for P pairs within ``r_pot_out``; see `local_potential_sorted`.
    """
    return local_potential_sorted(pos, mass, r_pot_out, epsilon, max_pairs=max_pairs)


@cu.code_units(pos=cu.LENGTH)
def spatial_order(pos, tree=None):
    """A permutation that puts points in the leaf order of a KD-tree."""
    tree = cKDTree(pos) if tree is None else tree
    return np.asarray(tree.indices, dtype=np.intp)


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, r_pot_out=cu.LENGTH, epsilon=cu.LENGTH)
def local_potential_sorted(pos, mass, r_pot_out=2.0, epsilon=0.05, *, tree=None,
                           max_pairs=None, dense_min=None, stats=None):
    """Eq. 4.1 by cells, in bounded memory (the work of `local_potential`).

    Parameters
    ----------
    pos : ndarray, shape (N, 3)
        Sink positions [pc], in any order (the finder passes them in
        `spatial_order`; the result depends on the order only by rounding).
    mass : ndarray, shape (N,)
        Sink masses [Msun].
    r_pot_out : float
        Outer radius [pc].
    epsilon : float
        Smoothing length [pc].
    tree : cKDTree, optional
        Not needed (the cells are made here); accepted so that callers that
        built one may pass it.
    max_pairs : int, optional
        Largest number of sink pairs held in memory at once: the distances of
        one dense block, or the bound on the pairs of one sparse chunk
        (default `MAX_PAIRS`).  Beyond O(N) arrays, the peak memory is a few
        arrays of this many elements.
    dense_min : int, optional
        A cell is dense when (its sinks) x (sinks in the 5 x 5 x 5 cells
        around it) reaches this (default 2048, capped at ``max_pairs``).
        Only the speed depends on it.
    stats : dict, optional
        If given, filled with ``max_block_pairs`` (largest dense block),
        ``max_chunk_pairs`` (largest bound on the pairs of a sparse chunk;
        the pairs it held are fewer), ``max_pairs`` (the limit used),
        ``n_dense_cells``, ``n_sparse_sinks`` and ``dense_pairs_evaluated``.

    Returns
    -------
    ndarray, shape (N,)
        Phi_i [(pc/Myr)^2], <= 0; exactly 0 for a sink with no neighbour
        within ``r_pot_out``.

    Notes
    -----
    The sinks are binned in cubic cells of side ``r_pot_out / 2``, so every
    pair closer than ``r_pot_out`` lies in cells at most 2 apart along each
    axis (the 5 x 5 x 5 cells around a cell).  Cells are *dense* or *sparse*
    (``dense_min``).

    * Dense cells: for each, its sinks (rows) against the sinks of its own
      cell, of the dense cells in the half of its neighbourhood with larger
      cell keys, and of all sparse cells in its neighbourhood (columns), in
      blocks of at most ``max_pairs``: distances by
      `scipy.spatial.distance.cdist` (the difference of the coordinates, as
      in a pair list), ``1 / (R + eps)`` zeroed at ``R >= r_pot_out`` and on
      the diagonal, then row sums (Phi of the rows) and column sums (Phi of
      the partners) as BLAS matrix-vector products.  Every pair is
      evaluated once.
    * Sparse cells: pair lists, by chunks of consecutive sparse cells whose
      sinks have at most ``max_pairs`` sinks around them in all (a bound on
      their pairs known before any query): `cKDTree.query_pairs` inside the
      chunk and `cKDTree.sparse_distance_matrix` against the sparse sinks of
      the cells after it within reach.

    Why: `cKDTree.query_pairs` for all pairs at once needs 16 bytes per pair
    (1e6 sinks in 100 clusters of 6,000: 1.8e9 pairs, 29 GB, MemoryError on
    23 GB), and the query and the numpy sums over the list cost ~65 ns per
    pair (1e5 sinks in 100 Plummer spheres, 4.8e7 pairs: 3.1 s CPU); a dense
    block costs ~5-6 ns per pair evaluated (0.42 s for the same sinks; see
    ``docs/benchmarks.md``), sqrt and the division being a third of it.  The
    sums are exact pair sums (each pair's own distance, no expansion); they
    differ from a pair-list sum only in the order of the additions (a few
    1e-15 relative).
    """
    pos = np.ascontiguousarray(pos, dtype=float)
    mass = np.ascontiguousarray(mass, dtype=float)
    n = len(pos)
    if len(mass) != n:
        raise ValueError(f"mass: expected {n} values, got {len(mass)}")
    max_pairs = MAX_PAIRS if max_pairs is None else int(max_pairs)
    if max_pairs < 1:
        raise ValueError(f"max_pairs: expected a positive integer, got {max_pairs}")
    dense_min = min(_DENSE_MIN if dense_min is None else int(dense_min), max_pairs)
    st = {"max_block_pairs": 0, "max_chunk_pairs": 0, "max_pairs": max_pairs,
          "n_dense_cells": 0, "n_sparse_sinks": 0, "dense_pairs_evaluated": 0}
    acc = np.zeros(n)                      # sum_j m_j / (R_ij + eps)
    if n >= 2:
        r_out = float(r_pot_out)
        eps = float(epsilon)
        grid = _cell_keys(pos, r_out)
        with np.errstate(divide="ignore"):   # eps = 0 and coincident sinks: inf, as before
            if grid is None:
                # Positions spread over more than ~1e6 cells per axis: no int64
                # cell keys; every sink is "sparse", chunked by its exact
                # neighbour count (a chunk is one sink at least).
                cnt = cKDTree(pos).query_ball_point(pos, r_out, return_length=True)
                _onesided_sums(pos, mass, np.asarray(cnt, np.int64), r_out, eps,
                               max_pairs, acc, st)
            else:
                _cell_sums(pos, mass, grid, r_out, eps, max_pairs, dense_min, acc, st)
    if stats is not None:
        stats.update(st)
    return cu.G * (0.0 - acc)              # 0.0 - 0.0 = +0.0 for isolated sinks


def _cell_keys(pos, r_out):
    """Cell keys (int64) of cubic cells of side r_out / 2, with a 2-cell margin.

    Returns ``(key, dims)``, or None when the grid would overflow int64.  The
    side is enlarged by 1e-9 so that rounding in the binning cannot put two
    sinks closer than ``r_out`` more than 2 cells apart along an axis.
    """
    side = 0.5 * r_out * (1.0 + 1e-9)
    lo = pos.min(axis=0)
    span = (pos.max(axis=0) - lo) / side
    if not np.all(np.isfinite(span)) or np.prod(span + 6.0) > 2.0 ** 62:
        return None
    ijk = ((pos - lo) / side).astype(np.int64) + 2     # floor: the values are >= 0
    dims = ijk.max(axis=0) + 3
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    return key, (int(dims[0]), int(dims[1]), int(dims[2]))


def _prefix(cell_keys, cell_counts, n_grid):
    """A function q -> number of sinks (of these cells) with cell key < q.

    A dense table over the grid when it is small (one gather per query), else
    a binary search in the sorted keys.
    """
    if n_grid is not None:
        c = np.zeros(n_grid + 1, np.int64)
        c[cell_keys + 1] = cell_counts
        np.cumsum(c, out=c)
        return c.__getitem__
    starts = np.concatenate([[0], np.cumsum(cell_counts)])
    return lambda q: starts[np.searchsorted(cell_keys, q, "left")]


def _concat_ranges(starts, ends):
    """Indices of the ranges [starts, ends) concatenated (row-major order)."""
    lens = np.maximum(ends - starts, 0).ravel()
    starts = starts.ravel()
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, np.intp)
    before = np.cumsum(lens) - lens
    return np.repeat(starts - before, lens) + np.arange(total)


def _cell_sums(pos, mass, grid, r_out, eps, max_pairs, dense_min, acc, st):
    """Add sum_j m_j / (R_ij + eps) over the pairs closer than r_out to ``acc``."""
    key, dims = grid
    n = len(pos)
    order = np.argsort(key, kind="stable")
    ukeys, first, counts = np.unique(key[order], return_index=True, return_counts=True)
    del first
    n_grid = dims[0] * dims[1] * dims[2]
    n_grid = n_grid if n_grid <= max(4 * n, 1 << 21) else None
    ystep, xstep = dims[2], dims[1] * dims[2]
    # the 25 columns (x, y offsets) of the 5 x 5 x 5 cells around a cell; each
    # is the key range [k + off - 2, k + off + 2]
    offs = [dx * xstep + dy * ystep for dx in range(-2, 3) for dy in range(-2, 3)]
    fwd = [off for off in offs if off > 0]       # the 12 columns after a cell's own
    before_all = _prefix(ukeys, counts, n_grid)
    nnb = np.zeros(len(ukeys), np.int64)
    for off in offs:
        nnb += before_all(ukeys + (off + 3)) - before_all(ukeys + (off - 2))
    del before_all
    dense = counts * nnb >= dense_min
    pdense = np.repeat(dense, counts)
    didx, sidx = order[pdense], order[~pdense]          # cell-sorted, dense first
    del order, pdense
    nd = len(didx)
    st["n_dense_cells"] = int(dense.sum())
    st["n_sparse_sinks"] = len(sidx)
    allidx = np.concatenate([didx, sidx])
    apos, am = pos[allidx], mass[allidx]
    aacc = np.zeros(n)
    dk, dc = ukeys[dense], counts[dense]
    sk, sc = ukeys[~dense], counts[~dense]
    snb = nnb[~dense]
    del ukeys, counts, nnb, dense
    before_d = _prefix(dk, dc, n_grid) if nd else None
    before_s = _prefix(sk, sc, n_grid) if len(sidx) else None
    if len(sidx):
        _sparse_cell_sums(apos[nd:], am[nd:], sk, sc, snb, before_s, fwd, r_out, eps,
                          max_pairs, aacc[nd:], st)
    if nd:
        # columns of a dense cell: its own sinks and those of z + 1, z + 2
        # (one range), the dense sinks of the 12 forward columns, and the
        # sparse sinks of all 25 columns
        lo = [before_d(dk)]
        hi = [before_d(dk + 3)]
        for off in fwd:
            lo.append(before_d(dk + (off - 2)))
            hi.append(before_d(dk + (off + 3)))
        if len(sidx):
            for off in offs:
                lo.append(nd + before_s(dk + (off - 2)))
                hi.append(nd + before_s(dk + (off + 3)))
        lo = np.stack(lo, axis=1)
        hi = np.stack(hi, axis=1)
        _dense_cell_sums(apos, am, lo, hi, dc, r_out, eps, max_pairs, aacc, st)
    acc[allidx] += aacc


def _dense_cell_sums(apos, am, lo, hi, dc, r_out, eps, max_pairs, aacc, st):
    """The dense cells: row sums and column sums of 1 / (R + eps) blocks.

    Cell c owns the rows [lo[c, 0], lo[c, 0] + dc[c]); its columns are the
    ranges [lo[c], hi[c]) concatenated, the first ``dc[c]`` being the rows
    themselves (one-sided: only row sums; the diagonal is zeroed), the rest
    two-sided (row and column sums).
    """
    blk = min(_BLOCK, max_pairs)
    buf = np.empty(blk)
    fbuf = np.empty(blk, dtype=bool)
    ncol = np.maximum(hi - lo, 0).sum(axis=1)
    rows0 = lo[:, 0].tolist()
    dcl = dc.tolist()
    cap = max(blk, 1 << 22)               # column indices built per batch of cells
    csum = np.cumsum(ncol)
    max_block = 0
    evaluated = 0
    c_lo = 0
    ncell = len(dc)
    while c_lo < ncell:
        base = int(csum[c_lo - 1]) if c_lo else 0
        c_hi = int(np.searchsorted(csum, base + cap, "right"))
        c_hi = min(max(c_hi, c_lo + 1), ncell)
        idx = _concat_ranges(lo[c_lo:c_hi], hi[c_lo:c_hi])
        ends = (csum[c_lo:c_hi] - base).tolist()
        o0 = 0
        for c in range(c_lo, c_hi):
            o1 = ends[c - c_lo]
            cols = idx[o0:o1]
            o0 = o1
            nc = len(cols)
            r0 = rows0[c]
            nown = dcl[c]
            r1 = r0 + nown
            if nc < 2:
                continue
            cp = apos[cols]
            cm = am[cols]
            del cols
            col_acc = np.zeros(nc - nown)
            # rows [q0, q1) take the columns from their own first one on: the
            # h x h square (both orders, row sums only, diagonal zeroed), then
            # the rest of the cell's own sinks and the other cells' (row and
            # column sums), so every pair is evaluated once
            nr = min(max(1, blk // nc), _ROWS) if nc <= blk else 1
            for q0 in range(r0, r1, nr):
                q1 = min(q0 + nr, r1)
                h = q1 - q0
                k0 = q0 - r0                       # column of row q0 itself
                rows = apos[q0:q1]
                rm = am[q0:q1]
                cw = min(nc - k0, max(blk // h, 1))
                for c0 in range(k0, nc, cw):
                    c1 = min(c0 + cw, nc)
                    w = c1 - c0
                    d = buf[:h * w].reshape(h, w)
                    # R by cdist (coordinate differences, as the pair list did;
                    # "sqeuclidean" + sqrt is 10 % faster than "euclidean")
                    cdist(rows, cp[c0:c1], "sqeuclidean", out=d)
                    np.sqrt(d, out=d)
                    far = fbuf[:h * w].reshape(h, w)
                    np.greater_equal(d, r_out, out=far)
                    d += eps
                    np.divide(1.0, d, out=d)
                    if far.any():
                        np.copyto(d, 0.0, where=far)
                    if c0 < k0 + h:                # the diagonal: row k is column k0 + k
                        k_hi = min(h, c1 - k0)
                        f0 = k0 - c0
                        d.reshape(-1)[f0:f0 + k_hi * (w + 1):w + 1] = 0.0
                    aacc[q0:q1] += d @ cm[c0:c1]
                    t0 = max(c0, k0 + h)
                    if c1 > t0:
                        part = rm @ d[:, t0 - c0:]
                        t1 = min(c1, nown)
                        if t1 > t0:            # the cell's own later sinks
                            aacc[r0 + t0:r0 + t1] += part[:t1 - t0]
                        if c1 > nown:          # the other cells' sinks
                            u0 = max(t0, nown)
                            col_acc[u0 - nown:c1 - nown] += part[u0 - t0:]
                    max_block = max(max_block, h * w)
                    evaluated += h * w
            if nc > nown:
                aacc[idx[o0 - nc + nown:o0]] += col_acc          # the column indices are distinct
        c_lo = c_hi
    st["max_block_pairs"] = max(st["max_block_pairs"], max_block)
    st["dense_pairs_evaluated"] = evaluated


def _sparse_cell_sums(spos, sm, sk, sc, snb, before, fwd, r_out, eps, max_pairs, sacc, st):
    """The pairs between sinks of sparse cells (cell-sorted ``spos``).

    Chunks of consecutive sparse cells whose sinks' neighbourhood counts
    ``snb`` (sinks in the 5 x 5 x 5 cells around a cell: an upper bound on
    a sink's partners) add up to at most ``max_pairs``, which bounds the
    pairs of either query.  Pairs inside a chunk: `cKDTree.query_pairs` (each once);
    pairs between a chunk and the sparse sinks of the cells after it in key
    order within reach (its "band"): `cKDTree.sparse_distance_matrix` of the
    chunk against the band (each once).  A pair belongs to the chunk of its
    sink with the smaller cell key, so every pair is summed exactly once.
    """
    ncell = len(sk)
    per_cell = sc * snb
    csum = np.cumsum(per_cell)
    cstart = np.concatenate([[0], np.cumsum(sc)])
    c_lo = 0
    while c_lo < ncell:
        base = int(csum[c_lo - 1]) if c_lo else 0
        c_hi = int(np.searchsorted(csum, base + max_pairs, "right"))
        c_hi = min(max(c_hi, c_lo + 1), ncell)
        st["max_chunk_pairs"] = max(st["max_chunk_pairs"], int(csum[c_hi - 1]) - base)
        p0, p1 = int(cstart[c_lo]), int(cstart[c_hi])
        ck = sk[c_lo:c_hi]
        tree = cKDTree(spos[p0:p1])
        pairs = tree.query_pairs(r_out, output_type="ndarray")
        if len(pairs):
            i, j = pairs[:, 0], pairs[:, 1]
            del pairs
            d = spos[p0:p1][i] - spos[p0:p1][j]
            r = np.sqrt(np.einsum("ij,ij->i", d, d))
            del d
            keep = r < r_out                # query_pairs includes R == r_out
            i, j, r = i[keep], j[keep], r[keep]
            w = 1.0 / (r + eps)
            sacc[p0:p1] += np.bincount(i, weights=w * sm[p0 + j], minlength=p1 - p0)
            sacc[p0:p1] += np.bincount(j, weights=w * sm[p0 + i], minlength=p1 - p0)
            del i, j, r, w, keep
        # the band: sparse sinks after the chunk in the forward reach of its cells
        lo = [before(ck + 1)]
        hi = [before(ck + 3)]
        for off in fwd:
            lo.append(before(ck + (off - 2)))
            hi.append(before(ck + (off + 3)))
        lo = np.maximum(np.concatenate(lo), p1)
        hi = np.concatenate(hi)
        ok = hi > lo
        band = _union_ranges(lo[ok], hi[ok])
        if len(band):
            res = tree.sparse_distance_matrix(cKDTree(spos[band]), r_out, output_type="ndarray")
            i, j, r = res["i"], res["j"], res["v"]
            del res
            keep = r < r_out
            i, j, r = i[keep], j[keep], r[keep]
            w = 1.0 / (r + eps)
            sacc[p0:p1] += np.bincount(i, weights=w * sm[band[j]], minlength=p1 - p0)
            sacc[band] += np.bincount(j, weights=w * sm[p0 + i], minlength=len(band))
        c_lo = c_hi


def _union_ranges(lo, hi):
    """Sorted distinct indices covered by the ranges [lo, hi)."""
    if not len(lo):
        return np.zeros(0, np.intp)
    o = np.argsort(lo, kind="stable")
    lo, hi = lo[o], np.maximum.accumulate(hi[o])
    # merge: a range starts a new run when it begins after every earlier end
    new = np.empty(len(lo), bool)
    new[0] = True
    new[1:] = lo[1:] > hi[:-1]
    starts = lo[new]
    run = np.cumsum(new) - 1
    ends = np.zeros(len(starts), hi.dtype)
    np.maximum.at(ends, run, hi)
    return _concat_ranges(starts, ends)


def _onesided_sums(pos, mass, bound, r_out, eps, max_pairs, acc, st):
    """All pairs by chunks of sinks against all sinks (`sparse_distance_matrix`).

    Used only when the cells cannot be keyed (positions spread over more than
    ~1e6 cells per axis).  ``bound[k]`` >= the sinks within ``r_out`` of sink
    k (itself included); a chunk's bounds add up to at most ``max_pairs`` (one
    sink at least).
    """
    tree = cKDTree(pos)
    cum = np.concatenate([[0], np.cumsum(bound)])
    m = len(pos)
    s = 0
    while s < m:
        e = int(np.searchsorted(cum, cum[s] + max_pairs, "right")) - 1
        e = min(max(e, s + 1), m)
        st["max_chunk_pairs"] = max(st["max_chunk_pairs"], int(cum[e] - cum[s]))
        res = cKDTree(pos[s:e]).sparse_distance_matrix(tree, r_out, output_type="ndarray")
        i, j, r = res["i"], res["j"], res["v"]
        keep = (r < r_out) & (i + s != j)     # the query includes R == r_out and the sink itself
        i, j, r = i[keep], j[keep], r[keep]
        acc[s:e] += np.bincount(i, weights=mass[j] / (r + eps), minlength=e - s)
        s = e


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, r_pot_out=cu.LENGTH, epsilon=cu.LENGTH)
def local_potential_naive(pos, mass, r_pot_out=2.0, epsilon=0.05):
    """Eq. 4.1 by brute force over all pairs (O(N^2); the benchmark baseline).

    Same parameters and result as `local_potential`; rows are done in blocks
    to bound memory.
    """
    pos = np.asarray(pos, float)
    mass = np.asarray(mass, float)
    n = len(pos)
    phi = np.zeros(n)
    block = max(1, 2_000_000 // max(n, 1))
    for s in range(0, n, block):
        d = pos[s:s + block, None, :] - pos[None, :, :]
        r = np.sqrt(np.einsum("ijk,ijk->ij", d, d))
        w = np.where((r < r_pot_out) & (r > 0), 1.0 / (r + epsilon), 0.0)
        idx = np.arange(s, min(s + block, n))
        w[idx - s, idx] = 0.0
        phi[s:s + block] = -(w @ mass)
    return cu.G * phi


@cu.code_units(r_k=cu.LENGTH, r_sinks=cu.LENGTH, m_sinks=cu.MASS, r_pot_out=cu.LENGTH,
               epsilon=cu.LENGTH)
def enclosed_potential(r_k, r_sinks, m_sinks, r_pot_out=2.0, epsilon=0.05,
                       form="spherical", beyond="flat"):
    """Enclosed potential of candidates relative to a centre (thesis eq. 4.2).

    Parameters
    ----------
    r_k : float or ndarray
        Distance(s) of the candidate(s) from the cluster centre of mass [pc].
    r_sinks : ndarray, shape (M,)
        Distances from the same centre of the sinks that make the potential
        (all sinks, the candidate excluded) [pc]; those at or beyond
        ``r_pot_out`` are ignored.
    m_sinks : ndarray, shape (M,)
        Their masses [Msun].
    r_pot_out, epsilon : float
        Outer radius and smoothing length [pc].
    form : {"spherical", "literal"}
        Reading of eq. 4.2 (module docstring).
    beyond : {"flat", "none"}
        For ``r_k >= r_pot_out``: the value at ``r_pot_out`` (flat, the
        thesis text) or 0 (no potential from the cluster there).

    Returns
    -------
    float or ndarray
        Phi_enc [(pc/Myr)^2].
    """
    if form not in ENCLOSED_FORMS:
        raise ValueError(f"form must be one of {ENCLOSED_FORMS}, not {form!r}")
    if beyond not in BEYOND_FORMS:
        raise ValueError(f"beyond must be one of {BEYOND_FORMS}, not {beyond!r}")
    r_sinks = np.asarray(r_sinks, float)
    m_sinks = np.asarray(m_sinks, float)
    keep = r_sinks < r_pot_out
    rs, ms = r_sinks[keep], m_sinks[keep]
    order = np.argsort(rs, kind="stable")
    rs, ms = rs[order], ms[order]
    rk = np.minimum(np.atleast_1d(np.asarray(r_k, float)), r_pot_out)
    n_in = np.searchsorted(rs, rk, side="left")        # sinks with R_j < R_k
    if form == "spherical":
        m_in = np.concatenate([[0.0], np.cumsum(ms)])[n_in]
        w = ms / (rs + epsilon)
        ext = np.concatenate([np.cumsum(w[::-1])[::-1], [0.0]])[n_in]
        phi = m_in / (rk + epsilon) + ext
    else:
        w = ms / (rs + epsilon)
        inner = np.concatenate([[0.0], np.cumsum(w)])[n_in]
        m_out = np.concatenate([np.cumsum(ms[::-1])[::-1], [0.0]])[n_in]
        phi = inner + m_out / (rk + epsilon)
    phi = -cu.G * phi
    if beyond == "none":
        phi = np.where(np.atleast_1d(np.asarray(r_k, float)) >= r_pot_out, 0.0, phi)
    return phi if np.ndim(r_k) else float(phi[0])


def _sink_arrays(snap, ids=None):
    """Ids, positions and masses of a snapshot's live sinks (``ids`` replaces
    the file's; sinks kept in their slot after a merger are left out)."""
    s = snap.sinks
    if len(s) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0)
    ids = np.asarray(s["id"] if ids is None else ids, np.int64)
    live = ~merged_mask(s)
    return (ids[live], np.asarray(s["pos"], float)[live],
            np.asarray(s["mass"], float)[live])


@cu.code_units(r_pot_out=cu.LENGTH, epsilon=cu.LENGTH)
def potential_change_data(series, r_pot_out=2.0, epsilon=0.05):
    """The data of thesis Fig. 4.1: how local potentials change between snapshots.

    For every pair of successive snapshots (i, i+1) and every sink present in
    both (matched by ``id``) with a non-zero local potential at both, the mean
    of its two local potentials and their ratio.

    Parameters
    ----------
    series : sequence of `clustertrace.Snapshot`
        A `SnapshotSeries` or any time-ordered sequence of snapshots with sink
        columns ``pos``, ``mass`` and ``id``; where the files carry no sink
        ids (Phantom, sphNG) they are reconstructed as `clustertrace.trace`
        does (`clustertrace.sink_identity.sink_identities`).
    r_pot_out, epsilon : float or Quantity
        As in eq. 4.1 [pc].

    Returns
    -------
    pandas.DataFrame
        Columns ``sink`` (id), ``snapshot`` (i), ``t0``, ``t1`` [Myr],
        ``phi0_cgs``, ``phi1_cgs`` (local potentials at i and i+1),
        ``phi_mean_cgs`` = (phi0 + phi1) / 2 [cm^2 s^-2] and ``ratio`` =
        phi1 / phi0.  Fig. 4.1 plots ``ratio`` against ``phi_mean_cgs``.

    Notes
    -----
    The thesis also includes protosinks (gas particles that become sinks
    later); here only sinks are used.
    """
    r_out = float(cu.to_code(r_pot_out, cu.LENGTH, name="r_pot_out"))
    eps = float(cu.to_code(epsilon, cu.LENGTH, name="epsilon"))
    snaps = list(series)
    known = [None] * len(snaps)
    if any(len(s.sinks) and "id" not in s.sinks for s in snaps):
        from .sink_identity import sink_identities
        known = sink_identities(snaps)
    steps = []
    for snap, given in zip(snaps, known):
        ids, pos, mass = _sink_arrays(snap, given)
        phi = local_potential(pos, mass, r_out, eps) if len(ids) else np.zeros(0)
        steps.append((snap.time, ids, phi))
    return potential_change_table(steps)


def potential_change_table(steps):
    """Fig. 4.1 data from local potentials already computed.

    Parameters
    ----------
    steps : iterable of (time, ids, phi)
        Per snapshot in time order: time [Myr], sink ids and their local
        potentials [(pc/Myr)^2] (e.g. cached by a pipeline).

    Returns
    -------
    pandas.DataFrame
        As `potential_change_data`.
    """
    frames = []
    prev = None
    for i, (t, ids, phi) in enumerate(steps):
        ids = np.asarray(ids)
        phi = np.asarray(phi, float)
        if prev is not None:
            t0, ids0, phi0 = prev
            common, a, b = np.intersect1d(ids0, ids, return_indices=True)
            p0, p1 = phi0[a], phi[b]
            ok = (p0 < 0) & (p1 < 0)
            frames.append(pd.DataFrame({
                "sink": common[ok], "snapshot": i - 1, "t0": t0, "t1": t,
                "phi0_cgs": cu.potential_to_cgs(p0[ok]),
                "phi1_cgs": cu.potential_to_cgs(p1[ok])}))
        prev = (t, ids, phi)
    cols = ["sink", "snapshot", "t0", "t1", "phi0_cgs", "phi1_cgs"]
    df = (pd.concat(frames, ignore_index=True) if frames
          else pd.DataFrame({c: pd.Series(dtype=float) for c in cols}))
    df["phi_mean_cgs"] = 0.5 * (df["phi0_cgs"] + df["phi1_cgs"])
    df["ratio"] = df["phi1_cgs"] / df["phi0_cgs"]
    cc.annotate(df, "potential_change")
    return df


@cu.code_units(bins=cu.POTENTIAL_CGS_UNIT)
def potential_change_scatter(data, bins=None):
    """Scatter of the Fig. 4.1 ratio in bins of the mean potential.

    Parameters
    ----------
    data : pandas.DataFrame
        The result of `potential_change_data`.
    bins : array_like, optional
        Edges in -phi_mean [cm^2 s^-2] (positive, increasing); default 20
        logarithmic bins over the range of the data.

    Returns
    -------
    pandas.DataFrame
        One row per bin with ``phi_lo_cgs``, ``phi_hi_cgs`` (the bin's
        potentials, negative, lo deeper), ``n``, ``median_ratio`` and
        ``scatter`` (half the 16-84 % range of ln(ratio)).  Virialised,
        clustered sinks show a scatter that grows with depth; Phi_bg is
        chosen where it rises above the level of the shallow, distributed
        sinks (thesis 4.1.4).
    """
    x = -np.asarray(data["phi_mean_cgs"], float)
    lr = np.log(np.asarray(data["ratio"], float))
    if bins is None:
        if len(x) == 0:
            bins = np.array([1.0, 10.0])
        else:
            bins = np.logspace(np.log10(x.min()), np.log10(x.max()) * (1 + 1e-12), 21)
    bins = np.asarray(bins, float)
    which = np.digitize(x, bins) - 1
    rows = []
    for b in range(len(bins) - 1):
        sel = which == b
        n = int(sel.sum())
        if n:
            q16, q50, q84 = np.percentile(lr[sel], [16, 50, 84])
        else:
            q16 = q50 = q84 = np.nan
        rows.append({"phi_lo_cgs": -bins[b + 1], "phi_hi_cgs": -bins[b], "n": n,
                     "median_ratio": float(np.exp(q50)), "scatter": 0.5 * (q84 - q16)})
    return pd.DataFrame(rows)
